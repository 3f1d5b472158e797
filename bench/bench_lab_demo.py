"""
The lab demo over several seeds.

`prb demo --seed N` one seed after the other (each about 12–16 minutes on 2 cores: the whole
pipeline runs in real time), then each run's side-by-side comparison (its comparison.json)
collected into one table: positions-only uncalibrated and fused calibrated, force error against the
truth (mean per-axis y/z, mN), shape error per point (Eq. 29, mm), the fused force errors inside
their 2σ, the steps kept; the mean and the worst seed; a plot (bench/results/lab_demo_seeds.png)
and JSON (bench/results/lab_demo_seeds.json).
    .venv/bin/python bench/bench_lab_demo.py [--seeds 1 2 3 4 5] [--out out/lab_demo]
    .venv/bin/python bench/bench_lab_demo.py --collect out/lab_demo/seed1 out/lab_demo/seed2 …

`--collect` only reads runs made before (`prb demo --out DIR --seed N`), e.g. one at a time.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))
import benchlib  # noqa: E402

FUSED, POSITIONS = 'fused, calibrated', 'positions-only, uncalibrated'


def run_seed(seed: int, out: Path, domain_id: int) -> Path:
    """`prb demo --out OUT/seedN --seed N` in its own process; returns its folder."""
    d = out / f'seed{seed}'
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    cmd = [
        sys.executable,
        '-m',
        'prb_estimator.cli.main',
        'demo',
        '--out',
        str(d),
        '--seed',
        str(seed),
        '--domain-id',
        str(domain_id),
    ]
    t0 = time.monotonic()
    print(f'seed {seed}: {" ".join(cmd[1:])} (load {benchlib.loadavg()[0]})', flush=True)
    d.mkdir(parents=True, exist_ok=True)
    with open(d.parent / f'seed{seed}.log', 'w') as log:
        rc = subprocess.run(
            cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT
        ).returncode
    print(
        f'seed {seed}: exit {rc} after {time.monotonic() - t0:.0f} s (load '
        f'{benchlib.loadavg()[0]})',
        flush=True,
    )
    return d


def collect(run: Path) -> dict:
    """One run's figures from its summary.json and comparison.json."""
    s = json.loads((run / 'summary.json').read_text())
    c = s['comparison']
    f, p = c['rows'][FUSED], c['rows'][POSITIONS]
    return {
        'run': str(run),
        'realism_label': s['realism_label'],
        'steps': s['steps'],
        'samples': s['samples'],
        'elapsed_s': s['elapsed_s'],
        'coil_lapses': s.get('coil_lapses'),
        'positions_only': {'force_mN': p['force_truth'], 'shape_mm': p['shape_truth']},
        'fused': {
            'force_mN': f['force_truth'],
            'shape_mm': f['shape_truth'],
            'inside_2sigma': f['inside_2sigma'],
            'mean_sigma_mN': f['mean_sigma'],
            'n': c['coverage_n'],
        },
        'sensors_mN': c['rows']['force sensors']['force_truth'],
    }


def summary(runs: dict) -> dict:
    """Mean and worst over the seeds; the fraction inside 2σ pooled over every force error."""
    def mean_worst(get):
        v = [get(r) for r in runs.values()]
        return {'mean': sum(v) / len(v), 'worst': max(v)}
    n = sum(r['fused']['n'] for r in runs.values())
    return {
        'fused_force_mN': mean_worst(lambda r: r['fused']['force_mN']),
        'fused_shape_mm': mean_worst(lambda r: r['fused']['shape_mm']),
        'positions_only_force_mN': mean_worst(lambda r: r['positions_only']['force_mN']),
        'positions_only_shape_mm': mean_worst(lambda r: r['positions_only']['shape_mm']),
        'inside_2sigma_range': [
            min(r['fused']['inside_2sigma'] for r in runs.values()),
            max(r['fused']['inside_2sigma'] for r in runs.values()),
        ],
        'inside_2sigma_pooled': sum(
            r['fused']['inside_2sigma'] * r['fused']['n'] for r in runs.values()
        )
        / n,
    }


def table(runs: dict, summ: dict) -> str:
    lines = [
        '| seed | positions-only: force / shape | fused + calibrated: force / shape | inside 2σ '
        '(mean σ) | '
        'steps kept |',
        '|---|---|---|---|---|',
    ]
    for seed, r in runs.items():
        p, f = r['positions_only'], r['fused']
        lines.append(
            f'| {seed} | {p["force_mN"]:.2f} mN / {p["shape_mm"]:.2f} mm | {f["force_mN"]:.2f} mN '
            '/ '
            f'{f["shape_mm"]:.2f} mm | {100 * f["inside_2sigma"]:.0f} % ({f["mean_sigma_mN"]:.2f} '
            'mN) | '
            f'{r["samples"]} of {r["steps"]} |'
        )
    s = summ
    lines.append(
        f'| mean (worst) | {s["positions_only_force_mN"]["mean"]:.2f} '
        f'({s["positions_only_force_mN"]["worst"]:.2f})'
        f' mN / {s["positions_only_shape_mm"]["mean"]:.2f} '
        f'({s["positions_only_shape_mm"]["worst"]:.2f}) mm | '
        f'{s["fused_force_mN"]["mean"]:.2f} ({s["fused_force_mN"]["worst"]:.2f}) mN / '
        f'{s["fused_shape_mm"]["mean"]:.2f} ({s["fused_shape_mm"]["worst"]:.2f}) mm | '
        f'{100 * s["inside_2sigma_pooled"]:.0f} % pooled | |'
    )
    return '\n'.join(lines)


def plot(runs: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    seeds = list(runs)
    x = range(len(seeds))
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    for k, (key, unit, target) in enumerate(
        (
            ('force_mN', 'mean per-axis force error vs truth, mN', 4.0),
            ('shape_mm', 'shape error per point (Eq. 29), mm', 0.2),
        )
    ):
        ax[k].bar(
            [i - 0.2 for i in x],
            [runs[s]['positions_only'][key] for s in seeds],
            0.4,
            color='grey',
            label='positions-only, uncalibrated',
        )
        ax[k].bar(
            [i + 0.2 for i in x],
            [runs[s]['fused'][key] for s in seeds],
            0.4,
            color='tab:green',
            label='fused, calibrated',
        )
        ax[k].axhline(target, color='k', ls='--', lw=1, label='target')
        ax[k].set_ylabel(unit)
    ax[2].bar(
        list(x), [100 * runs[s]['fused']['inside_2sigma'] for s in seeds], 0.5, color='tab:green'
    )
    ax[2].axhspan(85, 99, color='k', alpha=0.08, label='target 85–99 %')
    ax[2].set_ylim(0, 100)
    ax[2].set_ylabel('fused force errors inside 2σ, %')
    for a in ax:
        a.set_xticks(list(x), [f'seed {s}' for s in seeds])
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=8, loc='lower right')
    fig.suptitle(
        'prb demo, lab realism: the same run estimated positions-only and fused + calibrated'
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3, 4, 5])
    ap.add_argument('--out', default='out/lab_demo', help='the runs (one folder a seed)')
    ap.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 37)))
    ap.add_argument(
        '--collect', nargs='+', metavar='RUN', help='only read these runs (prb demo --out folders)'
    )
    benchlib.add_json_argument(ap, 'lab_demo_seeds')
    a = ap.parse_args(argv)
    run = benchlib.Run(
        'lab_demo_seeds', argv if argv is not None else sys.argv[1:], script=__file__
    )
    if a.collect:
        dirs = [Path(d) for d in a.collect]
    else:
        dirs = [run_seed(s, Path(a.out), a.domain_id) for s in a.seeds]
    runs = {}
    for d in dirs:
        r = collect(d)
        seed = (
            r['realism_label'].split('seed ')[-1].split(',')[0]
            if 'seed ' in r['realism_label']
            else d.name
        )
        runs[seed] = r
    summ = summary(runs)
    text = table(runs, summ)
    print(text)
    png = benchlib.RESULTS / 'lab_demo_seeds.png'
    plot(runs, png)
    print(f'plot: {png}')
    run.write({'runs': runs, 'summary': summ, 'table': text}, a.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
