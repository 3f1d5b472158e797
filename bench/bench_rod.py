"""
Benchmark the reference rod on the paper grid (7776 tip loads).

Benchmark of the reference rod on the paper grid (7776 tip loads), run as
`.venv/bin/python bench/bench_rod.py`.

Reports, all measured in this run:
- wall time and cases/s of the batched shooting solver on the whole grid (median and p99 over
  repeats), Newton iterations, RK4 steps;
- the compiled march (kernels.rod) against the pure numpy loop, like for like in this run: grid
  cases solved one at a time (as the simulated rig solves), cold and warm-started from the same
  solution, alternating between the paths; and the whole grid batched once on the pure path;
- the convergence of the tip position with the step count: error against a 4x finer reference
  on a random subset of the grid (max and mean, mm), and the observed order;
- a naive baseline: scipy.integrate.solve_ivp (RK45, tight tolerances) + scipy.optimize.root per
  case, timed on a subset (median, p99 per case) and EXTRAPOLATED to the grid (labelled so in
  the output and the JSON), and its agreement;
- the end-to-end check of Sec. 3.2: mean tip error of the paper's Table 1 PRB against the rod.
Writes JSON (bench/results/bench_rod.json).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchlib  # noqa: E402
from prb_estimator.core import compiled  # noqa: E402
from prb_estimator.core.rod import DEFAULT_STEPS, PAPER_ROD, Rod, solve  # noqa: E402
from prb_estimator.core.rod.datasets import paper_grid  # noqa: E402

TABLE1 = (0.1699, 2.5064, 4.8339, 2.4914, 5.0303)


def naive_case(rod: Rod, F, M):
    """One case the textbook way: solve_ivp on the 18-state ODE, root on n(0), m(0)."""
    K = rod.stiffness
    L = rod.length

    def rhs(s, y):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        u = (R.T @ m) / K
        uh = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        dR = R @ uh
        dr = R[:, 0]
        return np.concatenate([dr, dR.ravel(), np.zeros(3), -np.cross(dr, n)])

    def shoot(x):
        y0 = np.concatenate([np.zeros(3), np.eye(3).ravel(), x[:3] * rod.EI_y / L ** 2,
                             x[3:] * rod.EI_y / L])
        sol = solve_ivp(rhs, (0.0, L), y0, rtol=1e-10, atol=1e-13)
        y = sol.y[:, -1]
        return np.concatenate([(y[12:15] - F) * L**2 / rod.EI_y, (y[15:18] - M) * L / rod.EI_y]), y

    x0 = np.concatenate([F * L ** 2 / rod.EI_y, (M + np.cross([L, 0, 0], F)) * L / rod.EI_y])
    r = root(lambda x: shoot(x)[0], x0, method='hybr', tol=1e-12)
    return shoot(r.x)[1][0:3], bool(r.success)


def pct(a, q):
    return float(np.percentile(np.asarray(a), q))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, nargs='+', default=[32, DEFAULT_STEPS],
                    help='step counts to time on the whole grid')
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--convergence-cases', type=int, default=500)
    ap.add_argument('--baseline-cases', type=int, default=12)
    ap.add_argument('--single-cases', type=int, default=40,
                    help='grid cases solved one at a time on each path (compiled vs pure)')
    ap.add_argument('--poisson-sweep', action='store_true',
                    help='also the Table 1 check for nu = 0.3 and 0.5 (torsion stiffness)')
    benchlib.add_json_argument(ap, 'bench_rod')
    args = ap.parse_args(argv)
    run = benchlib.Run('bench_rod', argv if argv is not None else sys.argv[1:])
    out = {}

    loads = paper_grid()
    F, M = loads[:, :3], loads[:, 3:]
    N = len(loads)
    print(f'paper grid: {N} tip loads, L = {PAPER_ROD.length} m, EI = {PAPER_ROD.EI_y:.4e} N m^2, '
          f'GJ = {PAPER_ROD.GJ:.4e} N m^2 (nu = {PAPER_ROD.poisson})')

    compiled.warm_up_checked()          # no figure includes the kernels' compilation
    # 1. the whole grid, batched
    grid_sol, grid_time = {}, {}
    for steps in args.steps:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            sol = solve(PAPER_ROD, F, M, steps=steps, store_shape=False)
            times.append(time.perf_counter() - t0)
        grid_sol[steps], grid_time[steps] = sol, float(np.median(times))
        out.setdefault('grid', {})[str(steps)] = {
            'cases': N,
            'median_s': grid_time[steps],
            'p99_s': pct(times, 99),
            'repeats': args.repeats,
            'converged': int(sol.converged.sum()),
        }
        it = np.bincount(sol.iterations)
        print(
            f'rod grid, {sol.steps} RK4 steps: median {np.median(times):.2f} s, p99 '
            f'{pct(times, 99):.2f} s '
            f'over {args.repeats} runs -> {N / np.median(times):.0f} cases/s; converged '
            f'{int(sol.converged.sum())}/{N}; max residual {sol.residual.max():.1e}; '
            f'Newton iterations {{n: cases}} '
            f'{dict((k, v) for k, v in enumerate(it.tolist()) if v)}'
        )

    # 1b. compiled march vs the pure loop, like for like
    out['kernels'] = kernels = {'compiled_available': compiled.available()}
    if compiled.available():
        rng1 = np.random.default_rng(1)
        one = rng1.choice(N, size=min(args.single_cases, N), replace=False)
        steps = DEFAULT_STEPS
        warm = solve(PAPER_ROD, F[one], M[one], steps=steps, store_shape=False).unknowns
        per = {True: {'cold': [], 'warm': []}, False: {'cold': [], 'warm': []}}
        for j, i in enumerate(one):
            for path in (True, False) if j % 2 == 0 else (False, True):
                with compiled.forced(path):
                    t0 = time.perf_counter()
                    solve(PAPER_ROD, F[i], M[i], steps=steps)
                    per[path]['cold'].append(time.perf_counter() - t0)
                    # warm: 5 % more load from the grid load's solution (a step of a sequence)
                    t0 = time.perf_counter()
                    solve(PAPER_ROD, F[i] * 1.05, M[i] * 1.05, steps=steps,
                          initial_guess=warm[j:j + 1])
                    per[path]['warm'].append(time.perf_counter() - t0)
        for kind in ('cold', 'warm'):
            c_ms, p_ms = (float(np.median(per[p][kind])) * 1e3 for p in (True, False))
            kernels[f'single_{kind}'] = {'cases': int(one.size), 'steps': steps,
                                         'compiled_median_ms': c_ms, 'pure_median_ms': p_ms,
                                         'ratio': p_ms / c_ms}
            print(f'one case at a time, {kind} ({one.size} grid cases, {steps} RK4 steps): '
                  f'compiled {c_ms:.2f} ms, pure {p_ms:.2f} ms median -> {p_ms / c_ms:.1f}x')
        steps = min(args.steps)
        with compiled.forced(False):
            t0 = time.perf_counter()
            sol = solve(PAPER_ROD, F, M, steps=steps, store_shape=False)
            t_pure = time.perf_counter() - t0
        kernels['grid_pure'] = {'steps': steps, 'seconds': t_pure, 'repeats': 1,
                                'compiled_median_s': grid_time[steps],
                                'ratio': t_pure / grid_time[steps]}
        print(f'the grid batched on the pure path ({steps} RK4 steps, once): {t_pure:.1f} s vs '
              f'compiled {grid_time[steps]:.1f} s -> {t_pure / grid_time[steps]:.1f}x')

    # 2. step convergence against a 4x finer reference on a subset
    rng = np.random.default_rng(0)
    sub = rng.choice(N, size=min(args.convergence_cases, N), replace=False)
    print(f'\nstep convergence on {sub.size} random grid cases (tip error vs 4x finer steps):')
    prev = None
    for steps in (8, 16, 32, 64, 128):
        a = solve(PAPER_ROD, F[sub], M[sub], steps=steps, store_shape=False)
        b = solve(PAPER_ROD, F[sub], M[sub], steps=4 * steps, store_shape=False)
        e = np.linalg.norm(a.tip_position - b.tip_position, axis=1) * 1e3
        order = '' if prev is None else f', observed order {np.log2(prev / e.max()):.2f}'
        print(f'  {steps:4d} steps: max {e.max():.2e} mm, mean {e.mean():.2e} mm{order}')
        prev = e.max()

    # 3. naive baseline on a subset
    bsub = rng.choice(N, size=args.baseline_cases, replace=False)
    per_case, dev, ok = [], [], 0
    ref = grid_sol[max(grid_sol)]
    for i in bsub:
        t0 = time.perf_counter()
        tip, success = naive_case(PAPER_ROD, F[i], M[i])
        per_case.append(time.perf_counter() - t0)
        ok += success
        dev.append(np.linalg.norm(tip - ref.tip_position[i]) * 1e3)
    med = float(np.median(per_case))
    print(
        f'\nnaive baseline (solve_ivp RK45 rtol 1e-10 + root hybr, one case at a time) on '
        f'{bsub.size} cases: median {med * 1e3:.0f} ms/case, p99 {pct(per_case, 99) * 1e3:.0f} '
        'ms/case, '
        f'{ok}/{bsub.size} converged; extrapolated to the grid: {med * N:.0f} s'
    )
    for steps, t in grid_time.items():
        print(f'  batched rod, {steps} steps: {t:.2f} s for the grid = {t / N * 1e3:.2f} ms/case, '
              f'{med * N / t:.0f}x faster than the baseline')
    print(f'  tip agreement baseline vs rod ({max(grid_sol)} steps): max {max(dev):.2e} mm')
    out['baseline'] = {
        'what': 'solve_ivp RK45 + root hybr per case',
        'timed_cases': int(bsub.size),
        'median_ms_per_case': med * 1e3,
        'p99_ms_per_case': pct(per_case, 99) * 1e3,
        'extrapolated_grid_s': med * N,
        'extrapolated': True,
        'converged': int(ok),
        'speedup_extrapolated': {str(k): med * N / t for k, t in grid_time.items()},
    }

    # 4. end-to-end check: Table 1 PRB against the rod (paper: 0.488 mm)
    try:
        from prb_estimator.core.model.solvers import solve_tip_loads
        from prb_estimator.core.model.params import PRBParams, RodSpec
    except ImportError as exc:
        print(f'\nTable 1 check skipped: PRB model not importable ({exc})')
        run.write(out, args.json)
        return 0
    params = PRBParams.symmetric(*TABLE1)
    spec = RodSpec(PAPER_ROD.length, PAPER_ROD.youngs_modulus, PAPER_ROD.second_moment)
    t0 = time.perf_counter()
    prb = solve_tip_loads(params, spec, F, M)
    t_prb = time.perf_counter() - t0
    print(f'\nTable 1 PRB on the grid: {t_prb:.2f} s, converged {int(prb.converged.sum())}/{N}')
    rods = [(PAPER_ROD.poisson, ref)]
    if args.poisson_sweep:
        for nu in (0.3, 0.5):
            r = Rod(
                PAPER_ROD.length, PAPER_ROD.youngs_modulus, PAPER_ROD.second_moment, poisson=nu
            )
            rods.append((nu, solve(r, F, M, steps=max(grid_sol), store_shape=False)))
    for nu, rs in rods:
        e = np.linalg.norm(prb.kin.tip - rs.tip_position, axis=1) * 1e3
        print(
            f'  vs rod (nu = {nu}): mean tip error {e.mean():.4f} mm ({e.mean() / 0.488 - 1:+.1%} '
            'vs the '
            f"paper's 0.488 mm; {e.mean() / (PAPER_ROD.length * 1e3):.2%} of L), median "
            f"{np.median(e):.4f}, "
            f'p99 {pct(e, 99):.3f}, max {e.max():.3f} mm'
        )
        out.setdefault('table1_vs_rod', {})[str(nu)] = {
            'mean_mm': float(e.mean()),
            'max_mm': float(e.max()),
        }
    out['table1_prb_grid_s'] = t_prb
    run.write(out, args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
