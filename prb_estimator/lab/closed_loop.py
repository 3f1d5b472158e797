"""
Closed-loop tip control in the simulated lab: the pipeline and the in-process conductor.

The pipeline tip_controller_node → coil_field_node → sim_rig_node (Cosserat rod, coil model) →
cameras → stereo_tracker_node [→ estimator_node] → tip_controller_node runs each node in its own
process (prb_estimator.lab.graph.closed_loop). The scenario steps the target from the rest
position to the first point of a circle (settling time), then moves it around the circle
(tracking error; prb_estimator.core.sim.closed_loop_path), and reports both against the true tip
(`sim/tip_pose`) and against the measurement (prb_estimator.core.sim.closed_loop_figures).

The simulated rod is the reference Cosserat rod (not the controller's PRB model); the controller
uses the PRB Table 1 parameters, the predictor feedback with an assumed latency, and leads a
moving target by the latency it estimates (see prb_estimator.core.control.loop). On the tracker
it closes the loop on the tracked tip registered against the clamp
(prb_estimator.core.control.registration: the tracked tube's offset at the clamp, which the `lab`
cameras' calibration error puts there, is subtracted), and when the tracker falls silent for
longer than stale_timeout it keeps following the path by the feed-forward with the feedback
frozen (hold_on_stale false): a tracker on a loaded machine delivers irregularly. The cameras
render slower than the controller and the coils run, since the tracker's CPU time per image pair
bounds its rate and faster frames only take CPU from the rig. The variants are the options'
(prb_estimator.lab.closed_loop_options).

    prb control --out out/closed_loop

writes closed_loop.png (target vs measured vs true path, errors over time), samples.csv,
fields.csv and summary.json, and prints the figures.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prb_estimator.core.sim.closed_loop_figures import analyse, comparison_table
from prb_estimator.core.sim.closed_loop_path import FIXTURE_ARCS, Target, circle_path
from prb_estimator.lab import graph as lab_graph
from prb_estimator.lab.closed_loop_options import (MEASUREMENTS, REALISMS, ClosedLoopOptions,
                                                   circle_of, registration_of)
from prb_estimator.lab.closed_loop_plot import plot
from prb_estimator.ros.bringup import Bringup, bring_up_managed, call_service


def log(opts: ClosedLoopOptions, text: str) -> None:
    """Print a progress line unless opts.quiet."""
    if not opts.quiet:
        print(text, flush=True)


def realism_params(opts: ClosedLoopOptions, out: Path) -> dict:
    """Return sim_rig_node's realism parameters ({} for 'ideal' on a rig without a profile)."""
    from prb_estimator.core.parameters import sim_rig_node as sim_schema
    if opts.realism not in REALISMS:
        raise ValueError(f'realism must be one of {REALISMS}, got {opts.realism!r}')
    if 'realism' not in sim_schema.SCHEMA.names:
        if opts.realism != 'ideal':
            raise ValueError("this sim_rig_node has no realism profile: only 'ideal' runs")
        return {}
    extra = {'field_map_out': str(out / 'field_map.npz')} if opts.realism == 'lab' else {}
    return {'realism': opts.realism, 'realism_seed': int(opts.realism_seed), **extra}


def controller_params(opts: ClosedLoopOptions) -> dict:
    """Return tip_controller_node's parameters for the run."""
    # the estimator sees the field at once, the tracker the rig's move
    tracker = opts.measurement == 'tracker'
    delay = opts.actuation_delay
    if delay is None:
        delay = 0.7 if tracker else 0.05
    spread = opts.delay_spread
    if spread is None:
        spread = 0.4 if tracker else 0.05
    adaptive_lead = tracker if opts.adaptive_lead is None else bool(opts.adaptive_lead)
    return {'measurement_topic': 'tracker/tip_pose' if tracker else 'prb/tip_pose',
            'ki': float(opts.ki), 'kp': float(opts.kp), 'b_max': float(opts.b_max),
            'target_lead': float(opts.target_lead), 'actuation_delay': float(delay),
            'delay_spread': float(spread), 'feedback': opts.feedback,
            'adaptive_lead': adaptive_lead,
            'max_field_rate': float(opts.max_field_rate), 'diagnostics_period': 0.5,
            'rate': float(opts.loop_rate),
            'registration': registration_of(opts),
            # a tracker on a loaded machine falls silent for seconds: keep following the path
            'hold_on_stale': False, **opts.params}


def start_nodes(b: Bringup, out: Path, opts: ClosedLoopOptions) -> list:
    """
    Start the closed-loop graph (prb_estimator.lab.graph.closed_loop).

    With realism 'lab' the coil node starts once the simulated rig has written the field map
    the lab calibrated.
    """
    arcs = list(FIXTURE_ARCS) if opts.fixtures else []
    field_map = out / 'field_map.npz'
    sim = {'camera_rate': float(opts.camera_rate), 'rod_steps': int(opts.rod_steps),
           **realism_params(opts, out)}
    coil = {'publish_rate': float(opts.loop_rate),
            **({'field_map': str(field_map)} if opts.realism == 'lab' else {})}
    graph = lab_graph.closed_loop(str(out / 'pty'), opts.prb_set, opts.measurement,
                                  controller_params(opts), contacts=arcs, sim=sim, coil=coil)
    for spec in graph:
        if spec.executable == 'coil_field_node' and opts.realism == 'lab':
            deadline = time.monotonic() + 120
            while not field_map.exists():
                if time.monotonic() > deadline or b.dead():
                    raise RuntimeError(f'sim_rig_node wrote no field map {field_map} '
                                       f'(exited: {b.dead()}); see {out / "logs"}')
                time.sleep(0.2)
        b.start_node(spec)
    return graph


class Conductor:
    """The in-process side: publishes the target, records tips and commands, calls `enable`."""

    def __init__(self, measurement_topic: str):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, PoseStamped
        from rclpy.context import Context
        from sensor_msgs.msg import MagneticField
        from std_srvs.srv import SetBool

        from msg_adapters import geometry as geo, magnetic as mag, time as tm
        self.geo, self.tm, self.mag = geo, tm, mag
        self.rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = n = rclpy.create_node('closed_loop_conductor', context=self.ctx)
        self.pub_target = n.create_publisher(PointStamped, 'target_tip', 10)
        self.enable = n.create_client(SetBool, 'enable')
        self.lock = threading.Lock()
        self.rec = {'true': [], 'meas': [], 'cmd': [], 'sim_field': []}

        def pose_cb(key):
            def cb(msg):
                p = geo.vector3_to_np(msg.pose.position)
                with self.lock:
                    self.rec[key].append((tm.stamp_to_sec(msg.header.stamp), time.time(), *p))
            return cb
        n.create_subscription(PoseStamped, 'sim/tip_pose', pose_cb('true'), 50)
        n.create_subscription(PoseStamped, measurement_topic, pose_cb('meas'), 50)

        def field_cb(key):
            def cb(msg):
                with self.lock:
                    self.rec[key].append((tm.stamp_to_sec(msg.header.stamp),
                                          *mag.field_to_np(msg)))
            return cb
        n.create_subscription(MagneticField, 'field_command', field_cb('cmd'), 50)
        n.create_subscription(MagneticField, 'sim/field', field_cb('sim_field'), 50)
        self.diag = {}                  # the last status of every diagnostic task
        self.diag_history = []          # (wall time, status) of the tip controller's

        def diag_cb(m):
            for s in m.status:
                self.diag[s.name] = {'level': int(s.level[0]), 'message': s.message,
                                     **{kv.key: kv.value for kv in s.values}}
                if s.name.endswith('tip controller'):
                    self.diag_history.append((time.time(), self.diag[s.name]))
        n.create_subscription(DiagnosticArray, '/diagnostics', diag_cb, 50)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self._spin = threading.Thread(target=self._run, daemon=True)
        self._stop = False
        self._spin.start()

    def _run(self):
        while not self._stop and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def count(self, key: str) -> int:
        """Return how many messages of `key` ('true', 'meas', 'cmd', 'sim_field') arrived."""
        with self.lock:
            return len(self.rec[key])

    def set_enabled(self, on: bool, timeout: float = 20.0) -> None:
        """Enable or disable the coils (coil_field_node's `enable`)."""
        from std_srvs.srv import SetBool
        r = call_service(self.enable, SetBool.Request(data=on), timeout)
        if not r.success:
            raise RuntimeError(f'coil_field_node refused enable={on}: {r.message}')

    def publish_target(self, p, t_wall: float) -> None:
        """Publish the target tip p (prb_base) stamped t_wall."""
        stamp = self.tm.sec_to_stamp(t_wall)
        self.pub_target.publish(self.geo.point_stamped(p, stamp, 'prb_base'))

    def arrays(self) -> dict:
        """Return the recordings as arrays, each stamp once."""
        with self.lock:
            out = {k: np.array(v, dtype=float).reshape(-1, 5 if k in ('true', 'meas') else 4)
                   for k, v in self.rec.items()}
        # sim_rig_node repeats its truth with every camera frame
        for k in ('true', 'meas', 'sim_field'):
            a = out[k]
            _, first = np.unique(a[:, 0], return_index=True)
            out[k] = a[np.sort(first)]
        return out

    def close(self) -> None:
        """Stop spinning and shut the conductor's context down."""
        self._stop = True
        self._spin.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def progress_line(c: Conductor, target: Target) -> str:
    """Return the latest true tip error, measurement count and controller state."""
    with c.lock:
        last = c.rec['true'][-1] if c.rec['true'] else None
        n_meas = len(c.rec['meas'])
    if last is None:
        err = 'no truth yet'
    else:
        e = np.linalg.norm(np.array(last[2:5]) - target(last[0])[0])
        err = f'|true tip − target| {e * 1e3:.3f} mm'
    state = next((v.get('state', v['message']) for k, v in c.diag.items()
                  if 'tip controller' in k), 'no diagnostics yet')
    return f'{err}, {n_meas} measurements; controller: {state}'


@dataclass
class Recording:
    """What the conductor recorded of one run (times on the wall clock, s, as the stamps)."""

    rec: dict
    target: Target
    t_step: float
    t_circle: float
    t_end: float
    start_tip: np.ndarray
    diagnostics: dict
    history: list


def conduct(c: Conductor, b: Bringup, graph: list, path: np.ndarray, radius: float,
            topic: str, out: Path, opts: ClosedLoopOptions) -> Recording:
    """
    Bring the drivers up, wait for the pipeline, then step to the circle and go around it.

    The step lasts opts.settle, and on a slow pipeline until opts.step_measurements
    measurements arrived after it (at most 10 opts.settle).
    """
    bring_up_managed(c.node, graph)       # the drivers: configure, then activate
    deadline = time.monotonic() + 180     # a loaded machine starts slowly
    while c.count('true') < 3 or c.count('meas') < 3:
        if time.monotonic() > deadline or b.dead():
            raise RuntimeError(f'pipeline did not come up: {c.count("true")} sim/tip_pose and '
                               f'{c.count("meas")} {topic} messages (exited: {b.dead()}); '
                               f'see {out / "logs"}')
        time.sleep(0.1)
    time.sleep(1.0)
    rec0 = c.arrays()
    start_tip = rec0['true'][-1, 2:5]
    n_meas0 = c.count('meas')
    c.set_enabled(True)
    t0 = time.time()
    t_circle = t0 + opts.settle
    t_end = t_circle + opts.turns * opts.period
    target = Target(path, t_circle, opts.period)
    log(opts, f'step to {np.round(path[0] * 1e3, 2).tolist()} mm, then {opts.turns:g} turn(s) '
              f'of a {2e3 * radius:.0f} mm circle in {opts.period:g} s')
    t_progress = t0
    while True:
        now = time.time()
        if now > t_end:
            break
        if (now >= t_circle and c.count('meas') - n_meas0 < opts.step_measurements
                and now < t0 + 10 * opts.settle):   # a slow pipeline: the step lasts until seen
            t_circle, t_end = now + 0.5, now + 0.5 + opts.turns * opts.period
            target = Target(path, t_circle, opts.period)
        c.publish_target(target(now)[0], now)
        if b.dead():
            raise RuntimeError(f'nodes exited during the run: {b.dead()}')
        if now - t_progress >= 5.0:
            t_progress = now
            log(opts, f'  {now - t0:5.1f} / {t_end - t0:.0f} s: {progress_line(c, target)}')
        time.sleep(1.0 / opts.target_rate)
    recording = Recording(c.arrays(), target, t0, t_circle, t_end, start_tip, dict(c.diag),
                          list(c.diag_history))
    c.set_enabled(False)
    return recording


def write_samples(out: Path, rec: dict, target: Target) -> None:
    """Write samples.csv (tips and their targets) and fields.csv (commanded and applied)."""
    with open(out / 'samples.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['source', 'stamp_s', 'received_s', 'x', 'y', 'z',
                    'target_x', 'target_y', 'target_z'])
        for key in ('true', 'meas'):
            for row in rec[key]:
                w.writerow([key, *row, *target(row[0])[0]])
    with open(out / 'fields.csv', 'w', newline='') as f:   # the rig's applied fields, world
        w = csv.writer(f)
        w.writerow(['source', 'stamp_s', 'bx', 'by', 'bz'])
        for key in ('cmd', 'sim_field'):
            for row in rec[key]:
                w.writerow([key, *row])


def run(opts: ClosedLoopOptions) -> dict:
    """
    Run the scenario once into opts.out and return its figures (as summary.json).

    Raises ValueError on bad options (before any node starts) and RuntimeError when the
    pipeline does not come up or a node exits.
    """
    out = Path(opts.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if opts.measurement not in MEASUREMENTS:
        raise ValueError("measurement must be 'tracker' or 'estimator'")
    radius, center = circle_of(opts)
    path = circle_path(radius, center, prb_set=opts.prb_set, b_max=opts.b_max,
                       fixtures=opts.fixtures)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(opts.domain_id)
    topic = 'tracker/tip_pose' if opts.measurement == 'tracker' else 'prb/tip_pose'
    t_wall0 = time.monotonic()
    with Bringup(opts.domain_id, out / 'logs') as b:
        graph = start_nodes(b, out, opts)
        log(opts, f'started {", ".join(s.key for s in graph)} (logs in {out / "logs"})')
        c = Conductor(topic)
        try:
            r = conduct(c, b, graph, path, radius, topic, out, opts)
        finally:
            c.close()
        codes = b.stop()
    rec, target = r.rec, r.target
    figures = analyse(rec, target, r.t_step, r.t_circle, r.t_end, r.start_tip,
                      opts.settle_band, opts.settle_floor)
    controller = r.diagnostics.get('tip_controller_node: tip controller', {})
    figures.update({'t_step': r.t_step, 't_circle': r.t_circle, 't_end': r.t_end,
                    'step_phase_s': r.t_circle - r.t_step,
                    'radius_m': radius, 'period_s': opts.period, 'turns': opts.turns,
                    'fixtures': opts.fixtures, 'realism': opts.realism,
                    'feedback': opts.feedback,
                    'measurement': topic, 'registration': registration_of(opts),
                    'registration_offset_mm': controller.get('registration_offset_mm', 'n/a'),
                    'elapsed_s': time.monotonic() - t_wall0,
                    'exit_codes': codes})
    write_samples(out, rec, target)
    (out / 'controller_history.json').write_text(json.dumps(r.history, default=str))
    if opts.plot:
        figures['plot'] = str(plot(rec, target, r.t_step, r.t_circle, r.t_end, out, figures,
                                   opts.measurement))
    (out / 'summary.json').write_text(json.dumps(figures, indent=2, default=float))
    (out / 'diagnostics.json').write_text(json.dumps(r.diagnostics, indent=2, default=str))
    if not opts.quiet:
        for k, v in figures.items():
            if k in ('t_step', 't_circle', 't_end'):
                continue
            print(f'  {k}: {v:.4g}' if isinstance(v, float) else f'  {k}: {v}')
    return figures


def compare(opts: ClosedLoopOptions, other: str) -> dict:
    """
    Run the scenario with opts.feedback and again with `other`, each in its own sub-folder.

    Writes comparison.json and comparison.md (a table) and returns {feedback: figures}.
    """
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {}
    for fb in (opts.feedback, other):
        log(opts, f'--- feedback: {fb}')
        res[fb] = run(dataclasses.replace(opts, feedback=fb, out=out / f'feedback_{fb}'))
    where = 'fixtures' if opts.fixtures else 'free'
    table = comparison_table(res, f'{opts.realism}, {where}, loop on the {opts.measurement}')
    (out / 'comparison.md').write_text(table)
    (out / 'comparison.json').write_text(json.dumps(res, indent=2, default=float))
    log(opts, table)
    return res
