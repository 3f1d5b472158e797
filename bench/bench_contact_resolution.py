"""
Measure what limits the contact search's resolution: shape noise, force size, spacing.

    .venv/bin/python bench/bench_contact_resolution.py [--seed 0] [--fields 4] [--repeats 3]
        [--json bench/results/contact_resolution.json]
        [--plot bench/results/contact_resolution.png]

The truth is the Cosserat reference rod of bench/bench_contact_search.py (the 82 mm catheter,
nominal; point loads normal to the deformed tube), the field and gradient drawn as there
(`--fields` of them from the seed), the tracked shape at 41 points with Gaussian noise.

(a) The detection limit F_lim(s) (ContactSearchEstimator.detection_limit: the smallest lateral
    force in its least visible direction whose χ² gain reaches the count's threshold) along the
    tube, with no contact, for shape noise 0.05, 0.1, 0.2 and 0.4 mm: median and range over the
    fields.
(b) One contact of 4–40 mN at a few arc lengths (random direction): the fraction of noisy
    frames (0.1 mm; `--repeats` per field) in which the search finds it (a contact within 10 mm
    of the truth), beside the limit (a) predicts there.
(c) Two contacts of 20 mN each, their midpoint at 45 mm, 10–40 mm apart (random directions):
    the fraction of frames with exactly the two found (each within 10 mm, nothing else), and
    the arc-length error of those matched; beside it, the reference rod's own fit of every
    frame, the count told and started at the truth (`--rod-fit`): the frame's information on
    where two contacts are, free of the PRB chain and of the search.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import bench_contact_search as cs  # noqa: E402
import benchlib  # noqa: E402
from prb_estimator.core.estimation.contact_search import ContactSearchEstimator  # noqa: E402
from prb_estimator.core.estimation.fused import Measurements  # noqa: E402
from prb_estimator.core.evaluation.rod_frames import nominal_config  # noqa: E402
from prb_estimator.core.rod.obstacles import draw_field_direction  # noqa: E402

NAME = 'contact_resolution'
NOISES = (0.05e-3, 0.1e-3, 0.2e-3, 0.4e-3)         # m per coordinate
LIMIT_GRID = np.arange(0.005, 0.0775, 0.0025)       # m
RATE_ARCS = (0.015, 0.030, 0.050, 0.070)            # m
RATE_FORCES = (4e-3, 6e-3, 8e-3, 12e-3, 20e-3, 40e-3)   # N
PAIR_FORCE, PAIR_MID = 20e-3, 0.045                 # N, m
SPACINGS = (0.010, 0.015, 0.020, 0.030, 0.040)      # m
SIGMA = cs.SHAPE_SIGMA
MATCH = cs.MATCH


def log(text: str) -> None:
    print(text, flush=True)


def draw_fields(seed: int, n: int) -> list:
    """Return n (B, G) drawn as bench_contact_search draws a frame's field."""
    rng = np.random.default_rng([seed, 7])
    out = []
    for _ in range(n):
        u, g = draw_field_direction(rng, cs.FIELD_AXIAL, cs.GRADIENT_MAX)
        b = rng.uniform(*cs.FIELD)
        out.append((b * u, b * g))
    return out


def measure(est, shape, B, G, sigma, rng):
    """Return (the search's result, the tracked shape): `shape` with N(0, sigma) noise."""
    noisy = shape + rng.normal(0.0, sigma, shape.shape)
    return est.estimate(Measurements(B, G, tracked_shape=noisy, shape_sigma=sigma)), noisy


def limits(est, fields, rng) -> dict:
    """Return (a): the detection limit (mN) on LIMIT_GRID per noise and field, no contact."""
    out = {}
    for sigma in NOISES:
        curves = []
        for B, G in fields:
            shape = cs.solve_truth([], [], [], B, G)['shape']
            meas = Measurements(B, G, tracked_shape=shape + rng.normal(0.0, sigma, shape.shape),
                                shape_sigma=sigma)
            curves.append((1e3 * est.detection_limit(meas)(LIMIT_GRID)).tolist())
        c = np.array(curves)
        out[f'{1e3 * sigma:g}'] = dict(curves=curves, median=np.median(c, axis=0).tolist(),
                                       low=c.min(axis=0).tolist(), high=c.max(axis=0).tolist())
        log(f'(a) σ {1e3 * sigma:g} mm: limit at 15/35/70 mm (median) '
            f'{np.round(np.interp([15, 35, 70], 1e3 * LIMIT_GRID, np.median(c, axis=0)), 2)} mN')
    return out


def rates(est, fields, repeats, rng, limit_median) -> dict:
    """Return (b): the fraction of frames in which one contact is found, per arc and force."""
    out = {}
    for s in RATE_ARCS:
        row = []
        for F in RATE_FORCES:
            found, n = 0, 0
            for B, G in fields:
                truth = cs.solve_truth([s], [F], [rng.uniform(0, 2 * math.pi)], B, G)
                if truth is None:
                    continue
                for _ in range(repeats):
                    res, _ = measure(est, truth['shape'], B, G, SIGMA, rng)
                    n += 1
                    found += any(abs(c.arc_length - s) <= MATCH for c in res.contacts)
            row.append(dict(force_mN=1e3 * F, frames=n, found=found / n if n else None))
        lim = float(np.interp(s, LIMIT_GRID, limit_median))
        out[f'{1e3 * s:g}'] = dict(rows=row, predicted_limit_mN=lim)
        log(f'(b) {1e3 * s:g} mm (limit {lim:.2g} mN): found '
            + ', '.join(f"{r['force_mN']:g} mN {100 * r['found']:.0f} %" for r in row))
    return out


def pairs(est, fields, repeats, rng, rod_fits: bool = True) -> list:
    """
    Return (c): two contacts of PAIR_FORCE: right-count fraction, arc error per spacing.

    With `rod_fits`, each frame is also fitted by the reference rod itself, the count told
    (bench_contact_search.rod_fit): its arc error over both contacts of every frame.
    """
    out = []
    for d in SPACINGS:
        arcs = np.array([PAIR_MID - 0.5 * d, PAIR_MID + 0.5 * d])
        right, n, errors, counts, rod = 0, 0, [], [], []
        for B, G in fields:
            phis = rng.uniform(0, 2 * math.pi, 2)
            truth = cs.solve_truth(arcs, [PAIR_FORCE] * 2, phis, B, G)
            if truth is None:
                continue
            for _ in range(repeats):
                res, noisy = measure(est, truth['shape'], B, G, SIGMA, rng)
                n += 1
                counts.append(res.count)
                found = res.arc_lengths
                if res.count == 2 and np.all(np.abs(found - arcs) <= MATCH):
                    right += 1
                    errors += np.abs(found - arcs).tolist()
                if rod_fits:
                    fit = cs.rod_fit(dict(arcs=arcs, forces=truth['forces'], field=B, gradient=G,
                                          tracked=noisy, magnitudes=np.full(2, PAIR_FORCE),
                                          angles=phis, catheter=cs.Catheter()), len(noisy))
                    if fit is not None:
                        rod.append(fit)
        rod_arc = [abs(v) for f in rod for v in f['arc_errors']]
        out.append(dict(spacing_mm=1e3 * d, frames=n, right_count=right / n if n else None,
                        counts=counts,
                        arc_error_mean_mm=1e3 * float(np.mean(errors)) if errors else None,
                        rod_fit_frames=len(rod),
                        rod_fit_arc_error_mean_mm=(1e3 * float(np.mean(rod_arc))
                                                   if rod_arc else None),
                        rod_fit_arc_sigma_median_mm=(1e3 * float(np.median(
                            [v for f in rod for v in f['arc_sigmas']])) if rod else None)))
        r = out[-1]
        e, g = r['arc_error_mean_mm'], r['rod_fit_arc_error_mean_mm']
        log(f'(c) {1e3 * d:g} mm apart: {100 * r["right_count"]:.0f} % two found, arc error '
            f'{"–" if e is None else f"{e:.2f}"} mm; counts {counts}; the rod\'s own fit '
            f'{"–" if g is None else f"{g:.2f}"} mm')
    return out


def table(results: dict) -> str:
    """Return the figures as markdown tables: (a) and (b) per arc length, (c) per spacing."""
    lim = results['limits']
    lines = ['| arc length | ' + ' | '.join(f'F_lim σ {k} mm' for k in lim) + ' | '
             + ' | '.join(f"found {f:g} mN" for f in (1e3 * np.array(RATE_FORCES))) + ' |',
             '|---' * (1 + len(lim) + len(RATE_FORCES)) + '|']
    for s, v in results['rates'].items():
        lims = [float(np.interp(float(s), results['limit_arc_lengths_mm'], x['median']))
                for x in lim.values()]
        lines.append(f'| {s} mm | ' + ' | '.join(f'{x:.2g} mN' for x in lims) + ' | '
                     + ' | '.join(f"{100 * r['found']:.0f} %" for r in v['rows']) + ' |')
    lines += ['', '| spacing | two found | arc error mm | the rod\'s own fit, count told: '
              'arc error / σ mm |', '|---|---|---|---|']

    def mm(v):
        return '–' if v is None else f'{v:.2f}'
    for r in results['pairs']:
        lines.append(f"| {r['spacing_mm']:g} mm | {100 * r['right_count']:.0f} % "
                     f"| {mm(r['arc_error_mean_mm'])} | {mm(r.get('rod_fit_arc_error_mean_mm'))}"
                     f" / {mm(r.get('rod_fit_arc_sigma_median_mm'))} |")
    return '\n'.join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    a = ax[0]
    s = np.array(results['limit_arc_lengths_mm'])
    for i, (k, v) in enumerate(results['limits'].items()):
        a.semilogy(s, v['median'], color=f'C{i}', label=f'shape noise {k} mm')
        a.fill_between(s, v['low'], v['high'], color=f'C{i}', alpha=0.2)
    a.axhspan(1e3 * cs.FORCES[0], 1e3 * cs.FORCES[1], color='0.85', label='forces of the bench')
    a.set_xlabel('arc length, mm')
    a.set_ylabel('detection limit F_lim(s), mN')
    a.set_title(f'(a) detection limit, no contact ({len(results["fields"])} fields: median, '
                'range)', fontsize=9)
    a.legend(fontsize=8)
    a.grid(alpha=0.3, which='both')
    a = ax[1]
    for i, (arc, v) in enumerate(results['rates'].items()):
        f = [r['force_mN'] for r in v['rows']]
        a.semilogx(f, [100 * r['found'] for r in v['rows']], 'o-', color=f'C{i}',
                   label=f'{arc} mm')
        a.axvline(v['predicted_limit_mN'], color=f'C{i}', ls='--', lw=1)
    a.set_xlabel('force, mN')
    a.set_ylabel('found, % of frames')
    a.set_title('(b) one contact found (0.1 mm noise); dashed: predicted limit', fontsize=9)
    a.legend(fontsize=8)
    a.grid(alpha=0.3, which='both')
    a = ax[2]
    d = [r['spacing_mm'] for r in results['pairs']]
    a.plot(d, [100 * r['right_count'] for r in results['pairs']], 'o-', color='C0',
           label='both found, nothing else')
    a.set_xlabel('spacing of two 20 mN contacts, mm')
    a.set_ylabel('frames, %', color='C0')
    a.set_ylim(-5, 105)
    b = a.twinx()
    e = [r['arc_error_mean_mm'] for r in results['pairs']]
    b.plot([x for x, y in zip(d, e) if y is not None], [y for y in e if y is not None], 's--',
           color='C3', label='arc error of those, mm')
    g = [r.get('rod_fit_arc_error_mean_mm') for r in results['pairs']]
    if any(y is not None for y in g):
        b.plot([x for x, y in zip(d, g) if y is not None], [y for y in g if y is not None],
               'x:', color='0.4', label='the rod\'s own fit, count told (every frame), mm')
    b.set_ylabel('mean arc-length error, mm', color='C3')
    a.set_title('(c) two contacts resolved vs spacing (0.1 mm noise)', fontsize=9)
    a.grid(alpha=0.3)
    a.legend(loc='upper left', fontsize=8)
    b.legend(loc='lower right', fontsize=8)
    fig.suptitle('What limits the contact search: shape noise, force, spacing '
                 '(reference rod, 82 mm catheter)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--fields', type=int, default=4)
    ap.add_argument('--repeats', type=int, default=3, help='noisy frames per field and case')
    ap.add_argument('--rod-fit', action=argparse.BooleanOptionalAction, default=True,
                    help="(c): fit each frame with the reference rod itself, the count told")
    benchlib.add_json_argument(ap, NAME)
    ap.add_argument('--plot', default=None,
                    help=f'where to draw the plot (default bench/results/{NAME}.png)')
    a = ap.parse_args(argv)
    run = benchlib.Run(NAME, argv if argv is not None else sys.argv[1:], script=__file__)
    est = ContactSearchEstimator(nominal_config(()), max_contacts=2)
    fields = draw_fields(a.seed, a.fields)
    rng = np.random.default_rng([a.seed, 11])
    t0 = time.perf_counter()
    lim = limits(est, fields, rng)
    t1 = time.perf_counter()
    rate = rates(est, fields, a.repeats, rng, np.array(lim[f'{1e3 * SIGMA:g}']['median']))
    t2 = time.perf_counter()
    pair = pairs(est, fields, a.repeats, rng, a.rod_fit)
    t3 = time.perf_counter()
    results = dict(seed=a.seed, repeats=a.repeats, points=41, threshold=est.threshold,
                   fields=[dict(field=B.tolist(), gradient=G.tolist()) for B, G in fields],
                   noises_mm=[1e3 * x for x in NOISES], shape_sigma_mm=1e3 * SIGMA,
                   limit_arc_lengths_mm=(1e3 * LIMIT_GRID).tolist(), limits=lim, rates=rate,
                   pairs=pair, pair_force_mN=1e3 * PAIR_FORCE, pair_mid_mm=1e3 * PAIR_MID,
                   match_mm=1e3 * MATCH,
                   seconds=dict(limits=t1 - t0, rates=t2 - t1, pairs=t3 - t2),
                   wall_seconds=t3 - t0)
    results['markdown'] = table(results)
    run.write(results, a.json)
    plot_path = Path(a.plot) if a.plot else benchlib.RESULTS / f'{NAME}.png'
    plot(results, plot_path)
    log(f'plot: {plot_path}')
    print(results['markdown'])
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
