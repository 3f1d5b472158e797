"""`prb control`: closed-loop tip control in the simulated lab (prb_estimator.lab.closed_loop)."""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

HELP = ('closed-loop tip control in the simulated lab: a step and a circle, true tip vs target '
        '(plot, CSV, figures); --compare none for the feed-forward-only baseline')
FEEDBACKS = ('predictor', 'integral', 'none')


def add_arguments(p) -> None:
    """Add the scenario's options (prb_estimator.lab.closed_loop_options) to the parser p."""
    from prb_estimator.lab.closed_loop_options import MEASUREMENTS, REALISMS, ClosedLoopOptions
    d = ClosedLoopOptions()
    p.add_argument('--out', default=str(d.out),
                   help='output folder (plot, samples.csv, summary.json, logs)')
    p.add_argument('--domain-id', type=int,
                   default=int(os.environ.get('ROS_DOMAIN_ID', d.domain_id)),
                   help='ROS_DOMAIN_ID for every process (DDS stays on loopback)')
    p.add_argument('--realism', choices=REALISMS, default=d.realism,
                   help="simulated lab: 'ideal' (model-form error only) or 'lab' (truth drawn "
                        "from --seed)")
    p.add_argument('--seed', type=int, default=d.realism_seed, help="the lab draw ('lab')")
    p.add_argument('--fixtures', action='store_true',
                   help='the two fixtures at 30 and 60 mm (default: free)')
    p.add_argument('--measurement', choices=MEASUREMENTS, default=d.measurement,
                   help='close the loop on the stereo tracker or on the estimator')
    p.add_argument('--feedback', choices=FEEDBACKS, default=d.feedback)
    p.add_argument('--registration', choices=('clamp', 'none'), default=None,
                   help="register the tracker against the clamp (default: 'clamp' with "
                        "--measurement tracker)")
    p.add_argument('--compare', choices=FEEDBACKS, default=None,
                   help='also run the same scenario with this feedback and print both (e.g. none)')
    p.add_argument('--radius', type=float, default=d.radius,
                   help='circle radius, m (default 5 mm; 2 mm with fixtures)')
    p.add_argument('--center', type=float, nargs=2, default=d.center,
                   help='circle centre (y z) in prb_base, m (default 0 -0.005; 0 -0.010 with '
                        'fixtures)')
    p.add_argument('--period', type=float, default=d.period, help='seconds per turn')
    p.add_argument('--turns', type=float, default=d.turns)
    p.add_argument('--settle', type=float, default=d.settle, help='seconds of the step phase')
    p.add_argument('--ki', type=float, default=d.ki, help='integral gain, 1/s')
    p.add_argument('--kp', type=float, default=d.kp)
    p.add_argument('--lead', type=float, default=d.target_lead, help='controller target_lead, s')
    p.add_argument('--delay', type=float, default=d.actuation_delay,
                   help='controller actuation_delay, s')
    p.add_argument('--delay-spread', type=float, default=d.delay_spread,
                   help='controller delay_spread, s')
    p.add_argument('--fixed-lead', action='store_true',
                   help='lead by --lead only (no adaptive lead)')
    p.add_argument('--camera-rate', type=float, default=d.camera_rate, help='Hz')
    p.add_argument('--no-plot', action='store_true')


def options_from_args(a):
    """Return the ClosedLoopOptions of add_arguments' namespace; ValueError names a bad value."""
    from prb_estimator.core.control.loop import ControllerSettings
    from prb_estimator.lab.closed_loop_options import ClosedLoopOptions
    for name in ('period', 'settle', 'camera_rate'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'--{name.replace("_", "-")} must be positive, got {v}')
    if not (math.isfinite(a.turns) and a.turns >= 0):
        raise ValueError(f'--turns must be ≥ 0, got {a.turns}')
    if a.radius is not None and not (math.isfinite(a.radius) and a.radius > 0):
        raise ValueError(f'--radius must be positive, got {a.radius}')
    if a.center is not None and not all(math.isfinite(v) for v in a.center):
        raise ValueError('--center must be two finite values (m)')
    for name in ('ki', 'kp', 'lead', 'delay', 'delay_spread'):
        v = getattr(a, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ValueError(f'--{name.replace("_", "-")} must be ≥ 0, got {v}')
    # the node would refuse them
    ControllerSettings(ki=a.ki, kp=a.kp, feedback=a.feedback).validate()
    if not 0 <= a.domain_id <= 232:
        raise ValueError(f'--domain-id must be in 0..232, got {a.domain_id}')
    return ClosedLoopOptions(out=Path(a.out), domain_id=a.domain_id, radius=a.radius,
                             center=None if a.center is None else tuple(a.center),
                             period=a.period, turns=a.turns, settle=a.settle,
                             measurement=a.measurement, registration=a.registration,
                             fixtures=a.fixtures, realism=a.realism, realism_seed=a.seed,
                             ki=a.ki, kp=a.kp, target_lead=a.lead, actuation_delay=a.delay,
                             delay_spread=a.delay_spread, feedback=a.feedback,
                             adaptive_lead=False if a.fixed_lead else None,
                             camera_rate=a.camera_rate, plot=not a.no_plot)


def main(args) -> int:
    """Run the scenario (or the comparison of two feedback modes) the options describe."""
    from prb_estimator.core.input_files import check_output_dir
    from prb_estimator.lab.closed_loop import compare, run
    opts = options_from_args(args)          # ValueError: a one-line error, exit 2
    check_output_dir(opts.out)
    try:
        if args.compare:
            compare(opts, args.compare)
        else:
            run(opts)
    except RuntimeError as exc:             # the pipeline did not come up or a node exited
        print(f'prb control: failed: {exc}', file=sys.stderr)
        return 1
    return 0
