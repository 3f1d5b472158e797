"""`prb bag record|replay|info`: rosbag2 recording and offline replay without a ROS install."""
from __future__ import annotations

import signal
import sys
import time

# s the recorder goes on taking messages after Ctrl-C / SIGTERM / --duration: those already sent
DRAIN = 0.3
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
    r.add_argument('--executor', choices=['events', 'single'], default='events',
                   help="events (default): rclpy's EventsExecutor, the least CPU per message, log "
                        'time = when the message is taken; single: SingleThreadedExecutor, log '
                        "time = the middleware's reception and publish time = the publisher's")
    r.add_argument('--node-name', default='prb_bag_recorder', help='name of the recorder node')
    r.set_defaults(_bag=_record)

    y = sub.add_parser('replay',
                       help='run the estimator offline over a bag; write a bag with the estimates',
                       description='Estimate the fields of IN offline (same code path as '
                                   'estimator_node) and write OUT: the inputs, the live estimates '
                                   'under <ns>/live/prb/..., and the replayed estimates under '
                                   '<ns>/prb/.... With no option it reproduces the live '
                                   "estimates: the estimator's parameters recorded in the bag, "
                                   'the fields it estimated in its order with the inputs it used.')
    y.add_argument('input', metavar='IN', help='input bag (directory, .mcap or .db3)')
    y.add_argument('--out', required=True, help='output bag directory (must not exist)')
    y.add_argument('--params', default=None,
                   help='estimator params file (ROS 2 form) instead of the parameters recorded '
                        'in the bag (<ns>/estimator_node/parameters; without them '
                        'config/estimator.yaml of the package)')
    y.add_argument('--no-params-file', action='store_true',
                   help='use only the declared defaults and --param')
    y.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='override one estimator parameter (YAML value) over the recorded ones or '
                        '--params, e.g. contact_arc_lengths:=[0.03,0.06]')
    y.add_argument('--namespace', default=None,
                   help='namespace of the topics in the bag (default: detected)')
    y.add_argument('--inputs-namespace', default=None,
                   help="namespace of the estimator's inputs when they are not in --namespace "
                        "(e.g. / for the demo's --namespace /fused estimator, whose inputs are "
                        "the lab's root topics; default: --namespace)")
    y.add_argument('--order', choices=['auto', 'record', 'stamp', 'log'], default='auto',
                   help="record: the fields the live estimator took, in its order, with its "
                        'inputs (its prb/estimate_inputs); stamp, log: every field in header-'
                        'stamp or log order; auto (default): record when the bag has it, else '
                        'stamp')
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
    from prb_estimator.ros.bag.replay import (check_overrides, describe_overrides, load_values,
                                              replay)
    over = describe_overrides(args.param)
    if args.params or args.no_params_file:
        params = None if args.no_params_file else args.params
        values = load_values(params, args.param)
        label = (f'params file {params}' if params else 'the declared defaults') + (
            f' + overrides {over}' if over else '')
    else:
        check_overrides(args.param)          # before the bag is read
        values, label = None, None
    stats = replay(args.input, args.out, values,
                   overrides=None if values is not None else args.param or None,
                   params_label=label, namespace=args.namespace, order=args.order,
                   live_prefix=None if args.no_live else 'live', markers=args.markers,
                   storage=args.storage, allow_truncated=args.allow_truncated,
                   inputs_namespace=args.inputs_namespace)
    print(stats.summary())
    return 0 if stats.estimates else 1


def _record(args) -> int:
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from prb_estimator.ros.bag.record import BagRecorder
    from prb_estimator.ros.executors import make_executor

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = {'now': False}

    def _stop(*_):
        stop['now'] = True
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node(args.node_name, parameter_overrides=[
        Parameter('use_sim_time', Parameter.Type.BOOL, bool(args.use_sim_time))])
    rec = None
    try:
        ex = make_executor(args.executor)
        rec = BagRecorder(node, args.out, topics=args.topics, namespace=args.namespace,
                          images=args.images, markers=args.markers, storage=args.storage,
                          compression=args.compression,
                          message_info=args.executor != 'events')
        ex.add_node(node)
        print(f'recording into {args.out} (Ctrl-C to stop)', file=sys.stderr, flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop['now'] and rclpy.ok() and (t_end is None or time.monotonic() < t_end):
            ex.spin_once(timeout_sec=0.1)
        drain = time.monotonic() + DRAIN        # what has arrived by the stop goes in too
        while rclpy.ok() and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.02)
        ex.remove_node(node)
        ex.shutdown()
    finally:
        if rec is not None:
            rec.close()
            print(rec.summary(), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
