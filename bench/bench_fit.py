"""
Benchmark of the PRB parameter fit (the paper's Sec. 3) on the 7776-case paper grid.

    .venv/bin/python bench/bench_fit.py [--repeats 3] [--links 2,3,4,5,6,8] [--cache FILE]

Measured in this run:
1. the rod's paper grid (timed separately; --cache reuses a saved grid and says so);
2. Table 1 against the rod, and the complete five-parameter fit (Eqs. 19–24) from Table 1:
   wall time (median and max over --repeats), evaluations, mean/median/p90/p99/max tip error;
3. baselines: (a) Nelder–Mead on the same objective with cold batched solves and no gradient,
   run to convergence on a subset, its evaluation count extrapolated with the measured time of a
   cold full-grid evaluation; (b) the same evaluation count with per-case scipy.optimize.root
   solves (finite-difference Jacobian, from straight; what fsolve does), timed on a subset of
   cases and extrapolated;
4. the general (non-symmetric) model and symmetric PRBs with more links per segment, fitted on a
   seeded 1500-case subset and evaluated on all 7776 cases, with their single-solve times (cold
   `solve` of one case; WarmSolver along a smooth load sequence; batched per case).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize, root

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import benchlib  # noqa: E402
from prb_estimator.core.fitting import error_stats, fit, format_stats, tip_errors  # noqa: E402
from prb_estimator.core.fitting.models import make_model  # noqa: E402
from prb_estimator.core.model.chain import Chain  # noqa: E402
from prb_estimator.core.model.equilibrium import Equilibrium  # noqa: E402
from prb_estimator.core.model.loads import Loads  # noqa: E402
from prb_estimator.core.model.solvers import WarmSolver, solve  # noqa: E402
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1, PRBParams  # noqa: E402
from prb_estimator.core.rod import PAPER_ROD  # noqa: E402
from prb_estimator.core.rod.datasets import Progress, paper_grid, tip_dataset  # noqa: E402

ROD = PAPER_FEA_ROD


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def grid(cache: str | None):
    if cache and Path(cache).is_file():
        z = np.load(cache)
        log(f'paper grid loaded from {cache} (its generation is not timed in this run)')
        return z['loads'], z['tips'], None
    loads = paper_grid()
    t0 = time.perf_counter()
    ds = tip_dataset(loads, PAPER_ROD, progress=Progress('rod paper grid'))
    dt = time.perf_counter() - t0
    if not ds.converged.all():
        raise RuntimeError(f'{int((~ds.converged).sum())} rod cases did not converge')
    if cache:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, loads=loads, tips=ds.tips)
    return loads, ds.tips, dt


def cold_objective(params_vec, loads, tips):
    """Return the mean tip error with a cold batched solve (no warm start)."""
    try:
        p = PRBParams.symmetric(*params_vec)
    except ValueError:
        return 1.0
    e, conv = tip_errors(p, ROD, loads, tips)
    return float(np.nanmean(e)) if conv.all() else 1.0


def naive_case_time(params, loads, n_cases=40):
    """Per-case scipy.optimize.root (hybr, finite-difference Jacobian) from straight."""
    chain = Chain(params, [ROD.length], ROD.EI)
    ts, tips = [], []
    for f in loads[:n_cases]:
        eq = Equilibrium(chain, Loads(forces=f[None, :3], moments=f[None, 3:]))
        t0 = time.perf_counter()
        r = root(
            lambda z: eq.evaluate(z[None], jacobian=False)[0][0],
            np.zeros(chain.n_dof),
            method='hybr',
            options={'xtol': 1e-12},
        )
        ts.append(time.perf_counter() - t0)
        tips.append(chain.forward_kinematics(r.x[None]).tip[0])
    ref = solve(
        chain, Loads(forces=loads[:n_cases, None, :3], moments=loads[:n_cases, None, 3:])
    ).kin.tip
    return np.array(ts), float(np.abs(np.array(tips) - ref).max())


def solve_times(params, loads, n_single=100, n_warm=300):
    """Cold single-case solves, WarmSolver along a smooth sequence, batched per case (s)."""
    chain = Chain(params, [ROD.length], ROD.EI)
    rng = np.random.default_rng(4)
    idx = rng.choice(len(loads), n_single, replace=False)
    cold = []
    for i in idx:
        ld = Loads(forces=loads[i, None, :3], moments=loads[i, None, 3:])
        t0 = time.perf_counter()
        s = solve(chain, ld)
        cold.append(time.perf_counter() - t0)
        assert s.converged[0]
    # a smooth load sequence through the grid's range (live estimation)
    t = np.linspace(0, 2 * np.pi, n_warm)
    seq = np.stack([4e-3 * np.sin(t), 4e-3 * np.cos(0.7 * t), 4e-3 * np.sin(1.3 * t + 1), 0 * t,
                    2.5e-4 * np.cos(t), 2.5e-4 * np.sin(0.5 * t)], axis=1)
    ws = WarmSolver(chain)
    warm = []
    for f in seq:
        ld = Loads(forces=f[None, :3], moments=f[None, 3:])
        t0 = time.perf_counter()
        s = ws.solve(ld)
        warm.append(time.perf_counter() - t0)
        assert s.converged[0]
    t0 = time.perf_counter()
    s = solve(chain, Loads(forces=loads[:, None, :3], moments=loads[:, None, 3:]))
    batched = (time.perf_counter() - t0) / len(loads)
    return np.array(cold), np.array(warm[1:]), batched


def ms(a):
    a = np.asarray(a) * 1e3
    return f'median {np.median(a):.3f} ms, p99 {np.percentile(a, 99):.3f} ms'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=3, help='five-parameter fits timed')
    ap.add_argument(
        '--links', default='2,3,4,5,6,8', help='link counts of the symmetric n-link models'
    )
    ap.add_argument(
        '--subset', type=int, default=1500, help='cases the n-link models are fitted on'
    )
    ap.add_argument(
        '--nm-subset', type=int, default=400, help='cases the Nelder–Mead baseline runs on'
    )
    ap.add_argument('--cache', default=None, help='npz to load the rod grid from / save it to')
    benchlib.add_json_argument(ap, 'bench_fit')
    args = ap.parse_args(argv)
    run = benchlib.Run('bench_fit', argv if argv is not None else sys.argv[1:])
    out = {}

    loads, tips, t_grid = grid(args.cache)
    out['grid_time_s'] = t_grid
    N = len(loads)
    e_t1, _ = tip_errors(TABLE1, ROD, loads, tips)
    out['table1'] = error_stats(e_t1)

    # --- the five-parameter fit ------------------------------------------------------------------
    walls, res = [], None
    for k in range(args.repeats):
        log(f'five-parameter fit, repeat {k + 1}/{args.repeats}')
        r = fit(loads, tips, ROD, 'symmetric', start=TABLE1, progress=(k == 0))
        walls.append(r.wall_time)
        if res is not None:
            assert np.allclose(r.p, res.p, rtol=1e-6), 'repeats disagree'
        res = r
    out['fit'] = {
        'wall_s': walls,
        'params': res.p.tolist(),
        'evaluations': res.n_evaluations,
        **res.stats,
    }

    # --- baselines
    # ---------------------------------------------------------------------------------
    rng = np.random.default_rng(0)
    sub = np.sort(rng.choice(N, min(args.nm_subset, N), replace=False))
    log(f'Nelder–Mead baseline on {len(sub)} cases (cold batched solves, no gradient)')
    t0 = time.perf_counter()
    nm = minimize(
        cold_objective,
        TABLE1.symmetric_vector(),
        args=(loads[sub], tips[sub]),
        method='Nelder-Mead',
        options={'xatol': 1e-5, 'fatol': 1e-10, 'maxfev': 3000},
    )
    t_nm_sub = time.perf_counter() - t0
    t_eval = []
    for _ in range(3):
        t0 = time.perf_counter()
        cold_objective(TABLE1.symmetric_vector(), loads, tips)
        t_eval.append(time.perf_counter() - t0)
    t_eval = float(np.median(t_eval))
    e_nm, _ = tip_errors(PRBParams.symmetric(*nm.x), ROD, loads, tips)
    nm_full_est = nm.nfev * t_eval
    t_case, agree = naive_case_time(TABLE1, loads)
    naive_est = nm.nfev * N * float(np.median(t_case))
    out['baseline'] = {
        'nm_nfev': int(nm.nfev),
        'nm_subset_wall_s': t_nm_sub,
        'cold_full_eval_s': t_eval,
        'nm_full_grid_estimate_s': nm_full_est,
        'nm_mean_error_full_grid': float(np.nanmean(e_nm)),
        'per_case_root_s': float(np.median(t_case)),
        'per_case_root_p99_s': float(np.percentile(t_case, 99)),
        'per_case_naive_estimate_s': naive_est,
        'per_case_root_agreement_m': agree,
        'extrapolated': ['nm_full_grid_estimate_s', 'per_case_naive_estimate_s'],
        'nm_subset_cases': int(len(sub)),
        'per_case_timed_cases': int(len(t_case)),
    }

    # --- more links and the general model
    # ----------------------------------------------------------
    sub2 = np.sort(np.random.default_rng(1).choice(N, min(args.subset, N), replace=False))
    rows = []
    models = [('general', 4)] + [('links', int(n)) for n in args.links.split(',') if n.strip()]
    for kind, n in models:
        log(f'{kind} model, {n} links, fitted on {len(sub2)} cases')
        m = make_model(kind, n)
        r = fit(loads[sub2], tips[sub2], ROD, m, progress=False, max_evaluations=200)
        e, conv = tip_errors(r.params, ROD, loads, tips)
        cold, warm, batched = solve_times(r.params, loads)
        rows.append(
            {
                'model': kind,
                'links': n,
                'free': m.n_free,
                'fit_wall_s': r.wall_time,
                'evaluations': r.n_evaluations,
                'converged': int(conv.sum()),
                **error_stats(e),
                'cold_median_s': float(np.median(cold)),
                'cold_p99_s': float(np.percentile(cold, 99)),
                'warm_median_s': float(np.median(warm)),
                'warm_p99_s': float(np.percentile(warm, 99)),
                'batched_per_case_s': batched,
                'params': {
                    'gamma': list(r.params.gamma),
                    'k_eta': list(r.params.k_eta),
                    'k_theta': list(r.params.k_theta),
                },
            }
        )
    out['models'] = rows

    # --- report
    # --------------------------------------------------------------------------------------
    print(
        f'\nPRB parameter fit on the paper grid (N = {N}, L = 50 mm, E = 350 MPa, I = 4.91e-2 '
        'mm^4)'
    )
    print(f'rod grid: {"%.1f s" % t_grid if t_grid is not None else "loaded from cache"}')
    print(f'Table 1 PRB vs rod:  {format_stats(out["table1"])}   (paper vs FEA: mean 0.488 mm)')
    print(f'fitted 5-parameter:  {format_stats(res.stats)}')
    print(f'  parameters (γ1, k_η2, k_η3, k_θ2, k_θ3) = {np.array2string(res.p, precision=4)}')
    print(
        f'  fit wall time: median {np.median(walls):.1f} s, max {np.max(walls):.1f} s over '
        f'{len(walls)} '
        f'run(s) (target ≤ 120 s); {res.n_evaluations} batched evaluations with gradients'
    )
    b = out['baseline']
    print(
        f'baseline (a) Nelder–Mead, cold batched solves, no gradient: {b["nm_nfev"]} evaluations '
        'to converge '
        f'(on {len(sub)} cases, {t_nm_sub:.1f} s); one cold full-grid evaluation {t_eval:.3f} s → '
        f'extrapolated ≈ {nm_full_est:.0f} s on the full grid '
        f'({nm_full_est / np.median(walls):.1f}× ours); its parameters give '
        f'{b["nm_mean_error_full_grid"] * 1e3:.4f} mm on the full grid'
    )
    print(
        f'baseline (b) per-case scipy root (FD Jacobian, from straight): {ms(t_case)} per case '
        f'(agrees to {agree * 1e3:.1e} mm) → extrapolated ≈ {naive_est / 3600:.1f} h for '
        f'{b["nm_nfev"]} evaluations × {N} '
        f'cases ({naive_est / np.median(walls):.0f}× ours)'
    )
    print(
        f'\nmodels fitted on {len(sub2)} cases, errors on all {N} (mm); single-case solve times '
        '(ms)'
    )
    print(
        f'{"model":<8}{"links":>6}{"free":>5}{"mean":>8}{"median":>8}{"p90":>8}{"p99":>8}'
        f'{"max":>8}'
        f'{"fit s":>7}{"cold med":>10}{"cold p99":>9}{"warm med":>10}{"warm p99":>9}'
        f'{"batch/case":>11}'
    )
    for r in rows:
        print(
            f'{r["model"]:<8}{r["links"]:>6}{r["free"]:>5}{r["mean"] * 1e3:8.4f}'
            f'{r["median"] * 1e3:8.4f}'
            f'{r["p90"] * 1e3:8.4f}{r["p99"] * 1e3:8.4f}{r["max"] * 1e3:8.4f}'
            f'{r["fit_wall_s"]:7.1f}'
            f'{r["cold_median_s"] * 1e3:10.3f}{r["cold_p99_s"] * 1e3:9.3f}'
            f'{r["warm_median_s"] * 1e3:10.3f}'
            f'{r["warm_p99_s"] * 1e3:9.3f}{r["batched_per_case_s"] * 1e6:9.1f}µs'
        )
    best = min((r for r in rows if r['model'] == 'links'), key=lambda r: r['mean'])
    print(
        f'best more-link PRB: {best["links"]} links, mean {best["mean"] * 1e3:.4f} mm, single '
        'cold solve '
        f'{best["cold_median_s"] * 1e3:.2f} ms (median), warm {best["warm_median_s"] * 1e3:.3f} ms'
    )
    run.write(out, args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
