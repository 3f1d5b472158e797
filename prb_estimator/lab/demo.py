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
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prb_estimator.lab import comparison as lab_comparison
from prb_estimator.lab import graph as lab_graph
from prb_estimator.lab.access_policy import OPERATOR
from prb_estimator.ros.bag.report import ReportOptions
from prb_estimator.ros.bringup import Bringup, bring_up_managed, call_service
from prb_estimator.core.coils.heartbeat import COMMANDING
from prb_estimator.core.model import catheter
from prb_estimator.core.sim.experiment import calibration_sequence, paper_sequence

CONTACTS = list(catheter.CONTACT_ARC_LENGTHS)
# a step is marked once the bag holds, of its settled state, these (an estimate, a tracked shape),
# the truth the conductor judged settled, and of each force sensor that streams the report's whole
# averaging window: a slow machine's recorder lags and can lose messages the conductor itself saw
CAUGHT_UP = tuple(f'prb/contact_{k + 1}/wrench' for k in range(len(CONTACTS))) + ('tracker/shape',)
TRUTHS = tuple(f'sim/contact_{k + 1}/wrench' for k in range(len(CONTACTS)))
COMMAND_PERIOD = 0.05       # s between streamed commands: ten per coil watchdog timeout (0.5 s)
SENSORS = tuple(f'fixture_{k + 1}/wrench' for k in range(len(CONTACTS)))
SENSOR_WINDOW = ReportOptions.sensor_window    # readings the report averages before a mark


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


def start_nodes(b: Bringup, out: Path, opts: DemoOptions) -> list:
    """
    Start the lab graph (prb_estimator.lab.graph.sim_lab).

    The K3D40 nodes start once the simulated rig has made its emulated sensors' links, the coil
    node (in `lab`) once the rig has written its Hall-probe field map.
    """
    pty = out / 'pty'
    # the truth is drawn inside sim_rig_node; the others get the nominal config and what the lab
    # measured (the Hall-probe field map it writes, `constraints`, sensor readings, images)
    field_map = Path(lab_graph.field_map_path(str(pty))) if opts.realism == 'lab' else None
    graph = lab_graph.sim_lab(str(pty), prb_set=opts.prb_set, contacts=CONTACTS,
                              realism=opts.realism, seed=opts.seed, sim={'seed': opts.seed})
    links = [pty / f'fixture_{k + 1}' for k in range(len(CONTACTS))]
    for spec in graph:
        needs = links if spec.executable == 'k3d40_node' else \
            [field_map] if (spec.executable == 'coil_field_node' and field_map) else []
        deadline = time.monotonic() + 30
        while not all(p.exists() for p in needs):
            if time.monotonic() > deadline or b.dead():
                raise RuntimeError('sim_rig_node did not come up:\n'
                                   + b.log_text('sim_rig_node')[-2000:])
            time.sleep(0.05)
        b.start_node(spec)
    return graph


class Conductor:
    """The in-process side of the demo: recorder, experiment commands, frame marks, services."""

    def __init__(self, opts: DemoOptions, bag_path: Path):
        import rclpy
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from geometry_msgs.msg import Vector3Stamped, WrenchStamped
        from nav_msgs.msg import Path as PathMsg
        from sensor_msgs.msg import MagneticField
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Header, String
        from std_srvs.srv import SetBool, Trigger

        from msg_adapters.serialized import header_stamp_from_cdr
        from prb_estimator.ros.bag.record import BagRecorder
        from prb_estimator.core.bagfile.topics import default_topics
        from prb_estimator.ros.executors import JoiningMultiThreadedExecutor
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node(OPERATOR)     # the operator console of the access policy
        n = self.node
        self.pub_field = n.create_publisher(MagneticField, 'field_command', 10)
        self.pub_force = n.create_publisher(Vector3Stamped, 'force_command', 10)
        self.pub_frame = n.create_publisher(Header, 'experiment/frame', 10)
        self.pub_dropped = n.create_publisher(Header, 'experiment/dropped', 10)
        # the command of the step under way, streamed by a timer of its own callback group (the
        # coil watchdog stays fed however slowly the experiment's loop runs); None: no command
        self._streamed = None
        n.create_timer(COMMAND_PERIOD, self._stream,
                       callback_group=MutuallyExclusiveCallbackGroup())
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
        self.tares = [n.create_client(Trigger, f'fixture_{k + 1}/tare')
                      for k in range(len(CONTACTS))]
        self.seen = {}
        self.coil_field = self.sim_field = None
        n.create_subscription(MagneticField, 'field', lambda m: setattr(self, 'coil_field', m), 10)
        n.create_subscription(MagneticField, 'sim/field',
                              lambda m: setattr(self, 'sim_field', m), 10)
        self.sim_contacts, self.sensor_forces = {}, {}    # newest per fixture, for settled()
        for k in range(len(CONTACTS)):
            n.create_subscription(WrenchStamped, f'sim/contact_{k + 1}/wrench',
                                  lambda m, k=k: self.sim_contacts.__setitem__(k, m), 10)
            n.create_subscription(WrenchStamped, f'fixture_{k + 1}/wrench',
                                  lambda m, k=k: self.sensor_forces.__setitem__(k, m), 10)
        for topic, typ in [('prb/contact_1/wrench', WrenchStamped),
                           ('prb/contact_2/wrench', WrenchStamped),
                           ('tracker/shape', PathMsg), ('sim/shape', PathMsg),
                           ('fixture_1/wrench', WrenchStamped),
                           ('fixture_2/wrench', WrenchStamped), ('field', MagneticField)]:
            n.create_subscription(typ, topic, lambda m, t=topic: self._saw(t, m), 10)
        # per topic in CAUGHT_UP and TRUTHS: the newest stamp the bag holds
        self.bag_stamp_ns = {}
        # per force sensor: its newest stamps in the bag
        self.sensor_stamps_ns = {t: collections.deque(maxlen=SENSOR_WINDOW) for t in SENSORS}
        self._header_stamp = header_stamp_from_cdr
        topics = default_topics(images=opts.images)
        if opts.realism == 'lab' and opts.calibration_steps > 0:   # the fused estimator's too
            topics += lab_comparison.recorded_topics()
        self.recorder = BagRecorder(n, bag_path, topics=topics, on_written=self._written)
        self.executor = JoiningMultiThreadedExecutor(2)
        self.executor.add_node(n)
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._spin.start()

    def _saw(self, topic: str, msg) -> None:
        self.seen[topic] = self.seen.get(topic, 0) + 1

    def _written(self, topic: str, data: bytes) -> None:
        """
        Note the stamp of `data`, which the recorder wrote on `topic` (absolute name).

        Keeps the newest stamps as the bag holds them (a lagging recorder can lose or delay what
        this node saw).
        """
        topic = topic.lstrip('/')
        d = self.sensor_stamps_ns.get(topic)
        if d is None and topic not in CAUGHT_UP and topic not in TRUTHS:
            return
        stamp = self._header_stamp(data)
        if stamp is None:
            return
        if d is not None:
            d.append(stamp)
        elif stamp > self.bag_stamp_ns.get(topic, -1):
            self.bag_stamp_ns[topic] = stamp

    def ros_now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def caught_up(self, since_ns: int) -> bool:
        """
        Return whether the bag holds outputs of the settled state from `since_ns` on.

        That is: the estimator's estimates of a field and the tracker's shape of an image stamped
        at or after `since_ns` (ROS time), the truth stamped then or later, and, of every force
        sensor that streams, SENSOR_WINDOW readings stamped then or later; so what the report
        samples at the mark is of the settled state.
        """
        bag = self.bag_stamp_ns
        return all(bag.get(t, -1) >= since_ns for t in CAUGHT_UP + TRUTHS) and \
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
        from msg_adapters import geometry as geo, magnetic as mag
        if self.coil_field is None or self.sim_field is None:
            return False
        for k in range(len(CONTACTS)):
            if k not in self.sim_contacts or k not in self.sensor_forces:
                return False
            truth = geo.wrench_to_np(self.sim_contacts[k])[0]             # on the manipulator
            sensed = geo.wrench_to_np(self.sensor_forces[k])[0]           # on the sensor
            if np.linalg.norm(sensed + truth) > 0.008 + 0.05 * np.linalg.norm(truth):
                return False
        a, b = mag.field_to_np(self.coil_field), mag.field_to_np(self.sim_field)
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

    def drop_frame(self, index: int) -> None:
        """
        Record a step that could not be marked, so the report says how many and which.

        A step is not marked when the coils were not commanding through a settled window.
        """
        from std_msgs.msg import Header
        stamp = self.node.get_clock().now().to_msg()
        self.pub_dropped.publish(Header(stamp=stamp, frame_id=str(index)))

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            # the spin thread and its running callbacks end before the node is destroyed
            self.executor.shutdown(timeout_sec=2.0)
            self._spin.join(timeout=2.0)
            self.node.destroy_node()
            self.rclpy.try_shutdown()


def run_steps(c: Conductor, steps, opts: DemoOptions, mark, drop=None):
    """
    Command each step until the simulated truth has settled, then mark it (mark(index)).

    A step is settled once the truth has agreed with the applied field, with the coil node
    commanding, for `settle` s (after at least `hold`); from then on the step waits only for the
    bag to hold the outputs of that state (estimates, shape, truth and sensor readings stamped
    since it settled), however far a loaded tracker lags, unless the coils stop commanding. A
    step not marked after max_wait is dropped (drop(index)), never marked: a truth still moving
    would be counted as estimation error. The experiment's `stalls` apply when `drop` is given:
    the command stream stops for that long first, so the coil watchdog trips. Returns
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
                mark(s.index)
                break
            if now - t0 >= opts.max_wait:   # not commanding, or the truth still moving: dropped
                unsettled += commanding >= opts.settle
                dropped.append(s.index)
                if drop is not None:
                    drop(s.index)
                break
        if not opts.quiet and (s.index + 1) % 20 == 0:
            print(f'  step {s.index + 1}/{len(steps)}', flush=True)
    return unsettled, dropped


def run(opts: DemoOptions) -> dict:
    """
    Run the demo and return the report's summary (also written to out/summary.json).

    In `lab` with calibration_steps > 0: a calibration run first, then the experiment with both
    the positions-only (uncalibrated) and the fused (calibrated) estimator, compared side by
    side.
    """
    from std_srvs.srv import SetBool, Trigger

    from prb_estimator.ros.bag.report import report
    out = check_output_folder(opts.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(opts.domain_id)
    bag_path = out / 'demo_bag'
    fused = opts.realism == 'lab' and opts.calibration_steps > 0
    calibrated = None
    t_start = time.monotonic()
    with Bringup(opts.domain_id, out / 'logs') as b:
        graph = start_nodes(b, out, opts)
        log(opts, f'started {len(graph)} nodes (logs in {out / "logs"})')
        c = Conductor(opts, bag_path)
        try:
            bring_up_managed(c.node, graph)      # the drivers: configure, then activate
            log(opts, 'drivers configured and active: '
                + ', '.join(s.key for s in graph if s.managed))
            missing = c.wait_for(['tracker/shape', 'sim/shape', 'fixture_1/wrench',
                                  'fixture_2/wrench', 'field'], 60)
            if missing:
                dead = b.dead()
                raise RuntimeError(f'pipeline did not come up: no {", ".join(missing)}'
                                   + (f'; exited: {dead}' if dead else ''))
            time.sleep(0.5)
            for k, cl in enumerate(c.tares):          # zero field: the fixtures rest unloaded
                r = call_service(cl, Trigger.Request(), 20.0)
                if not r.success:
                    raise RuntimeError(f'tare of fixture {k + 1} failed: {r.message}')
            r = call_service(c.enable, SetBool.Request(data=True), 20.0)
            if not r.success:
                raise RuntimeError(f'enabling the coils failed: {r.message}')
            if fused:
                log(opts, f'calibration run: {opts.calibration_steps} steps')
                calibrated = lab_comparison.calibration_phase(
                    c, b, out, opts, run_steps, calibration_sequence(opts.calibration_steps),
                    CONTACTS)
                log(opts, 'calibrated; fused estimator started: '
                    + ', '.join(f'{k} = {v}' for k, v in calibrated.items()))
            steps = paper_sequence(opts.steps)
            log(opts, f'running {len(steps)} steps of {opts.hold:.2f} s')
            lapses0 = c.lapses              # (the calibration run's are not counted)
            unsettled, dropped = run_steps(c, steps, opts, c.mark_frame, c.drop_frame)
            lapses = c.lapses - lapses0     # during the steps (not the final disable)
            if unsettled:
                log(opts, f'{unsettled} step(s) did not settle within {opts.max_wait} s (dropped)')
            if dropped or lapses:
                log(opts, f'the coils stopped commanding {lapses} time(s) during the experiment; '
                          f'{len(dropped)} step(s) dropped (not marked, left out of the '
                          f'report): {dropped}')
            c.command(np.zeros(3), np.zeros(3))
            call_service(c.enable, SetBool.Request(data=False), 20.0)
            time.sleep(0.3)
            dead = b.dead()
            if dead:
                raise RuntimeError(f'nodes exited during the experiment: {dead}')
        finally:
            c.close()
        codes = b.stop()
    bad_exit = {k: v for k, v in codes.items() if v not in (0, None)}
    rep = report(bag_path, out, namespace='')          # the graph's estimator (fused: in /fused)
    elapsed = time.monotonic() - t_start
    summary = rep.summary() if hasattr(rep, 'summary') else {}
    summary.update({'elapsed_s': elapsed, 'exit_codes': codes, 'steps': opts.steps,
                    'realism': opts.realism, 'realism_label': realism_label(opts),
                    'coil_lapses': lapses})
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    table = out / 'report.txt'
    if table.exists():                      # every report says what the truth was
        table.write_text(f'realism: {realism_label(opts)}\n' + table.read_text())
    if fused:
        cmp = lab_comparison.compare(bag_path, out, calibrated)
        summary['comparison'] = {k: v for k, v in cmp.items()
                                 if k in ('rows', 'coverage_n', 'calibrated')}
        (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    if not opts.quiet:
        print(f'realism: {realism_label(opts)}')
        print(rep.table() if hasattr(rep, 'table') else rep)
        if fused:
            print(cmp['table'])
        print(f'demo finished in {elapsed:.0f} s; bag {bag_path}, plots and CSV in {out}')
    if bad_exit:
        print(f'warning: nodes exited with {bad_exit}', file=sys.stderr)
    return summary
