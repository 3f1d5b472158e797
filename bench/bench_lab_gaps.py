"""
Which of the lab's gaps costs what, in-process and without the ROS graph.

The demo's simulated rig (the Cosserat rod with the lab truth's features switched on one at a time)
driven by the demo's field sequence through the coil inverse, estimated positions-only (fixtures
exact) and fused (fixtures with 0.2 mm, the tracked shape with 0.1 mm) with the truth's own E, |μ|,
tilt and mass (an oracle calibration: what remains is the model-form error of each gap).
    .venv/bin/python bench/bench_lab_gaps.py [--seed 1] [--steps 40] [--cases all]

Prints the mean per-axis (y, z) contact-force error and the fraction inside 2σ per case.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from prb_estimator.lab import graph as lab_graph  # noqa: E402
from prb_estimator.core.coils.inverse import CurrentSolver  # noqa: E402
from prb_estimator.core.coils.model import load_coil_config  # noqa: E402
from prb_estimator.core.estimation.fused import (  # noqa: E402
    ContactMeasurement,
    FusedEstimator,
    Measurements,
)
from prb_estimator.core.estimation.config import ManipulatorConfig  # noqa: E402
from prb_estimator.core.model import catheter  # noqa: E402
from prb_estimator.core.model.params import NAMED, RodSpec  # noqa: E402
from prb_estimator.core.screw import quaternion_to_rotation  # noqa: E402
from prb_estimator.core.sim.experiment import paper_sequence  # noqa: E402
from prb_estimator.core.sim.realism import (  # noqa: E402
    LabProfile,
    Nominal,
    draw_truth,
    hall_probe_field_map,
)
from prb_estimator.core.sim.rig import RigConfig, SimRig  # noqa: E402

CASES = {
    'point magnet, no weight, rigid fixtures': dict(
        magnet_length=0.0, linear_density=0.0, fixture_compliance=0.0
    ),
    '+ tube weight': dict(magnet_length=0.0, fixture_compliance=0.0),
    '+ 8 mm magnet': dict(linear_density=0.0, fixture_compliance=0.0),
    '+ compliant fixtures': dict(magnet_length=0.0, linear_density=0.0),
    'all three': dict(),
}


# the tracked shape: (1 + κ) r + t + noise
TRACKER = dict(stretch=0.0, offset=np.zeros(3), noise=0.1e-3)
FUSED = dict(shape_sigma=0.1e-3)


def run_case(
    seed: int, steps: int, overrides: dict, estimator_extra: dict, coil_truth: bool = False
):
    cfg_coils = load_coil_config(ROOT / 'config' / 'coils.yaml')
    nominal = Nominal(catheter.YOUNGS_MODULUS, catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS)
    truth = draw_truth(LabProfile(), seed, nominal, len(cfg_coils.names), 2)
    truth = dataclasses.replace(truth, **overrides)
    coils = truth.coil_model(cfg_coils) if coil_truth else cfg_coils.dipole_model()
    pose = lab_graph.BASE_POSE
    R = quaternion_to_rotation(np.asarray(pose[3:]))
    rig = SimRig(
        RigConfig(
            youngs_modulus=truth.youngs_modulus,
            dipole_moment=truth.dipole_moment,
            magnet_mass=truth.magnet_mass,
            base_position=tuple(pose[:3]),
            base_rotation=R,
            magnet_length=truth.magnet_length,
            dipole_direction=tuple(truth.dipole_direction),
            linear_density=truth.linear_density,
            fixture_compliance=truth.fixture_compliance,
        ),
        coils,
    )
    est_coils = (
        hall_probe_field_map(truth, cfg_coils, seed) if coil_truth else cfg_coils.dipole_model()
    )
    solver = CurrentSolver(est_coils, cfg_coils.max_current)
    d = truth.dipole_direction
    from prb_estimator.core.estimation.config import dipole_direction
    tz = np.arcsin(np.clip(d[1], -1, 1))
    ty = np.arctan2(-d[2], d[0])
    cfg = ManipulatorConfig(
        RodSpec(catheter.LENGTH, truth.youngs_modulus, catheter.SECOND_MOMENT),
        NAMED['table1'],
        catheter.CONTACT_ARC_LENGTHS,
        truth.dipole_moment,
        truth.magnet_mass,
        tuple(R.T @ np.asarray(catheter.GRAVITY)),
        dipole_direction=dipole_direction(ty, tz),
        **estimator_extra,
    )
    assert np.allclose(cfg.dipole_direction, d, atol=1e-9), (cfg.dipole_direction, d)
    pos_est, fused = FusedEstimator(cfg), FusedEstimator(cfg)
    targets = rig.fixture_targets
    rng = np.random.default_rng(seed)
    measured = targets + rng.normal(0, 0.2e-3, targets.shape) * [0, 1, 1]
    seq = paper_sequence(169)[::max(1, 169 // steps)]
    tip_w = R @ rig._rest_centre + np.asarray(pose[:3])
    errs = {'positions': [], 'fused': []}
    inside = []
    for st in seq:
        mu_w = truth.dipole_moment * (
            R @ (rig.truth.tip_rotation if rig.truth is not None else np.eye(3)) @ d
        )
        amps = solver.solve(st.field, tip_w, force=st.force, moment=mu_w).currents
        t = rig.step(amps)
        if not t.converged:
            continue
        tip_w = R @ t.tip_position + np.asarray(pose[:3])
        A_B, A_G = est_coils.matrices(tip_w[None])
        Bw, Gw = (A_B @ amps)[0], (A_G @ amps)[0]
        Bb, Gb = R.T @ Bw, R.T @ Gw @ R
        m_pos = Measurements(Bb, Gb, [ContactMeasurement(p, 0.0) for p in targets])
        track = (
            t.shape * (1 + TRACKER['stretch'])
            + TRACKER['offset']
            + rng.normal(0, TRACKER['noise'], t.shape.shape)
        )
        m_fused = Measurements(
            Bb,
            Gb,
            [ContactMeasurement(p, 0.2e-3) for p in measured],
            track,
            FUSED['shape_sigma'],
            shape_offset_sigma=0.5e-3,
            field_sigma=0.02,
            stiffness_sigma=0.03,
        )
        for key, fe, m in (('positions', pos_est, m_pos), ('fused', fused, m_fused)):
            e = fe.estimate(m)
            if not e.converged:
                continue
            err = (e.contact_forces - t.contact_forces)[:, 1:]
            errs[key].append(np.abs(err).mean())
            if key == 'fused':
                sd = np.sqrt(np.diagonal(e.force_covariance, axis1=1, axis2=2))[:, 1:]
                inside.append(np.abs(err) <= 2 * sd)
    return {k: 1e3 * float(np.mean(v)) for k, v in errs.items()} | {
        'inside': float(np.mean(inside))
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--steps', type=int, default=40)
    ap.add_argument('--cases', nargs='*', default=None)
    ap.add_argument('--models', nargs='*', default=['paper', 'modelled'])
    ap.add_argument('--tracker-stretch', type=float, default=0.0)
    ap.add_argument('--tracker-offset', type=float, nargs=3, default=[0.0, 0.0, 0.0])
    ap.add_argument('--shape-sigma', type=float, default=0.1e-3)
    ap.add_argument(
        '--lab-coils',
        action='store_true',
        help="the truth's Biot–Savart coils with gain errors, "
        'the estimator on the Hall-probe field map',
    )
    a = ap.parse_args(argv)
    TRACKER.update(stretch=a.tracker_stretch, offset=np.asarray(a.tracker_offset))
    FUSED.update(shape_sigma=a.shape_sigma)
    models = {'paper': {}, 'modelled': dict(magnet_length=catheter.MAGNET_LENGTH,
                                            tube_linear_density=catheter.TUBE_LINEAR_DENSITY)}
    for name, ov in CASES.items():
        if a.cases and name not in a.cases:
            continue
        for mname in a.models:
            r = run_case(a.seed, a.steps, ov, models[mname], coil_truth=a.lab_coils)
            print(
                f'{name:<42} {mname:<9} positions-only {r["positions"]:6.2f} mN   fused '
                f'{r["fused"]:6.2f} mN   '
                f'in 2σ {100 * r["inside"]:4.0f} %',
                flush=True,
            )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
