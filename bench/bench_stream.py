"""
Memory and time of `prb solve` on a large generated loads file (streaming).

Generates LOADS.csv of about --size-mb MB (tip loads on a grid of the paper's ranges, short
numbers: 100 MB is about 2.7 M rows), runs `prb solve` on it in a child process and reports the
child's peak resident memory (getrusage) and wall time. `--tree DIR` runs the `prb` of another
source tree (e.g. an older commit checked out with `git worktree add`) for a before/after
comparison.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def generate(path: Path, size_mb: float, seed: int = 0) -> int:
    """Write loads rows until the file reaches size_mb; returns the number of rows."""
    rng = np.random.default_rng(seed)
    target = size_mb * 1e6
    rows = 0
    with open(path, 'w') as fh:
        fh.write('fx,fy,fz,mx,my,mz\n')
        while fh.tell() < target:
            n = 100_000
            f = rng.integers(-4, 5, (n, 3)) * 1e-3                       # N, the paper's ±4 mN
            # N·m, ±0.25 N·mm
            m = np.hstack([np.zeros((n, 1)), rng.integers(-5, 6, (n, 2)) * 5e-5])
            np.savetxt(fh, np.hstack([f, m]), fmt='%.6g', delimiter=',')
            rows += n
    return rows


def run(tree: Path, loads: Path, out: Path, extra=()) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, exit code) of `prb solve` from `tree`, run in a fresh child."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [
        sys.executable,
        '-c',
        'import sys; from prb_estimator.cli.main import main; sys.exit(main())',
        'solve',
        '--params',
        str(ROOT / 'config/prb_table1.yaml'),
        '--loads',
        str(loads),
        '--out',
        str(out),
        *extra,
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=tree)
    _, status, usage = os.wait4(proc.pid, 0)
    return usage.ru_maxrss / 1024.0, time.perf_counter() - t0, os.waitstatus_to_exitcode(status)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--size-mb', type=float, default=100.0)
    ap.add_argument(
        '--tree', type=Path, default=ROOT, help='source tree whose prb runs (default: this one)'
    )
    ap.add_argument(
        '--dir', type=Path, default=None, help='where the files go (default: a temporary folder)'
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        loads, out = Path(tmp) / 'loads.csv', Path(tmp) / 'tips.csv'
        t0 = time.perf_counter()
        rows = generate(loads, args.size_mb)
        print(
            f'generated {loads.stat().st_size / 1e6:.1f} MB, {rows} rows in '
            f'{time.perf_counter() - t0:.1f} s',
            flush=True,
        )
        rss, wall, code = run(args.tree, loads, out)
        n_out = sum(1 for _ in open(out)) - 1 if out.exists() else 0
        print(f'prb solve ({args.tree}): exit {code}, {n_out} tip rows, peak memory {rss:.0f} MB, '
              f'wall {wall:.1f} s ({rows / wall:.0f} rows/s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
