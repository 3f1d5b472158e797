"""`prb solve`: one clamped segment under tip loads, CSV in, tip positions out."""
from __future__ import annotations

import sys

import numpy as np

from prb_estimator.cli import api
from prb_estimator.estimator import solve_tip_loads

HELP = 'one clamped PRB segment under tip loads: LOADS.csv (fx,fy,fz,mx,my,mz; N, N·m) → TIPS.csv (x,y,z; m)'


def add_arguments(p) -> None:
    p.add_argument('--params', help='params YAML (a config/ file or one written by `prb fit`)')
    p.add_argument('--loads', required=True, help='CSV with header fx,fy,fz,mx,my,mz (N, N·m, prb_base)')
    p.add_argument('--out', required=True, help='output CSV with columns x,y,z (m), one row per load row')
    p.add_argument('--length', type=float, help='segment length L (m)')
    p.add_argument('--youngs-modulus', type=float, help="Young's modulus E (Pa)")
    p.add_argument('--second-moment', type=float, help='second moment of area I (m^4)')
    p.add_argument('--prb', help='GAMMA1,K_ETA2,K_ETA3,K_THETA2,K_THETA3 (overrides the file)')


def main(args) -> int:
    params, rod = api.resolve_model(args.params, args.length, args.youngs_modulus, args.second_moment, args.prb)
    loads = api.read_loads_csv(args.loads)
    if loads.shape[0] == 0:
        api.write_csv(args.out, ('x', 'y', 'z'), [])
        return 0
    sol = solve_tip_loads(params, rod, loads[:, :3], loads[:, 3:])
    tips = np.where(sol.converged[:, None], sol.kin.tip, np.nan)
    api.write_csv(args.out, ('x', 'y', 'z'), tips)
    bad = np.flatnonzero(~sol.converged)
    if bad.size:
        print(f'prb solve: {bad.size} of {len(tips)} load row(s) did not converge (written as nan): rows '
              f'{", ".join(str(i + 2) for i in bad[:10])}{" …" if bad.size > 10 else ""}', file=sys.stderr)
        return 1
    return 0
