"""
Validation report of fitted PRB parameters as PNG files (matplotlib, Agg backend).

- ``tip_error_histogram.png``: tip errors of the fitted model (and a baseline, e.g. Table 1);
- ``example_shapes.png``: four cases like the paper's Fig. 3, the reference rod's centreline
  against the PRB joints and the spline through them, in the x–y and x–z projections;
- ``multi_load.png``: the paper's Fig. 4 comparison (110 mm, point loads P1, P2 and the tip),
  the rod against the multi-segment PRB under the same loads;
- ``summary.json``: the numbers behind the figures.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.solvers import solve
from prb_estimator.core.model.params import PRBParams, RodSpec
from prb_estimator.core.model.shape import resample_curve
from prb_estimator.core.rod import Rod
from prb_estimator.core.rod import solve as rod_solve
from prb_estimator.core.rod.datasets import fig4_scenarios

from .fit import error_stats
from .validation import multi_load_validation, solve_rods

MM = 1e3


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_error_histogram(path, errors: dict, length: float | None = None) -> None:
    """Histogram of tip errors (m) per label, with mean and p99 in the legend."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    allv = np.concatenate([np.asarray(e)[np.isfinite(e)] for e in errors.values()]) * MM
    bins = np.linspace(0.0, np.percentile(allv, 99.7) if allv.size else 1.0, 50)
    for (label, e), color in zip(
        errors.items(), ('tab:red', 'tab:blue', 'tab:green', 'tab:orange')
    ):
        e = np.asarray(e)[np.isfinite(e)] * MM
        s = error_stats(e)
        first = color == 'tab:red'
        ax.hist(
            e,
            bins=bins,
            histtype='stepfilled' if first else 'step',
            alpha=0.45 if first else 1.0,
            color=color,
            lw=1.6,
            label=f'{label}: mean {s["mean"]:.3f}, median {s["median"]:.3f}, '
            f'p99 {s["p99"]:.3f}, max {s["max"]:.3f} mm',
        )
        ax.axvline(s['mean'], color=color, ls='--', lw=1)
    ax.set_xlabel('tip error ||Y − Y_PRB|| (mm)')
    ax.set_ylabel('cases')
    n = len(next(iter(errors.values())))
    ax.set_title(f'PRB tip error against the reference rod, N = {n}'
                 + (f', L = {length * MM:.0f} mm' if length else ''))
    ax.legend(fontsize=7.5, loc='upper right')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _prb_curve(joints):
    P, _ = resample_curve(joints, 60)
    return P


def plot_example_shapes(path, params: PRBParams, rod: Rod, loads: np.ndarray, titles=None,
                        label: str = 'PRB') -> list:
    """
    Four (or any number of) tip-load cases.

    Rod centreline vs PRB joints and spline, two projections each (like Fig. 3). Returns the tip
    errors (m).
    """
    plt = _plt()
    loads = np.atleast_2d(np.asarray(loads, dtype=float))
    r = rod_solve(rod, loads[:, :3], loads[:, 3:], steps=128)
    s = np.linspace(0, rod.length, 101)
    rod_pts = r.sample(s)
    chain = Chain(params, [rod.length], rod.youngs_modulus * rod.second_moment)
    sol = solve(chain, Loads(forces=loads[:, None, :3], moments=loads[:, None, 3:]))
    n = loads.shape[0]
    fig, axes = plt.subplots(2, n, figsize=(3.4 * n, 6.2), dpi=120, squeeze=False)
    errs = []
    for i in range(n):
        J = sol.kin.joints[i]
        C = _prb_curve(J)
        e = float(np.linalg.norm(J[-1] - r.tip_position[i]))
        errs.append(e)
        for row, (c, name) in enumerate(((1, 'y'), (2, 'z'))):
            ax = axes[row, i]
            ax.plot(
                rod_pts[i, :, 0] * MM, rod_pts[i, :, c] * MM, color='tab:blue', lw=2.2, label='rod'
            )
            ax.plot(
                C[:, 0] * MM,
                C[:, c] * MM,
                color='tab:red',
                lw=1.2,
                ls='--',
                label=f'{label} spline',
            )
            ax.plot(
                J[:, 0] * MM, J[:, c] * MM, 'o', color='tab:red', ms=4, label=f'{label} joints'
            )
            ax.set_aspect('equal', adjustable='datalim')
            ax.grid(alpha=0.3)
            ax.set_xlabel('x (mm)')
            ax.set_ylabel(f'{name} (mm)')
            if row == 0:
                f, m = loads[i, :3] * 1e3, loads[i, 3:] * 1e6
                t = titles[i] if titles else f'case {i + 1}'
                ax.set_title(
                    f'{t}: tip error {e * MM:.3f} mm\n'
                    f'F = ({f[0]:.1f}, {f[1]:.1f}, {f[2]:.1f}) mN\n'
                    f'M = ({m[1]:.0f}, {m[2]:.0f}) mN·mm (y, z)',
                    fontsize=8,
                )
            if row == 0 and i == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return errs


def plot_multi_load(path, cases, title: str = '') -> None:
    """Fig. 4-like figure from `multi_load_validation` results: x–y and x–z projections."""
    plt = _plt()
    n = len(cases)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 6.6), dpi=120, squeeze=False)
    for i, c in enumerate(cases):
        C = _prb_curve(c.prb_joints)
        for row, (k, name) in enumerate(((1, 'y'), (2, 'z'))):
            ax = axes[row, i]
            ax.plot(
                c.rod_shape[:, 0] * MM,
                c.rod_shape[:, k] * MM,
                color='tab:blue',
                lw=2.2,
                label='rod',
            )
            ax.plot(
                C[:, 0] * MM, C[:, k] * MM, color='tab:red', lw=1.2, ls='--', label='PRB spline'
            )
            ax.plot(
                c.prb_joints[:, 0] * MM,
                c.prb_joints[:, k] * MM,
                'o',
                color='tab:red',
                ms=3,
                label='PRB joints',
            )
            for j, P in enumerate(c.rod_load_points):
                ax.plot(P[0] * MM, P[k] * MM, 'k*', ms=9)
                ax.annotate(
                    f'P{j + 1}',
                    (P[0] * MM, P[k] * MM),
                    textcoords='offset points',
                    xytext=(4, 4),
                    fontsize=8,
                )
            ax.plot(0, 0, 'ks', ms=6)
            ax.set_aspect('equal', adjustable='datalim')
            ax.grid(alpha=0.3)
            ax.set_xlabel('x (mm)')
            ax.set_ylabel(f'{name} (mm)')
            if row == 0:
                f = c.applied_forces * 1e3
                ax.set_title(
                    f'{c.name}: shape error {c.shape_error_mean * MM:.3f} mm (mean of 25)\n'
                    f'F1 = ({f[0, 1]:.2f}, {f[0, 2]:.2f}), '
                    f'F2 = ({f[1, 1]:.2f}, {f[1, 2]:.2f}) mN (y, z)\n'
                    f'fixture estimate error F1 {c.reaction_error_percent[0]:.1f} %, '
                    f'F2 {c.reaction_error_percent[1]:.1f} %',
                    fontsize=8,
                )
            if row == 0 and i == 0:
                ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def pick_examples(errors: np.ndarray, quantiles=(0.25, 0.5, 0.9, 1.0)) -> np.ndarray:
    """Return the indices of cases at the given error quantiles (1.0: the worst case)."""
    e = np.where(np.isfinite(errors), errors, -np.inf)
    order = np.argsort(e)
    order = order[np.isfinite(e[order])]
    return np.array(
        [order[min(len(order) - 1, int(round(q * (len(order) - 1))))] for q in quantiles]
    )


def write_report(
    out_dir,
    params: PRBParams,
    rod: RodSpec,
    loads,
    tips,
    baseline: dict | None = None,
    label: str = 'fitted PRB',
    multi_load: bool = True,
    multi_length: float = 0.110,
    poisson: float = 0.4,
    extra: dict | None = None,
) -> dict:
    """
    All PNGs and summary.json into out_dir.

    `baseline`: {label: PRBParams} compared in the histogram and the multi-load table (e.g. Table
    1). The multi-load figure uses a rod of the same section and material, `multi_length` long,
    under the paper's Fig. 4 loads scaled by EI / EI_paper (the same loads for the paper's rod).
    Returns the summary.
    """
    from .fit import tip_errors
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loads, tips = np.asarray(loads, dtype=float), np.asarray(tips, dtype=float)
    err, _ = tip_errors(params, rod, loads, tips)
    errors = {label: err}
    summary = {
        'params': {
            'gamma': list(params.gamma),
            'k_eta': list(params.k_eta),
            'k_theta': list(params.k_theta),
        },
        'rod': {
            'length': rod.length,
            'youngs_modulus': rod.youngs_modulus,
            'second_moment': rod.second_moment,
        },
        'tip_error_m': {label: error_stats(err)},
    }
    for name, p in (baseline or {}).items():
        e, _ = tip_errors(p, rod, loads, tips)
        errors[name] = e
        summary['tip_error_m'][name] = error_stats(e)
    plot_error_histogram(out / 'tip_error_histogram.png', errors, rod.length)
    full_rod = Rod(rod.length, rod.youngs_modulus, rod.second_moment, poisson=poisson)
    idx = pick_examples(err)
    titles = ['25th pct', 'median', '90th pct', 'worst']
    plot_example_shapes(
        out / 'example_shapes.png', params, full_rod, loads[idx], titles, label='PRB'
    )
    summary['example_cases'] = [int(i) for i in idx]
    files = ['tip_error_histogram.png', 'example_shapes.png']
    if multi_load:
        mrod = Rod(multi_length, rod.youngs_modulus, rod.second_moment, poisson=poisson)
        scale = rod.EI / (350e6 * 4.91e-14)
        scen = fig4_scenarios()
        for sc in scen:
            sc.forces, sc.tip_force, sc.tip_moment = (
                sc.forces * scale,
                sc.tip_force * scale,
                sc.tip_moment * scale,
            )
        rods = solve_rods(mrod, scen)
        cases = multi_load_validation(params, mrod, scen, rod_results=rods)
        plot_multi_load(
            out / 'multi_load.png',
            cases,
            f'{label}: multi-segment PRB (Eq. 15) against the rod, L = {multi_length * MM:.0f} mm',
        )
        files.append('multi_load.png')
        summary['multi_load'] = {label: _cases_summary(cases)}
        for name, p in (baseline or {}).items():
            summary['multi_load'][name] = _cases_summary(
                multi_load_validation(p, mrod, scen, rod_results=rods)
            )
    summary.update(extra or {})
    (out / 'summary.json').write_text(json.dumps(summary, indent=1))
    summary['files'] = [str(out / f) for f in files]
    return summary


def _cases_summary(cases) -> dict:
    return {
        'scenarios': [
            {
                'name': c.name,
                'shape_error_mean_m': c.shape_error_mean,
                'shape_error_sum_m': c.shape_error_sum,
                'shape_error_max_m': c.shape_error_max,
                'fixture_shape_error_mean_m': c.fixture_shape_error_mean,
                'applied_forces_N': c.applied_forces.tolist(),
                'reactions_N': c.reactions.tolist(),
                'reaction_error_percent': c.reaction_error_percent.tolist(),
                'converged': c.converged,
            }
            for c in cases
        ],
        'mean_shape_error_m': float(np.mean([c.shape_error_mean for c in cases])),
        'mean_reaction_error_percent': float(
            np.mean(np.concatenate([c.reaction_error_percent for c in cases]))
        ),
    }
