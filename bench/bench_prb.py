"""
Speed of the PRB solves: ours against scipy's root, like for like, in one run.

(a) one clamped segment under a smoothly varying tip load;
(b) three segments, two fixtures and a magnetic tip load (the paper's Sec. 4.3 set-up).
Baseline: scipy.optimize.root (hybr, finite-difference Jacobian) on our own residual
(Equilibrium.residual_scalar) and on the same equations written literally (4×4 transforms and
adjoints, as the paper's MATLAB fsolve would), each from the same start as ours:
  warm: the previous frame's solution (ours starts there too, with its kept inverse Jacobian);
  cold: the straight, unloaded configuration (zero);
  jump: the solution of a distant load case (a jump in the loads after steady tracking).
Prints medians and p99 in ms and the ratios; writes JSON (bench/results/bench_prb.json).

    .venv/bin/python bench/bench_prb.py [--frames N] [--json PATH]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import root

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib  # noqa: E402
from prb_estimator.core.estimation.config import ManipulatorConfig  # noqa: E402
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator  # noqa: E402
from prb_estimator.core.model.chain import Chain  # noqa: E402
from prb_estimator.core.model.equilibrium import Equilibrium  # noqa: E402
from prb_estimator.core.model.loads import Loads  # noqa: E402
from prb_estimator.core.model.solvers import WarmSolver, solve  # noqa: E402
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1, TABLE3, RodSpec  # noqa: E402
from prb_estimator.core.screw import rot_y, rot_z, transform  # noqa: E402


def naive_residual(eq: Equilibrium, z: np.ndarray) -> np.ndarray:
    """
    Evaluate the same equations written literally (the naive baseline).

    The same equations written literally, as a first implementation (or the paper's MATLAB)
    would: 4×4 transform products for the kinematics (Eqs. 1–2), the space Jacobian from adjoints
    (Eqs. 10–11) and τ = Jᵀ W summed block-triangularly (Eq. 15).
    """
    ch, loads, n = eq.chain, eq.loads, eq.chain.n_dof
    x = z * eq.col_scale
    theta, lam = x[:n], x[n:]
    T = transform(ch.base_rotation, ch.base_position)
    ends, j = [], 0
    for k in range(ch.n_seg):
        for i in range(ch.params.n_links):
            if i > 0:
                T = (
                    T
                    @ transform(rot_y(theta[j]), np.zeros(3))
                    @ transform(rot_z(theta[j + 1]), np.zeros(3))
                )
                j += 2
            T = T @ transform(np.eye(3), [ch.link_lengths[k, i], 0, 0])
        ends.append(T)
    J = ch.space_jacobian_adjoint(theta)
    F = (
        np.zeros((ch.n_seg, 3))
        if loads.forces is None
        else np.array(loads.forces, dtype=float).reshape(ch.n_seg, 3)
    )
    M = (
        np.zeros((ch.n_seg, 3))
        if loads.moments is None
        else np.array(loads.moments, dtype=float).reshape(ch.n_seg, 3)
    )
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


def baseline(eq: Equilibrium, fast: bool, x_start=None):
    """
    Solve with scipy.optimize.root on the naive (or on our fast) residual.

    scipy.optimize.root (hybr, finite-difference Jacobian) on the naive (or on our fast)
    residual from x_start (unscaled; default zero); returns (seconds, final scaled residual).
    """
    fun = (
        (lambda z: eq.residual_scalar(z.tolist())[0])
        if fast
        else (lambda z: naive_residual(eq, z))
    )
    z0 = np.zeros(eq.n_unknowns) if x_start is None else np.asarray(x_start) / eq.col_scale
    t = time.perf_counter()
    r = root(fun, z0, method='hybr', options={'xtol': 1e-12})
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
    ap.add_argument(
        '--baseline-frames', type=int, default=40, help='frames for the naive-residual baseline'
    )
    ap.add_argument('--jumps', type=int, default=100)
    benchlib.add_json_argument(ap, 'bench_prb')
    args = ap.parse_args(argv)
    run = benchlib.Run('bench_prb', argv if argv is not None else sys.argv[1:])
    n = args.frames

    # (a) one segment, tip load
    chain = Chain(TABLE1, [PAPER_FEA_ROD.length], PAPER_FEA_ROD.EI)
    F, M = sequence_a(n)
    out = {
        'one_segment': measure(
            '(a) one segment, tip load',
            chain,
            [Loads(forces=F[k][None], moments=M[k][None]) for k in range(n)],
            args,
        )
    }

    # (b) three segments, two fixtures, magnetic tip
    cfg = ManipulatorConfig(
        rod=RodSpec(0.082, 3e8, 6.836e-13),
        params=TABLE3,
        contact_arc_lengths=(0.03, 0.06),
        dipole_moment=0.176,
        magnet_mass=1.5e-3,
        gravity=(0.0, 0.0, -9.81),
    )
    contacts = [np.array([0.0299, 0.0015, -0.001]), np.array([0.0597, 0.004, -0.0015])]
    est = FixtureForceEstimator(cfg)
    B, G = sequence_b(n)
    out['three_segments'] = measure(
        '(b) three segments, two fixtures, magnetic tip',
        est.chain,
        [est.loads(contacts, field=B[k], gradient=G[k]) for k in range(n)],
        args,
    )
    run.write(out, args.json)
    return 0


def measure(title, chain, loads, args) -> dict:
    """
    Warm over the whole sequence, cold on a spread subset, jumps between distant frames.

    Each against root from the same start (our residual on every timed frame, the naive residual on
    `baseline_frames` of them).
    """
    n = len(loads)
    rng = np.random.default_rng(3)
    ws = WarmSolver(chain)
    t_ours = {'warm': [], 'cold': [], 'jump': []}
    t_root = {k: [] for k in t_ours}
    t_naive = {k: [] for k in t_ours}
    bad = {'ours': 0, 'root_ours': 0, 'root_naive': 0}
    every_naive = max(1, n // args.baseline_frames)
    prev = None
    for k, L in enumerate(loads):                      # warm: the previous solution as start
        t = time.perf_counter()
        s = ws.solve(L)
        t_ours['warm'].append(time.perf_counter() - t)
        bad['ours'] += not s.converged[0]
        if prev is not None:
            eq = Equilibrium(chain, L)
            _time(t_root['warm'], bad, 'root_ours', baseline(eq, True, prev))
            if k % every_naive == 0:
                _time(t_naive['warm'], bad, 'root_naive', baseline(eq, False, prev))
        prev = s.x[0]
    stats_warm = dict(
        chord=ws.chord_solves, refreshes=ws.refreshes, full=ws.full_solves, jumps=ws.jumps
    )
    cold_idx = np.linspace(0, n - 1, min(n, 200)).astype(int)
    for i, k in enumerate(cold_idx):                   # cold: from zero
        t = time.perf_counter()
        s = solve(chain, loads[k])
        t_ours['cold'].append(time.perf_counter() - t)
        bad['ours'] += not s.converged[0]
        eq = Equilibrium(chain, loads[k])
        _time(t_root['cold'], bad, 'root_ours', baseline(eq, True))
        if i % max(1, len(cold_idx) // args.baseline_frames) == 0:
            _time(t_naive['cold'], bad, 'root_naive', baseline(eq, False))
    for i in range(args.jumps):                        # jump: from a distant frame's solution
        a = int(rng.integers(n))
        b = (a + n // 4 + int(rng.integers(n // 2))) % n
        jw = WarmSolver(chain)
        xa = jw.solve(loads[a]).x[0]
        t = time.perf_counter()
        s = jw.solve(loads[b])
        t_ours['jump'].append(time.perf_counter() - t)
        bad['ours'] += not s.converged[0]
        eq = Equilibrium(chain, loads[b])
        _time(t_root['jump'], bad, 'root_ours', baseline(eq, True, xa))
        if i % max(1, args.jumps // args.baseline_frames) == 0:
            _time(t_naive['jump'], bad, 'root_naive', baseline(eq, False, xa))
    res = {
        'unknowns': int(Equilibrium(chain, loads[0]).n_unknowns),
        'warm_solver': stats_warm,
        'failures': bad,
    }
    for start in t_ours:
        res[start] = {
            'ours': benchlib.stats_ms(t_ours[start]),
            'root_our_residual': benchlib.stats_ms(t_root[start]),
            'root_naive_residual': benchlib.stats_ms(t_naive[start]),
        }
        res[start]['speedup_vs_root_our_residual'] = benchlib.ratio(
            res[start]['root_our_residual'], res[start]['ours']
        )
        res[start]['speedup_vs_root_naive_residual'] = benchlib.ratio(
            res[start]['root_naive_residual'], res[start]['ours']
        )
    report(title, res)
    return res


def _time(times, bad, key, result):
    dt, res = result
    bad[key] += not res <= 1e-9
    times.append(dt)


def report(title, res):
    print(title, f'({res["unknowns"]} unknowns)')
    for start, what in (
        ('warm', 'previous solution'),
        ('cold', 'zero'),
        ('jump', 'a distant solution'),
    ):
        r = res[start]
        o, b, nv = r['ours'], r['root_our_residual'], r['root_naive_residual']
        print(
            f'  {start} (from {what}): ours median {o["median_ms"]:.4f} ms p99 {o["p99_ms"]:.4f} '
            f'ms ({o["n"]});  '
            f'root on our residual {b["median_ms"]:.4f} / {b["p99_ms"]:.4f} ms -> '
            f'{r["speedup_vs_root_our_residual"]:.2f}x;  '
            f'root on the naive residual {nv["median_ms"]:.3f} ms ({nv["n"]}) -> '
            f'{r["speedup_vs_root_naive_residual"]:.1f}x'
        )
    w = res['warm_solver']
    print(
        f'  warm solver over the sequence: chord {w["chord"]}, refreshes {w["refreshes"]}, jumps '
        f'{w["jumps"]}, '
        f'full {w["full"]}; '
        f'not converged: {res["failures"]}'
    )


if __name__ == '__main__':
    sys.exit(main())
