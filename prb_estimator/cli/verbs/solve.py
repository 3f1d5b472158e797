"""`prb solve`: one clamped segment under tip loads, CSV in, tip positions out (streamed)."""
from __future__ import annotations

import sys

import numpy as np

from prb_estimator.cli import api
from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.input_files import atomic_output, check_output_path

HELP = ('one clamped PRB segment under tip loads: LOADS.csv (fx,fy,fz,mx,my,mz; N, N·m) → '
        'TIPS.csv (x,y,z; m)')


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    p.add_argument('--params', help='params YAML (a config/ file or one written by `prb fit`)')
    p.add_argument('--loads', required=True,
                   help='CSV with header fx,fy,fz,mx,my,mz (N, N·m, prb_base)')
    p.add_argument('--out', required=True,
                   help='output CSV with columns x,y,z (m), one row per load row')
    p.add_argument('--length', type=float, help='segment length L (m)')
    p.add_argument('--youngs-modulus', type=float, help="Young's modulus E (Pa)")
    p.add_argument('--second-moment', type=float, help='second moment of area I (m^4)')
    p.add_argument('--prb', help='GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3 (overrides the file)')
    p.add_argument('--chunk-rows', type=int, default=api.CHUNK_ROWS,
                   help='rows read, solved and written together (memory grows with it, not with '
                        'the file)')
    p.add_argument('--quiet', action='store_true', help='no progress line')


def main(args) -> int:
    """Solve every load row into a tip row; exit 1 if a row did not converge."""
    if args.chunk_rows < 1:
        raise ValueError('--chunk-rows must be >= 1')
    check_output_path(args.out)
    params, rod = api.resolve_model(args.params, args.length, args.youngs_modulus,
                                    args.second_moment, args.prb)
    progress = api.StreamProgress('prb solve', args.loads, enabled=not args.quiet)
    bad: list[int] = []
    n_bad = rows = 0
    try:
        with atomic_output(args.out, newline='') as fh:
            fh.write('x,y,z\n')
            for line, loads in api.iter_csv_columns(args.loads, api.LOAD_COLUMNS, args.chunk_rows,
                                                    progress=lambda b: progress(rows, b)):
                sol = solve_tip_loads(params, rod, loads[:, :3], loads[:, 3:])
                tips = np.where(sol.converged[:, None], sol.kin.tip, np.nan)
                fh.write(''.join(api.format_row(r) + '\n' for r in tips.tolist()))
                miss = np.flatnonzero(~sol.converged)
                n_bad += miss.size
                bad.extend(int(line + i) for i in miss[:max(0, 10 - len(bad))])
                rows += len(loads)
    finally:
        progress.close()
    if n_bad:
        more = ' …' if n_bad > len(bad) else ''
        print(f'prb solve: {n_bad} of {rows} load row(s) did not converge (written as nan): lines '
              f'{", ".join(str(i) for i in bad)}{more}', file=sys.stderr)
        return 1
    return 0
