"""`prb demo`: the simulated lab, the whole pipeline, the paper's comparison."""
from __future__ import annotations

import os
from pathlib import Path

HELP = ('run the simulated lab and the whole pipeline (paper Sec. 4.3, or contacts of unknown '
        'location), record a bag, print the comparison')


def add_arguments(p) -> None:
    """Add the demo's options to the parser p."""
    p.add_argument('--out', default='out/demo', help='output folder (bag, logs, plots, CSV)')
    p.add_argument('--scenario', choices=('paper', 'contact'), default='paper',
                   help="'paper': fixtures and force sensors, the paper's Sec. 4.3; 'contact': "
                        'rings placed from --seed that the estimator is not told about, found '
                        'in the tracked shape (docs/demo.md)')
    p.add_argument('--steps', type=int, default=None,
                   help='scripted field steps (default 169; --scenario contact: 48)')
    p.add_argument('--hold', type=float, default=0.25,
                   help='least seconds per step (then it waits for the simulated truth to settle)')
    p.add_argument('--max-wait', type=float, default=None,
                   help='seconds a step may take to settle (the truth, then an estimate and a '
                        'tracked shape of the settled state) before it is dropped, never marked '
                        '(default 5; --scenario contact: 20)')
    p.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 37)),
                   help='ROS_DOMAIN_ID for every process (DDS stays on loopback)')
    p.add_argument('--images', action='store_true', help='record the camera images too')
    p.add_argument('--prb-set', default='table1',
                   help="estimator PRB parameters: 'table1', 'table3' or ''")
    p.add_argument('--realism', choices=('lab', 'ideal'), default='lab',
                   help="simulated lab: 'lab' (truth drawn from --seed within stated "
                        "uncertainties the estimator does not know) or 'ideal' (truth = the "
                        "nominal model: model-form error only)")
    p.add_argument('--seed', type=int, default=1,
                   help='seed of the lab draw and of the sensor and image noise')
    p.add_argument('--stall', action='append', default=[], metavar='STEP:SECONDS',
                   help='testing: the conductor stops commanding for SECONDS at STEP, as a '
                        'stalled one would (the coil watchdog zeroes the currents; the step is '
                        're-settled or dropped)')
    p.add_argument('--calibration-steps', type=int, default=24,
                   help='lab: steps of the calibration run before the experiment, whose result '
                        'the fused estimator uses (compared with positions-only); 0: no '
                        'calibration and no fused estimator')


def main(args) -> int:
    """Check the options, then run the demo."""
    from prb_estimator.lab import contact_demo
    from prb_estimator.lab.demo import DemoOptions, check_output_folder, run
    check_output_folder(args.out)
    contact = args.scenario == 'contact'
    if args.steps is None:
        args.steps = contact_demo.DEFAULT_STEPS if contact else 169
    if args.max_wait is None:
        args.max_wait = contact_demo.MAX_WAIT if contact else 5.0
    if args.steps < 1 or args.hold <= 0:
        raise ValueError('--steps must be ≥ 1 and --hold > 0')
    if contact and args.steps < contact_demo.min_steps():
        raise ValueError(f'--scenario contact needs --steps ≥ {contact_demo.min_steps()}')
    if not 0 < args.max_wait <= 600 or args.max_wait < args.hold:
        raise ValueError('--max-wait must be within [--hold, 600] s')
    if not 0 <= args.seed < 2 ** 31:
        raise ValueError('--seed must be in [0, 2^31)')
    if args.calibration_steps != 0 and args.calibration_steps < 2:
        raise ValueError('--calibration-steps must be 0 or at least 2')
    stalls = {}
    for item in args.stall:
        try:
            step, sec = item.split(':')
            stalls[int(step)] = float(sec)
        except ValueError:
            raise ValueError(f'--stall takes STEP:SECONDS, got {item!r}') from None
        if not (0 <= int(step) < args.steps and 0 < float(sec) < 60):
            raise ValueError(f'--stall {item}: STEP within 0..{args.steps - 1}, SECONDS within '
                             '(0, 60)')
    summary = run(DemoOptions(out=Path(args.out), steps=args.steps, hold=args.hold,
                              domain_id=args.domain_id, images=args.images, prb_set=args.prb_set,
                              realism=args.realism, seed=args.seed, stalls=stalls,
                              calibration_steps=args.calibration_steps, max_wait=args.max_wait,
                              scenario=args.scenario))
    # interrupted (the report covers the steps done): 130 for SIGINT, 143 for SIGTERM
    return int(summary.get('exit_status', 0))
