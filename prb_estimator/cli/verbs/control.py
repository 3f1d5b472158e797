"""`prb control`: closed-loop tip control in the simulated lab (prb_estimator.lab.closed_loop)."""
from __future__ import annotations

import sys

HELP = ('closed-loop tip control in the simulated lab: a step and a circle, true tip vs target (plot, CSV, '
        'figures); --compare none for the feed-forward-only baseline')


def add_arguments(p) -> None:
    from prb_estimator.lab.closed_loop import add_arguments as scenario_arguments
    scenario_arguments(p)


def main(args) -> int:
    from prb_estimator.lab.closed_loop import compare, options_from_args, run
    opts = options_from_args(args)          # ValueError: a one-line error, exit 2
    try:
        if args.compare:
            compare(opts, args.compare)
        else:
            run(opts)
    except RuntimeError as exc:             # the pipeline did not come up or a node exited
        print(f'prb control: failed: {exc}', file=sys.stderr)
        return 1
    return 0
