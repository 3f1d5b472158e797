"""`prb estimate`: several segments with fixtures (the paper's Sec. 4.3), one scenario per call."""
from __future__ import annotations

import json
import sys

import numpy as np

from prb_estimator.cli import api
from prb_estimator.core import compiled
from prb_estimator.core.input_files import check_output_path, write_text

HELP = 'shape and fixture reaction forces for one scenario: S.json → OUT.json (SI units)'


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    p.add_argument('--scenario', required=True, help='scenario JSON (docs/interfaces.md)')
    p.add_argument('--out', required=True, help='output JSON')
    p.add_argument('--print', action='store_true', help='also print a readable summary')


def main(args) -> int:
    """Estimate the scenario; exit 1 if the estimate did not converge."""
    check_output_path(args.out)
    s = api.load_scenario(args.scenario)
    compiled.warm_up_checked()  # (solve_time_s: the estimate's, not the kernels' compilation)
    if api.scenario_is_search(s):    # contacts of unknown location: from the shape and field
        search, meas, known = api.scenario_contact_search(s)
        try:
            res = search.estimate(meas, known=known)
        except ValueError as exc:       # a known contact out of the tube's range, too close
            print(f'prb estimate: {exc}', file=sys.stderr)
            return 2
        write_text(args.out, json.dumps(api.search_to_json(res, search), indent=2))
        if args.print:
            print(search_summary(res))
        if not res.converged:
            print('prb estimate: the contact search did not converge; results are not valid',
                  file=sys.stderr)
            return 1
        if not res.fits:
            print(f'prb estimate: the tracked shape does not fit the model with the contacts '
                  f'found (χ² {res.chi2:.1f} > {res.chi2_limit:.1f}, the goodness-of-fit limit): '
                  'they are uncertain beyond their covariance (a contact not placed, the '
                  f"model's calibration, the shape's sigma?){res.distal_load_note}",
                  file=sys.stderr)
        return 0
    if api.scenario_is_fused(s):   # uncertain or unknown fixtures, tracked shape: fused MAP
        estimator, meas = api.scenario_fused(s)
        est = estimator.estimate(meas)
        points = None
    else:
        estimator, kwargs = api.scenario_estimator(s)
        est = estimator.estimate(**kwargs)
        points = est.joint_positions[estimator.chain.load_point_index[:len(est.contact_forces)]]
    out = api.estimate_to_json(est, points)
    write_text(args.out, json.dumps(out, indent=2))
    if args.print:
        print(summary(s, est))
    if not est.converged:
        print(f'prb estimate: did not converge (residual {est.residual:.3g}); results are not '
              'valid', file=sys.stderr)
        return 1
    return 0


def search_summary(res) -> str:
    """Return a readable summary of a contact search."""
    mm = 1e3
    lines = [f'contact search: {res.count} contact(s) found ({res.solve_time * 1e3:.0f} ms, '
             f'χ² {res.chi2:.1f} of {res.n_residuals} residuals)']
    for c in res.known:
        sd = np.sqrt(np.diag(c.force_covariance)) * 1e3
        lines.append(f'  known at s = {c.arc_length * mm:.1f} ± {c.arc_length_sigma * mm:.1f} '
                     f'mm: force on manipulator [mN] '
                     f'{np.array2string(c.force * 1e3, precision=2)} '
                     f'± {np.array2string(sd, precision=2)} (1σ)')
    for c in res.contacts:
        sd = np.sqrt(np.diag(c.force_covariance)) * 1e3
        lines.append(f'  at s = {c.arc_length * mm:.1f} ± {c.arc_length_sigma * mm:.1f} mm: '
                     f'force on manipulator [mN] {np.array2string(c.force * 1e3, precision=2)} '
                     f'± {np.array2string(sd, precision=2)} (1σ); Δχ² {c.evidence:.0f}')
    return '\n'.join(lines)


def summary(s: dict, est) -> str:
    """Return a readable summary of the estimate of scenario s."""
    mm = 1e3
    lines = [f'PRB estimate: L = {s["length"] * mm:.1f} mm, {len(est.contact_forces)} fixture(s), '
             f'{"converged" if est.converged else "NOT converged"} (residual {est.residual:.2e}, '
             f'{est.iterations} iterations, {est.solve_time * 1e3:.2f} ms)']
    force = np.array2string(est.tip_force * 1e3, precision=3)
    moment = np.array2string(est.tip_moment * 1e6, precision=2)
    lines.append(f'  applied tip force  [mN]   {force}')
    lines.append(f'  applied tip moment [mN·mm] {moment}')
    for k, f in enumerate(est.contact_forces):
        c = s['contacts'][k]
        sd = ''
        if getattr(est, 'force_covariance', None) is not None:
            sigma = np.sqrt(np.diag(est.force_covariance[k])) * 1e3
            sd = f' ± {np.array2string(sigma, precision=3)} (1σ)'
        lines.append(f'  contact {k + 1} at s = {c["arc_length"] * mm:.1f} mm: force on '
                     f'manipulator [mN] {np.array2string(f * 1e3, precision=3)}{sd}')
    lines.append(f'  tip position [mm] {np.array2string(est.tip_position * mm, precision=3)}')
    return '\n'.join(lines)
