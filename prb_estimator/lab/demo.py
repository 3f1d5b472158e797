"""
The one-command demo: the whole pipeline on the simulated lab.

Starts sim_rig_node, coil_field_node, one k3d40_node per fixture, stereo_tracker_node and
estimator_node as separate processes (a small bringup: there is no ros2 launch in the wheel
install), records everything into a rosbag2 (mcap), runs the scripted experiment of the paper's
Sec. 4.3, shuts everything down cleanly (also on Ctrl-C) and reports like the paper (Figs. 7, 8).
"""
from __future__ import annotations

import collections
import json
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prb_estimator.lab import comparison as lab_comparison
from prb_estimator.lab import graph as lab_graph
from prb_estimator.lab.access_policy import OPERATOR, RECORDER
from prb_estimator.ros import publish_counts
from prb_estimator.ros.bag.record import PUBLISHER_SEEN
from prb_estimator.ros.bag.report import ReportOptions
from prb_estimator.ros.bringup import Bringup, bring_up_managed, call_service
from prb_estimator.core.coils.heartbeat import COMMANDING
from prb_estimator.core.evaluation.report import DROP_REASONS
from prb_estimator.core.model import catheter
from prb_estimator.core.sim.experiment import calibration_sequence, paper_sequence

CONTACTS = list(catheter.CONTACT_ARC_LENGTHS)
# a step is marked once the conductor has received, of its settled state, an estimate of the live
# estimator's (of a field, and a tracked shape if it uses one, of that state: its record of the
# inputs it used), these (a tracked shape), the truth it judged settled, and of each force sensor
# that streams the report's whole averaging window
WAITED = ('tracker/shape',)
TRUTHS = tuple(f'sim/contact_{k + 1}/wrench' for k in range(len(CONTACTS)))
COMMAND_PERIOD = 0.05       # s between streamed commands: ten per coil watchdog timeout (0.5 s)
SENSORS = tuple(f'fixture_{k + 1}/wrench' for k in range(len(CONTACTS)))
SENSOR_WINDOW = ReportOptions.sensor_window    # readings the report averages before a mark
# why a step was dropped (experiment/dropped frame_id '<index>:<reason>', as prb report reads
# it): the estimates, shape or readings of the settled state had not all arrived; the coils were
# not commanding through a settle window at the deadline; the truth never agreed with the
# applied field long enough
WAIT_EXCEEDED, NOT_COMMANDING, NOT_SETTLED = DROP_REASONS
# what `prb bag record` logs once its subscriptions exist (prb_estimator.cli.verbs.bag)
RECORDING = 'recording into'
# the drivers' streams, which start at activation: the recorder knows their publishers first
# (the force sensors' only in a scenario with fixtures)
DRIVER_TOPICS = ('/field', '/field_gradient', '/coil_currents', '/tracker/shape',
                 '/tracker/tip_pose') + tuple(f'/fixture_{k + 1}/wrench'
                                              for k in range(len(CONTACTS)))
# the scenarios: 'paper' (the paper's Sec. 4.3 with fixtures and force sensors), 'contact'
# (contacts of unknown location: obstacles the estimator is not told about; lab/contact_demo.py)
SCENARIOS = ('paper', 'contact')

# the estimators run at this lower CPU priority: on the demo's two cores the rig, the drivers and
# the recorder keep their rates first, and an estimator takes the rest (it estimates the newest
# field whenever it is free)
ESTIMATOR_NICE = 10


def estimator_nice(opts) -> int:
    """
    Return the live estimator's nice value.

    The contact scenario's estimator is what it measures (does the search keep the camera
    rate?): it shares the cores with the rest of the graph as an equal (0).
    """
    return ESTIMATOR_NICE if opts.scenario == 'paper' else 0


@dataclass
class DemoOptions:
    out: Path
    steps: int = 169
    hold: float = 0.25            # s: least time per step
    settle: float = 0.15          # s the truth must agree with the commanded state before the mark
    # s: a step not settled (truth, estimate, tracked shape) by then is dropped
    max_wait: float = 5.0
    domain_id: int = 37
    images: bool = False          # record the camera streams too
    prb_set: str = 'table1'
    quiet: bool = False
    # 'lab': truth drawn from `seed`, unknown to the estimator; 'ideal': model-form error only
    realism: str = 'lab'
    seed: int = 1
    # {step: s}: the conductor stops commanding that long (tests)
    stalls: dict = field(default_factory=dict)
    # lab: the calibration run before the experiment (0: none, no fused comparison)
    calibration_steps: int = 24
    scenario: str = 'paper'       # SCENARIOS


def realism_label(opts: DemoOptions) -> str:
    from prb_estimator.core.sim.realism import IDEAL_LABEL, LAB_LABEL
    return IDEAL_LABEL if opts.realism == 'ideal' else LAB_LABEL.format(seed=opts.seed)


# what a previous demo run leaves in its folder
OUTPUT_MARKS = ('summary.json', 'demo_bag', 'logs')


def check_output_folder(path) -> Path:
    """
    Return the demo's output folder; refuse one that is not a previous demo's (or empty).

    The demo replaces its output folder, so `--out .` or `--out ~` never deletes anything else.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f'{out}: --out names a file; give a folder for the demo output')
    if out.is_dir() and any(out.iterdir()) and not any((out / m).exists() for m in OUTPUT_MARKS):
        raise ValueError(f'{out}: --out is a folder that is not a previous demo output (no '
                         f'{", ".join(OUTPUT_MARKS)}); the demo replaces its folder, so give a '
                         'new or empty one')
    return out


def log(opts: DemoOptions, text: str) -> None:
    if not opts.quiet:
        print(text, flush=True)


def fused_run(opts: DemoOptions) -> bool:
    """Tell whether the run calibrates and estimates fused (lab realism with calibration steps)."""
    return opts.scenario == 'paper' and opts.realism == 'lab' and opts.calibration_steps > 0


def fixtures_of(opts: DemoOptions) -> list:
    """Return the fixtures' arc lengths (m) of the scenario: one force sensor each."""
    return CONTACTS if opts.scenario == 'paper' else []


def lab_graph_of(out: Path, opts: DemoOptions, estimator: bool) -> list:
    """Return the demo's lab graph (prb_estimator.lab.graph.sim_lab), with or without estimator."""
    sim, est, coil = {'seed': opts.seed}, None, None
    if opts.scenario == 'contact':
        from prb_estimator.lab import contact_demo
        sim, est = {**sim, **contact_demo.sim_params(opts)}, contact_demo.ESTIMATOR_PARAMS
        coil = contact_demo.COIL_PARAMS
    return lab_graph.sim_lab(str(out / 'pty'), prb_set=opts.prb_set, contacts=fixtures_of(opts),
                             realism=opts.realism, seed=opts.seed, sim=sim, coil=coil,
                             estimator=estimator, estimator_params=est)


def start_nodes(b: Bringup, out: Path, opts: DemoOptions) -> list:
    """
    Start the lab graph; return it.

    Its positions-only estimator_node runs live unless the run is fused (:func:`fused_run`: the
    fused estimator starts after the calibration, and positions-only is replayed from the bag
    afterwards). A node that needs what the simulated rig makes starts once it is there: the
    K3D40 nodes its emulated sensors' links, the coil node (in `lab`) its Hall-probe field map;
    the others start meanwhile.
    """
    pty = out / 'pty'
    # the truth is drawn inside sim_rig_node; the others get the nominal config and what the lab
    # measured (the Hall-probe field map it writes, `constraints`, sensor readings, images)
    field_map = Path(lab_graph.field_map_path(str(pty))) if opts.realism == 'lab' else None
    graph = lab_graph_of(out, opts, estimator=not fused_run(opts))
    links = [pty / f'fixture_{k + 1}' for k in range(len(fixtures_of(opts)))]
    waiting = list(graph)
    # (the rig places its obstacles before it writes the field map: a minute more on 2 cores)
    deadline = time.monotonic() + (30 if opts.scenario == 'paper' else 180)
    while waiting:
        for spec in list(waiting):
            needs = links if spec.executable == 'k3d40_node' else \
                [field_map] if (spec.executable == 'coil_field_node' and field_map) else []
            if all(p.exists() for p in needs):
                b.start_node(spec, nice=estimator_nice(opts)
                             if spec.executable == 'estimator_node' else 0)
                waiting.remove(spec)
        if waiting and (time.monotonic() > deadline or b.dead()):
            raise RuntimeError('sim_rig_node did not come up:\n'
                               + b.log_text('sim_rig_node')[-2000:])
        if waiting:
            time.sleep(0.05)
    return graph


def recorded_topics(opts: DemoOptions) -> list[str]:
    """Return the topic names the demo's recorder records (`prb bag record --topics`)."""
    from prb_estimator.core.bagfile.topics import default_topics
    topics = [t.name for t in default_topics(images=opts.images)]
    if not opts.images:         # the cameras' rate, without their images
        topics += ['camera_top/camera_info', 'camera_side/camera_info']
    if fused_run(opts):                     # the fused estimator's outputs, in its namespace
        topics += [t.name for t in lab_comparison.recorded_topics()]
    # each contact's topics by name too: the recorder subscribes to those before their
    # publishers start, so it has their first messages (the contact scenario: every slot of the
    # truth's obstacle contacts and of the found ones)
    if opts.scenario == 'contact':
        from prb_estimator.lab import contact_demo
        n = contact_demo.SLOTS
    else:
        n = len(CONTACTS)
    return topics + [t.replace('{i}', str(k + 1)) for t in topics if '{i}' in t
                     for k in range(n)]


def wait_publishers_known(b: Bringup, key: str, topics, timeout: float) -> None:
    """Wait until recorder `key` has logged that it knows a publisher of each of `topics`."""
    deadline = time.monotonic() + timeout
    while True:
        text = b.log_text(key)
        missing = [t for t in topics if f'{PUBLISHER_SEEN} {t}\n' not in text]
        if not missing:
            return
        if key in b.dead() or time.monotonic() > deadline:
            raise RuntimeError(f'{key} knows no publisher of {", ".join(missing)} within '
                               f'{timeout:g} s')
        time.sleep(0.05)


def start_recorder(b: Bringup, key: str, bag: Path, topics: list[str],
                   timeout: float = 60.0) -> None:
    """
    Start `prb bag record` into `bag` as process `key` (node name `key`); return once it records.

    That is, once it says so in its log: its subscriptions (those it makes ahead among them)
    exist, so the nodes started after it have it matched when they begin to publish.
    """
    b.start_tool(key, 'prb_estimator.cli.main',
                 ['bag', 'record', '--out', bag, '--node-name', key, '--topics', *topics])
    deadline = time.monotonic() + timeout
    while RECORDING not in b.log_text(key):
        if key in b.dead() or time.monotonic() > deadline:
            raise RuntimeError(f'{key} did not start recording:\n' + b.log_text(key)[-2000:])
        time.sleep(0.05)


class DemoInterrupted(Exception):
    """Ctrl-C (SIGINT) or SIGTERM during the demo: `code` is the exit status (130, 143)."""

    def __init__(self, signum: int):
        self.signal = signal.Signals(signum).name
        self.code = 128 + int(signum)
        super().__init__(f'interrupted by {self.signal}')


class Conductor:
    """
    The in-process side of the demo: experiment commands, frame marks, services.

    It subscribes raw to what it waits for (stamps and the newest bytes; a message is decoded
    only when a check reads it), spun on a thread of its own. The recorder is a process of its
    own (`prb bag record`).
    """

    def __init__(self, opts: DemoOptions):
        """Make the conductor's node; it waits for the force sensors of `opts`' fixtures."""
        import rclpy
        from geometry_msgs.msg import Vector3Stamped, WrenchStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import MagneticField
        from std_msgs.msg import Header, String
        from std_srvs.srv import SetBool, Trigger

        from msg_adapters.serialized import header_stamp_from_cdr
        from rclpy.signals import SignalHandlerOptions
        self.rclpy = rclpy
        # the demo's own handlers take SIGINT and SIGTERM (run): rclpy's would end the context
        # under the conductor's spin thread
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        # the operator console of the access policy; no parameter services (fewer entities for
        # every wait of its executor)
        self.node = rclpy.create_node(OPERATOR, start_parameter_services=False)
        n = self.node
        self.pub_field = n.create_publisher(MagneticField, 'field_command', 10)
        self.pub_force = n.create_publisher(Vector3Stamped, 'force_command', 10)
        self.pub_frame = n.create_publisher(Header, 'experiment/frame', 10)
        self.pub_dropped = n.create_publisher(Header, 'experiment/dropped', 10)
        # the command of the step under way, streamed by a timer (the coil watchdog stays fed
        # however slowly the experiment's loop runs); None: no command
        self._streamed = None
        n.create_timer(COMMAND_PERIOD, self._stream)
        # monotonic time coil_state became 'commanding …' (None: it is not)
        self.commanding_since = None
        self.lapses = 0         # times coil_state left 'commanding' during the experiment
        # depth 10: a lapse and the return to commanding both reach the callback, also when they
        # come closer together than the (loaded) executor runs it (depth 1 can keep only the
        # return, and the lapse would go uncounted)
        n.create_subscription(String, 'coil_state', self._on_coil_state,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.enable = n.create_client(SetBool, 'enable')
        n_fix = len(fixtures_of(opts))
        # the force sensors and the truth's reactions at the fixtures (none: no fixture)
        self.sensors, self.truths = SENSORS[:n_fix], TRUTHS[:n_fix]
        self.tares = [n.create_client(Trigger, f'fixture_{k + 1}/tare') for k in range(n_fix)]
        # ROS time (ns) since which the step being marked had settled (set by run_steps)
        self.settled_since_ns = None
        self._header_stamp = header_stamp_from_cdr
        self.seen = {}              # topic → messages received
        self.newest = {}            # topic → the newest message's CDR bytes
        self.newest_stamp_ns = {}   # topic → the newest header stamp received
        # per force sensor: its newest stamps
        self.sensor_stamps_ns = {t: collections.deque(maxlen=SENSOR_WINDOW)
                                 for t in self.sensors}
        # the live estimator's outputs a mark waits for (none while no estimator runs), and the
        # newest distinct tracked shapes it estimated from (wait_for_estimates)
        self.estimates: tuple = ()
        self.estimate_shapes = collections.deque(maxlen=1)
        types = {'field': MagneticField, 'sim/field': MagneticField, 'tracker/shape': PathMsg,
                 'sim/shape': PathMsg}
        types.update({t: WrenchStamped for t in self.sensors + self.truths})
        for topic, typ in types.items():
            self._listen(topic, typ)

    def _listen(self, topic: str, typ) -> None:
        self.node.create_subscription(typ, topic, lambda data, t=topic: self._on_raw(t, data),
                                      10, raw=True)

    def start(self) -> None:
        """Spin the node on a thread of its own (EventsExecutor: the least CPU per message)."""
        from prb_estimator.ros.executors import make_executor
        self.executor = make_executor('events')
        self.executor.add_node(self.node)
        self._spinning = True

        from rclpy.executors import ExternalShutdownException

        def spin():             # (spin_once: its spin() holds the thread's GIL while it waits)
            try:
                while self._spinning:
                    self.executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:       # the context ended: nothing more to spin
                pass
        self._spin = threading.Thread(target=spin, daemon=True)
        self._spin.start()

    def wait_for_estimates(self, namespace: str, shapes: int = 1) -> None:
        """
        From now on a mark also waits for an estimate of estimator_node in `namespace`.

        One of a field stamped in the settled state and, when it used a tracked shape, of a
        shape stamped then too: the node's record of each estimate's inputs
        (prb/estimate_inputs) says which it used. `shapes` > 1: estimates of that many distinct
        tracked shapes stamped in the settled state (a contact search reports a contact after
        `contact_search.confirm_frames` shapes).
        """
        from std_msgs.msg import Float64MultiArray

        from msg_adapters.estimate_inputs import TOPIC
        ns = f'{namespace.strip("/")}/' if namespace.strip('/') else ''
        topic = f'{ns}{TOPIC}'
        self.estimate_shapes = collections.deque(maxlen=max(1, int(shapes)))
        self.node.create_subscription(Float64MultiArray, topic, self._on_estimate_inputs, 10,
                                      raw=True)
        self.estimates = (topic,)

    def _on_estimate_inputs(self, data: bytes) -> None:
        from msg_adapters import estimate_inputs
        topic = self.estimates[0]
        self.seen[topic] = self.seen.get(topic, 0) + 1
        rec = estimate_inputs.from_cdr(data)
        if rec is None or rec.outcome != estimate_inputs.PUBLISHED:
            return
        shape = rec.tracked_shape_stamp_ns
        used = rec.field_stamp_ns if shape is None else min(rec.field_stamp_ns, shape)
        if used > self.newest_stamp_ns.get(topic, -1):
            self.newest_stamp_ns[topic] = used
        if shape is not None and (not self.estimate_shapes or shape > self.estimate_shapes[-1]):
            self.estimate_shapes.append(shape)

    def _on_raw(self, topic: str, data: bytes) -> None:
        self.seen[topic] = self.seen.get(topic, 0) + 1
        self.newest[topic] = data
        stamp = self._header_stamp(data)
        if stamp is None:
            return
        d = self.sensor_stamps_ns.get(topic)
        if d is not None:
            d.append(stamp)
        if stamp > self.newest_stamp_ns.get(topic, -1):
            self.newest_stamp_ns[topic] = stamp

    def _decoded(self, topic: str, typ):
        data = self.newest.get(topic)
        if data is None:
            return None
        from rclpy.serialization import deserialize_message
        return deserialize_message(data, typ)

    def recording(self, recorder: str, topics) -> bool:
        """Tell whether node `recorder` subscribes to every one of `topics` (absolute names)."""
        return all(any(i.node_name == recorder
                       for i in self.node.get_subscriptions_info_by_topic(t)) for t in topics)

    def wait_recording(self, recorder: str, topics, timeout: float, dead) -> None:
        """Wait until `recorder` subscribes to every one of `topics`; RuntimeError if not."""
        deadline = time.monotonic() + timeout
        while not self.recording(recorder, topics):
            gone = dead()
            if time.monotonic() > deadline or gone:
                missing = [t for t in topics if not self.recording(recorder, [t])]
                raise RuntimeError(f'{recorder} did not subscribe to {", ".join(missing)} within '
                                   f'{timeout:g} s' + (f'; exited: {gone}' if gone else ''))
            time.sleep(0.05)

    def ros_now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def caught_up(self, since_ns: int) -> bool:
        """
        Return whether outputs of the settled state from `since_ns` on have arrived.

        That is: the live estimator's estimates of a field and the tracker's shape of an image
        stamped at or after `since_ns` (ROS time), the truth stamped then or later, and, of every
        force sensor that streams, SENSOR_WINDOW readings stamped then or later; so what the
        report samples at the mark (by stamp, from the recorder's lossless bag) is of the settled
        state.
        """
        newest, shapes = self.newest_stamp_ns, self.estimate_shapes
        if shapes.maxlen > 1 and (len(shapes) < shapes.maxlen or shapes[0] < since_ns):
            return False
        return all(newest.get(t, -1) >= since_ns for t in self.estimates + WAITED) and \
            all(not self.seen.get(t) or (len(d) == SENSOR_WINDOW and d[0] >= since_ns)
                for t, d in self.sensor_stamps_ns.items())

    def wait_for(self, topics, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            missing = [t for t in topics if not self.seen.get(t)]
            if not missing:
                return []
            time.sleep(0.1)
        return [t for t in topics if not self.seen.get(t)]

    def command(self, field, force) -> None:
        """Command `field` and `force` now and stream them until the next command."""
        self._streamed = (np.array(field, dtype=float), np.array(force, dtype=float))
        self._publish(*self._streamed)

    def stop_commands(self) -> None:
        """Stop streaming commands (a stalled conductor: the coil watchdog zeroes the coils)."""
        self._streamed = None

    def _stream(self) -> None:
        cmd = self._streamed
        if cmd is not None:
            self._publish(*cmd)

    def _publish(self, field, force) -> None:
        from msg_adapters import geometry as geo, magnetic as mag
        stamp = self.node.get_clock().now().to_msg()
        self.pub_field.publish(mag.np_to_field(field, stamp, 'world'))
        self.pub_force.publish(geo.vector3_stamped(force, stamp, 'world'))

    def settled(self, rel: float = 0.03, abs_tol: float = 1e-4) -> bool:
        """
        Return whether the simulated truth has caught up with the applied currents.

        The field at the true tip agrees with the field the coil node reports at the tracked tip
        (in `lab` within the coil gain and calibration errors: rel and abs_tol are wider), neither
        moved since the last check (1 % + 20 µT), and the force sensors have caught up with the
        truth (within 8 mN + 5 %: their noise, crosstalk and tare; a loaded machine can delay them
        by a step).
        """
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import MagneticField

        from msg_adapters import geometry as geo, magnetic as mag
        coil_field = self._decoded('field', MagneticField)
        sim_field = self._decoded('sim/field', MagneticField)
        if coil_field is None or sim_field is None:
            return False
        for truth_topic, sensor_topic in zip(self.truths, self.sensors):
            truth, sensed = (self._decoded(t, WrenchStamped) for t in (truth_topic, sensor_topic))
            if truth is None or sensed is None:
                return False
            truth = geo.wrench_to_np(truth)[0]             # on the manipulator
            sensed = geo.wrench_to_np(sensed)[0]           # on the sensor
            if np.linalg.norm(sensed + truth) > 0.008 + 0.05 * np.linalg.norm(truth):
                return False
        a, b = mag.field_to_np(coil_field), mag.field_to_np(sim_field)
        prev, self._prev_fields = getattr(self, '_prev_fields', None), (a, b)
        still = prev is not None and all(np.linalg.norm(x - p) <= 0.01 * np.linalg.norm(x) + 2e-5
                                         for x, p in zip((a, b), prev))
        return bool(still and np.linalg.norm(a - b) <= rel * np.linalg.norm(a) + abs_tol)

    def _on_coil_state(self, msg) -> None:
        if msg.data.startswith(COMMANDING):
            if self.commanding_since is None:
                self.commanding_since = time.monotonic()
        elif self.commanding_since is not None:
            self.commanding_since = None
            self.lapses += 1

    def commanding_for(self, now: float) -> float:
        """Seconds the coil node has been commanding without a break (0 when it is not)."""
        since = self.commanding_since
        return 0.0 if since is None else now - since

    def mark_frame(self, index: int) -> None:
        from std_msgs.msg import Header
        stamp = self.node.get_clock().now().to_msg()
        self.pub_frame.publish(Header(stamp=stamp, frame_id=str(index)))

    def drop_frame(self, index: int, reason: str) -> None:
        """
        Record a step that could not be marked, and why, so the report says how many and which.

        frame_id = '<index>:<reason>', the reason one of DROP_REASONS.
        """
        from std_msgs.msg import Header
        stamp = self.node.get_clock().now().to_msg()
        self.pub_dropped.publish(Header(stamp=stamp, frame_id=f'{index}:{reason}'))

    def close(self) -> None:
        # the spin thread and its running callbacks end before the node is destroyed
        executor = getattr(self, 'executor', None)
        if executor is not None:
            self._spinning = False
            self._spin.join(timeout=2.0)
            executor.shutdown(timeout_sec=2.0)
        fqn = self.node.get_fully_qualified_name()
        self.node.destroy_node()
        publish_counts.write(fqn)
        self.rclpy.try_shutdown()


def run_steps(c: Conductor, steps, opts: DemoOptions, mark, drop=None):
    """
    Command each step until the simulated truth has settled, then mark it (mark(index)).

    A step is settled once the truth has agreed with the applied field, with the coil node
    commanding, for `settle` s (after at least `hold`); from then on the step waits only for the
    outputs of that state (an estimate, shape, truth and sensor readings stamped since it
    settled: Conductor.caught_up), however far a loaded tracker lags, unless the coils stop
    commanding. A
    step not marked after max_wait is dropped (drop(index, reason)), never marked: a truth still
    moving would be counted as estimation error. The experiment's `stalls` apply when `drop` is
    given: the command stream stops for that long first, so the coil watchdog trips. Returns
    (unsettled count: dropped while the coils were commanding, dropped indices).
    """
    tol = (0.03, 1e-4) if opts.realism == 'ideal' else (0.10, 3e-4)
    unsettled, dropped = 0, []
    for s in steps:
        t0 = time.monotonic()
        if drop is not None and s.index in opts.stalls:
            c.stop_commands()
            time.sleep(opts.stalls[s.index])
        c.command(s.field, s.force)             # streamed by the conductor from here on
        ok_since = since_ns = None
        while True:
            time.sleep(0.04)
            now = time.monotonic()
            commanding = c.commanding_for(now)
            if since_ns is None:
                # settled: the truth agrees with the applied field, and the coil node has been
                # commanding (no watchdog zero, no fault) through the whole settle window
                if c.settled(*tol) and commanding > 0:
                    ok_since = max(ok_since or now, now - commanding)
                else:
                    ok_since = None
                if now - t0 >= opts.hold and ok_since is not None and \
                        now - ok_since >= opts.settle:
                    since_ns = c.ros_now_ns() - int((now - ok_since) * 1e9)
            elif commanding == 0:               # the coils stopped: the state may move again
                ok_since = since_ns = None
            if since_ns is not None and c.caught_up(since_ns):
                c.settled_since_ns = since_ns
                mark(s.index)
                break
            if now - t0 >= opts.max_wait:   # not commanding, or the truth still moving: dropped
                unsettled += commanding >= opts.settle
                dropped.append(s.index)
                if drop is not None:
                    drop(s.index, NOT_COMMANDING if commanding < opts.settle else
                         NOT_SETTLED if since_ns is None else WAIT_EXCEEDED)
                break
        if not opts.quiet and (s.index + 1) % 10 == 0:
            print(f'  step {s.index + 1}/{len(steps)}', flush=True)
    return unsettled, dropped


def process_start() -> float:
    """Return when this process started, in time.monotonic()'s clock (Linux; else now)."""
    try:
        ticks = int(Path('/proc/self/stat').read_text().rsplit(')', 1)[1].split()[19])
        boot = float(Path('/proc/uptime').read_text().split()[0])
        return time.monotonic() - (boot - ticks / os.sysconf('SC_CLK_TCK'))
    except (OSError, ValueError, IndexError):
        return time.monotonic()


def _raise_interrupt(signum, _frame) -> None:
    raise DemoInterrupted(signum)


def _interrupts_raise() -> dict:
    """Make SIGINT and SIGTERM raise DemoInterrupted in the main thread; return the old ones."""
    return {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}


def _interrupts_end() -> None:
    """After the first interrupt: the shutdown goes on; a second Ctrl-C aborts it."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


@dataclass
class Progress:
    """How far a run got: the experiment's steps done, and the ROS times of its steps."""

    steps_done: int = 0
    window_ns: tuple | None = None          # (first command, last step end), ROS time
    interrupted: DemoInterrupted | None = None
    phases: dict = field(default_factory=dict)      # phase → s
    settled: dict = field(default_factory=dict)     # marked step → ROS time (ns) it settled


def run(opts: DemoOptions) -> dict:
    """
    Run the demo and return the report's summary (also written to out/summary.json).

    In `lab` with calibration_steps > 0: a calibration run first, then the experiment with the
    fused (calibrated) estimator live; positions-only (uncalibrated) is replayed from the bag
    and compared with it side by side. Ctrl-C (SIGINT) or SIGTERM stops every process and
    reports the steps done so far, marked partial; the summary's `exit_status` is then 130 or
    143 (what `prb demo` exits with).
    """
    out = check_output_folder(opts.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(opts.domain_id)
    # every node (and this conductor) counts what it publishes, for the rate table
    os.environ[publish_counts.ENV] = str(out / 'logs' / 'published')
    publish_counts.install_from_env()
    bag_path = out / 'demo_bag'
    progress = Progress()
    t_start = process_start()
    old_handlers = _interrupts_raise()
    calibrated, lapses, graph = None, 0, []
    try:
        with Bringup(opts.domain_id, out / 'logs') as b:
            try:
                t = time.monotonic()
                recorders = [RECORDER]
                # the recorder first: it subscribes ahead to the topics it knows, so it has the
                # nodes' first messages
                start_recorder(b, RECORDER, bag_path, recorded_topics(opts))
                graph = start_nodes(b, out, opts)
                log(opts, f'started the recorder and {len(graph)} nodes (logs in '
                          f'{out / "logs"})')
                c = Conductor(opts)
                try:
                    c.start()
                    calibrated, lapses = _conduct(c, b, graph, out, opts, progress, recorders, t)
                except DemoInterrupted as exc:
                    progress.interrupted = exc
                finally:
                    _interrupts_end()
                    c.close()
            except DemoInterrupted as exc:                                    # at start-up
                progress.interrupted = exc
            _interrupts_end()
            t = time.monotonic()
            # the nodes first, then the recorders, which take what the nodes published until
            # their end
            codes = b.stop(keys=[k for k in b.procs if k not in recorders])
            codes.update(b.stop())
            progress.phases['stop'] = time.monotonic() - t
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    return _finish(out, bag_path, opts, graph, codes, calibrated, lapses, progress, t_start)


def _conduct(c: Conductor, b: Bringup, graph: list, out: Path, opts: DemoOptions,
             progress: Progress, recorders: list, t_phase: float):
    """Bring the drivers up, calibrate (fused runs), run the steps; return (calibrated, lapses)."""
    from std_srvs.srv import SetBool, Trigger
    # the drivers: configure, then activate once the recorder knows their publishers (their
    # first messages go into the bag)
    drivers = DRIVER_TOPICS[:len(DRIVER_TOPICS) - len(CONTACTS) + len(c.sensors)]
    # and the estimators' records of what they used: one per field from the coils' first field
    # on, which is sent once the drivers are active
    from msg_adapters.estimate_inputs import TOPIC
    records = [f'/{s.namespace}/{TOPIC}' if s.namespace else f'/{TOPIC}' for s in graph
               if s.executable == 'estimator_node']
    bring_up_managed(c.node, graph, configured=lambda: wait_publishers_known(
        b, RECORDER, [*drivers, *records], 60))
    log(opts, 'drivers configured and active: ' + ', '.join(s.key for s in graph if s.managed))
    missing = c.wait_for(['tracker/shape', 'sim/shape', *c.sensors, 'field'], 60)
    if missing:
        dead = b.dead()
        raise RuntimeError(f'pipeline did not come up: no {", ".join(missing)}'
                           + (f'; exited: {dead}' if dead else ''))
    c.wait_recording(RECORDER, ['/field', '/tracker/shape', *('/' + t for t in c.sensors[:1]),
                                '/sim/field', '/constraints'], 60, b.dead)
    for k, cl in enumerate(c.tares):          # zero field: the fixtures rest unloaded
        r = call_service(cl, Trigger.Request(), 20.0)
        if not r.success:
            raise RuntimeError(f'tare of fixture {k + 1} failed: {r.message}')
    r = call_service(c.enable, SetBool.Request(data=True), 20.0)
    if not r.success:
        raise RuntimeError(f'enabling the coils failed: {r.message}')
    progress.phases['start-up'] = time.monotonic() - t_phase
    calibrated = None
    if fused_run(opts):
        t = time.monotonic()
        log(opts, f'calibration run: {opts.calibration_steps} steps')
        calibrated = lab_comparison.calibration_phase(
            c, b, out, opts, run_steps, calibration_sequence(opts.calibration_steps), CONTACTS,
            recorders, progress.phases)
        log(opts, 'calibrated; fused estimator started: '
            + ', '.join(f'{k} = {v}' for k, v in calibrated.items()))
        progress.phases['calibration'] = time.monotonic() - t
    elif opts.scenario == 'contact':
        from prb_estimator.lab import contact_demo
        c.wait_for_estimates('', shapes=contact_demo.CONFIRM_FRAMES)
    else:
        c.wait_for_estimates('')
    if opts.scenario == 'contact':
        from prb_estimator.lab import contact_demo
        steps = contact_demo.sequence(opts)
    else:
        steps = paper_sequence(opts.steps)
    log(opts, f'running {len(steps)} steps of {opts.hold:.2f} s')
    t = time.monotonic()
    lapses0 = c.lapses              # (the calibration run's are not counted)
    start_ns = c.ros_now_ns()

    def mark(index: int) -> None:
        c.mark_frame(index)
        progress.steps_done += 1
        progress.settled[index] = c.settled_since_ns

    def drop(index: int, reason: str) -> None:
        c.drop_frame(index, reason)
        progress.steps_done += 1
    try:
        unsettled, dropped = run_steps(c, steps, opts, mark, drop)
    finally:
        progress.window_ns = (start_ns, c.ros_now_ns())
        progress.phases['steps'] = time.monotonic() - t
    lapses = c.lapses - lapses0     # during the steps (not the final disable)
    if unsettled:
        log(opts, f'{unsettled} step(s) did not settle within {opts.max_wait} s (dropped)')
    if dropped or lapses:
        log(opts, f'the coils stopped commanding {lapses} time(s) during the experiment; '
                  f'{len(dropped)} step(s) dropped (not marked, left out of the report): '
                  f'{dropped}')
    c.command(np.zeros(3), np.zeros(3))
    call_service(c.enable, SetBool.Request(data=False), 20.0)
    dead = b.dead()
    if dead:
        raise RuntimeError(f'nodes exited during the experiment: {dead}')
    return calibrated, lapses


def _finish(out: Path, bag_path: Path, opts: DemoOptions, graph: list, codes: dict,
            calibrated, lapses: int, progress: Progress, t_start: float) -> dict:
    """Report on the bag (the steps done so far when interrupted); write summary.json."""
    from prb_estimator.core.bagfile.errors import BagError
    from prb_estimator.lab import rates
    from prb_estimator.ros.bag.extract import bag_index
    from prb_estimator.ros.bag.report import report
    t = time.monotonic()
    bad_exit = {k: v for k, v in codes.items() if v not in (0, None)}
    fused = fused_run(opts) and calibrated is not None
    stopped = progress.interrupted
    summary, text = {}, None
    index = None
    try:
        if opts.scenario == 'contact':  # found contacts against the truth's (lab/contact_demo)
            from prb_estimator.lab import contact_demo
            rep = contact_demo.report(bag_path, out, opts, graph, progress.settled,
                                      progress.window_ns)
        elif fused:                     # positions-only: replayed from the bag
            live = lab_comparison.replay_positions_only(
                bag_path, out / 'positions_only_bag', lab_graph_of(out, opts, estimator=True))
            index = bag_index(live)
            rep = report(live, out, index=index, namespace='')
        else:
            index = bag_index(bag_path)
            rep = report(bag_path, out, index=index, namespace='')
        summary = rep.summary()
        text = rep.table()
    except BagError as exc:
        summary = {'report_error': str(exc)}
        text = f'no report: {exc}'
    progress.phases['report'] = time.monotonic() - t
    summary.update({'exit_codes': codes, 'steps': opts.steps, 'steps_done': progress.steps_done,
                    'realism': opts.realism, 'realism_label': realism_label(opts),
                    'coil_lapses': lapses})
    if opts.scenario != 'paper':
        summary['scenario'] = opts.scenario
    if stopped is not None:
        summary.update({'partial': True, 'interrupted': stopped.signal,
                        'exit_status': stopped.code})
    table = out / 'report.txt'
    head = f'realism: {realism_label(opts)}\n'
    if stopped is not None:
        head += (f'PARTIAL: interrupted by {stopped.signal} after {progress.steps_done} of '
                 f'{opts.steps} steps\n')
    table.write_text(head + (table.read_text() if table.exists() else text + '\n'))
    cmp = None
    if fused and 'report_error' not in summary:
        t = time.monotonic()
        cmp = lab_comparison.compare(bag_path, out, calibrated, positions_only=summary)
        summary['comparison'] = {k: v for k, v in cmp.items()
                                 if k in ('rows', 'coverage_n', 'calibrated')}
        progress.phases['comparison'] = time.monotonic() - t
    rate_rows = rates.rate_table(bag_path, out / 'logs' / 'published', progress.window_ns,
                                 rates.nominal_rates(graph, len(fixtures_of(opts)))
                                 if graph else {})
    window_s = None if progress.window_ns is None else \
        (progress.window_ns[1] - progress.window_ns[0]) / 1e9
    rate_text = rates.format_table(rate_rows, window_s)
    (out / 'rates.txt').write_text(rate_text + '\n')
    elapsed = time.monotonic() - t_start
    summary.update({'rates': rate_rows, 'phases_s': progress.phases, 'elapsed_s': elapsed})
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    if not opts.quiet:
        print(f'realism: {realism_label(opts)}')
        print(text)
        if cmp is not None:
            print(cmp['table'])
        print(rate_text)
        print('phases: ' + ', '.join(f'{k} {v:.0f} s' for k, v in progress.phases.items()))
        if stopped is not None:
            print(f'PARTIAL: interrupted by {stopped.signal} after {progress.steps_done} of '
                  f'{opts.steps} steps; the report covers those')
        print(f'demo finished in {elapsed:.0f} s; bag {bag_path}, plots and CSV in {out}')
    if bad_exit:
        print(f'warning: nodes exited with {bad_exit}', file=sys.stderr)
    return summary
