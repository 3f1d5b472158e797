"""
Validation of the PRB against the reference rod (the paper's Figs. 3 and 4).

    .venv/bin/python bench/validate_prb.py [OUT_DIR] [--params FILE] [--links N] [--cache FILE]

1. The paper grid from the rod (7776 tip loads, L = 50 mm); Table 1 and the five-parameter fit
   (or --params FILE) against it: tip-error statistics, a histogram and four example shapes.
2. Multi-load (Fig. 4): three 110 mm scenarios with point loads at 40 and 80 mm and a tip load.
   (a) the multi-segment PRB (Eq. 15) under the rod's loads: shape error by Eq. 29 (mean of the 25
   point distances, and their sum); (b) the rod's positions at the two load points as fixtures of
   the PRB estimator (FixtureForceEstimator, tip load known): the fixture reaction forces (the
   force each fixture exerts on the manipulator) against the rod's applied point loads, in percent.
PNGs and summary.json go to OUT_DIR (default out/validation/).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from prb_estimator.core.fitting import error_stats, fit, format_stats, tip_errors  # noqa: E402
from prb_estimator.core.fitting.report import plot_multi_load, write_report  # noqa: E402
from prb_estimator.core.fitting.validation import (  # noqa: E402
    multi_load_table,
    multi_load_validation,
    solve_rods,
)
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1  # noqa: E402
from prb_estimator.core.parameters.estimator_node import load_params_file  # noqa: E402
from prb_estimator.core.rod import PAPER_ROD, Rod  # noqa: E402
from prb_estimator.core.rod.datasets import (  # noqa: E402
    MULTI_LENGTH,
    Progress,
    fig4_scenarios,
    paper_grid,
    tip_dataset,
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument(
        'out', nargs='?', default=str(ROOT / 'out/validation'), help='folder for the PNGs'
    )
    ap.add_argument(
        '--params', help='params YAML to validate instead of fitting the five parameters'
    )
    ap.add_argument(
        '--links',
        type=int,
        default=6,
        help='also validate a symmetric PRB with this many links '
        '(fitted on 1500 grid cases; 0: skip)',
    )
    ap.add_argument('--cache', default=None, help='npz to load the rod grid from / save it to')
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    if args.cache and Path(args.cache).is_file():
        z = np.load(args.cache)
        loads, tips = z['loads'], z['tips']
    else:
        loads = paper_grid()
        ds = tip_dataset(loads, PAPER_ROD, progress=Progress('rod paper grid'))
        assert ds.converged.all()
        tips = ds.tips
        if args.cache:
            np.savez(args.cache, loads=loads, tips=tips)

    if args.params:
        params, rod = load_params_file(args.params)
        rod = rod or PAPER_FEA_ROD
        label = Path(args.params).stem
    else:
        res = fit(loads, tips, PAPER_FEA_ROD, 'symmetric', start=TABLE1)
        params, rod, label = res.params, PAPER_FEA_ROD, 'fitted 5-parameter'
        print(f'five-parameter fit: {res.wall_time:.1f} s, (γ1, k_η2, k_η3, k_θ2, k_θ3) = '
              f'{np.array2string(res.p, precision=4)}')
    models = {label: params, 'Table 1': TABLE1}
    if args.links:
        sub = np.sort(np.random.default_rng(1).choice(len(loads), 1500, replace=False))
        r = fit(loads[sub], tips[sub], PAPER_FEA_ROD, 'links', n_links=args.links, progress=False)
        models[f'{args.links}-link PRB'] = r.params

    summ = write_report(out, params, rod, loads, tips, baseline={'Table 1': TABLE1}, label=label)
    print(f'\ntip error against the rod on the paper grid (N = {len(loads)}):')
    stats = {}
    for name, p in models.items():
        e, _ = tip_errors(p, PAPER_FEA_ROD, loads, tips)
        stats[name] = error_stats(e)
        print(f'  {name:<20} {format_stats(stats[name])}')
    print('  (paper: Table 1 against FEA, mean 0.488 mm)')

    mrod = Rod(
        MULTI_LENGTH, PAPER_ROD.youngs_modulus, PAPER_ROD.second_moment, poisson=PAPER_ROD.poisson
    )
    scen = fig4_scenarios()
    rods = solve_rods(mrod, scen)
    print(
        f'\nmulti-load, L = {MULTI_LENGTH * 1e3:.0f} mm, loads at '
        f'{[s * 1e3 for s in scen[0].arc_lengths]} mm '
        'and the tip; shape error Eq. 29 (25 points): mean per point, sum, max; "fixt. shape": '
        'the shape '
        'error of the fixture-constrained estimate'
    )
    ml = {}
    for name, p in models.items():
        cases = multi_load_validation(p, mrod, scen, rod_results=rods)
        print(multi_load_table(cases, f'-- {name}'))
        ml[name] = {'mean_shape_error_m': float(np.mean([c.shape_error_mean for c in cases])),
                    'reaction_error_percent': [c.reaction_error_percent.tolist() for c in cases]}
        if name != label:
            tag = name.replace(' ', '_').lower()
            plot_multi_load(
                out / f'multi_load_{tag}.png',
                cases,
                f'{name}: multi-segment PRB (Eq. 15) against the rod, L = '
                f'{MULTI_LENGTH * 1e3:.0f} mm',
            )
    (out / 'validation.json').write_text(
        json.dumps({'tip_error_m': stats, 'multi_load': ml}, indent=1)
    )
    files = summ['files'] + [
        str(out / f'multi_load_{n.replace(" ", "_").lower()}.png') for n in models if n != label
    ]
    print(
        '\nwritten: ' + ', '.join(files) + f', {out / "summary.json"}, {out / "validation.json"}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
