"""
A probe on one host of a lab network: what arrives there, as JSON lines, and the operator's part.

Started on a host (prb_estimator.lab.network) beside the nodes, it logs to a file one JSON object
per event, each with `t` (time.monotonic() of its receipt: one clock for every host of the
machine) and `ev`:
- `currents` (--currents): coil_currents, their largest magnitude `max_abs` and `finite`;
- `coil_state` (--currents): coil_state's text;
- `diag` (--diagnostics NAME…): the /diagnostics statuses of those names: `name`, `level`,
  `message`, `field_age_s`, `estimates`;
- `estimate` (--estimates): prb/tip_pose, its `stamp` (ns) and whether every value is `finite`;
- `arrival` (--arrivals TOPIC=TYPE…, TYPE as `geometry_msgs/msg/WrenchStamped`): each message
  of those topics, its `topic` and header `stamp` (ns);
- `publishers` (--publishers TOPIC…): the count of a topic's publishers this host knows, on change;
- `nodes` (--nodes): the node names this host has discovered, on change;
- `talking` (--talk TOPIC=TYPE…, a stamped type): once, then a message of each such topic
  (default values, header stamp now) at --rate Hz until stopped;
- `operator`: with --operator GRAPH (a JSON list of the lab graph's NodeSpec fields) the probe
  configures and activates the managed drivers (prb_estimator.ros.bringup.bring_up_managed),
  arms the coils (`enable`) and then streams `field_command` (--field, T, world) at --rate Hz, as
  the demo's conductor and tip_controller_node do; `phase` is `up`, `enabled` or `failed`
  (with `error`).

    python -m prb_estimator.lab.network_probe --log FILE [--currents] [--estimates]
        [--diagnostics NAME ...] [--arrivals TOPIC=TYPE ...] [--publishers TOPIC ...] [--nodes]
        [--talk TOPIC=TYPE ... --rate HZ] [--operator GRAPH.json --field X,Y,Z --rate HZ]
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path


class EventLog:
    """JSON lines into a file, one per event, flushed at once (another process tails it)."""

    def __init__(self, path):
        self._f = open(path, 'a', buffering=1)
        self._lock = threading.Lock()

    def write(self, ev: str, **values) -> None:
        line = json.dumps({'t': time.monotonic(), 'ev': ev, **values})
        with self._lock:
            self._f.write(line + '\n')

    def close(self) -> None:
        with self._lock:
            self._f.close()


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def _graph(path: str) -> list:
    from prb_estimator.lab.graph import NodeSpec
    return [NodeSpec(**d) for d in json.loads(Path(path).read_text())]


def _topic_type(text: str):
    """Return (topic, message class) of 'TOPIC=pkg/msg/Type'."""
    import importlib
    topic, sep, typ = text.partition('=')
    pkg, sep2, name = typ.rpartition('/msg/')
    if not (sep and sep2 and topic and pkg and name):
        raise ValueError(f'--arrivals {text!r}: not TOPIC=pkg/msg/Type')
    return topic, getattr(importlib.import_module(f'{pkg}.msg'), name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='network_probe', description=__doc__.splitlines()[1])
    ap.add_argument('--log', required=True)
    ap.add_argument('--currents', action='store_true')
    ap.add_argument('--estimates', action='store_true')
    ap.add_argument('--diagnostics', nargs='*', default=[])
    ap.add_argument('--arrivals', nargs='*', default=[])
    ap.add_argument('--publishers', nargs='*', default=[])
    ap.add_argument('--nodes', action='store_true')
    ap.add_argument('--talk', nargs='*', default=[])
    ap.add_argument('--operator', default=None)
    ap.add_argument('--field', default='0.0,0.01,0.0')
    ap.add_argument('--rate', type=float, default=50.0)
    ap.add_argument('--name', default='network_probe')
    args = ap.parse_args(argv)
    try:
        field = [float(v) for v in args.field.split(',')]
        graph = _graph(args.operator) if args.operator else None
        arrivals = [_topic_type(a) for a in args.arrivals]
        talk = [_topic_type(a) for a in args.talk]
    except (ValueError, OSError, TypeError, ImportError, AttributeError) as exc:
        print(f'[error] {exc}', file=sys.stderr)
        return 2
    if talk and graph is not None:
        print('[error] --talk and --operator: one of them', file=sys.stderr)
        return 2
    if len(field) != 3 or not args.rate > 0:
        print('[error] --field needs three values and --rate a positive rate', file=sys.stderr)
        return 2

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import MagneticField
    from std_msgs.msg import Float64MultiArray, String
    from std_srvs.srv import SetBool
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from msg_adapters import magnetic as mag, time as tm
    from prb_estimator.ros.bringup import bring_up_managed, call_service

    log = EventLog(args.log)
    rclpy.init()
    node = rclpy.create_node(args.name)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.currents:
        node.create_subscription(
            Float64MultiArray, 'coil_currents',
            lambda m: log.write('currents', max_abs=max((abs(v) for v in m.data), default=0.0),
                                finite=_finite(m.data)), 50)
        node.create_subscription(
            String, 'coil_state', lambda m: log.write('coil_state', data=m.data),
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
    if args.estimates:
        def on_estimate(m):
            p, q = m.pose.position, m.pose.orientation
            log.write('estimate', stamp=tm.stamp_to_ns(m.header.stamp),
                      finite=_finite([p.x, p.y, p.z, q.x, q.y, q.z, q.w]))
        node.create_subscription(PoseStamped, 'prb/tip_pose', on_estimate, 50)
    if args.diagnostics:
        wanted = set(args.diagnostics)

        def on_diag(arr):
            for s in arr.status:
                if s.name in wanted:
                    kv = {v.key: v.value for v in s.values}
                    log.write('diag', name=s.name, level=int.from_bytes(s.level, 'little'),
                              message=s.message, field_age_s=kv.get('field_age_s'),
                              estimates=kv.get('estimates'))
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
    for topic, typ in arrivals:
        def on_arrival(m, topic=topic):
            log.write('arrival', topic=topic, stamp=tm.stamp_to_ns(m.header.stamp))
        node.create_subscription(typ, topic, on_arrival, 50)
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=lambda: _spin(executor, stop), daemon=True)
    spinner.start()
    seen = {'publishers': {}, 'nodes': None}

    def watch_graph():
        for topic in args.publishers:
            n = node.count_publishers(topic)
            if seen['publishers'].get(topic) != n:
                seen['publishers'][topic] = n
                log.write('publishers', topic=topic, count=n)
        if args.nodes:
            names = sorted(f'{ns.rstrip("/")}/{n}' for n, ns in
                           node.get_node_names_and_namespaces())
            if names != seen['nodes']:
                seen['nodes'] = names
                log.write('nodes', names=names)
    try:
        if graph is not None:
            _operate(node, graph, field, args.rate, log, stop, watch_graph,
                     bring_up_managed, call_service, SetBool, MagneticField, mag, tm)
        if talk:
            _talk(node, talk, args.rate, log, stop, watch_graph, tm)
        while not stop.is_set():
            watch_graph()
            stop.wait(0.05)
    finally:
        stop.set()
        spinner.join(timeout=2.0)
        node.destroy_node()
        rclpy.try_shutdown()
        log.close()
    return 0


def _spin(executor, stop) -> None:
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.05)


def _talk(node, talk, rate, log, stop, watch_graph, tm) -> None:
    """Publish a message of each (topic, class) of `talk`, stamped now, at `rate` Hz."""
    pubs = [(node.create_publisher(cls, topic, 10), cls) for topic, cls in talk]
    log.write('talking', topics=[topic for topic, _ in talk])
    period, k, t0 = 1.0 / rate, 0, time.monotonic()
    while not stop.is_set():
        for pub, cls in pubs:
            m = cls()
            m.header.stamp = tm.ns_to_stamp(time.time_ns())
            pub.publish(m)
        watch_graph()
        k += 1
        stop.wait(max(0.0, t0 + k * period - time.monotonic()))


def _operate(node, graph, field, rate, log, stop, watch_graph, bring_up_managed, call_service,
             SetBool, MagneticField, mag, tm) -> None:
    """Bring the drivers up, arm the coils, then stream field_command until stopped."""
    pub = node.create_publisher(MagneticField, 'field_command', 10)
    try:
        bring_up_managed(node, graph, timeout=60.0)
        log.write('operator', phase='up')
        enable = node.create_client(SetBool, 'enable')
        r = call_service(enable, SetBool.Request(data=True), timeout=30.0)
        if not r.success:
            raise RuntimeError(f'enable refused: {r.message}')
        log.write('operator', phase='enabled')
    except RuntimeError as exc:
        log.write('operator', phase='failed', error=str(exc))
        return
    period, k, t0 = 1.0 / rate, 0, time.monotonic()
    while not stop.is_set():
        pub.publish(mag.np_to_field(field, tm.ns_to_stamp(time.time_ns()), 'world'))
        watch_graph()
        k += 1
        stop.wait(max(0.0, t0 + k * period - time.monotonic()))


if __name__ == '__main__':
    raise SystemExit(main())
