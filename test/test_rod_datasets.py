"""Reference data sets, their files, and the `prb reference` verb."""
import argparse
import csv

import numpy as np
import pytest

from prb_estimator.cli.verbs import reference
from prb_estimator.core.rod import PAPER_ROD, PointLoad, Rod, solve
from prb_estimator.core.rod import datasets as ds


def run_verb(argv):
    p = argparse.ArgumentParser(prog='prb reference')
    reference.add_arguments(p)
    return reference.main(p.parse_args(argv))


def test_paper_grid_levels_and_order():
    g = ds.paper_grid()
    assert g.shape == (7776, 6)
    assert np.all(g[:, 3] == 0.0)
    f = np.linspace(-4e-3, 4e-3, 6)
    m = np.linspace(-0.25e-3, 0.25e-3, 6)
    for j, levels in zip((0, 1, 2, 4, 5), (f, f, f, m, m)):
        assert np.allclose(np.unique(g[:, j]), levels)
    assert len({tuple(r) for r in g}) == 7776
    assert np.allclose(g[0], [-4e-3, -4e-3, -4e-3, 0, -2.5e-4, -2.5e-4])
    assert np.allclose(g[1], [-4e-3, -4e-3, -4e-3, 0, -2.5e-4, -1.5e-4])   # Mz fastest


def test_paper_rod_constants_are_si():
    assert PAPER_ROD.length == 0.05
    assert PAPER_ROD.EI_y == pytest.approx(350e6 * 4.91e-2 * 1e-12)


def test_random_loads_are_seeded_and_in_range():
    a = ds.random_loads(200, seed=5, force_range=(-1e-3, 2e-3), moment_range=1e-4)
    b = ds.random_loads(200, seed=5, force_range=(-1e-3, 2e-3), moment_range=1e-4)
    c = ds.random_loads(200, seed=6, force_range=(-1e-3, 2e-3), moment_range=1e-4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a[:, :3].min() >= -1e-3 and a[:, :3].max() <= 2e-3
    assert np.all(np.abs(a[:, 4:]) <= 1e-4) and np.all(a[:, 3] == 0)
    with pytest.raises(ValueError):
        ds.random_loads(3, force_range=(2.0, 1.0))


def test_csv_round_trip_and_reader_checks(tmp_path):
    loads = ds.random_loads(7, seed=1)
    d = ds.tip_dataset(loads, steps=16)
    p = tmp_path / 'd.csv'
    ds.write_tip_csv(p, d.loads, d.tips)
    with open(p) as fh:
        assert fh.readline().strip() == 'fx,fy,fz,mx,my,mz,x,y,z'
    l2, t2 = ds.read_tip_csv(p)
    assert np.array_equal(l2, loads) and np.array_equal(t2, d.tips)
    bad = tmp_path / 'bad.csv'
    bad.write_text('fx,fy,fz,mx,my,mz,x,y\n1,2,3,4,5,6,7,8\n')
    with pytest.raises(ValueError, match='missing column'):
        ds.read_tip_csv(bad)
    bad.write_text('fx,fy,fz,mx,my,mz,x,y,z\n1,2,3,4,5,6,7,8,oops\n')
    with pytest.raises(ValueError, match=':2: not a number'):
        ds.read_tip_csv(bad)


def test_verb_random_with_shapes(tmp_path):
    out, shp = tmp_path / 'r.csv', tmp_path / 'r.npz'
    rc = run_verb(['--random', '6', '--seed', '2', '--out', str(out), '--shapes', str(shp),
                   '--steps', '16', '--quiet'])
    assert rc == 0
    loads, tips = ds.read_tip_csv(out)
    assert loads.shape == (6, 6)
    z = ds.read_shapes_npz(shp)
    assert np.allclose(z['positions'][:, -1], tips)
    assert np.allclose(z['positions'][:, 0], 0.0)
    # the rows are the rod's answer for those loads
    one = solve(PAPER_ROD, loads[3, :3], loads[3, 3:], steps=16)
    assert np.allclose(one.tip_position[0], tips[3], atol=1e-13)


def test_verb_grid_small_levels_and_material_overrides(tmp_path):
    out = tmp_path / 'g.csv'
    rc = run_verb(
        [
            '--grid',
            'paper',
            '--levels',
            '2',
            '--out',
            str(out),
            '--length',
            '0.06',
            '--youngs-modulus',
            '2e8',
            '--second-moment',
            '5e-14',
            '--steps',
            '16',
            '--quiet',
        ]
    )
    assert rc == 0
    loads, tips = ds.read_tip_csv(out)
    assert loads.shape == (32, 6)
    rod = Rod(0.06, 2e8, 5e-14)
    ref = solve(rod, loads[:, :3], loads[:, 3:], steps=16)
    assert np.allclose(ref.tip_position, tips, atol=1e-13)


def test_verb_multi_load_json_and_csv(tmp_path):
    js = tmp_path / 'm.json'
    assert run_verb(['--multi-load', 'fig4', '--out', str(js), '--quiet']) == 0
    doc = ds.read_multi_load_json(js)
    assert doc['length'] == pytest.approx(0.11)
    sc = doc['scenarios'][0]
    assert np.allclose(sc['point_loads'][0]['force'], [0, 5.15e-3, 0])
    assert sc['converged'] and len(sc['shape']) == 25
    assert np.allclose(sc['shape'][-1], sc['tip_position'])
    # the shape samples lie at their arc lengths: chord lengths add up to at most L
    pts = np.array(sc['shape'])
    assert np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() <= 0.11 + 1e-12
    # the load point position is the rod's point at that arc length (independent solve)
    rod = Rod(0.11, 350e6, 4.91e-14)
    pl = [PointLoad(p['arc_length'], p['force'], p['moment']) for p in sc['point_loads']]
    ref = solve(rod, sc['tip_force'], sc['tip_moment'], point_loads=pl, steps=64)
    k = int(np.argmin(np.abs(ref.s - 0.04)))
    assert np.allclose(ref.positions[0, k], sc['point_loads'][0]['position'], atol=1e-8)
    cs = tmp_path / 'm.csv'
    assert run_verb(['--multi-load', '4', '--seed', '1', '--out', str(cs), '--quiet']) == 0
    with open(cs) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 3 and list(rows[0])[:2] == ['scenario', 'arc_length']


def test_verb_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match='length'):
        run_verb(['--random', '3', '--length', '-1', '--out', str(tmp_path / 'x.csv'), '--quiet'])
    with pytest.raises(ValueError, match='arc-lengths'):
        run_verb(
            [
                '--multi-load',
                '2',
                '--arc-lengths',
                '0.2',
                '--out',
                str(tmp_path / 'x.csv'),
                '--quiet',
            ]
        )
    with pytest.raises(ValueError, match='fig4'):
        run_verb(['--multi-load', 'lots', '--out', str(tmp_path / 'x.csv'), '--quiet'])
    with pytest.raises(SystemExit):
        run_verb(['--random', '3'])    # --out is required


def test_progress_line(capsys):
    import io
    buf = io.StringIO()
    pr = ds.Progress('x', stream=buf)
    pr(5, 10)
    pr(10, 10)
    text = buf.getvalue()
    assert '5/10 cases' in text and '10/10 cases' in text and 'ETA' in text and text.endswith('\n')
