"""`prb reference`: reference data from the geometrically exact rod (the paper's Sec. 3 data)."""
from __future__ import annotations

import sys
import time

import numpy as np

from prb_estimator.core.input_files import atomic_output, check_output_path
from prb_estimator.core.rod import DEFAULT_STEPS, PAPER_ROD, Rod
from prb_estimator.core.rod import datasets as ds

HELP = ('reference data from a geometrically exact (Kirchhoff) rod: the paper grid, random tip '
        'loads or multi-load scenarios → CSV (fx,fy,fz,mx,my,mz,x,y,z; SI)')


def _floats(text):
    """Return the comma-separated finite numbers of text."""
    try:
        vals = [float(v) for v in str(text).split(',') if v.strip() != '']
    except ValueError as exc:
        raise ValueError(f'not a comma-separated list of numbers: {text!r}') from exc
    if not vals or not all(np.isfinite(vals)):
        raise ValueError(f'expected finite numbers, got {text!r}')
    return vals


def _range_arg(text):
    """Return the range of text: 'A' → [-A, A]; 'LO,HI'; or LO,HI per component x, y, z."""
    v = _floats(text)
    if len(v) == 1:
        return v[0]
    if len(v) == 2:
        return tuple(v)
    if len(v) == 6:
        return np.array(v).reshape(3, 2)
    raise ValueError(f'a range is A, LO,HI or LOx,HIx,LOy,HIy,LOz,HIz; got {text!r}')


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument('--grid', choices=['paper'],
                      help='the paper grid: 6^5 = 7776 tip loads, Fx,Fy,Fz in [-4,4] mN, My,Mz in '
                           '[-250,250] mN·mm, six evenly spaced levels, Mx = 0 (ranges and levels '
                           'can be changed with --force-range A, --moment-range A, --levels)')
    what.add_argument('--random', type=int, metavar='N', help='N tip loads uniform in the ranges')
    what.add_argument('--multi-load', metavar='fig4|N',
                      help="multi-load scenarios on a 110 mm rod: 'fig4' (the paper's Fig. 4 "
                           "cases) or N random ones (point forces at --arc-lengths plus a tip "
                           'load); output .json (loads, load-point positions, tip, shape) or .csv '
                           '(one row per load point: scenario,arc_length,fx,fy,fz,mx,my,mz,x,y,z)')
    p.add_argument('--out', required=True,
                   help='output file (CSV; .json allowed for --multi-load)')
    p.add_argument('--shapes', metavar='SHAPES.npz',
                   help='also write the shapes (s, positions) to an npz')
    p.add_argument('--steps', type=int, default=DEFAULT_STEPS, help='RK4 steps over the length')
    p.add_argument('--seed', type=int, default=0, help='random seed')
    p.add_argument('--force-range', type=_range_arg, default=None,
                   help='force range, N: A (= -A,A), LO,HI, or LO,HI per x,y,z [default 4e-3]; '
                        'write a negative LO as --force-range=-1e-3,2e-3')
    p.add_argument('--moment-range', type=_range_arg, default=None,
                   help='moment range (My, Mz), N·m: as --force-range [default 2.5e-4]')
    p.add_argument('--torsion-range', type=_range_arg, default=0.0,
                   help='torsion Mx range for --random, N·m (A or LO,HI)')
    p.add_argument('--levels', type=int, default=ds.PAPER_LEVELS,
                   help='levels per component for --grid')
    p.add_argument('--point-force-range', type=_range_arg, default=5e-3,
                   help='range of the intermediate point forces for --multi-load N, N')
    p.add_argument('--arc-lengths', type=_floats, default=list(ds.MULTI_ARC_LENGTHS),
                   help='arc lengths of the intermediate load points for --multi-load, m')
    p.add_argument('--shape-points', type=int, default=25,
                   help='shape points per scenario (--multi-load)')
    p.add_argument('--length', type=float,
                   help=f'rod length L, m [default {PAPER_ROD.length} for tip loads, '
                        f'{ds.MULTI_LENGTH} for --multi-load]')
    p.add_argument('--youngs-modulus', type=float, default=PAPER_ROD.youngs_modulus,
                   help="Young's modulus E, Pa")
    p.add_argument('--second-moment', type=float, default=PAPER_ROD.second_moment,
                   help='second moment of area I, m^4')
    p.add_argument('--poisson', type=float, default=PAPER_ROD.poisson,
                   help="Poisson's ratio (torsion: G = E / (2 (1 + nu)), J = 2 I)")
    p.add_argument('--chunk-size', type=int, default=2048, help='cases solved together')
    p.add_argument('--quiet', action='store_true', help='no progress line')


def main(args) -> int:
    """Generate the reference data set; exit 1 if a case did not converge."""
    multi = args.multi_load is not None
    length = args.length
    if length is None:
        length = ds.MULTI_LENGTH if multi else PAPER_ROD.length
    rod = Rod(length=length, youngs_modulus=args.youngs_modulus, second_moment=args.second_moment,
              poisson=args.poisson)
    if args.steps < 1:
        raise ValueError('--steps must be >= 1')
    if args.chunk_size < 1:
        raise ValueError('--chunk-size must be >= 1')
    progress = ds.Progress('prb reference', enabled=not args.quiet)
    frange = ds.PAPER_FORCE if args.force_range is None else args.force_range
    mrange = ds.PAPER_MOMENT if args.moment_range is None else args.moment_range

    if multi:
        check_output_path(args.out)
        if args.shapes:
            raise ValueError('--shapes is for tip-load sets; --multi-load writes its shapes into '
                             'the output')
        if any(not (0.0 < s < rod.length) for s in args.arc_lengths):
            raise ValueError(f'--arc-lengths must lie inside (0, {rod.length}) m')
        if args.multi_load == 'fig4':
            scen = ds.fig4_scenarios(args.arc_lengths)
        else:
            try:
                n = int(args.multi_load)
            except ValueError:
                raise ValueError("--multi-load takes 'fig4' or a number of scenarios, got "
                                 f'{args.multi_load!r}')
            scen = ds.random_multi_load(n, args.seed, args.arc_lengths, args.point_force_range,
                                        frange, mrange)
        res = ds.multi_load_dataset(scen, rod, steps=args.steps, shape_points=args.shape_points,
                                    progress=progress)
        ds.write_multi_load(args.out, res)
        bad = int((~res.converged).sum())
        print(f'prb reference: {len(scen)} scenario(s) → {args.out} ({res.steps} RK4 steps)',
              file=sys.stderr)
        if bad:
            print(f'prb reference: {bad} scenario(s) did not converge (flagged in the output)',
                  file=sys.stderr)
            return 1
        return 0

    if args.grid:
        if not np.isscalar(frange) or not np.isscalar(mrange):
            raise ValueError('--grid takes symmetric ranges: --force-range A --moment-range A')
        if args.levels < 1:
            raise ValueError('--levels must be >= 1')
        total = args.levels ** 5
        chunks = ds.iter_paper_grid(abs(float(frange)), abs(float(mrange)), args.levels,
                                    chunk=STREAM_ROWS)
    else:
        if args.random < 1:
            raise ValueError('--random takes a number of cases >= 1')
        total = args.random
        chunks = ds.iter_random_loads(args.random, args.seed, frange, mrange, args.torsion_range,
                                      chunk=STREAM_ROWS)
    return _stream_tip_set(args, rod, chunks, total, progress)


# cases generated, solved and written together (memory does not grow with N)
STREAM_ROWS = 16384


def _stream_tip_set(args, rod, chunks, total: int, progress) -> int:
    """
    Generate, solve and write the tip-load set chunk by chunk.

    The CSV is written as it goes (into a temporary file that becomes --out only when complete);
    only --shapes keeps every shape (its npz is written at the end).
    """
    check_output_path(args.out)
    if args.shapes:
        check_output_path(args.shapes)
    parts, bad = [], []
    done, t0, steps = 0, time.perf_counter(), args.steps
    with atomic_output(args.out, newline='') as fh:
        ds.write_rows(fh, ds.TIP_COLUMNS, [])
        for loads in chunks:
            data = ds.tip_dataset(loads, rod, steps=args.steps, shapes=bool(args.shapes),
                                  chunk_size=args.chunk_size,
                                  progress=lambda d, _n, base=done: progress(base + d, total))
            ok = data.converged
            ds.write_rows(fh, None, np.concatenate([data.loads[ok], data.tips[ok]], axis=1))
            bad.extend(done + int(i) for i in np.flatnonzero(~ok))
            if args.shapes:
                parts.append(data)
            done += len(loads)
            steps = data.steps
    wall = time.perf_counter() - t0
    if args.shapes:
        ds.write_shapes_npz(args.shapes, ds.concatenate_tip_datasets(parts))
    print(f'prb reference: {done - len(bad)}/{done} cases → {args.out} ({steps} RK4 steps, '
          f'{wall:.1f} s, {done / max(wall, 1e-9):.0f} cases/s)', file=sys.stderr)
    if bad:
        more = ' …' if len(bad) > 10 else ''
        print(f'prb reference: {len(bad)} case(s) did not converge and were left out: load rows '
              f'{", ".join(str(i) for i in bad[:10])}{more}', file=sys.stderr)
        return 1
    return 0
