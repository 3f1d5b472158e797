"""
Compare the demo's positions-only estimate on `lab` realism against `ideal`.

The demo's positions-only estimate (no calibration) on the `lab` realism, several seeds, against
`ideal` (model-form error only): per-axis mean contact-force error and shape error (Eq. 29 per
point) against the simulated truth, from each run's summary.json.

    python bench/bench_lab_realism.py --seeds 1 2 3 --out out/lab_realism        # runs the demos
    python bench/bench_lab_realism.py --seeds 1 2 3 --out out/lab_realism --no-run  # tabulates

Writes OUT/lab_realism.json and OUT/lab_realism.png (bars per seed and axis).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

AXES = ('F1y', 'F1z', 'F2y', 'F2z')
ROOT = Path(__file__).resolve().parent.parent


def run(out: Path, realism: str, seed: int, steps: int, domain: int) -> None:
    cmd = [
        sys.executable,
        '-m',
        'prb_estimator.cli.main',
        'demo',
        '--out',
        str(out),
        '--realism',
        realism,
        '--seed',
        str(seed),
        '--steps',
        str(steps),
        '--domain-id',
        str(domain),
    ]
    print(' '.join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)


def figures(summary: dict) -> dict:
    f = {k: summary['forces'][k]['est_vs_truth_mN']['mae'] for k in AXES}
    f['sensor_mean'] = sum(summary['forces'][k]['sensor_vs_truth_mN']['mae'] for k in AXES) / len(
        AXES
    )
    f['force_mean'] = sum(f[k] for k in AXES) / len(AXES)
    f['force_max'] = max(summary['forces'][k]['est_vs_truth_mN']['max'] for k in AXES)
    sh = summary['shape_error_mm']
    f['shape_mm'] = sh['truth']['per_point_mean']['mae']
    f['tracker_mm'] = sh['tracker_vs_truth']['per_point_mean']['mae']
    f['samples'] = summary['samples']
    f['label'] = summary.get('realism_label', '')
    return f


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3])
    ap.add_argument('--steps', type=int, default=169)
    ap.add_argument('--out', type=Path, default=Path('out/lab_realism'))
    ap.add_argument('--no-run', action='store_true', help='only tabulate existing runs')
    ap.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 37)))
    a = ap.parse_args(argv)
    runs = [('ideal', a.seeds[0])] + [('lab', s) for s in a.seeds]
    res = {}
    for realism, seed in runs:
        d = a.out / (f'lab_seed{seed}' if realism == 'lab' else 'ideal')
        if not a.no_run:
            run(d, realism, seed, a.steps, a.domain_id)
        res[d.name] = figures(json.loads((d / 'summary.json').read_text()))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / 'lab_realism.json').write_text(json.dumps(res, indent=2))
    print(
        f"{'run':<12}"
        + ''.join(f'{k:>8}' for k in AXES)
        + f"{'mean':>8}{'max':>8}{'shape':>8}{'tracker':>8}"
        f"{'sensor':>8}{'n':>5}   (mN, mm)"
    )
    for name, f in res.items():
        print(
            f'{name:<12}'
            + ''.join(f'{f[k]:8.2f}' for k in AXES)
            + f"{f['force_mean']:8.2f}{f['force_max']:8.1f}{f['shape_mm']:8.3f}"
              f"{f['tracker_mm']:8.3f}"
            f"{f['sensor_mean']:8.2f}{f['samples']:5d}"
        )
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={'width_ratios': [3, 1]})
    w = 0.8 / len(res)
    for i, (name, f) in enumerate(res.items()):
        ax1.bar([j + i * w for j in range(len(AXES))], [f[k] for k in AXES], w, label=name)
        ax2.bar(i, f['shape_mm'], 0.6, label=name)
    ax1.set_xticks([j + 0.4 - w / 2 for j in range(len(AXES))], AXES)
    ax1.set_ylabel('mean |estimate − truth|, mN')
    ax1.set_title('contact force, positions-only estimator, no calibration')
    ax1.legend()
    ax2.set_xticks(range(len(res)), list(res), rotation=30)
    ax2.set_ylabel('shape error per point, mm')
    ax2.set_title('shape (Eq. 29)')
    fig.tight_layout()
    fig.savefig(a.out / 'lab_realism.png', dpi=110)
    print(f'wrote {a.out / "lab_realism.json"} and {a.out / "lab_realism.png"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
