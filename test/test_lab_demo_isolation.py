"""
In `lab` no truth parameter reaches the estimator side.

The truth is drawn inside sim_rig_node's process from its seed; the estimator, coil node, tracker
and force-sensor nodes get byte-identical nominal configuration whatever the seed, and only what
the lab measured (the Hall-probe field map, `constraints`, sensor frames, images).
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import prb_estimator.ros.bringup as bringup
from prb_estimator.lab import demo
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.sim.realism import LabProfile, Nominal, draw_truth, hall_probe_field_map

ROOT = Path(__file__).resolve().parent.parent


class _NoProcess:
    """
    Stands in for a node process.

    sim_rig_node 'creates' its pty links and field map, nothing runs.
    """

    def __init__(self, cmd, **kw):
        self.cmd, self.pid, self.returncode = cmd, 0, None
        if 'prb_estimator.ros.nodes.sim_rig_node' in cmd:
            params = yaml.safe_load(Path(cmd[cmd.index('--params-file') + 1]).read_text())['/**'][
                'ros__parameters'
            ]
            pty = Path(params['pty_dir'])
            pty.mkdir(parents=True, exist_ok=True)
            for k in (1, 2):
                (pty / f'fixture_{k}').touch()
            if params.get('field_map_out'):
                Path(params['field_map_out']).parent.mkdir(parents=True, exist_ok=True)
                Path(params['field_map_out']).touch()

    def poll(self):
        return None


def demo_graph(tmp_path, monkeypatch, seed, realism='lab'):
    """Return the demo's node command lines and parameter files for one seed (nothing started)."""
    monkeypatch.setattr(bringup.subprocess, 'Popen', _NoProcess)
    out = tmp_path / 'run'                       # the same output folder for every seed
    logs = tmp_path / f'logs_{realism}_{seed}'
    b = bringup.Bringup(40, logs)
    demo.start_nodes(b, out, demo.DemoOptions(out=out, realism=realism, seed=seed))
    files = {f.name: f.read_bytes() for f in logs.glob('*_params.yaml')}
    cmds = {k: [a.replace(str(logs), 'LOGS') for a in p.cmd] for k, p in b.procs.items()}
    b.procs.clear()
    return cmds, files


def test_estimator_side_configuration_does_not_depend_on_the_seed(tmp_path, monkeypatch):
    cmds1, files1 = demo_graph(tmp_path, monkeypatch, 1)
    cmds2, files2 = demo_graph(tmp_path, monkeypatch, 2)
    sim = '_sim_rig_node_params.yaml'
    estimator_side = [k for k in cmds1 if k != 'sim_rig_node']
    # (the fused estimator starts after the calibration: its spec is checked in
    # test_the_fused_estimators_model_beyond_the_paper_is_nominal)
    assert sorted(estimator_side) == ['coil_field_node', 'fixture_1/k3d40_node',
                                      'fixture_2/k3d40_node', 'stereo_tracker_node']
    for k in estimator_side:                      # same command line, same packaged params files
        assert cmds1[k] == cmds2[k], k
    assert set(files1) == set(files2) and len(files1) == 5
    for name in files1:
        if name != sim:
            assert files1[name] == files2[name], name          # byte-identical
            assert b'realism' not in files1[name] and b'lab.' not in files1[name]
    # only the sim gets the seed; the coil node gets the path of the lab's calibration (a
    # measurement)
    p1 = yaml.safe_load(files1[sim])['/**']['ros__parameters']
    p2 = yaml.safe_load(files2[sim])['/**']['ros__parameters']
    assert {k for k in p1 if p1[k] != p2[k]} == {'realism_seed', 'seed'}
    assert p1['realism'] == 'lab'
    coil = yaml.safe_load(files1['_coil_field_node_params.yaml'])['/**']['ros__parameters']
    assert coil['field_map'] == p1['field_map_out']
    # the estimator is configured with the nominal values, which the drawn truths are not
    doc = yaml.safe_load((ROOT / 'config' / 'estimator.yaml').read_text())
    est = next(v for k, v in doc.items() if k.endswith('estimator_node'))['ros__parameters']
    nominal = Nominal(est['youngs_modulus'], est['dipole_moment'], est['magnet_mass'])
    for seed in (1, 2):
        t = draw_truth(LabProfile(), seed, nominal, 6, 2)
        assert (
            t.youngs_modulus != est['youngs_modulus'] and t.dipole_moment != est['dipole_moment']
        )
        assert t.magnet_mass != est['magnet_mass']


def test_ideal_graph_simulates_the_nominal_model(tmp_path, monkeypatch):
    _, files = demo_graph(tmp_path, monkeypatch, 1, realism='ideal')
    sim = yaml.safe_load(files['_sim_rig_node_params.yaml'])['/**']['ros__parameters']
    coil = yaml.safe_load(files['_coil_field_node_params.yaml'])['/**']['ros__parameters']
    assert (
        sim.get('realism', 'ideal') == 'ideal'
        and not sim.get('field_map_out')
        and 'field_map' not in coil
    )


@pytest.mark.graph
def test_estimator_side_modules_do_not_load_the_simulated_truth():
    code = (
        'import sys; import prb_estimator.ros.nodes.estimator_node, '
        'prb_estimator.ros.nodes.coil_field_node, '
        'prb_estimator.ros.nodes.stereo_tracker_node, prb_estimator.ros.nodes.k3d40_node; '
        "print(sorted(m for m in sys.modules if m.startswith('prb_estimator.core.sim')))"
    )
    r = subprocess.run(
        [sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == '[]'


def test_the_field_map_file_holds_only_measurements(tmp_path):
    """
    What coil_field_node loads.

    A grid of per-ampere fields (no gains, no truth parameters); two seeds' calibrations differ by
    the probe noise only.
    """
    cfg = load_coil_config()
    nominal = Nominal(300e6, 0.176, 1.52e-3)
    maps = []
    for seed in (1, 2):
        truth = draw_truth(LabProfile(), seed, nominal, 6, 2)
        path = tmp_path / f'map_{seed}.npz'
        hall_probe_field_map(truth, cfg, seed).save_npz(path)
        with np.load(path) as z:
            assert sorted(z.files) == ['field_per_ampere', 'names', 'origin', 'spacing']
            maps.append(z['field_per_ampere'])
    rel = np.linalg.norm(maps[0] - maps[1], axis=-1) / np.linalg.norm(maps[0], axis=-1)
    assert 0 < np.median(rel) < 0.005                # the probe noise, averaged by the fit


def test_the_fused_estimators_model_beyond_the_paper_is_nominal():
    """
    Check that the fused estimator's model beyond the paper is nominal.

    The fused estimator's magnet length and tube weight are the catheter's datasheet
    values, the same for every seed and profile; the sim's truth takes its own from its lab.*
    parameters (changing those does not reach the estimator).
    """
    import dataclasses
    from prb_estimator.lab import comparison as lc
    from prb_estimator.core.model import catheter
    assert lc.LAB_MODEL == {
        'magnet_length': catheter.MAGNET_LENGTH,
        'tube_linear_density': catheter.TUBE_LINEAR_DENSITY,
    }
    spec = lc.fused_estimator_spec('table1', (0.03, 0.06), {'youngs_modulus': 3.1e8})
    assert {k: spec.params[k] for k in lc.LAB_MODEL} == lc.LAB_MODEL
    nominal = Nominal(catheter.YOUNGS_MODULUS, catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS)
    other = dataclasses.replace(LabProfile(), magnet_length=0.006, tube_linear_density=1e-3)
    t = draw_truth(other, 3, nominal, 6, 2)
    assert (t.magnet_length, t.linear_density) == (0.006, 1e-3)
