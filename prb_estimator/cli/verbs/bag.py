"""`prb bag record|replay|info`: rosbag2 recording and offline replay without a ROS install."""
from __future__ import annotations

import signal
import sys
import time

HELP = ('record a live graph into a rosbag2 bag (mcap), replay the estimator offline over a bag, '
        'list a bag')


def add_arguments(p) -> None:
    """Add the sub-verbs record, replay and info with their options to the parser p."""
    sub = p.add_subparsers(dest='bag_verb', metavar='SUBVERB', required=True)
    r = sub.add_parser('record', help='record topics of the live graph until Ctrl-C or --duration',
                       description='Record the docs/interfaces.md topics (or --topics) from the '
                                   'live graph into a rosbag2 bag with message definitions '
                                   '(readable by ros2 bag info/play).')
    r.add_argument('--out', required=True, help='bag directory to create (must not exist)')
    r.add_argument('--topics', nargs='+', default=None,
                   help='topic names (relative ones in --namespace; {i} matches any index); '
                        'default: the docs/interfaces.md topics')
    r.add_argument('--namespace', default='', help='namespace the relative names resolve in')
    r.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    r.add_argument('--images', action='store_true',
                   help='also record the camera images and camera_info')
    r.add_argument('--markers', action='store_true',
                   help='also record prb/markers and tracker/markers')
    r.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    r.add_argument('--compression', choices=['none', 'zstd'], default='none',
                   help='zstd: compress the mcap chunks (as ros2 bag record '
                        '--storage-preset-profile zstd_fast)')
    r.add_argument('--use-sim-time', action='store_true', help='log times from /clock')
    r.set_defaults(_bag=_record)

    y = sub.add_parser('replay',
                       help='run the estimator offline over a bag; write a bag with the estimates',
                       description='Estimate every field of IN offline (same code path as '
                                   'estimator_node) and write OUT: the inputs, the live estimates '
                                   'under <ns>/live/prb/..., and the replayed estimates under '
                                   '<ns>/prb/....')
    y.add_argument('input', metavar='IN', help='input bag (directory, .mcap or .db3)')
    y.add_argument('--out', required=True, help='output bag directory (must not exist)')
    y.add_argument('--params', default=None,
                   help='estimator params file (ROS 2 form; default: config/estimator.yaml of the '
                        'package)')
    y.add_argument('--no-params-file', action='store_true',
                   help='use only the declared defaults and --param')
    y.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='override one estimator parameter (YAML value), e.g. '
                        'contact_arc_lengths:=[0.03,0.06]')
    y.add_argument('--namespace', default=None,
                   help='namespace of the topics in the bag (default: detected)')
    y.add_argument('--order', choices=['stamp', 'log'], default='stamp',
                   help='field processing order')
    y.add_argument('--no-live', action='store_true',
                   help="drop the input's own estimates instead of keeping them under "
                        '<ns>/live/prb/...')
    y.add_argument('--markers', action='store_true', help='also write prb/markers')
    y.add_argument('--allow-truncated', action='store_true',
                   help='replay the readable part of a truncated bag')
    y.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    y.set_defaults(_bag=_replay)

    i = sub.add_parser('info', help='topics, types and message counts of a bag')
    i.add_argument('input', metavar='BAG')
    i.set_defaults(_bag=_info)


def main(args) -> int:
    """Run the sub-verb."""
    return args._bag(args)


def _info(args) -> int:
    from prb_estimator.ros.bag.reader import BagReader
    with BagReader(args.input, allow_truncated=True) as r:
        print(r.summary())
    return 0


def _replay(args) -> int:
    from prb_estimator.ros.bag.replay import default_config, load_values, replay
    params = None if args.no_params_file else (args.params or default_config())
    values = load_values(params, args.param)
    stats = replay(args.input, args.out, values, namespace=args.namespace, order=args.order,
                   live_prefix=None if args.no_live else 'live', markers=args.markers,
                   storage=args.storage, allow_truncated=args.allow_truncated)
    print(f'parameters: {params or "declared defaults"}'
          + (f' + {args.param}' if args.param else ''))
    print(stats.summary())
    return 0 if stats.estimates else 1


def _record(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from prb_estimator.ros.bag.record import BagRecorder

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = {'now': False}

    def _stop(*_):
        stop['now'] = True
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node('prb_bag_recorder', parameter_overrides=[
        Parameter('use_sim_time', Parameter.Type.BOOL, bool(args.use_sim_time))])
    rec = None
    try:
        rec = BagRecorder(node, args.out, topics=args.topics, namespace=args.namespace,
                          images=args.images, markers=args.markers, storage=args.storage,
                          compression=args.compression)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        print(f'recording into {args.out} (Ctrl-C to stop)', file=sys.stderr)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop['now'] and rclpy.ok() and (t_end is None or time.monotonic() < t_end):
            ex.spin_once(timeout_sec=0.1)
        ex.remove_node(node)
    finally:
        if rec is not None:
            rec.close()
            print(rec.summary())
        node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
