"""`prb fit`: fit the PRB parameters to a tip-load data set (the paper's Sec. 3)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from prb_estimator.core.input_files import (InputFileError, check_output_dir, check_output_path,
                                            check_row_count, write_text)
from prb_estimator.core.model.params import NAMED, RodSpec
from prb_estimator.core.parameters.estimator_node import load_params_file

# The data set is held in memory and every case solved at each evaluation: a bound far above
# the paper grid (7776 cases) and any measured set.
MAX_DATA_ROWS = 1_000_000

HELP = ('fit PRB parameters to tip-load data (DATA.csv: fx,fy,fz,mx,my,mz,x,y,z; SI) → a params '
        'YAML for `prb solve --params`, `prb estimate` and the nodes')


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    p.add_argument('--data', required=True,
                   help='CSV with header fx,fy,fz,mx,my,mz,x,y,z (N, N·m, m; e.g. from `prb '
                        'reference` or measured)')
    p.add_argument('--out', required=True, help='output params YAML (ROS 2 params-file form)')
    p.add_argument('--model', choices=['symmetric', 'general', 'links'], default='symmetric',
                   help="'symmetric': the paper's five parameters (Eqs. 21–24); 'general': all "
                        "γ_i, k_η, k_θ free (Σγ = 1); 'links': a symmetric PRB with --links links")
    p.add_argument('--links', type=int, default=None,
                   help='links per segment for --model links or general [default 4; 6 for links]')
    p.add_argument('--params', help='params YAML giving the rod geometry (length, youngs_modulus, '
                   'second_moment); options below override it')
    p.add_argument('--length', type=float, help='segment length L (m)')
    p.add_argument('--youngs-modulus', type=float, help="Young's modulus E (Pa)")
    p.add_argument('--second-moment', type=float, help='second moment of area I (m^4)')
    p.add_argument('--init', default=None,
                   help="start: 'table1', 'table3', 'uniform' (plain discretisation) or a params "
                        "YAML [default table1 for four links, uniform otherwise]")
    p.add_argument('--coarse', type=int, default=1500,
                   help='fit a random subset of this many cases first when the data set is larger '
                        '(0: off)')
    p.add_argument('--max-evaluations', type=int, default=200,
                   help='budget of batched model evaluations')
    p.add_argument('--report', metavar='DIR',
                   help='also write the validation PNGs (tip-error histogram, example shapes '
                        'against the reference rod, multi-load comparison) and summary.json')
    p.add_argument('--poisson', type=float, default=0.4,
                   help="Poisson's ratio of the reference rod drawn in the report (torsion)")
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    p.add_argument('--write-anyway', action='store_true',
                   help='write the params file even when the fit failed (cases that do not '
                        'converge with the fitted parameters, or worse than the start); its '
                        'header then says FIT FAILED')


def _rod(args) -> RodSpec:
    base = None
    if args.params:
        _, base = load_params_file(args.params)
    vals = {'length': args.length, 'youngs_modulus': args.youngs_modulus,
            'second_moment': args.second_moment}
    if base is not None:
        vals = {k: (v if v is not None else getattr(base, k)) for k, v in vals.items()}
    missing = [k for k, v in vals.items() if v is None]
    if missing:
        raise ValueError(f'rod geometry missing: {", ".join(missing)} (give --params FILE or '
                         '--length, --youngs-modulus, --second-moment)')
    return RodSpec(**{k: float(v) for k, v in vals.items()})


def _start(args, model):
    from prb_estimator.core.fitting.models import uniform_params
    init = args.init
    if init is None:
        return model.default_start()
    if init.lower() in NAMED:
        return NAMED[init.lower()]
    if init.lower() == 'uniform':
        return uniform_params(model.n_links)
    if Path(init).is_file():
        return load_params_file(init)[0]
    raise ValueError(f"--init must be table1, table3, uniform or a params file, got {init!r}")


def main(args) -> int:
    """Fit, write the params file (and the report); exit 1 if the fit failed."""
    from prb_estimator.core.fitting import (fit, fit_params_yaml, format_stats, make_model,
                                            solve_timing)
    from prb_estimator.core.model.params import TABLE1
    from prb_estimator.core.rod.datasets import read_tip_csv

    rod = _rod(args)
    n_links = args.links if args.links is not None else (6 if args.model == 'links' else 4)
    if n_links < 2 or n_links > 20:
        raise ValueError(f'--links must be between 2 and 20, got {n_links}')
    if args.max_evaluations < 10:
        raise ValueError('--max-evaluations must be at least 10')
    if args.coarse < 0:
        raise ValueError('--coarse must be >= 0')
    model = make_model(args.model, n_links)
    start = _start(args, model)
    if start.n_links != model.n_links:
        raise ValueError(f'the start parameters have {start.n_links} links, the model '
                         f'{model.n_links}')
    check_output_path(args.out)
    if args.report:
        check_output_dir(args.report)
    check_row_count(args.data, MAX_DATA_ROWS, 'data rows (a fit reads them all at once)')
    loads, tips = read_tip_csv(args.data)
    check_reachable(args.data, tips, rod.length)
    if len(loads) < model.n_free:
        raise ValueError(f'{args.data}: {len(loads)} case(s) cannot determine {model.n_free} '
                         'parameters')
    res = fit(loads, tips, rod, model, start=start, coarse=args.coarse, progress=not args.quiet,
              max_evaluations=args.max_evaluations)
    failure = res.failure()
    comments = [f'FIT FAILED: {failure}; written because of --write-anyway: do not use these '
                'parameters'] if failure else []
    comments += [f'PRB fitted to {Path(args.data).name} ({len(loads)} cases), model {res.model}, '
                 f'{model.n_links} links, {res.wall_time:.1f} s, {res.n_evaluations} batched '
                 'evaluations',
                 f'tip error: {format_stats(res.stats)}',
                 f'start ({args.init or "default"}): {format_stats(res.start_stats)}']
    if not failure or args.write_anyway:
        write_text(args.out, fit_params_yaml(res.params, rod, comments))
    print(f'model {res.model} ({model.n_links} links, {model.n_free} free parameters), '
          f'N = {len(loads)}, {res.wall_time:.1f} s')
    print(f'  gamma   {np.array2string(np.asarray(res.params.gamma), precision=5)}')
    print(f'  k_eta   {np.array2string(np.asarray(res.params.k_eta), precision=4)}')
    print(f'  k_theta {np.array2string(np.asarray(res.params.k_theta), precision=4)}')
    print(f'  start   {format_stats(res.start_stats)}')
    print(f'  fitted  {format_stats(res.stats)}')
    written = f'written {args.out}' + (' (marked FIT FAILED)' if failure else '') \
        if not failure or args.write_anyway else 'nothing written'
    print(f'  mean error {res.stats["mean"] / rod.length * 100:.3f} % of L; {written}')
    if res.at_bounds:
        print(f'  note: {", ".join(res.at_bounds)} ended on a bound of the search box (a '
              'stiffness at its upper bound makes that joint axis practically rigid)')
    t = solve_timing(res.params, rod, loads)
    print(f'  solve time of this model: one case {t["single_median"] * 1e3:.2f} ms (median, '
          f'cold), {t["batched_per_case"] * 1e6:.1f} µs per case batched')
    if args.report and (not failure or args.write_anyway):
        from prb_estimator.core.fitting.report import write_report
        base = {'Table 1': TABLE1} if model.n_links == 4 and res.params != TABLE1 else {}
        extra = {'fit': {'wall_time_s': res.wall_time, 'evaluations': res.n_evaluations,
                         'start_tip_error_m': res.start_stats}}
        summ = write_report(args.report, res.params, rod, loads, tips, baseline=base,
                            label=f'fitted ({res.model})', poisson=args.poisson, extra=extra)
        print(f'  report: {", ".join(summ["files"])}')
    if failure:
        print(f'prb fit: the fit failed: {failure}; '
              + (f'{args.out} is marked FIT FAILED' if args.write_anyway else
                 f'{args.out} not written (--write-anyway writes it, marked FIT FAILED)'),
              file=sys.stderr)
        return 1
    return 0


def check_reachable(path, tips, length: float) -> None:
    """
    Refuse tips farther from the clamp than the rod is long (InputFileError).

    Such a tip is impossible: the rod does not stretch.
    """
    far = np.flatnonzero(np.linalg.norm(tips, axis=1) > length * (1 + 1e-6))
    if far.size:
        k = int(far[0])
        rows = f' ({far.size} such rows)' if far.size > 1 else ''
        raise InputFileError(f'{path}: data row {k + 1} (of {len(tips)}): tip '
                             f'{np.round(tips[k], 6).tolist()} m is '
                             f'{np.linalg.norm(tips[k]) * 1e3:.3f} mm from the clamp, beyond the '
                             f'rod length {length * 1e3:.3f} mm' + rows)
