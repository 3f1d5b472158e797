"""
The compiled kernels' switch (prb_estimator.core.compiled) and the offline tools' warm-up.

PRB_ESTIMATOR_KERNELS=pure selects the pure path and says so; `python -m
prb_estimator.core.compiled` (what `make venv` runs) compiles every kernel into the cache and
exits 0; `prb estimate` and `prb bag replay` warm the kernels before anything is timed, and a
warm-up that fails is one line with exit status 1, no traceback.
"""
import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

from prb_estimator.cli.main import main as prb
from prb_estimator.core import compiled

ROOT = Path(__file__).resolve().parent.parent


def test_the_pure_environment_selects_the_pure_path_and_says_so(monkeypatch, capsys):
    monkeypatch.setenv(compiled.ENV, 'pure')
    assert compiled.wanted() == 'pure' and not compiled.active()
    assert compiled.describe() == f'pure ({compiled.ENV}=pure)'
    # nothing to warm: warm, at once, and `python -m prb_estimator.core.compiled` compiles nothing
    assert compiled.is_warm() and compiled.warm_up() == 0.0
    assert compiled.main() == 0
    assert 'nothing to compile' in capsys.readouterr().out
    with compiled.forced(False):                   # and forced off, whatever the environment
        monkeypatch.delenv(compiled.ENV)
        assert not compiled.active() and compiled.describe() == 'pure (forced)'


def test_any_other_value_asks_for_the_compiled_kernels(monkeypatch):
    for value in ('compiled', '', 'COMPILED', 'fast'):
        monkeypatch.setenv(compiled.ENV, value)
        assert compiled.wanted() == 'compiled'
        assert compiled.active() == compiled.available()
        assert compiled.describe().startswith('compiled' if compiled.available() else 'pure')


@pytest.mark.filterwarnings('ignore:.*found in sys.modules:RuntimeWarning')
def test_run_as_a_module_it_calls_the_package_modules_main(monkeypatch):
    """`python -m` runs a copy named __main__: the warmers are registered with the package's."""
    calls = []
    monkeypatch.setattr(compiled, 'main', lambda argv=None: calls.append(argv) or 0)
    with pytest.raises(SystemExit) as exc:
        runpy.run_module('prb_estimator.core.compiled', run_name='__main__')
    assert exc.value.code == 0 and calls == [None]


@pytest.mark.graph
def test_python_m_compiles_the_kernels_and_exits_0():
    # (the suite's environment: with PRB_ESTIMATOR_KERNELS=pure it has nothing to compile)
    r = subprocess.run([sys.executable, '-m', 'prb_estimator.core.compiled'], cwd=ROOT,
                       env={**os.environ, 'PYTHONPATH': str(ROOT)}, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    if compiled.active():
        assert 'prb_estimator kernels: compiled and cached in' in r.stdout, r.stdout
    else:
        assert 'nothing to compile' in r.stdout, r.stdout


def failing_warm_up():
    raise ImportError('libLLVM.so: cannot open shared object file\n(the loader\'s details)')


def test_prb_estimate_warms_the_kernels_first(monkeypatch, tmp_path, capsys):
    calls = []
    monkeypatch.setattr(compiled, 'warm_up', lambda: calls.append(1) or 0.0)
    out = tmp_path / 'out.json'
    assert prb(['estimate', '--scenario', str(ROOT / 'config/example_scenario.json'),
                '--out', str(out)]) == 0
    assert calls == [1] and out.exists()
    monkeypatch.setattr(compiled, 'warm_up', failing_warm_up)
    assert prb(['estimate', '--scenario', str(ROOT / 'config/example_scenario.json'),
                '--out', str(tmp_path / 'not.json')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'Traceback' not in err, err
    assert ('prb estimate: error: the compiled kernels failed to warm up (ImportError: '
            'libLLVM.so: cannot open shared object file;') in err, err
    assert not (tmp_path / 'not.json').exists()


def test_prb_bag_replay_warms_the_kernels_before_it_reads_the_bag(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(compiled, 'warm_up', failing_warm_up)
    assert prb(['bag', 'replay', str(tmp_path / 'no_bag'), '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err
    assert err.startswith('prb bag: error: the compiled kernels failed to warm up (ImportError: '
                          'libLLVM.so: cannot open shared object file;'), err
    assert 'Traceback' not in err and err.count('\n') == 1, err
