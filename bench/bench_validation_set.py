"""
Measure estimator variants on the validation set (frames from the rod), by fixture count.

    .venv/bin/python bench/bench_validation_set.py [--seed 0] [--frames-per-count 8]
        [--calibration-frames 10] [--variants positions-only,fused,fused-calibrated]
        [--json bench/results/validation_set.json] [--plot bench/results/validation_set.png]
        [--markdown FILE]

The set (prb_estimator/core/evaluation/validation_set.py): single lab-like frames of the
Cosserat rod on the 82 mm tube with one, two and three fixtures (spacing down to 20 mm), each
with its own truth unknown to the estimator (E ±8 %, |μ| ±5 % tilted up to 3°, magnet mass ±5 %,
field and gradient 2 % over the commanded ones, fixture positions measured with 0.2 mm, axial
fixture friction up to 15 % of the lateral reaction, tracked shape with 0.1 mm noise and a common
0.3 mm camera offset). Each variant's mean lateral force error, shape error (Eq. 29), fraction of
lateral force errors inside the published 2σ and frames refused, by fixture count, go to the JSON
with every frame's truth, conditioning and errors, a plot, and a markdown table on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import benchlib  # noqa: E402
from prb_estimator.core.evaluation import validation_set as vs  # noqa: E402

NAME = 'validation_set'


def log(text: str) -> None:
    print(text, flush=True)


def plot(ev: vs.Evaluation, summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    groups = [g for g in next(iter(summary.values())) if g != 'all']
    counts = sorted({f.n_fixtures for f in ev.vset.frames})
    names = ev.names
    width = 0.8 / len(names)
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    x = np.arange(len(groups))
    panels = (('force_mN', 'mean lateral force error, mN', lambda r: 1e3 * r.force_error),
              ('shape_mm', 'shape error per point (Eq. 29), mm', lambda r: 1e3 * r.shape_error),
              ('inside_2sigma', 'lateral force errors inside 2σ, %', None))
    for j, (key, label, per_frame) in enumerate(panels):
        a = ax.flat[j]
        for i, name in enumerate(names):
            vals = [summary[name][g][key] for g in groups]
            vals = [np.nan if v is None else (100 * v if key == 'inside_2sigma' else v)
                    for v in vals]
            a.bar(x + (i - (len(names) - 1) / 2) * width, vals, width, label=name,
                  color=colours[i % len(colours)])
            if per_frame is not None:
                for k, n in enumerate(counts):
                    ys = [per_frame(r) for r in ev.of(name) if r.n_fixtures == n and not r.refused]
                    a.plot(np.full(len(ys), x[k] + (i - (len(names) - 1) / 2) * width), ys,
                           'k.', ms=3)
        a.set_xticks(x, groups)
        a.set_ylabel(label)
        if key == 'force_mN':
            a.set_yscale('log')
        if key == 'inside_2sigma':
            a.axhline(95.4, color='k', lw=0.8, ls='--')
            a.set_ylim(0, 105)
        a.grid(alpha=0.3, axis='y')
    ax.flat[0].legend(fontsize=8)
    a = ax.flat[3]
    for i, name in enumerate(names):
        rows = [r for r in ev.of(name) if r.min_spacing is not None and not r.refused]
        a.semilogy([1e3 * r.min_spacing for r in rows], [1e3 * r.force_error for r in rows],
                   'o', ms=4, mfc='none' if i else None, color=colours[i % len(colours)],
                   label=name)
    a.set_xlabel('smallest fixture spacing, mm (two and three fixtures)')
    a.set_ylabel('lateral force error of the frame, mN')
    a.grid(alpha=0.3)
    fig.suptitle(f'Validation set: {len(ev.vset.frames)} rod frames, seed {ev.vset.seed} '
                 '(bars: mean, dots: frames)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--frames-per-count', type=int, default=vs.SetSpec.frames_per_count)
    ap.add_argument('--calibration-frames', type=int, default=vs.SetSpec.calibration_frames)
    ap.add_argument('--variants', default=','.join(vs.DEFAULT_VARIANTS),
                    help=f'comma-separated, of {sorted(vs.VARIANTS)}')
    benchlib.add_json_argument(ap, NAME)
    ap.add_argument('--plot', default=None,
                    help=f'where to draw the plot (default bench/results/{NAME}.png)')
    ap.add_argument('--markdown', default=None, help='also write the table to this file')
    a = ap.parse_args(argv)
    names = [n.strip() for n in a.variants.split(',') if n.strip()]
    run = benchlib.Run(NAME, argv if argv is not None else sys.argv[1:], script=__file__)
    spec = dataclasses.replace(vs.SetSpec(), frames_per_count=a.frames_per_count,
                               calibration_frames=a.calibration_frames)
    t0 = time.perf_counter()
    vset = vs.draw_set(spec, a.seed, progress=log)
    log(f'drew {len(vset.frames)} frames in {vset.seconds:.1f} s')
    ev = vs.evaluate(vset, names, progress=log)
    summary = vs.summarise(ev)
    table = vs.markdown_table(summary)
    cal = vset.calibrated
    results = dict(
        seed=a.seed, spec=dataclasses.asdict(spec), variants=ev.names,
        counts={vs.group_label(n): sum(f.n_fixtures == n for f in vset.frames)
                for n in spec.fixture_counts},
        summary=summary,
        frames=[vs.frame_record(f, ev.conditioning[f.index]) for f in vset.frames],
        results=[vs.result_record(r) for r in ev.results],
        calibration=None if cal is None else dict(
            values=cal.values, sigmas=cal.sigmas, chi2_per_dof=cal.chi2_per_dof,
            frames=cal.frames_used, iterations=cal.iterations, converged=cal.converged,
            seconds=cal.solve_time),
        seconds=dict(draw=vset.seconds, variants=ev.seconds, wall=time.perf_counter() - t0),
        markdown=table)
    run.write(results, a.json)
    plot_path = Path(a.plot) if a.plot else benchlib.RESULTS / f'{NAME}.png'
    plot(ev, summary, plot_path)
    log(f'plot: {plot_path}')
    if a.markdown:
        Path(a.markdown).write_text(table + '\n')
    print(table)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
