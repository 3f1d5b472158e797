"""`prb calibrate BAG`: stiffness scale, |μ|, dipole tilt and magnet mass with their uncertainties
from a calibration run, into a params file estimator_node loads after its own."""
from __future__ import annotations

import json
import math
from pathlib import Path

import yaml

from prb_estimator.core.input_files import check_output_path, write_text

HELP = ('calibrate stiffness scale, |mu|, dipole tilt and magnet mass from a calibration bag '
        '(tracked shapes, fixtures, field sweep, force sensors) -> estimator params file')


def add_arguments(p) -> None:
    p.add_argument('bag', metavar='BAG', help='bag of the calibration run (directory, .mcap or .db3)')
    p.add_argument('--out', required=True, help='params file to write (/**/estimator_node: ros__parameters)')
    p.add_argument('--params', default='default',
                   help="the nominal estimator params file (default: config/estimator.yaml; 'none': the node's defaults)")
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE', help='override a nominal parameter')
    p.add_argument('--report', default=None, help='JSON with values, sigmas, covariance and fit statistics')
    p.add_argument('--namespace', default=None, help='namespace of the topics (default: detected)')
    p.add_argument('--constraint-sigma', type=float, default=None,
                   help='sigma of the measured fixture positions, m (default: the params file\'s constraint_sigma)')
    p.add_argument('--shape-sigma', type=float, default=None,
                   help='sigma of each tracked point, m (default: the params file\'s shape_sigma)')
    p.add_argument('--sensor-sigma', type=float, default=2e-3, help='force sensor sigma per axis, N')
    p.add_argument('--no-sensors', action='store_true', help='do not use the force sensors (only ratios are then '
                   'identifiable; the prior holds the scale)')
    p.add_argument('--prior', default='0.10,0.05,3.0,0.05', metavar='E,MU,TILT_DEG,MASS',
                   help='1-sigma tolerances: relative stiffness, relative |mu|, tilt (deg), relative mass')
    p.add_argument('--no-registration', action='store_true',
                   help='do not estimate the tracked shape\'s offset (camera registration) with the parameters')
    p.add_argument('--no-fixtures', action='store_true',
                   help='do not estimate where the fixtures are (a correction of their measured positions, needs '
                   'the force sensors and a constraint sigma > 0)')
    p.add_argument('--frame-topic', default='experiment/frame',
                   help='the settled-step marks (std_msgs/Header) at which frames are taken')
    p.add_argument('--quiet', action='store_true', help='no progress lines')


def main(args) -> int:
    import numpy as np

    from msg_adapters import geometry as geo
    from prb_estimator.ros.bag.calibration_frames import calibration_frames
    from prb_estimator.ros.bag.replay import load_values
    from prb_estimator.core.estimation.calibration import (NAMES, REGISTRATION_NAMES, REGISTRATION_UNITS, UNITS, Prior, calibrate,
                                           fixture_names)
    from prb_estimator.core.estimation.frames import BasePose
    from prb_estimator.core.estimation.config import config_from_values

    check_output_path(args.out)                 # before a minute of calibration, not after it
    if args.report:
        check_output_path(args.report)
    values = load_values(None if args.params == 'none' else args.params, args.param)
    p, R = geo.pose7_to_np(values['base_pose'])
    base = BasePose(p, R)
    nominal = config_from_values(values, base)
    try:
        tol = [float(v) for v in args.prior.split(',')]
    except ValueError as exc:
        raise ValueError(f'--prior {args.prior!r}: four comma-separated numbers') from exc
    if len(tol) != 4 or not all(math.isfinite(v) and v > 0 for v in tol):
        raise ValueError(f'--prior {args.prior!r}: four positive tolerances (E, mu, tilt deg, mass)')
    sig_c = values['constraint_sigma'] if args.constraint_sigma is None else args.constraint_sigma
    sig_s = values['shape_sigma'] if args.shape_sigma is None else args.shape_sigma
    for name, v, lo in (('--constraint-sigma', sig_c, 0.0), ('--shape-sigma', sig_s, 1e-12),
                        ('--sensor-sigma', args.sensor_sigma, 1e-12)):
        if not (math.isfinite(v) and v >= lo):
            raise ValueError(f'{name} must be finite and {"> 0" if lo else "≥ 0"}, got {v}')
    frames, notes = calibration_frames(args.bag, len(nominal.contact_arc_lengths), base, sig_c, sig_s,
                                       None if args.no_sensors else args.sensor_sigma, args.namespace,
                                       registration=(values['shape_offset_sigma'], values['shape_rotation_sigma']),
                                       frame_topic=args.frame_topic)
    for n in notes:
        print(f'note: {n}')
    print(f'calibrating from {len(frames)} frame(s) of {args.bag}')
    prior = Prior.around(nominal, tol[0], tol[1], tol[2], tol[3])

    res_names = NAMES + (REGISTRATION_NAMES if not args.no_registration else ())

    def progress(it, cost, pv):
        if not args.quiet:
            print(f'  iteration {it}: cost {cost:.4g}  ' + '  '.join(f'{n}={v:.5g}' for n, v in zip(res_names, pv)),
                  flush=True)
    registration = not args.no_registration
    fixtures = not args.no_fixtures and not args.no_sensors and sig_c > 0
    if fixtures:
        res_names = res_names + fixture_names(len(nominal.contact_arc_lengths))
    res = calibrate(nominal, frames, prior, registration=registration, fixtures=fixtures, progress=progress)
    names = res.names
    p0, s0 = prior.arrays(registration)
    if fixtures:
        p0 = np.concatenate([p0, np.zeros(len(names) - len(p0))])
        s0 = np.concatenate([s0, np.full(len(names) - len(s0), sig_c)])
    units = UNITS + (REGISTRATION_UNITS if registration else ()) + ('m',) * (len(names) - len(UNITS) - 3 * registration)
    print(f'{"parameter":<16} {"nominal":>12} {"calibrated":>12} {"1 sigma":>10}')
    for n, u, a in zip(names, units, p0):
        print(f'{n:<16} {a:>12.5g} {res.values[n]:>12.5g} {res.sigmas[n]:>10.2g} {u}')
    print(f'chi2/dof {res.chi2_per_dof:.3f}, {res.iterations} iteration(s), '
          f'{"converged" if res.converged else "NOT converged"}, {res.solve_time:.1f} s')
    node = res.node_values(values['youngs_modulus'])
    sig = res.sigmas
    header = ('# estimator_node calibration by `prb calibrate` (load after the nominal params file)\n'
              f'# from {args.bag}: {len(frames)} frames, chi2/dof {res.chi2_per_dof:.3f}\n'
              f'# 1 sigma: youngs_modulus {values["youngs_modulus"] * sig["stiffness_scale"]:.4g} Pa, '
              f'dipole_moment {sig["dipole_moment"]:.3g} A m^2, dipole_tilt [{sig["dipole_tilt_y"]:.3g}, '
              f'{sig["dipole_tilt_z"]:.3g}] rad, magnet_mass {sig["magnet_mass"]:.3g} kg\n')
    out = Path(args.out)
    write_text(out, header + yaml.safe_dump({'/**/estimator_node': {'ros__parameters': node}}, sort_keys=False))
    print(f'wrote {out}')
    if args.report:
        rep = {'bag': str(args.bag), 'frames': len(frames), 'values': res.values, 'sigmas': res.sigmas,
               'nominal': dict(zip(names, map(float, p0))), 'prior_sigmas': dict(zip(names, map(float, s0))),
               'covariance': np.asarray(res.covariance).tolist(), 'names': list(names),
               'chi2_per_dof': res.chi2_per_dof, 'iterations': res.iterations, 'converged': res.converged,
               'node_parameters': node, 'notes': notes}
        write_text(args.report, json.dumps(rep, indent=2))
    return 0 if res.converged else 1
