"""Speed of the PRB solves (issue 2): warm and cold against a naive baseline in the same run.

(a) one clamped segment under a smoothly varying tip load;
(b) three segments, two fixtures and a magnetic tip load (the paper's Sec. 4.3 set-up).
Baseline: scipy.optimize.root (hybr, finite-difference Jacobian) on the same equations, started
from zero, as the paper did with MATLAB's fsolve. Prints medians and p99 in ms.

    .venv/bin/python bench/bench_prb.py [--frames N]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import root

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prb_estimator.estimator import ManipulatorConfig, ShapeEstimator  # noqa: E402
from prb_estimator.model.chain import Chain  # noqa: E402
from prb_estimator.model.equilibrium import Equilibrium, Loads, WarmSolver, solve  # noqa: E402
from prb_estimator.model.params import PAPER_FEA_ROD, TABLE1, TABLE3, RodSpec  # noqa: E402
from prb_estimator.screw import rot_y, rot_z, transform  # noqa: E402


def stats(ts):
    a = np.asarray(ts) * 1e3
    return np.median(a), np.percentile(a, 99)


def naive_residual(eq: Equilibrium, z: np.ndarray) -> np.ndarray:
    """The same equations written literally, as a first implementation (or the paper's MATLAB)
    would: 4×4 transform products for the kinematics (Eqs. 1–2), the space Jacobian from adjoints
    (Eqs. 10–11) and τ = Jᵀ W summed block-triangularly (Eq. 15)."""
    ch, loads, n = eq.chain, eq.loads, eq.chain.n_dof
    x = z * eq.col_scale
    theta, lam = x[:n], x[n:]
    T = transform(ch.base_rotation, ch.base_position)
    ends, j = [], 0
    for k in range(ch.n_seg):
        for i in range(ch.params.n_links):
            if i > 0:
                T = T @ transform(rot_y(theta[j]), np.zeros(3)) @ transform(rot_z(theta[j + 1]), np.zeros(3))
                j += 2
            T = T @ transform(np.eye(3), [ch.link_lengths[k, i], 0, 0])
        ends.append(T)
    J = ch.space_jacobian_adjoint(theta)
    F = np.zeros((ch.n_seg, 3)) if loads.forces is None else np.array(loads.forces, dtype=float).reshape(ch.n_seg, 3)
    M = np.zeros((ch.n_seg, 3)) if loads.moments is None else np.array(loads.moments, dtype=float).reshape(ch.n_seg, 3)
    for k, f in enumerate(loads.fixtures):
        F[f.point] += np.asarray(f.held) @ lam[2 * k:2 * k + 2]
    if loads.magnet is not None:
        mu, Fm, Mm = loads.magnet.wrench(ends[-1][None, :3, :3])
        F[-1] += Fm[0]
        M[-1] += Mm[0]
    tau = np.zeros(n)
    for k in range(ch.n_seg):
        W = np.concatenate([F[k], M[k] + np.cross(ends[k][:3, 3], F[k])])      # Eq. 13
        tau += ch.distal[:, k] * (J.T @ W)                                     # Eq. 14–15
    r = [(ch.stiffness * theta - tau) / ch.stiffness]
    for f in loads.fixtures:
        r.append((ends[f.point][:3, 3] - f.position) @ np.asarray(f.held) / ch.total_length)
    return np.concatenate(r)


def baseline(eq: Equilibrium, fast: bool):
    """scipy.optimize.root (hybr, finite-difference Jacobian) from zero on the naive (or on our
    fast) residual; returns (seconds, final scaled residual)."""
    fun = (lambda z: eq.residual_scalar(z.tolist())[0]) if fast else (lambda z: naive_residual(eq, z))
    t = time.perf_counter()
    r = root(fun, np.zeros(eq.n_unknowns), method='hybr', options={'xtol': 1e-12})
    dt = time.perf_counter() - t
    return dt, float(np.max(np.abs(eq.evaluate(r.x[None], jacobian=False)[0])))


def sequence_a(n):
    t = np.linspace(0, 2 * np.pi, n)
    F = np.stack([2e-3 * np.sin(t), 3e-3 * np.cos(1.3 * t), 3e-3 * np.sin(0.7 * t + 1)], 1)
    M = np.stack([np.zeros_like(t), 2e-4 * np.sin(0.9 * t), 2e-4 * np.cos(1.1 * t)], 1)
    return F, M


def sequence_b(n):
    t = np.linspace(0, 2 * np.pi, n)
    B = np.stack([0.004 * np.sin(t), 0.015 * np.cos(t), 0.008 * np.sin(2 * t)], 1)
    G = np.zeros((n, 3, 3))
    G[:, 0, 0] = 0.1 * np.sin(t)
    G[:, 1, 1] = -0.2 * np.sin(t)
    G[:, 2, 2] = 0.1 * np.sin(t)
    return B, G


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--frames', type=int, default=2000)
    ap.add_argument('--baseline-frames', type=int, default=40)
    args = ap.parse_args(argv)
    n = args.frames

    # (a) one segment, tip load
    chain = Chain(TABLE1, [PAPER_FEA_ROD.length], PAPER_FEA_ROD.EI)
    F, M = sequence_a(n)
    measure('(a) one segment, tip load', chain, [Loads(forces=F[k][None], moments=M[k][None]) for k in range(n)],
            cold_frames=400, baseline_frames=args.baseline_frames)

    # (b) three segments, two fixtures, magnetic tip
    cfg = ManipulatorConfig(rod=RodSpec(0.082, 3e8, 6.836e-13), params=TABLE3, contact_arc_lengths=(0.03, 0.06),
                            dipole_moment=0.176, magnet_mass=1.5e-3, gravity=(0.0, 0.0, -9.81))
    contacts = [np.array([0.0299, 0.0015, -0.001]), np.array([0.0597, 0.004, -0.0015])]
    est = ShapeEstimator(cfg)
    B, G = sequence_b(n)
    measure('(b) three segments, two fixtures, magnetic tip', est.chain,
            [est.loads(contacts, field=B[k], gradient=G[k]) for k in range(n)],
            cold_frames=200, baseline_frames=args.baseline_frames)
    return 0


def measure(title, chain, loads, cold_frames: int, baseline_frames: int) -> None:
    """Warm over the whole sequence, cold and both baselines on evenly spread subsets."""
    n = len(loads)
    ws = WarmSolver(chain)
    warm, cold, base, base_fast, bad = [], [], [], [], 0
    for L in loads:
        t = time.perf_counter()
        s = ws.solve(L)
        warm.append(time.perf_counter() - t)
        bad += not s.converged[0]
    for L in loads[::max(1, n // cold_frames)]:
        t = time.perf_counter()
        s = solve(chain, L)
        cold.append(time.perf_counter() - t)
        bad += not s.converged[0]
    for L in loads[::max(1, n // baseline_frames)]:
        base.append(check(baseline(Equilibrium(chain, L), fast=False)))
        base_fast.append(check(baseline(Equilibrium(chain, L), fast=True)))
    report(title, warm, cold, base, base_fast, bad, ws)


def check(result):
    dt, res = result
    if not res < 1e-6:
        print(f'  (baseline ended at residual {res:.2e})')
    return dt


def report(title, warm, cold, base, base_fast, bad, ws):
    wm, wp = stats(warm)
    cm, cp = stats(cold)
    bm, bp = stats(base)
    fm, fp = stats(base_fast)
    print(title)
    print(f'  ours, warm   median {wm:8.4f} ms   p99 {wp:8.4f} ms   ({len(warm)} frames; chord {ws.chord_solves}, '
          f'refreshes {ws.refreshes}, full {ws.full_solves}; unconverged {bad})')
    print(f'  ours, cold   median {cm:8.4f} ms   p99 {cp:8.4f} ms   ({len(cold)} frames)')
    print(f'  baseline: root from zero, FD Jacobian, naive residual  median {bm:8.3f} ms   p99 {bp:8.3f} ms')
    print(f'  baseline: root from zero, FD Jacobian, our residual    median {fm:8.3f} ms   p99 {fp:8.3f} ms')
    print(f'  speed-up (medians) over the naive baseline: warm {bm / wm:7.1f}x, cold {bm / cm:6.1f}x;  '
          f'over root on our residual: warm {fm / wm:6.1f}x, cold {fm / cm:5.1f}x')


if __name__ == '__main__':
    sys.exit(main())
