"""Check that colcon builds the package and installs its executables in lib/prb_estimator."""
import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent


def console_scripts():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
            getattr(t, 'id', '') == 'CONSOLE_SCRIPTS' for t in node.targets
        ):
            return [ast.literal_eval(e).split('=')[0].strip() for e in node.value.elts]
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS list')


def test_colcon_build_installs_executables(tmp_path):
    src = tmp_path / 'ws' / 'src' / 'prb_estimator'
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            '.venv',
            '.git',
            'build',
            'install',
            'log',
            'out',
            '__pycache__',
            '.pytest_cache',
            '.hypothesis',
        ),
    )
    colcon = Path(sys.executable).parent / 'colcon'
    env = dict(os.environ, COLCON_HOME=str(tmp_path / 'colcon_home'))
    r = subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=tmp_path / 'ws', env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    install = tmp_path / 'ws' / 'install' / 'prb_estimator'
    libexec = install / 'lib' / 'prb_estimator'
    names = console_scripts()
    assert 'prb' in names
    for name in names:
        assert (libexec / name).is_file(), f'{name} not installed in lib/prb_estimator'
    assert (install / 'share' / 'prb_estimator' / 'package.xml').is_file()
    assert (
        install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'prb_estimator'
    ).is_file()
    assert list((install / 'share' / 'prb_estimator' / 'config').glob('*.yaml'))
    launch = install / 'share' / 'prb_estimator' / 'launch' / 'sim_lab.launch.py'
    assert launch.is_file()
    # valid Python (launch itself is not installed here)
    compile(launch.read_text(), str(launch), 'exec')
    # the installed tool runs from the install space
    env['PYTHONPATH'] = str(next((install / 'lib').glob('python3*/site-packages')))
    r = subprocess.run(
        [sys.executable, str(libexec / 'prb'), '--help'], env=env, capture_output=True, text=True
    )
    assert r.returncode == 0 and 'solve' in r.stdout
