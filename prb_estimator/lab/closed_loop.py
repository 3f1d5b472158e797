"""Closed-loop tip control in the simulated lab (issues 10, 17): the whole pipeline
tip_controller_node → coil_field_node → sim_rig_node (Cosserat rod, coil model) → cameras →
stereo_tracker_node [→ estimator_node] → tip_controller_node, each node its own process.

The scenario steps the target from the rest position to the first point of a circle (settling
time), then moves it around the circle (tracking error), and reports both against the true tip
(`sim/tip_pose`) and against the measurement. The circle lies in a y–z plane of `prb_base`; its
x coordinate is put on the model's reachable surface (a field alone moves the tip on a surface,
see prb_estimator.core.control.tip), so every target point is reachable by the model. The simulated
rod is the reference Cosserat rod (not the controller's PRB model); the controller uses the PRB
Table 1 parameters, the predictor feedback with an assumed latency of 0.7 ± 0.4 s, and leads a
moving target by the latency it estimates (see prb_estimator.core.control.loop). On the tracker it
closes the loop on the tracked tip registered against the clamp (prb_estimator.core.control.registration:
the tracked tube's offset at the clamp, which the `lab` cameras' calibration error puts there, is
subtracted), and when the tracker falls silent for longer than stale_timeout it keeps following
the path by the feed-forward with the feedback frozen (hold_on_stale false): on 2 shared cores
the tracker delivers every 0.2–3 s. The cameras render at 5 Hz and the controller and the coils
run at 20 Hz: the tracker takes ~0.2 s of CPU a pair, so faster frames only took CPU from the rig.

Variants: `fixtures` (the two fixtures at 30 and 60 mm, where the rod rests at zero field; the
controller's model gets their positions from sim_rig_node's `constraints`), `realism` `ideal`
(the truth is the nominal rod and coil model: model-form error only) or `lab` (the truth is drawn
from `realism_seed` within the lab's uncertainties, coil_field_node uses the Hall-probe field map;
see prb_estimator.core.sim.realism), the loop closed on the tracker (`tracker/tip_pose`) or on the
estimator (`prb/tip_pose`), any `feedback` mode (`none` gives the feed-forward-only baseline).

    python -m prb_estimator.lab.closed_loop --out out/closed_loop     (or: prb control)

writes closed_loop.png (target vs measured vs true path, errors over time), samples.csv and
summary.json, and prints the figures.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prb_estimator.lab import graph as lab_graph
from prb_estimator.ros.bringup import Bringup, bring_up_managed, call_service
from prb_estimator.core.model import catheter

FIXTURE_ARCS = catheter.CONTACT_ARC_LENGTHS              # m, the fixtures' arc lengths (as the demo)
REALISMS = ('ideal', 'lab')


@dataclass
class ClosedLoopOptions:
    out: Path = Path('out/closed_loop')
    domain_id: int = 80
    radius: float | None = None        # m (None: 5 mm, a 10 mm circle; 2 mm with fixtures, all the field reaches)
    center: tuple | None = None        # (y, z) of its centre in prb_base, m (None: (0, -5) mm; (0, -10) mm with fixtures)
    period: float = 40.0               # s per turn
    turns: float = 1.0
    settle: float = 12.0               # s of the step phase (target fixed at the circle's start) at least,
    step_measurements: int = 40        # and until this many measurements arrived after the step (at most 10 settle)
    measurement: str = 'tracker'       # 'tracker' (tracker/tip_pose) or 'estimator' (prb/tip_pose)
    registration: str | None = None    # the controller's tracker registration: 'clamp' or 'none' (None: 'clamp'
                                       # with the tracker; the estimator's tip is not registered)
    fixtures: bool = False             # the two fixtures (FIXTURE_ARCS) or a free manipulator
    realism: str = 'ideal'             # the simulated lab's profile: 'ideal' or 'lab'
    realism_seed: int = 1              # the lab draw ('lab')
    prb_set: str = 'table1'
    ki: float = 1.0
    kp: float = 0.0
    target_lead: float = 0.8           # s: the sim's actuation latency (rod solve ~0.3 s per step, cameras)
    actuation_delay: float | None = None   # s, for the predictor: command → measured motion (None:
                                           # 0.7 through the rig and tracker, 0.05 with the estimator)
    delay_spread: float | None = None      # s, ± its uncertainty (None: 0.4 with the tracker, 0.05)
    feedback: str = 'predictor'
    adaptive_lead: bool | None = None  # lead by the controller's latency estimate (None: with the tracker only;
                                       # the estimator sees the field at once, not the rig's latency)
    b_max: float = 0.02
    max_field_rate: float = 0.02
    camera_rate: float = 5.0           # Hz: the tracker takes ~0.2 s a pair, faster frames only cost CPU on 2 cores
    loop_rate: float = 20.0            # Hz of the controller's commands and the coil node's currents (both
                                       # above the 5 Hz the tracker delivers; the coils' watchdog is 0.5 s)
    rod_steps: int = 8                 # RK4 steps of the simulated rod (8: ~30 nm from 64 steps, 2.5× faster than 16)
    target_rate: float = 10.0          # Hz of target_tip messages
    settle_band: float = 0.05          # settling: |error| stays within this fraction of the step
    settle_floor: float = 3e-4         # m, but never a band narrower than this
    plot: bool = True
    quiet: bool = False
    params: dict = field(default_factory=dict)   # extra tip_controller_node parameters


def circle_of(opts: ClosedLoopOptions) -> tuple[float, tuple]:
    """The circle's radius and centre (the defaults depend on the fixtures)."""
    radius = (0.002 if opts.fixtures else 0.005) if opts.radius is None else float(opts.radius)
    center = ((0.0, -0.010) if opts.fixtures else (0.0, -0.005)) if opts.center is None else tuple(opts.center)
    return radius, center


def registration_of(opts: ClosedLoopOptions) -> str:
    """The controller's registration: 'clamp' on the tracker unless told, never on the estimator."""
    if opts.registration is None:
        return 'clamp' if opts.measurement == 'tracker' else 'none'
    if opts.registration not in ('clamp', 'none'):
        raise ValueError(f"registration must be 'clamp' or 'none', got {opts.registration!r}")
    return opts.registration


def log(opts, text):
    if not opts.quiet:
        print(text, flush=True)


# --------------------------------------------------------------------------- the target path
def rest_fixtures() -> list[np.ndarray]:
    """Where the nominal rod rests at zero field at FIXTURE_ARCS (prb_base): where the simulated lab
    puts its fixtures (the controller itself takes them from `constraints`)."""
    from prb_estimator.core.rod import cosserat
    rod = cosserat.Rod(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT)
    rest = cosserat.solve(rod, tip_mass=catheter.MAGNET_MASS, gravity=catheter.GRAVITY)
    return list(rest.sample(FIXTURE_ARCS)[0])


def model_statics(prb_set: str = 'table1', fixtures: bool = False):
    """The controller's model of the manipulator (prb_base, as in tip_controller.yaml), free or
    with the fixtures where the rod rests."""
    from prb_estimator.core.control.tip import TipStatics
    from prb_estimator.core.estimation.config import ManipulatorConfig
    from prb_estimator.core.model.params import NAMED, RodSpec
    cfg = ManipulatorConfig(RodSpec(catheter.LENGTH, catheter.YOUNGS_MODULUS, catheter.SECOND_MOMENT), NAMED[prb_set],
                            FIXTURE_ARCS if fixtures else (), catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS,
                            catheter.GRAVITY)
    return TipStatics(cfg, rest_fixtures() if fixtures else ())


def circle_path(radius: float, center, n: int = 120, prb_set: str = 'table1', b_max: float = 0.02,
                fixtures: bool = False):
    """n points (n, 3) of the circle (y, z) = center + r (cos φ, sin φ), φ = 2π k/n, with x on the
    model's reachable surface; raises ValueError if a point needs more than b_max."""
    from prb_estimator.core.control.tip import inverse_statics
    st = model_statics(prb_set, fixtures)
    pts, B = [], None
    for phi in np.linspace(0.0, 2 * np.pi, n, endpoint=False):
        y, z = center[0] + radius * np.cos(phi), center[1] + radius * np.sin(phi)
        res = inverse_statics(st, np.array([0.08, y, z]), b_max, weights=(0.0, 1.0, 1.0), field0=B,
                              tolerance=1e-6)
        if not res.reachable:
            raise ValueError(f'circle point (y, z) = ({y:.4f}, {z:.4f}) m is not reachable: {res.message}')
        B = res.field
        pts.append(res.tip)
    return np.array(pts)


class Target:
    """The target over time: the circle's first point until t_circle, then around the circle."""

    def __init__(self, path: np.ndarray, t_circle: float, period: float):
        self.path, self.t_circle, self.period = path, t_circle, period
        n = len(path)
        self._phi = np.linspace(0.0, 1.0, n + 1)
        self._ext = np.vstack([path, path[:1]])

    def __call__(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        u = np.clip(t - self.t_circle, 0.0, None) / self.period % 1.0
        return np.stack([np.interp(u, self._phi, self._ext[:, k]) for k in range(3)], axis=-1)


# --------------------------------------------------------------------------- the pipeline
def realism_params(opts: ClosedLoopOptions, out: Path) -> dict:
    """sim_rig_node's realism parameters ({} for 'ideal' on a sim_rig_node without a profile)."""
    from prb_estimator.core.parameters import sim_rig_node as sim_schema
    if opts.realism not in REALISMS:
        raise ValueError(f'realism must be one of {REALISMS}, got {opts.realism!r}')
    if 'realism' not in sim_schema.SCHEMA.names:
        if opts.realism != 'ideal':
            raise ValueError("this sim_rig_node has no realism profile: only 'ideal' runs")
        return {}
    extra = {'field_map_out': str(out / 'field_map.npz')} if opts.realism == 'lab' else {}
    return {'realism': opts.realism, 'realism_seed': int(opts.realism_seed), **extra}


def start_nodes(b: Bringup, out: Path, opts: ClosedLoopOptions) -> list:
    """Start the closed-loop graph (prb_estimator.lab.graph.closed_loop); with realism 'lab' the
    coil node once the simulated rig has written the field map the lab calibrated."""
    arcs = list(FIXTURE_ARCS) if opts.fixtures else []
    tracker = opts.measurement == 'tracker'   # the estimator sees the field at once, the tracker the rig move
    delay = (0.7 if tracker else 0.05) if opts.actuation_delay is None else opts.actuation_delay
    spread = (0.4 if tracker else 0.05) if opts.delay_spread is None else opts.delay_spread
    controller = {'measurement_topic': 'tracker/tip_pose' if tracker else 'prb/tip_pose',
                  'ki': float(opts.ki), 'kp': float(opts.kp), 'b_max': float(opts.b_max),
                  'target_lead': float(opts.target_lead), 'actuation_delay': float(delay),
                  'delay_spread': float(spread), 'feedback': opts.feedback,
                  'adaptive_lead': tracker if opts.adaptive_lead is None else bool(opts.adaptive_lead),
                  'max_field_rate': float(opts.max_field_rate), 'diagnostics_period': 0.5,
                  'rate': float(opts.loop_rate),
                  'registration': registration_of(opts),
                  # a tracker on a loaded machine delivers every few seconds: keep following the path
                  'hold_on_stale': False, **opts.params}
    field_map = out / 'field_map.npz'
    graph = lab_graph.closed_loop(str(out / 'pty'), opts.prb_set, opts.measurement, controller, contacts=arcs,
                                  sim={'camera_rate': float(opts.camera_rate), 'rod_steps': int(opts.rod_steps),
                                       **realism_params(opts, out)},
                                  coil={'publish_rate': float(opts.loop_rate),
                                        **({'field_map': str(field_map)} if opts.realism == 'lab' else {})})
    for spec in graph:
        if spec.executable == 'coil_field_node' and opts.realism == 'lab':
            deadline = time.monotonic() + 120
            while not field_map.exists():
                if time.monotonic() > deadline or b.dead():
                    raise RuntimeError(f'sim_rig_node wrote no field map {field_map} (exited: {b.dead()}); '
                                       f'see {out / "logs"}')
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
                    self.rec[key].append((tm.stamp_to_sec(msg.header.stamp), *mag.field_to_np(msg)))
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

    def count(self, key):
        with self.lock:
            return len(self.rec[key])

    def set_enabled(self, on: bool, timeout: float = 20.0) -> None:
        from std_srvs.srv import SetBool
        r = call_service(self.enable, SetBool.Request(data=on), timeout)
        if not r.success:
            raise RuntimeError(f'coil_field_node refused enable={on}: {r.message}')

    def publish_target(self, p, t_wall: float) -> None:
        self.pub_target.publish(self.geo.point_stamped(p, self.tm.sec_to_stamp(t_wall), 'prb_base'))

    def arrays(self):
        with self.lock:
            out = {k: np.array(v, dtype=float).reshape(-1, 5 if k in ('true', 'meas') else 4) for k, v in self.rec.items()}
        for k in ('true', 'meas', 'sim_field'):      # sim_rig_node repeats its truth with every camera frame
            a = out[k]
            _, first = np.unique(a[:, 0], return_index=True)
            out[k] = a[np.sort(first)]
        return out

    def close(self):
        self._stop = True
        self._spin.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def progress_line(c: Conductor, target: Target) -> str:
    """The latest true tip error, measurement count and controller state."""
    with c.lock:
        last = c.rec['true'][-1] if c.rec['true'] else None
        n_meas = len(c.rec['meas'])
    err = 'no truth yet' if last is None else f'|true tip − target| {np.linalg.norm(np.array(last[2:5]) - target(last[0])[0]) * 1e3:.3f} mm'
    state = next((v.get('state', v['message']) for k, v in c.diag.items() if 'tip controller' in k), 'no diagnostics yet')
    return f'{err}, {n_meas} measurements; controller: {state}'


# --------------------------------------------------------------------------- figures
def settling_time(t, err, t0, t_end, band) -> float:
    """First time after t0 from which |err| stays ≤ band until t_end (nan if it never does)."""
    m = (t >= t0) & (t <= t_end)
    t, e = t[m], err[m]
    if len(t) == 0 or e[-1] > band:
        return float('nan')
    out = np.flatnonzero(e > band)
    return float((t[out[-1] + 1] if len(out) else t[0]) - t0)


def analyse(rec: dict, target: Target, t0: float, t_circle: float, t_end: float, opts: ClosedLoopOptions,
            start_tip: np.ndarray) -> dict:
    """Figures of the run: step settling time and the circle's RMS error, true tip and tracker."""
    res = {}
    step = float(np.linalg.norm(target.path[0] - start_tip))
    band = max(opts.settle_band * step, opts.settle_floor)
    res['step_size_mm'] = step * 1e3
    res['settle_band_mm'] = band * 1e3
    for key in ('true', 'meas'):
        a = rec[key]
        t = a[:, 0]
        e = np.linalg.norm(a[:, 2:5] - target(t), axis=1)
        res[f'{key}_settling_time_s'] = settling_time(t, e, t0, t_circle, band)
        m = (t >= t_circle) & (t <= t_end)
        if np.any(m):
            res[f'{key}_circle_rms_mm'] = float(np.sqrt(np.mean(e[m] ** 2)) * 1e3)
            res[f'{key}_circle_max_mm'] = float(np.max(e[m]) * 1e3)
            dy = a[m, 2:5] - target(t[m])
            res[f'{key}_circle_rms_yz_mm'] = float(np.sqrt(np.mean(np.sum(dy[:, 1:] ** 2, axis=1))) * 1e3)
            res[f'{key}_circle_samples'] = int(m.sum())
        ms = (t >= t_circle - 2.0) & (t < t_circle)
        ms[np.flatnonzero(t < t_circle - 2.0)[-1:]] = True        # and the state in effect at its start
        if np.any(ms):
            res[f'{key}_step_final_error_mm'] = float(np.mean(e[ms]) * 1e3)
            dy = a[ms, 2:5] - target(t[ms])
            res[f'{key}_step_final_error_yz_mm'] = float(np.mean(np.linalg.norm(dy[:, 1:], axis=1)) * 1e3)
            res[f'{key}_step_final_error_xyz_mm'] = (np.mean(dy, axis=0) * 1e3).tolist()
    # tracker vs truth (interpolated to the tracker stamps)
    tt, mm = rec['true'], rec['meas']
    if len(tt) > 2 and len(mm) > 2:
        m = (mm[:, 0] >= tt[0, 0]) & (mm[:, 0] <= tt[-1, 0])
        truth_at = np.stack([np.interp(mm[m, 0], tt[:, 0], tt[:, 2 + k]) for k in range(3)], 1)
        d = np.linalg.norm(mm[m, 2:5] - truth_at, axis=1)
        res['measurement_vs_true_median_mm'] = float(np.median(d) * 1e3)
        res['measurement_vs_true_rms_mm'] = float(np.sqrt(np.mean(d ** 2)) * 1e3)   # incl. the cameras' lag in motion
    if len(rec['cmd']):
        res['max_field_mT'] = float(np.max(np.linalg.norm(rec['cmd'][:, 1:4], axis=1)) * 1e3)
    return res


def plot(rec: dict, target: Target, t0: float, t_circle: float, t_end: float, out: Path, figures: dict,
         label: str) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(16, 5))
    tt, mm = rec['true'], rec['meas']
    offset = figures.get('registration_offset_mm')
    if isinstance(offset, str) and offset.startswith('['):     # the controller's registration (diagnostics)
        mm = mm.copy()
        mm[:, 2:5] -= np.array(json.loads(offset)) * 1e-3
        label = f'{label}, registered'
    sel = lambda a: (a[:, 0] >= t_circle) & (a[:, 0] <= t_end)
    ring = np.vstack([target.path, target.path[:1]]) * 1e3
    ax[0].plot(ring[:, 1], ring[:, 2], 'k-', lw=2, label='target')
    ax[0].plot(mm[sel(mm), 3] * 1e3, mm[sel(mm), 4] * 1e3, '.', ms=2, color='tab:orange', label=f'measured ({label})')
    ax[0].plot(tt[sel(tt), 3] * 1e3, tt[sel(tt), 4] * 1e3, '-', color='tab:blue', lw=1, label='true tip (sim)')
    ax[0].set(xlabel='y in prb_base (mm)', ylabel='z in prb_base (mm)', aspect='equal',
              title=f'circle: RMS {figures.get("true_circle_rms_mm", float("nan")):.3f} mm (true tip)')
    ax[0].legend(fontsize=8)
    for a, name, c in ((tt, 'true tip', 'tab:blue'), (mm, f'measured ({label})', 'tab:orange')):
        e = np.linalg.norm(a[:, 2:5] - target(a[:, 0]), axis=1) * 1e3
        ax[1].plot(a[:, 0] - t0, e, color=c, lw=1, label=name)
    ax[1].axvline(t_circle - t0, color='k', ls=':', lw=1)
    ax[1].axhline(figures['settle_band_mm'], color='gray', ls='--', lw=1, label='settling band')
    ax[1].set(xlabel='time from the step (s)', ylabel='|tip − target| (mm)', yscale='log',
              title=f'settling {figures.get("true_settling_time_s", float("nan")):.2f} s (true tip)')
    ax[1].legend(fontsize=8)
    m = tt[:, 0] <= t_circle
    for k, c in zip(range(3), ('tab:red', 'tab:green', 'tab:purple')):
        ax[2].plot(tt[m, 0] - t0, tt[m, 2 + k] * 1e3, color=c, label=f'true {"xyz"[k]}')
        ax[2].axhline(target.path[0, k] * 1e3, color=c, ls='--', lw=1)
    ax[2].set(xlabel='time from the step (s)', ylabel='tip (mm, prb_base)', title='step response (dashed: target)')
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    path = out / 'closed_loop.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- run
def run(opts: ClosedLoopOptions) -> dict:
    out = Path(opts.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if opts.measurement not in ('tracker', 'estimator'):
        raise ValueError("measurement must be 'tracker' or 'estimator'")
    radius, center = circle_of(opts)
    path = circle_path(radius, center, prb_set=opts.prb_set, b_max=opts.b_max, fixtures=opts.fixtures)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(opts.domain_id)
    topic = 'tracker/tip_pose' if opts.measurement == 'tracker' else 'prb/tip_pose'
    t_wall0 = time.monotonic()
    with Bringup(opts.domain_id, out / 'logs') as b:
        graph = start_nodes(b, out, opts)
        log(opts, f'started {", ".join(s.key for s in graph)} (logs in {out / "logs"})')
        c = Conductor(topic)
        try:
            bring_up_managed(c.node, graph)      # the drivers: configure, then activate
            deadline = time.monotonic() + 180      # a loaded machine starts slowly
            while c.count('true') < 3 or c.count('meas') < 3:
                if time.monotonic() > deadline or b.dead():
                    raise RuntimeError(f'pipeline did not come up: {c.count("true")} sim/tip_pose and '
                                       f'{c.count("meas")} {topic} messages (exited: {b.dead()}); see {out / "logs"}')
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
            log(opts, f'step to {np.round(path[0] * 1e3, 2).tolist()} mm, then {opts.turns:g} turn(s) of a '
                      f'{2e3 * radius:.0f} mm circle in {opts.period:g} s')
            t_progress = t0
            while True:
                now = time.time()
                if now > t_end:
                    break
                if (now >= t_circle and c.count('meas') - n_meas0 < opts.step_measurements
                        and now < t0 + 10 * opts.settle):        # a slow pipeline: the step lasts until it was seen
                    t_circle, t_end = now + 0.5, now + 0.5 + opts.turns * opts.period
                    target = Target(path, t_circle, opts.period)
                c.publish_target(target(now)[0], now)
                if b.dead():
                    raise RuntimeError(f'nodes exited during the run: {b.dead()}')
                if now - t_progress >= 5.0:
                    t_progress = now
                    log(opts, f'  {now - t0:5.1f} / {t_end - t0:.0f} s: {progress_line(c, target)}')
                time.sleep(1.0 / opts.target_rate)
            rec = c.arrays()
            diagnostics = dict(c.diag)
            history = list(c.diag_history)
            c.set_enabled(False)
        finally:
            c.close()
        codes = b.stop()
    figures = analyse(rec, target, t0, t_circle, t_end, opts, start_tip)
    figures.update({'t_step': t0, 't_circle': t_circle, 't_end': t_end,       # wall clock, s (as the stamps)
                    'step_phase_s': t_circle - t0,
                    'radius_m': radius, 'period_s': opts.period, 'turns': opts.turns,
                    'fixtures': opts.fixtures, 'realism': opts.realism, 'feedback': opts.feedback,
                    'measurement': topic, 'registration': registration_of(opts),
                    'registration_offset_mm': diagnostics.get('tip_controller_node: tip controller', {}).get(
                        'registration_offset_mm', 'n/a'),
                    'elapsed_s': time.monotonic() - t_wall0,
                    'exit_codes': codes})
    with open(out / 'samples.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['source', 'stamp_s', 'received_s', 'x', 'y', 'z', 'target_x', 'target_y', 'target_z'])
        for key in ('true', 'meas'):
            for row in rec[key]:
                w.writerow([key, *row, *target(row[0])[0]])
    with open(out / 'fields.csv', 'w', newline='') as f:       # commanded and applied (the rig's) fields, world
        w = csv.writer(f)
        w.writerow(['source', 'stamp_s', 'bx', 'by', 'bz'])
        for key in ('cmd', 'sim_field'):
            for row in rec[key]:
                w.writerow([key, *row])
    (out / 'controller_history.json').write_text(json.dumps(history, default=str))
    if opts.plot:
        figures['plot'] = str(plot(rec, target, t0, t_circle, t_end, out, figures, opts.measurement))
    (out / 'summary.json').write_text(json.dumps(figures, indent=2, default=float))
    (out / 'diagnostics.json').write_text(json.dumps(diagnostics, indent=2, default=str))
    if not opts.quiet:
        for k, v in figures.items():
            if k in ('t_step', 't_circle', 't_end'):
                continue
            print(f'  {k}: {v:.4g}' if isinstance(v, float) else f'  {k}: {v}')
    return figures


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario's command line (`prb control` and `python -m prb_estimator.lab.closed_loop`)."""
    d = ClosedLoopOptions()
    p.add_argument('--out', default=str(d.out), help='output folder (plot, samples.csv, summary.json, logs)')
    p.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', d.domain_id)),
                   help='ROS_DOMAIN_ID for every process (DDS stays on loopback)')
    p.add_argument('--realism', choices=REALISMS, default=d.realism,
                   help="simulated lab: 'ideal' (model-form error only) or 'lab' (truth drawn from --seed)")
    p.add_argument('--seed', type=int, default=d.realism_seed, help="the lab draw ('lab')")
    p.add_argument('--fixtures', action='store_true', help='the two fixtures at 30 and 60 mm (default: free)')
    p.add_argument('--measurement', choices=('tracker', 'estimator'), default=d.measurement,
                   help='close the loop on the stereo tracker or on the estimator')
    p.add_argument('--feedback', choices=('predictor', 'integral', 'none'), default=d.feedback)
    p.add_argument('--registration', choices=('clamp', 'none'), default=None,
                   help="register the tracker against the clamp (default: 'clamp' with --measurement tracker)")
    p.add_argument('--compare', choices=('predictor', 'integral', 'none'), default=None,
                   help='also run the same scenario with this feedback and print both (e.g. none)')
    p.add_argument('--radius', type=float, default=d.radius, help='circle radius, m (default 5 mm; 2 mm with fixtures)')
    p.add_argument('--center', type=float, nargs=2, default=d.center,
                   help='circle centre (y z) in prb_base, m (default 0 -0.005; 0 -0.010 with fixtures)')
    p.add_argument('--period', type=float, default=d.period, help='seconds per turn')
    p.add_argument('--turns', type=float, default=d.turns)
    p.add_argument('--settle', type=float, default=d.settle, help='seconds of the step phase')
    p.add_argument('--ki', type=float, default=d.ki, help='integral gain, 1/s')
    p.add_argument('--kp', type=float, default=d.kp)
    p.add_argument('--lead', type=float, default=d.target_lead, help='controller target_lead, s')
    p.add_argument('--delay', type=float, default=d.actuation_delay, help='controller actuation_delay, s')
    p.add_argument('--delay-spread', type=float, default=d.delay_spread, help='controller delay_spread, s')
    p.add_argument('--fixed-lead', action='store_true', help='lead by --lead only (no adaptive lead)')
    p.add_argument('--camera-rate', type=float, default=d.camera_rate, help='Hz')
    p.add_argument('--no-plot', action='store_true')


def options_from_args(a) -> ClosedLoopOptions:
    """ClosedLoopOptions from add_arguments' namespace; ValueError names a bad value."""
    for name in ('period', 'settle', 'camera_rate'):
        v = getattr(a, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f'--{name.replace("_", "-")} must be positive, got {v}')
    if not (math.isfinite(a.turns) and a.turns >= 0):
        raise ValueError(f'--turns must be ≥ 0, got {a.turns}')
    if a.radius is not None and not (math.isfinite(a.radius) and a.radius > 0):
        raise ValueError(f'--radius must be positive, got {a.radius}')
    if a.center is not None and not all(math.isfinite(v) for v in a.center):
        raise ValueError('--center must be two finite values (m)')
    for name in ('ki', 'kp', 'lead', 'delay', 'delay_spread'):
        v = getattr(a, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ValueError(f'--{name.replace("_", "-")} must be ≥ 0, got {v}')
    from prb_estimator.core.control.loop import ControllerSettings
    ControllerSettings(ki=a.ki, kp=a.kp, feedback=a.feedback).validate()   # the node would refuse them
    if not 0 <= a.domain_id <= 232:
        raise ValueError(f'--domain-id must be in 0..232, got {a.domain_id}')
    return ClosedLoopOptions(out=Path(a.out), domain_id=a.domain_id, radius=a.radius,
                             center=None if a.center is None else tuple(a.center), period=a.period, turns=a.turns,
                             settle=a.settle, measurement=a.measurement, registration=a.registration,
                             fixtures=a.fixtures, realism=a.realism,
                             realism_seed=a.seed, ki=a.ki, kp=a.kp, target_lead=a.lead, actuation_delay=a.delay,
                             delay_spread=a.delay_spread, feedback=a.feedback,
                             adaptive_lead=False if a.fixed_lead else None, camera_rate=a.camera_rate,
                             plot=not a.no_plot)


COMPARED = [('true_circle_rms_mm', 'circle RMS, true tip (mm)'), ('true_circle_max_mm', 'circle max, true tip (mm)'),
            ('true_step_final_error_mm', 'step: final error, true tip (mm)'),
            ('true_settling_time_s', 'step: settling time, true tip (s)'),
            ('meas_circle_rms_mm', 'circle RMS, measured (mm)'), ('max_field_mT', 'largest field commanded (mT)')]


def compare(opts: ClosedLoopOptions, other: str) -> dict:
    """The scenario with opts.feedback and again with `other` (each in its own sub-folder);
    writes comparison.json and comparison.md (a table) and returns {feedback: figures}."""
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {}
    for fb in (opts.feedback, other):
        log(opts, f'--- feedback: {fb}')
        res[fb] = run(dataclasses.replace(opts, feedback=fb, out=out / f'feedback_{fb}'))
    head = f'| {opts.realism}, {"fixtures" if opts.fixtures else "free"}, loop on the {opts.measurement} |' + \
        ''.join(f' feedback: {fb} |' for fb in res) + '\n|---|' + '---:|' * len(res) + '\n'
    rows = ''.join(f'| {label} |' + ''.join(f' {res[fb].get(key, float("nan")):.3f} |' for fb in res) + '\n'
                   for key, label in COMPARED)
    (out / 'comparison.md').write_text(head + rows)
    (out / 'comparison.json').write_text(json.dumps(res, indent=2, default=float))
    log(opts, head + rows)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m prb_estimator.lab.closed_loop', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(p)
    a = p.parse_args(argv)
    try:
        opts = options_from_args(a)
    except ValueError as exc:
        p.error(str(exc))
    if a.compare:
        compare(opts, a.compare)
    else:
        run(opts)
    return 0


if __name__ == '__main__':
    sys.exit(main())
