"""Shared node glue: parameter declaration from a node's schema (prb_estimator.core.parameters) with
descriptors, ranges and runtime checks, a clean main loop, and a small diagnostic_updater stand-in."""
from __future__ import annotations

import copy
import faulthandler
import gc
import signal
import sys
import threading
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind, QoSProfile, qos_policy_name_from_kind
from rclpy.qos_overriding_options import QoSOverridingOptions

from msg_adapters.diagnostics import array_msg
from prb_estimator.core.diagnostics import Status
from prb_estimator.ros.executors import JoiningMultiThreadedExecutor  # noqa: F401 (re-exported)
from prb_estimator.core.parameters import files as param_files
from prb_estimator.core.parameters.schema import NodeSchema, Param, ParameterError  # noqa: F401 (re-exported)


def _descriptor(p: Param, dynamic: bool = False) -> ParameterDescriptor:
    extra = []
    if p.unit:
        extra.append(f'unit: {p.unit}')
    if p.choices:
        extra.append('one of: ' + ', '.join(repr(c) for c in p.choices))
    if p.size is not None:
        extra.append(f'{p.size} values')
    d = ParameterDescriptor(description=p.description, read_only=p.read_only,
                            additional_constraints='; '.join(extra), dynamic_typing=dynamic or _dynamic(p))
    if p.range is not None and p.type in ('integer', 'double'):
        lo, hi = p.range
        if p.type == 'integer':
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def check_range(p: Param, value) -> None:
    """The schema's check of one value (type, size, element-wise range, choices)."""
    p.check(value)


def _dynamic(p: Param) -> bool:
    """Declared with dynamic typing (the schema checks the type): a 'number' (scalar or list),
    and a list whose default is empty, since rclpy types every empty list as a byte array."""
    return p.type == 'number' or (p.is_array and not p.default)


def _widen_override(node: Node, p: Param) -> bool:
    """An integer (or integer list) from a params file for a double parameter becomes a double,
    as the loader reads it (rcl types a bare 16 as an integer and rclpy would refuse it); an
    empty list becomes an empty list (True: declare it with dynamic typing, since rclpy types an
    empty list as a byte array)."""
    overrides = getattr(node, '_parameter_overrides', None)
    ov = overrides.get(p.name) if isinstance(overrides, dict) else None
    if ov is None:
        return False
    if ov.type_ == Parameter.Type.NOT_SET and p.is_array:
        # an empty YAML list ([]) arrives unset (rcl cannot type it): it is the empty list
        overrides[p.name] = Parameter(p.name, value=[])
        return True
    if p.type == 'double' and ov.type_ == Parameter.Type.INTEGER:
        overrides[p.name] = Parameter(p.name, Parameter.Type.DOUBLE, float(ov.value))
    elif p.type == 'double[]' and ov.type_ == Parameter.Type.INTEGER_ARRAY:
        overrides[p.name] = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in ov.value])
    return False


def declare_parameters(node: Node, params) -> dict:
    """Declare every parameter with a descriptor; returns {name: value}. A bad override (wrong
    type, size, choice or range) raises ParameterError with a message that says which and why."""
    values = {}
    for p in params:
        default = list(p.default) if p.is_array else p.default
        empty = _widen_override(node, p)
        try:
            node.declare_parameter(p.name, default, _descriptor(p, dynamic=empty))
        except InvalidParameterValueException as exc:
            raise ParameterError(f'parameter {p.name!r} refused: {exc}') from exc
        except Exception as exc:  # wrong type from a params file
            raise ParameterError(f'parameter {p.name!r} refused ({p.description}): {exc}') from exc
        try:
            value = node.get_parameter(p.name).value
        except ParameterUninitializedException:
            # an empty YAML list ([]) arrives unset: rcl's parser cannot give it a type
            if not p.is_array:
                raise ParameterError(f'parameter {p.name!r} has no value ({p.description})') from None
            value = []
        values[p.name] = p.check(value)
    return values


def declare_schema(node: Node, schema: NodeSchema, argv=None) -> dict:
    """Declare the node's parameters from its schema, run the cross-parameter checks, and log
    where each value named in ``schema.logged`` came from when it is not the default (file or
    override, by the one loader reading the same command line). Returns {name: value}."""
    values = declare_parameters(node, schema.params)
    schema.cross_check(values)
    log_provenance(node, schema, values, sys.argv if argv is None else argv)
    return values


def log_provenance(node: Node, schema: NodeSchema, values: dict, argv) -> None:
    try:
        files, over, _, _ = param_files.ros_args(argv)
        loaded = param_files.load(schema, files, over, namespace=node.get_namespace(), node=node.get_name(),
                                  strict=False)
    except (ParameterError, OSError) as exc:
        node.get_logger().warn(f'cannot trace parameter sources: {exc}')
        return
    log = node.get_logger()
    for name, src in loaded.unknown:
        log.warn(f'{src} sets {name!r}, which {schema.node} does not have (ignored)')
    for name in schema.logged:
        src = loaded.sources.get(name, 'default')
        if src != 'default' and values[name] != schema[name].default:
            log.info(f'{name} = {values[name]} (from {src})')


def merge_parameter_changes(values: dict, params, specs) -> tuple[dict | None, str]:
    """The node's values with the changes `params` (rclpy Parameters) applied, after the
    schema's checks (a NodeSchema: every value and the cross-parameter checks; a list of Param:
    those values only); (None, reason) when one is refused."""
    changes = {prm.name: prm.value for prm in params}
    try:
        if isinstance(specs, NodeSchema):   # names outside the schema are rclpy's (qos_overrides.*, use_sim_time)
            return specs.apply(values, {k: v for k, v in changes.items() if k in specs}, allow_read_only=True), ''
        merged = dict(values)
        spec = {p.name: p for p in specs}
        for name, v in changes.items():
            merged[name] = spec[name].check(v) if name in spec else v
        return merged, ''
    except ParameterError as exc:
        return None, str(exc)


EXECUTORS = ('single', 'events', 'multi')
DEFAULT_EXECUTOR = 'single'     # of run_node; a node may choose its own:
# estimator_node's, measured with bench/bench_estimator_latency.py --executors single,events,multi
# (README figures): the EventsExecutor costs the least CPU per field
ESTIMATOR_EXECUTOR = 'events'


def make_executor(name: str):
    """'single': rclpy's SingleThreadedExecutor; 'events': rclpy.experimental.EventsExecutor (C++);
    'multi': MultiThreadedExecutor with two threads. Call after rclpy.init."""
    if name == 'single':
        return SingleThreadedExecutor()
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if name == 'multi':
        return JoiningMultiThreadedExecutor(2)
    raise ParameterError(f'--executor must be one of {", ".join(EXECUTORS)}, got {name!r}')


def take_executor_option(argv: list, default: str = DEFAULT_EXECUTOR) -> tuple[str, list]:
    """(executor name, argv without it) from a `--executor NAME` before any --ros-args."""
    argv = list(argv)
    end = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    for i, a in enumerate(argv[:end]):
        if a == '--executor' or a.startswith('--executor='):
            name = a.split('=', 1)[1] if '=' in a else (argv[i + 1] if i + 1 < end else '')
            del argv[i:i + (1 if '=' in a else 2)]
            return name, argv
    return default, argv


SHUTDOWN_WAIT = 2.0     # s run_node waits for running callbacks at exit (Bringup.stop allows 5 before SIGTERM)
EXIT_STACKS_AFTER = 4.0  # s after the stop: a node not gone by then writes every thread's stack to its log


def run_node(node_factory: Callable[[], Node], args=None, executor_factory=None,
             default_executor: str = DEFAULT_EXECUTOR) -> int:
    """rclpy.init, build the node, spin until SIGINT/SIGTERM, then shut down cleanly.

    rclpy's own signal handler would shut the context down at SIGINT before the node could
    publish its last messages, so both signals only set a flag here (raising from the handler
    could land inside a C++ call and surface as a RuntimeError); the spin wakes every 0.1 s to
    see it, and the node's optional ``before_exit()`` then runs with a valid context (for
    example to publish zero coil currents); the executor's running callbacks then finish before
    the node is destroyed. A process still alive EXIT_STACKS_AFTER s after the stop writes every
    thread's stack to stderr (its log). A ParameterError at
    construction exits with status 2 and the message. The executor is `default_executor`, or the
    one named by a `--executor NAME` argument (see :func:`make_executor`), or what
    `executor_factory` (called after rclpy.init) builds."""
    name, args = take_executor_option(sys.argv if args is None else args, default_executor)
    if name not in EXECUTORS:
        print(f'[error] --executor must be one of {", ".join(EXECUTORS)}, got {name!r}', file=sys.stderr)
        return 2
    faulthandler.enable(all_threads=True)    # a crash leaves every thread's stack in the node's log
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    code = 0
    executor = executor_factory() if executor_factory is not None else make_executor(name)
    try:
        node = node_factory()
        gc.collect()
        gc.freeze()       # start-up objects leave the collector's sight: shorter GC pauses in the loop
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ParameterError as exc:
        print(f'[error] {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # a node that does not exit in time (Bringup.stop's SIGTERM comes 5 s after SIGINT) says where
        # it hangs, even from the interpreter's own finalization
        faulthandler.dump_traceback_later(EXIT_STACKS_AFTER, exit=False)
        if node is not None:
            hook = getattr(node, 'before_exit', None)   # (a lifecycle node's on_shutdown is a transition)
            if hook is not None:
                try:
                    hook()
                except Exception as exc:  # never mask the shutdown
                    print(f'[warn] before_exit failed: {exc}', file=sys.stderr)
            executor.remove_node(node)
        # callbacks still running in an executor thread finish before the node is destroyed
        if not executor.shutdown(timeout_sec=SHUTDOWN_WAIT):
            print(f'[warn] callbacks still running {SHUTDOWN_WAIT:g} s after the stop', file=sys.stderr)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


QOS_POLICIES = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY)
_REMEDY = {  # (entity, policy, its value) -> what the other side must do
    ('subscription', 'durability', 'transient_local'): 'publish it with durability transient_local (latched)',
    ('subscription', 'reliability', 'reliable'): 'publish it reliable',
    ('publisher', 'durability', 'volatile'): 'subscribe with durability volatile',
    ('publisher', 'reliability', 'best_effort'): 'subscribe best effort',
}


class QosWatch:
    """Every publisher and subscription the node creates after :func:`watch_qos` accepts the
    standard ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` parameters (rclpy's
    QoSOverridingOptions: history, depth, reliability, durability; read-only, from a params file
    or -p), and reports an incompatible QoS pairing (rclpy's incompatible-QoS events) in the log
    and on /diagnostics as ERROR, naming the topic, the policy and the fix."""

    def __init__(self, node: Node):
        self.node = node
        self.problems: dict[tuple[str, str], tuple[int, str]] = {}     # (topic, policy) -> (count, text)
        self._lock = threading.Lock()
        create_publisher, create_subscription = node.create_publisher, node.create_subscription

        def publisher(msg_type, topic, qos, **kw):
            holder = []
            kw.setdefault('qos_overriding_options', QoSOverridingOptions(QOS_POLICIES))
            kw.setdefault('event_callbacks', PublisherEventCallbacks(
                incompatible_qos=lambda ev: self._incompatible('publisher', holder[0], ev)))
            holder.append(create_publisher(msg_type, topic, self._own(qos), **kw))
            return holder[0]

        def subscription(msg_type, topic, callback, qos, **kw):
            holder = []
            kw.setdefault('qos_overriding_options', QoSOverridingOptions(QOS_POLICIES))
            kw.setdefault('event_callbacks', SubscriptionEventCallbacks(
                incompatible_qos=lambda ev: self._incompatible('subscription', holder[0], ev)))
            holder.append(create_subscription(msg_type, topic, callback, self._own(qos), **kw))
            return holder[0]

        node.create_publisher, node.create_subscription = publisher, subscription

    @staticmethod
    def _own(qos):
        # the overrides are applied to the profile in place: never to a shared module constant
        return copy.copy(qos) if isinstance(qos, QoSProfile) else qos

    def _incompatible(self, kind: str, entity, event) -> None:
        policy = qos_policy_name_from_kind(event.last_policy_kind).lower()
        topic = entity.topic_name
        value = getattr(entity.qos_profile, policy, None)
        value = getattr(value, 'name', str(value)).lower()
        other = 'a publisher offers' if kind == 'subscription' else 'a subscriber requests'
        remedy = _REMEDY.get((kind, policy, value), f'give the other side a {policy} compatible with {value}')
        text = (f'{topic}: {other} QoS incompatible with this {kind} ({policy}: this {kind} has {value}); '
                f'no messages pass between them. Fix: {remedy}, or set qos_overrides.{topic}.{kind}.{policy} '
                'on this node')
        with self._lock:
            self.problems[(topic, policy)] = (int(event.total_count), text)
        self.node.get_logger().error(text)

    def merge_into(self, st: Status) -> None:
        """Add every incompatibility to a node status: ERROR with the text, and a count each."""
        with self._lock:
            problems = dict(self.problems)
        for (topic, policy), (count, text) in sorted(problems.items()):
            st.add(f'incompatible QoS: {policy} on {topic}', count)
            st.merge_summary(2, text)


def watch_qos(node: Node) -> QosWatch:
    """Install a :class:`QosWatch` on `node` (first thing in its constructor); the node's
    DiagnosticsPublisher merges what it finds into the node's statuses."""
    node.qos_watch = QosWatch(node)
    return node.qos_watch


class DiagnosticsPublisher:
    """Periodically runs registered tasks and publishes one DiagnosticArray on /diagnostics
    (an incompatible QoS pairing the node's :class:`QosWatch` saw makes each status ERROR)."""

    def __init__(self, node: Node, hardware_id: str, period: float = 1.0):
        self.node = node
        self.hardware_id = hardware_id
        self._tasks: list[tuple[str, Callable[[Status], None]]] = []
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._timer = node.create_timer(period, self.force_update)

    def add(self, name: str, fn: Callable[[Status], None]) -> None:
        self._tasks.append((name, fn))

    def force_update(self) -> None:
        statuses = []
        watch = getattr(self.node, 'qos_watch', None)
        prefix = self.node.get_fully_qualified_name().lstrip('/')
        for name, fn in self._tasks:
            st = Status(name=f'{prefix}: {name}', hardware_id=self.hardware_id)
            try:
                fn(st)
            except Exception as exc:
                st.summary(2, f'diagnostic task failed: {exc}')
            if watch is not None:
                watch.merge_into(st)
            statuses.append(st)
        if statuses:
            self._pub.publish(array_msg(statuses, self.node.get_clock().now().to_msg()))


class LatestWorker:
    """A worker thread fed by a one-slot mailbox, so slow processing never builds a queue:
    :meth:`put` replaces an item not yet taken (counted in `coalesced`) and the thread calls
    ``handler(item)`` for the newest one. Exceptions from the handler are passed to `on_error`
    (default: re-raised in the thread, which would end it) so one bad item never stops the node."""

    def __init__(self, handler: Callable[[Any], None], name: str, on_error: Callable[[Exception], None] | None = None):
        self._handler, self._on_error = handler, on_error
        self._cv = threading.Condition()
        self._item, self._has_item, self._stop = None, False, False
        self.coalesced = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item, skipped: int = 0) -> None:
        """Offer the newest item; `skipped` counts older items the caller dropped itself."""
        with self._cv:
            self.coalesced += skipped + (1 if self._has_item else 0)
            self._item, self._has_item = item, True
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._has_item and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                item, self._item, self._has_item = self._item, None, False
            try:
                self._handler(item)
            except Exception as exc:
                if self._on_error is None:
                    raise
                self._on_error(exc)

    def stop(self, timeout: float = 2.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=timeout)
