"""
Validation of PRB parameters against the reference rod on multi-load scenarios.

The scenarios are the paper's Fig. 4 and Sec. 4.3: shape under known loads, and loads recovered
from fixture positions. For every scenario (point forces at intermediate arc lengths plus a tip
load on a rod):
1. forward: the multi-segment PRB (Eq. 15; segments cut at the load points) under the same loads;
   shape error against the rod's centreline by Eq. (29) (both curves resampled to 25 points by
   arc length; the mean per point and the sum);
2. inverse: the rod's deformed positions at the load points become fixtures of the PRB estimator
   (lateral y, z held; Sec. 4.3) with the tip load known; the fixtures' reaction forces (the force
   each exerts on the manipulator) are compared with the rod's applied point loads.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.solvers import solve
from prb_estimator.core.model.params import PRBParams, RodSpec
from prb_estimator.core.model.shape import resample_curve
from prb_estimator.core.rod import PointLoad, Rod
from prb_estimator.core.rod import solve as rod_solve


@dataclass
class MultiLoadCase:
    name: str
    arc_lengths: np.ndarray          # (P,) intermediate load points, m
    applied_forces: np.ndarray       # (P, 3) the rod's point loads, N
    tip_force: np.ndarray
    tip_moment: np.ndarray
    rod_shape: np.ndarray            # (S, 3) dense rod centreline, m
    rod_load_points: np.ndarray      # (P + 1, 3), tip last
    prb_joints: np.ndarray           # forward PRB joints (n_pts, 3)
    prb_load_points: np.ndarray      # (P + 1, 3)
    shape_error_mean: float          # Eq. 29 per point (m), forward
    shape_error_sum: float           # Eq. 29 sum over the 25 points (m)
    shape_error_max: float
    fixture_joints: np.ndarray       # PRB joints with the fixtures
    reactions: np.ndarray            # (P, 3) fixture forces on the manipulator, N
    reaction_error: np.ndarray       # (P, 3) reactions − applied, N
    reaction_error_percent: np.ndarray   # (P,) |reaction − applied| / |applied| · 100
    fixture_shape_error_mean: float
    converged: bool


def _shape_errors(reference: np.ndarray, joints: np.ndarray, n: int = 25):
    a, _ = resample_curve(reference, n)
    b, _ = resample_curve(joints, n)
    d = np.linalg.norm(a - b, axis=1)
    return float(d.mean()), float(d.sum()), float(d.max())


def solve_rods(rod: Rod, scenarios, dense: int = 221, steps: int = 96):
    """
    Return the rod's dense centreline and load-point positions (tip last) of every scenario.

    Solved in one batch per set of load arc lengths.
    """
    groups: dict = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault(tuple(float(s) for s in sc.arc_lengths), []).append(i)
    res = [None] * len(scenarios)
    for arcs, idx in groups.items():
        P = len(arcs)
        F = np.array([np.asarray(scenarios[i].forces, dtype=float).reshape(P, 3) for i in idx])
        M = np.array(
            [
                (
                    np.zeros((P, 3))
                    if scenarios[i].moments is None
                    else np.asarray(scenarios[i].moments, dtype=float).reshape(P, 3)
                )
                for i in idx
            ]
        )
        r = rod_solve(
            rod,
            np.array([scenarios[i].tip_force for i in idx], dtype=float),
            np.array([scenarios[i].tip_moment for i in idx], dtype=float),
            point_loads=[PointLoad(s, F[:, k], M[:, k]) for k, s in enumerate(arcs)],
            steps=steps,
        )
        if not r.converged.all():
            bad = [scenarios[idx[j]].name for j in np.flatnonzero(~r.converged)]
            raise RuntimeError(f'the reference rod did not converge for scenario(s) {bad}')
        shapes = r.sample(np.linspace(0.0, rod.length, dense))
        pts = np.concatenate([r.sample(list(arcs)), r.tip_position[:, None]], axis=1)
        for j, i in enumerate(idx):
            res[i] = (shapes[j], pts[j])
    return res


def multi_load_validation(params: PRBParams, rod: Rod, scenarios, dense: int = 221,
                          steps: int = 96, rod_results=None) -> list:
    """
    Run both comparisons for each `MultiLoadScenario` (prb_estimator.core.rod.datasets) on `rod`.

    `rod_results`: the rod solutions of an earlier call (`solve_rods`) to reuse.
    """
    spec = RodSpec(rod.length, rod.youngs_modulus, rod.second_moment)
    EI = spec.EI
    scenarios = list(scenarios)
    rod_results = rod_results or solve_rods(rod, scenarios, dense, steps)
    out = []
    for sc, (rod_shape, rod_pts) in zip(scenarios, rod_results):
        arcs = np.asarray(sc.arc_lengths, dtype=float)
        Fp = np.asarray(sc.forces, dtype=float).reshape(len(arcs), 3)
        Mp = (
            np.zeros_like(Fp)
            if sc.moments is None
            else np.asarray(sc.moments, dtype=float).reshape(len(arcs), 3)
        )
        tf, tm = np.asarray(sc.tip_force, dtype=float), np.asarray(sc.tip_moment, dtype=float)
        # 1. forward multi-segment PRB under the same loads (Eq. 15)
        seg = np.diff(np.concatenate([[0.0], arcs, [rod.length]]))
        chain = Chain(params, seg, EI)
        F = np.concatenate([Fp, tf[None]])[None]
        M = np.concatenate([Mp, tm[None]])[None]
        sol = solve(chain, Loads(forces=F, moments=M))
        joints = sol.kin.joints[0]
        em, es, ex = _shape_errors(rod_shape, joints)
        # 2. loads from the fixture positions (Sec. 4.3); the tip load is known
        if np.any(np.abs(Mp) > 0):
            raise ValueError(
                f'scenario {sc.name}: fixtures exert no moment; point moments cannot be recovered'
            )
        cfg = ManipulatorConfig(
            rod=spec, params=params, contact_arc_lengths=tuple(float(s) for s in arcs)
        )
        est = FixtureForceEstimator(cfg).estimate(
            contacts=list(rod_pts[:-1]), tip_force=tf, tip_moment=tm, warm=False
        )
        react = est.contact_forces
        rerr = react - Fp
        pct = 100.0 * np.linalg.norm(rerr, axis=1) / np.maximum(np.linalg.norm(Fp, axis=1), 1e-300)
        fm, _, _ = _shape_errors(rod_shape, est.joint_positions)
        out.append(
            MultiLoadCase(
                name=sc.name,
                arc_lengths=arcs,
                applied_forces=Fp,
                tip_force=tf,
                tip_moment=tm,
                rod_shape=rod_shape,
                rod_load_points=rod_pts,
                prb_joints=joints,
                prb_load_points=sol.kin.load_points[0],
                shape_error_mean=em,
                shape_error_sum=es,
                shape_error_max=ex,
                fixture_joints=est.joint_positions,
                reactions=react,
                reaction_error=rerr,
                reaction_error_percent=pct,
                fixture_shape_error_mean=fm,
                converged=bool(sol.converged[0] and est.converged),
            )
        )
    return out


def multi_load_table(cases, label: str = '') -> str:
    """Return a readable table (mm, mN) of `multi_load_validation` results."""
    mm, mN = 1e3, 1e3
    head = f'{label}\n' if label else ''
    lines = [head + f'{"scenario":<8} {"shape mean":>10} {"sum(25)":>8} {"max":>7}  '
             f'{"fixt. shape":>11}  reaction force errors per load point (applied → PRB, mN; %)']
    for c in cases:
        parts = []
        for k in range(len(c.arc_lengths)):
            a, p = c.applied_forces[k] * mN, c.reactions[k] * mN
            parts.append(f'F{k + 1} ({a[1]:.2f},{a[2]:.2f})→({p[1]:.2f},{p[2]:.2f}) '
                         f'{c.reaction_error_percent[k]:.1f} %')
        lines.append(
            f'{c.name:<8} {c.shape_error_mean * mm:8.3f}mm {c.shape_error_sum * mm:8.2f} '
            f'{c.shape_error_max * mm:7.3f}  {c.fixture_shape_error_mean * mm:9.3f}mm  '
            + '; '.join(parts)
            + ('' if c.converged else '  NOT CONVERGED')
        )
    se = np.mean([c.shape_error_mean for c in cases]) * mm
    pe = np.concatenate([c.reaction_error_percent for c in cases])
    lines.append(
        f'mean over scenarios: shape {se:.3f} mm (paper, PRB vs FEA: 0.36 mm); '
        'reaction-force error '
        f'{pe.mean():.2f} % mean, {pe.max():.2f} % max'
    )
    return '\n'.join(lines)
