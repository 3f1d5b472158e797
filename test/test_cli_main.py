"""`prb solve` and `prb estimate` as interfaces.md states them."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.cli.main import main as prb
from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1, TABLE3, RodSpec

ROOT = Path(__file__).resolve().parent.parent


def write_loads(path, rows, header='fx,fy,fz,mx,my,mz'):
    path.write_text(header + '\n' + '\n'.join(','.join(str(v) for v in r) for r in rows) + '\n')


def read_tips(path):
    with open(path) as fh:
        r = csv.DictReader(fh)
        assert r.fieldnames == ['x', 'y', 'z']
        return np.array([[float(row[c]) for c in 'xyz'] for row in r])


def test_solve_csv_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    loads = np.hstack(
        [
            rng.uniform(-4e-3, 4e-3, (12, 3)),
            np.zeros((12, 1)),
            rng.uniform(-2.5e-4, 2.5e-4, (12, 2)),
        ]
    )
    write_loads(tmp_path / 'l.csv', loads)
    assert (
        prb(
            [
                'solve',
                '--params',
                str(ROOT / 'config/prb_table1.yaml'),
                '--loads',
                str(tmp_path / 'l.csv'),
                '--out',
                str(tmp_path / 't.csv'),
            ]
        )
        == 0
    )
    tips = read_tips(tmp_path / 't.csv')
    ref = solve_tip_loads(TABLE1, PAPER_FEA_ROD, loads[:, :3], loads[:, 3:]).kin.tip
    np.testing.assert_allclose(tips, ref, atol=1e-12)


def test_solve_overrides_and_column_order(tmp_path):
    write_loads(
        tmp_path / 'l.csv', [[0, 1e-4, 0, 0, 0, 0, 'ignored']], header='mz,fx,my,fz,mx,fy,note'
    )
    args = [
        'solve',
        '--loads',
        str(tmp_path / 'l.csv'),
        '--out',
        str(tmp_path / 't.csv'),
        '--length',
        '0.052',
        '--youngs-modulus',
        '3e8',
        '--second-moment',
        '6.836e-13',
        '--prb',
        '0.1184,1.8895,5.6053,2.0106,5.0667',
    ]
    assert prb(args) == 0
    ref = solve_tip_loads(
        TABLE3, RodSpec(0.052, 3e8, 6.836e-13), [[1e-4, 0, 0]], [[0, 0, 0]]
    ).kin.tip
    np.testing.assert_allclose(read_tips(tmp_path / 't.csv'), ref, atol=1e-12)


def test_solve_bad_input_is_a_clear_error(tmp_path, capsys):
    write_loads(tmp_path / 'l.csv', [[0, 0, 0, 0, 0]], header='fx,fy,fz,mx,my')
    assert (
        prb(
            [
                'solve',
                '--params',
                str(ROOT / 'config/prb_table1.yaml'),
                '--loads',
                str(tmp_path / 'l.csv'),
                '--out',
                str(tmp_path / 't.csv'),
            ]
        )
        == 2
    )
    assert 'missing column(s) mz' in capsys.readouterr().err
    write_loads(tmp_path / 'l.csv', [[0, 'nan', 0, 0, 0, 0]])
    assert (
        prb(
            [
                'solve',
                '--params',
                str(ROOT / 'config/prb_table1.yaml'),
                '--loads',
                str(tmp_path / 'l.csv'),
                '--out',
                str(tmp_path / 't.csv'),
            ]
        )
        == 2
    )
    assert 'finite' in capsys.readouterr().err
    assert (
        prb(['solve', '--loads', str(tmp_path / 'l.csv'), '--out', str(tmp_path / 't.csv')]) == 2
    )
    assert 'no PRB parameters' in capsys.readouterr().err


def test_estimate_json(tmp_path):
    out = tmp_path / 'o.json'
    assert (
        prb(
            [
                'estimate',
                '--scenario',
                str(ROOT / 'config/example_scenario.json'),
                '--out',
                str(out),
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    assert d['converged'] is True and d['residual'] < 1e-8 and d['solve_time_s'] > 0
    assert np.shape(d['contact_forces']) == (2, 3) and len(d['shape']) >= 25
    assert np.shape(d['joint_positions']) == (13, 3)          # 3 segments × 4 links + base
    s = json.loads((ROOT / 'config/example_scenario.json').read_text())
    for c, f in zip(s['contacts'], d['contact_forces']):
        assert f[0] == 0.0
    np.testing.assert_allclose(d['shape'][-1], d['tip_position'], atol=1e-9)
    np.testing.assert_allclose(d['shape'][0], [0, 0, 0], atol=1e-12)


def test_estimate_with_tip_loads_and_no_contacts(tmp_path):
    s = {
        'length': 0.05,
        'youngs_modulus': 350e6,
        'second_moment': 4.91e-14,
        'prb': {
            'gamma1': 0.1699,
            'k_eta2': 2.5064,
            'k_eta3': 4.8339,
            'k_theta2': 2.4914,
            'k_theta3': 5.0303,
        },
        'contacts': [],
        'tip_force': [0, 0, 1e-3],
        'tip_moment': [0, 0, 0],
    }
    (tmp_path / 's.json').write_text(json.dumps(s))
    assert (
        prb(
            ['estimate', '--scenario', str(tmp_path / 's.json'), '--out', str(tmp_path / 'o.json')]
        )
        == 0
    )
    d = json.loads((tmp_path / 'o.json').read_text())
    ref = solve_tip_loads(TABLE1, PAPER_FEA_ROD, [[0, 0, 1e-3]], [[0, 0, 0]]).kin.tip[0]
    np.testing.assert_allclose(d['tip_position'], ref, atol=1e-12)
    assert d['contact_forces'] == []


@pytest.mark.graph
def test_every_verb_has_help():
    import importlib.util
    from prb_estimator.cli.main import VERBS
    present = [
        v for v in VERBS if importlib.util.find_spec(f'prb_estimator.cli.verbs.{v}') is not None
    ]
    assert {'solve', 'estimate', 'reference', 'fit', 'demo', 'bag', 'report'} <= set(present)
    for verb in present:
        r = subprocess.run(
            [sys.executable, '-m', 'prb_estimator.cli.main', verb, '--help'],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        assert r.returncode == 0 and 'usage: prb ' + verb in r.stdout
