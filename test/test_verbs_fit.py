"""
`prb fit` end to end.

The params YAML it writes is read by `load_params_file`, `prb solve --params` and a `prb estimate`
scenario; bad input gives a clear error; the report PNGs.
"""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from prb_estimator.cli.main import main as prb
from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1
from prb_estimator.core.parameters.estimator_node import load_params_file
from prb_estimator.core.rod import PAPER_ROD
from prb_estimator.core.rod import solve as rod_solve
from prb_estimator.core.rod.datasets import random_loads, write_tip_csv

ROOT = Path(__file__).resolve().parent.parent
GEOM = ['--length', '0.05', '--youngs-modulus', '350e6', '--second-moment', '4.91e-14']


@pytest.fixture(scope='module')
def data_csv(tmp_path_factory):
    loads = random_loads(120, seed=11)
    r = rod_solve(PAPER_ROD, loads[:, :3], loads[:, 3:], steps=32, store_shape=False)
    path = tmp_path_factory.mktemp('fit') / 'data.csv'
    write_tip_csv(path, loads, r.tip_position)
    return path, loads, r.tip_position


def read_tips(path):
    with open(path) as fh:
        return np.array([[float(row[c]) for c in 'xyz'] for row in csv.DictReader(fh)])


def test_fit_yaml_round_trip_into_prb_solve(data_csv, tmp_path):
    path, loads, tips = data_csv
    out = tmp_path / 'fit.yaml'
    assert (
        prb(
            [
                'fit',
                '--data',
                str(path),
                '--out',
                str(out),
                '--params',
                str(ROOT / 'config/prb_table1.yaml'),
                '--quiet',
            ]
        )
        == 0
    )
    doc = yaml.safe_load(out.read_text())
    rp = doc['/**']['ros__parameters']                      # the ROS params-file form of config/
    assert set(rp['prb']) == {'gamma1', 'k_eta2', 'k_eta3', 'k_theta2', 'k_theta3'}
    assert rp['prb_set'] == '' and rp['length'] == 0.05 and rp['second_moment'] == 4.91e-14
    params, rod = load_params_file(out)
    assert (rod.length, rod.youngs_modulus, rod.second_moment) == (
        0.05,
        350e6,
        4.91e-14,
    ) and params.n_links == 4
    lcsv = tmp_path / 'loads.csv'
    lcsv.write_text(
        'fx,fy,fz,mx,my,mz\n'
        + '\n'.join(','.join(repr(float(v)) for v in r) for r in loads)
        + '\n'
    )
    assert (
        prb(
            ['solve', '--params', str(out), '--loads', str(lcsv), '--out', str(tmp_path / 't.csv')]
        )
        == 0
    )
    got = read_tips(tmp_path / 't.csv')
    np.testing.assert_allclose(
        got, solve_tip_loads(params, rod, loads[:, :3], loads[:, 3:]).kin.tip, atol=1e-12
    )
    fitted = np.linalg.norm(got - tips, axis=1).mean()
    table1 = np.linalg.norm(
        solve_tip_loads(TABLE1, rod, loads[:, :3], loads[:, 3:]).kin.tip - tips, axis=1
    ).mean()
    assert fitted < table1


@pytest.mark.parametrize('model,links', [('general', 4), ('links', 5)])
def test_list_form_yaml_into_solve_and_estimate(data_csv, tmp_path, model, links):
    path, loads, _ = data_csv
    out = tmp_path / 'fit.yaml'
    assert (
        prb(
            [
                'fit',
                '--data',
                str(path),
                '--out',
                str(out),
                '--model',
                model,
                '--links',
                str(links),
                '--max-evaluations',
                '60',
                '--quiet',
                *GEOM,
            ]
        )
        == 0
    )
    rp = yaml.safe_load(out.read_text())['/**']['ros__parameters']
    assert set(rp['prb']) == {'gamma', 'k_eta', 'k_theta'} and len(rp['prb']['gamma']) == links
    assert sum(rp['prb']['gamma']) == pytest.approx(1.0, abs=1e-12)
    params, rod = load_params_file(out)
    assert params.n_links == links
    lcsv = tmp_path / 'loads.csv'
    lcsv.write_text(
        'fx,fy,fz,mx,my,mz\n'
        + '\n'.join(','.join(repr(float(v)) for v in r) for r in loads[:5])
        + '\n'
    )
    assert (
        prb(
            ['solve', '--params', str(out), '--loads', str(lcsv), '--out', str(tmp_path / 't.csv')]
        )
        == 0
    )
    # the `prb` object of a scenario: two fixtures on a 110 mm manipulator of this material
    scen = {
        'length': 0.110,
        'youngs_modulus': rod.youngs_modulus,
        'second_moment': rod.second_moment,
        'prb': rp['prb'],
        'contacts': [
            {'arc_length': 0.04, 'position': [0.0399, 0.001, 0.001]},
            {'arc_length': 0.08, 'position': [0.0797, 0.002, 0.003]},
        ],
        'tip_force': [0, 0, -1e-3],
        'tip_moment': [0, 0, 0],
    }
    (tmp_path / 's.json').write_text(json.dumps(scen))
    assert (
        prb(
            ['estimate', '--scenario', str(tmp_path / 's.json'), '--out', str(tmp_path / 'e.json')]
        )
        == 0
    )
    est = json.loads((tmp_path / 'e.json').read_text())
    assert est['converged'] and len(est['joint_positions']) == 3 * links + 1


def test_fit_errors_are_clear(data_csv, tmp_path, capsys):
    path, _, _ = data_csv
    assert prb(['fit', '--data', str(path), '--out', str(tmp_path / 'a.yaml'), '--quiet']) == 2
    assert 'rod geometry missing' in capsys.readouterr().err
    bad = tmp_path / 'bad.csv'
    bad.write_text('fx,fy,fz,mx,my,mz\n0,0,0,0,0,0\n')
    assert (
        prb(['fit', '--data', str(bad), '--out', str(tmp_path / 'a.yaml'), '--quiet', *GEOM]) == 2
    )
    assert 'missing column' in capsys.readouterr().err
    assert (
        prb(
            [
                'fit',
                '--data',
                str(path),
                '--out',
                str(tmp_path / 'a.yaml'),
                '--init',
                'nosuch',
                *GEOM,
            ]
        )
        == 2
    )
    assert '--init' in capsys.readouterr().err
    assert prb(['fit', '--data', str(path), '--out', str(tmp_path / 'a.yaml'), '--model', 'links',
                '--links', '1', *GEOM]) == 2
    assert not (tmp_path / 'a.yaml').exists()


@pytest.mark.graph
def test_fit_help():
    r = subprocess.run(
        [sys.executable, '-m', 'prb_estimator.cli.main', 'fit', '--help'],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 0 and '--data' in r.stdout and '--report' in r.stdout


def test_report_pngs(data_csv, tmp_path):
    from prb_estimator.core.fitting.report import write_report
    _, loads, tips = data_csv
    write_report(tmp_path / 'rep', TABLE1, PAPER_FEA_ROD, loads, tips)
    for f in ('tip_error_histogram.png', 'example_shapes.png', 'multi_load.png'):
        data = (tmp_path / 'rep' / f).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20000
    summ = json.loads((tmp_path / 'rep' / 'summary.json').read_text())
    assert summ['tip_error_m']['fitted PRB']['n'] == len(loads)
    assert len(summ['multi_load']['fitted PRB']['scenarios']) == 3
