"""
`prb calibrate BAG`: the estimator's model from a calibration run, into a params file.

Stiffness scale, |μ|, dipole tilt and magnet mass with their uncertainties; estimator_node loads
the file after its own (prb_estimator.ros.bag.calibrate).
"""
from __future__ import annotations

import math

HELP = ('calibrate stiffness scale, |mu|, dipole tilt and magnet mass from a calibration bag '
        '(tracked shapes, fixtures, field sweep, force sensors) -> estimator params file')


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    p.add_argument('bag', metavar='BAG',
                   help='bag of the calibration run (directory, .mcap or .db3)')
    p.add_argument('--out', required=True,
                   help='params file to write (/**/estimator_node: ros__parameters)')
    p.add_argument('--params', default='default',
                   help="the nominal estimator params file (default: config/estimator.yaml; "
                        "'none': the node's defaults)")
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='override a nominal parameter')
    p.add_argument('--report', default=None,
                   help='JSON with values, sigmas, covariance and fit statistics')
    p.add_argument('--namespace', default=None, help='namespace of the topics (default: detected)')
    p.add_argument('--constraint-sigma', type=float, default=None,
                   help='sigma of the measured fixture positions, m (default: the params file\'s '
                        'constraint_sigma)')
    p.add_argument('--shape-sigma', type=float, default=None,
                   help='sigma of each tracked point, m (default: the params file\'s shape_sigma)')
    p.add_argument('--sensor-sigma', type=float, default=2e-3,
                   help='force sensor sigma per axis, N')
    p.add_argument('--no-sensors', action='store_true',
                   help='do not use the force sensors (only ratios are then identifiable; the '
                        'prior holds the scale)')
    p.add_argument('--prior', default='0.10,0.05,3.0,0.05', metavar='E,MU,TILT_DEG,MASS',
                   help='1-sigma tolerances: relative stiffness, relative |mu|, tilt (deg), '
                        'relative mass')
    p.add_argument('--no-registration', action='store_true',
                   help='do not estimate the tracked shape\'s offset (camera registration) with '
                        'the parameters')
    p.add_argument('--no-fixtures', action='store_true',
                   help='do not estimate where the fixtures are (a correction of their measured '
                        'positions, needs the force sensors and a constraint sigma > 0)')
    p.add_argument('--frame-topic', default='experiment/frame',
                   help='the settled-step marks (std_msgs/Header) at which frames are taken')
    p.add_argument('--quiet', action='store_true', help='no progress lines')


def prior_of(text: str) -> tuple:
    """Return the four prior tolerances of --prior (E, mu, tilt deg, mass)."""
    try:
        tol = [float(v) for v in text.split(',')]
    except ValueError as exc:
        raise ValueError(f'--prior {text!r}: four comma-separated numbers') from exc
    if len(tol) != 4 or not all(math.isfinite(v) and v > 0 for v in tol):
        raise ValueError(f'--prior {text!r}: four positive tolerances (E, mu, tilt deg, mass)')
    return tuple(tol)


def main(args) -> int:
    """Calibrate from the bag; exit 1 if the fit did not converge."""
    from prb_estimator.ros.bag.calibrate import CalibrationSettings, calibrate_bag, check_sigma
    prior = prior_of(args.prior)
    for name, flag in (('constraint_sigma', '--constraint-sigma'),
                       ('shape_sigma', '--shape-sigma'), ('sensor_sigma', '--sensor-sigma')):
        if getattr(args, name) is not None:
            check_sigma(name, getattr(args, name), flag)
    settings = CalibrationSettings(
        params=None if args.params == 'none' else args.params, overrides=tuple(args.param),
        namespace=args.namespace, constraint_sigma=args.constraint_sigma,
        shape_sigma=args.shape_sigma, sensor_sigma=None if args.no_sensors else args.sensor_sigma,
        prior=prior, registration=not args.no_registration, fixtures=not args.no_fixtures,
        frame_topic=args.frame_topic)
    run = calibrate_bag(args.bag, args.out, settings, report=args.report, log=print,
                        progress=None if args.quiet else lambda line: print(line, flush=True))
    return 0 if run.result.converged else 1
