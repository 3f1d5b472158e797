"""`prb report BAG`: comparison table, CSV and plots (cf. the paper's Figs. 7 and 8) of a bag."""
from __future__ import annotations

from pathlib import Path

import numpy as np

HELP = 'compare estimates with sensors, tracker and truth in a bag: table, CSV and plots'


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(',')]
    except ValueError as exc:
        raise ValueError(f'{what}: {text!r} is not {n} comma-separated numbers') from exc
    if len(v) != n:
        raise ValueError(f'{what}: {text!r} needs {n} comma-separated numbers')
    return v


def add_arguments(p) -> None:
    """Add the verb's options to the parser p."""
    p.add_argument('bag', metavar='BAG', help='bag directory, .mcap or .db3')
    p.add_argument('--out', default=None,
                   help='directory for report.csv, report.txt and the PNGs (default: BAG_report '
                        'beside the bag)')
    p.add_argument('--namespace', default=None, help='namespace of the topics (default: detected)')
    p.add_argument('--sensor-sign', type=float, default=-1.0,
                   help='F_equiv = sign · R · f_sensor: −1 as a sensor measures the force on '
                        'itself')
    p.add_argument('--sensor-rotation', action='append', default=[], metavar='I:QX,QY,QZ,QW',
                   help='orientation of sensor I in prb_base (default identity: frames parallel)')
    p.add_argument('--truth-sign', type=float, default=1.0,
                   help='sign applied to sim/contact_<i>/wrench')
    p.add_argument('--sensor-window', type=int, default=5,
                   help='sensor samples averaged per sample')
    p.add_argument('--max-age', type=float, default=1.0,
                   help='values older than this (s) at a sample are missing')
    p.add_argument('--base-pose', default='0,0,0,0,0,0,1',
                   help='prb_base in world x,y,z,qx,qy,qz,qw')
    p.add_argument('--no-plots', action='store_true')


def main(args) -> int:
    """Write the report of the bag and print its table."""
    from prb_estimator.core.input_files import check_output_dir
    from prb_estimator.ros.bag.report import ReportOptions, report
    from prb_estimator.core.screw import quaternion_to_rotation

    rot = {}
    for s in args.sensor_rotation:
        if ':' not in s:
            raise ValueError(f'--sensor-rotation {s!r} must be I:QX,QY,QZ,QW')
        i, q = s.split(':', 1)
        rot[int(i)] = quaternion_to_rotation(np.asarray(_floats(q, 4, '--sensor-rotation')))
    opts = ReportOptions(namespace=args.namespace, sensor_sign=args.sensor_sign,
                         sensor_rotations=rot, truth_sign=args.truth_sign,
                         sensor_window=args.sensor_window, max_age=args.max_age,
                         base_pose=tuple(_floats(args.base_pose, 7, '--base-pose')),
                         plots=not args.no_plots)
    if args.out:
        out = Path(args.out)
    else:
        out = Path(str(Path(args.bag).resolve()).rstrip('/') + '_report')
    check_output_dir(out)
    rep = report(args.bag, out, opts)
    print(rep.table())
    return 0
