"""
In-process cost of one estimate of estimator_node, stage by stage.

An EstimatorNode runs in this process (publishers matched by a subscriber node here, so every
output is really published); each field goes through the node's own handler (`_process`), as its
field callback calls it. Timed per estimate: the whole handler (input conversion, session, solve,
shape, every message, every publish), and, on the estimates in between (fields alternate, so both
see the same moments of the machine), each stage separately: input conversion (the field's
serialized bytes → numpy, as the node's raw subscription gets them), the session's own work
(frames, checks, loads), the solve, the shape (spline, frames), each message's serialisation and
each publish, and the preparation of the next solve the node does after publishing. Also the solver
tolerance's trade (`--tolerances`): for each value of `solver_tolerance`, the session on the same
field sequence: residual evaluations per estimate, CPU time per estimate, and how far its contact
forces and shape move from a 1e-13 solve. Markers at the node's marker_rate (default 30 Hz) for
fields 1 ms apart, and with every estimate (marker_rate 0) as a second figure. After idling
(`--idle-gaps`): the whole handler when the thread slept that long before each field, as the node's
executor thread does between fields at 100 Hz (caches and the idle core cool down: the cost at low
rates, which back-to-back fields hide). Each on two clocks: wall time, and this thread's CPU time
(time.thread_time: the cost itself, which other processes taking the CPU do not inflate; the figure
to read on a loaded machine). Writes JSON.

    .venv/bin/python bench/bench_estimate_path.py [--estimates 3000] [--tolerances 1e-9 1e-7]
        [--idle-gaps 0.009] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '88')

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

import benchlib  # noqa: E402
import prb_estimator.core.estimation.fixtures as estimator_mod  # noqa: E402
from msg_adapters import geometry as geo, magnetic as mag, serialized, time as tm  # noqa: E402
from msg_adapters.estimate import FEED  # noqa: E402
from prb_estimator.ros.bag.replay import load_values  # noqa: E402
from prb_estimator.cli import api  # noqa: E402
from prb_estimator.core.model import equilibrium, solvers  # noqa: E402
from prb_estimator.ros.nodes.estimator_node import EstimatorNode  # noqa: E402
from prb_estimator.core.estimation.session import EstimatorSession  # noqa: E402
from prb_estimator.core.estimation.settings import settings_from_values  # noqa: E402

SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
OUTPUTS = {'prb/contact_1/wrench': WrenchStamped, 'prb/contact_2/wrench': WrenchStamped,
           'prb/tip_wrench': WrenchStamped, 'prb/tip_pose': PoseStamped, 'prb/shape': PathMsg,
           'prb/markers': MarkerArray}


class Timed:
    """Wraps a callable and keeps the duration of each call (seconds, of `clock`)."""

    def __init__(self, fn, clock):
        self.fn, self.times, self.clock = fn, [], clock

    def __call__(self, *a, **kw):
        t = self.clock()
        try:
            return self.fn(*a, **kw)
        finally:
            self.times.append(self.clock() - t)


# wall time, and the CPU time of this thread (what the estimate costs; other processes taking the
# CPU in between do not count: the figure to read on a loaded machine)
CLOCKS = {'wall': time.perf_counter, 'cpu': time.thread_time}


def field_values(n: int):
    """N fields (T) of a slow sweep, one per ms."""
    for k in range(n):
        a = 2 * np.pi * k / 500.0
        yield [0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)]


def fields(n: int, period_ns: int = 1_000_000):
    """
    N serialized MagneticField messages, 1 ms apart.

    What the node's raw subscription hands it.
    """
    for k, B in enumerate(field_values(n)):
        yield bytes(
            serialize_message(
                mag.np_to_field(B, tm.ns_to_stamp(1_000_000_000 + k * period_ns), 'world')
            )
        )


def tolerance_study(tolerances, n: int) -> dict:
    """
    For each solver_tolerance.

    The session (the node's core, no messages) on the same n fields: residual evaluations per
    estimate, CPU time per estimate (median), and the largest change of any contact force (N) and
    any shape point (m) against a 1e-13 solve of the same field.
    """
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    evals = [0]
    residual = equilibrium.Equilibrium.residual_scalar

    def counted(self, z, fk=None):
        evals[0] += 1
        return residual(self, z, fk)

    def run(tol):
        ses = EstimatorSession(
            settings_from_values(
                load_values(None, {**api.scenario_node_values(SCENARIO), 'solver_tolerance': tol})
            )
        )
        ses.on_constraints(P, np.stack([np.eye(3)] * len(P)), 'prb_base')
        ses.on_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
        forces, shapes, cpu = [], [], []
        evals[0] = 0
        for k, B in enumerate(field_values(n)):
            t = time.thread_time()
            est = ses.on_field(
                np.asarray(B), 'world', 1_000_000_000 + k * 1_000_000, time.monotonic()
            ).estimate
            cpu.append(time.thread_time() - t)
            forces.append(est.contact_forces)
            shapes.append(est.shape_points)
        return np.array(forces), np.array(shapes), evals[0] / n, cpu[n // 10:]

    equilibrium.Equilibrium.residual_scalar = counted
    try:
        F0, S0, _, _ = run(1e-13)
        out = {}
        for tol in tolerances:
            F, S, per, cpu = run(tol)
            out[f'{tol:g}'] = {
                'residual_evaluations_per_estimate': per,
                'session_cpu': benchlib.stats_ms(cpu),
                'max_force_change_N': float(np.abs(F - F0).max()),
                'max_shape_change_m': float(np.linalg.norm(S - S0, axis=-1).max()),
            }
    finally:
        equilibrium.Equilibrium.residual_scalar = residual
    return out


def measure(node: EstimatorNode, n: int) -> dict:
    """
    Time node._process and its stages on alternate fields, on each clock.

    The whole of node._process and its stages, on alternate fields (n each, so both see the same
    moments of a machine whose speed drifts), on each clock.
    """
    out = {}
    for cname, clock in CLOCKS.items():
        total, stages, per_pub = _interleaved(node, n, clock)
        out[cname] = {
            'total': benchlib.stats_ms(total),
            'stages': {k: benchlib.stats_ms(v) for k, v in stages.items()},
            'publish_each': {k: benchlib.stats_ms(v) for k, v in per_pub.items()},
        }
    res = node.session.on_field(
        serialized.magnetic_field_from_cdr(next(fields(1)))[0], 'world', 5, time.monotonic()
    )
    per_msg = {}
    # each message's serialisation alone (markers forced due)
    for _ in range(min(n, 500)):
        node.messages._last_markers_ns = None
        for topic, dt in _each_message(node, res):
            per_msg.setdefault(topic, []).append(dt)
    out['serialize_each_wall'] = {k: benchlib.stats_ms(v) for k, v in per_msg.items()}
    return out


def handler_times(node: EstimatorNode, msgs, clock, idle: float = 0.0) -> list:
    """
    Time node._process for each serialized field after an idle sleep.

    Duration of node._process (on `clock`) for each serialized field, the thread asleep `idle`
    s before each.
    """
    times = []
    for msg in msgs:
        if idle:
            time.sleep(idle)
        t = clock()
        node._process(msg, time.monotonic())
        times.append(clock() - t)
    return times


def after_idle(node: EstimatorNode, gaps, n: int) -> dict:
    """
    Time the whole handler on n fields per idle gap and clock.

    The whole handler on n fields with the thread asleep `gap` s before each, per gap and clock
    (markers at the node's marker_rate; the fields' stamps one gap apart).
    """
    return {
        f'{gap:g}': {
            cname: benchlib.stats_ms(
                handler_times(node, fields(n, int(round(gap * 1e9))), clock, gap)
            )
            for cname, clock in CLOCKS.items()
        }
        for gap in gaps
    }


STAGES = ('input', 'session', 'solve', 'shape', 'messages', 'publish', 'prepare')


def _interleaved(node: EstimatorNode, n: int, clock):
    """
    (whole-handler times, stage times, per-topic publish times) over 2n fields.

    The whole handler on the even ones, the stages on the odd ones (the stage timers installed for
    those only).
    """
    total, stages, per_pub = [], {k: [] for k in STAGES}, {}
    shape_timer = Timed(estimator_mod.FixtureForceEstimator.shape, clock)
    solve_timer = Timed(solvers.WarmSolver.solve, clock)
    timed_shape = lambda self, joints: shape_timer(self, joints)      # noqa: E731
    timed_solve = lambda self, loads: solve_timer(self, loads)        # noqa: E731
    for k, msg in enumerate(fields(2 * n)):
        if k % 2 == 0:
            t = clock()
            node._process(msg, time.monotonic())
            total.append(clock() - t)
            continue
        estimator_mod.FixtureForceEstimator.shape, solvers.WarmSolver.solve = (
            timed_shape,
            timed_solve,
        )
        try:
            _stages_once(node, msg, clock, stages, per_pub, solve_timer, shape_timer)
        finally:
            estimator_mod.FixtureForceEstimator.shape = shape_timer.fn
            solvers.WarmSolver.solve = solve_timer.fn
    return total, stages, per_pub


def _stages_once(
    node: EstimatorNode, msg: bytes, clock, stages: dict, per_pub: dict, solve_timer, shape_timer
):
    """One field through the node's stages, called in its order on its own objects, each timed."""
    t0 = clock()
    B, frame, stamp = serialized.magnetic_field_from_cdr(msg)
    frame = frame or 'world'
    t1 = clock()
    n_solve, n_shape = len(solve_timer.times), len(shape_timer.times)
    res = node.session.on_field(B, frame, stamp, time.monotonic())
    t2 = clock()
    s_solve = sum(solve_timer.times[n_solve:])
    s_shape = sum(shape_timer.times[n_shape:])
    stages['input'].append(t1 - t0)
    stages['solve'].append(s_solve)
    stages['shape'].append(s_shape)
    stages['session'].append(t2 - t1 - s_solve - s_shape)
    t3 = clock()
    out = node.messages.serialized(res, node.values['marker_force_scale'], markers_too=True)
    stages['messages'].append(clock() - t3)
    pub_total = 0.0
    for topic, data in out:
        t4 = clock()
        node._pubs_by_topic[topic].publish(data)
        dt = clock() - t4
        pub_total += dt
        per_pub.setdefault(topic, []).append(dt)
    stages['publish'].append(pub_total)
    t5 = clock()
    # after the publishes, as the node does: the next solve's start
    node.session.prepare_next()
    stages['prepare'].append(clock() - t5)


def _each_message(node, res):
    """(topic, seconds) of building each message's bytes alone, as EstimateMessages does."""
    m, est = node.messages, res.estimate
    stamp = tm.ns_to_stamp(res.stamp_ns)
    from msg_adapters.estimate import MARKERS_TOPIC, contact_topic
    from prb_estimator.core.screw import rotation_to_quaternion
    out = []
    w = np.zeros(6)
    for k, f in enumerate(est.contact_forces):
        t = time.perf_counter()
        w[:3] = f
        m._wrench.fill(stamp, w)
        out.append((contact_topic(k + 1), time.perf_counter() - t))
    t = time.perf_counter()
    w[:3], w[3:] = est.tip_force, est.tip_moment
    m._wrench.fill(stamp, w)
    out.append(('prb/tip_wrench', time.perf_counter() - t))
    t = time.perf_counter()
    Q = rotation_to_quaternion(np.concatenate([est.tip_rotation[None], est.shape_frames]))
    out.append(('quaternions (tip + shape)', time.perf_counter() - t))
    t = time.perf_counter()
    m._pose.fill(stamp, np.concatenate([est.tip_position, Q[0]]))
    out.append(('prb/tip_pose', time.perf_counter() - t))
    t = time.perf_counter()
    m._paths[len(est.shape_points)].fill(stamp, np.hstack([est.shape_points, Q[1:]]).ravel())
    out.append(('prb/shape', time.perf_counter() - t))
    t = time.perf_counter()
    full = m.serialized(res, node.values['marker_force_scale'], markers_too=True)
    dt_all = time.perf_counter() - t
    assert full[-1][0] == MARKERS_TOPIC
    m._last_markers_ns = None
    t = time.perf_counter()
    m.serialized(res, node.values['marker_force_scale'], markers_too=False)
    out.append(('prb/markers', dt_all - (time.perf_counter() - t)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--estimates', type=int, default=3000)
    ap.add_argument('--tolerances', type=float, nargs='*', default=[1e-9, 1e-8, 1e-7, 1e-6],
                    help='solver_tolerance values to compare (the default is the node\'s)')
    ap.add_argument(
        '--idle-gaps',
        type=float,
        nargs='*',
        default=[0.009],
        help='seconds the thread sleeps before each field in the after-idle figure '
        '(0.009: 100 Hz)',
    )
    benchlib.add_json_argument(ap, 'bench_estimate_path')
    args = ap.parse_args(argv)
    run = benchlib.Run('bench_estimate_path', argv if argv is not None else sys.argv[1:])
    params = api.scenario_node_values(SCENARIO)
    rclpy.init(args=['bench', '--ros-args', '-r', '__ns:=/bench_path'] +
               [a for k, v in params.items() for a in ('-p', f'{k}:={_yaml(v)}')])
    node = EstimatorNode()
    sink = rclpy.create_node('estimate_sink', namespace='/bench_path')
    for topic, typ in OUTPUTS.items():
        sink.create_subscription(typ, topic, lambda _m: None, RELIABLE)
    cpub = sink.create_publisher(PoseArray, 'constraints', 1)
    try:
        deadline = time.time() + 20
        while (
            any(
                p.get_subscription_count() == 0
                for p in node.pub_contacts + [node.pub_shape, node.pub_markers]
            )
            and time.time() < deadline
        ):
            time.sleep(0.05)
        P = np.array([c['position'] for c in SCENARIO['contacts']])
        FEED['constraints'](
            node.session,
            geo.np_to_pose_array(P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0), 'prb_base'),
            time.monotonic(),
        )
        FEED['field_gradient'](
            node.session,
            mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3))),
            time.monotonic(),
        )
        handler_times(node, fields(200), time.perf_counter)    # warm-up
        out = {'marker_rate_hz': node.values['marker_rate'], 'field_period_ms': 1.0}
        out['markers_at_marker_rate'] = measure(node, args.estimates)
        out['after_idle'] = after_idle(node, args.idle_gaps, max(300, args.estimates // 10))
        node.set_parameters([Parameter('marker_rate', value=0.0)])
        out['markers_every_estimate'] = measure(node, max(500, args.estimates // 3))
        out['solver_tolerance'] = node.values['solver_tolerance']
        out['tolerances'] = tolerance_study(args.tolerances, max(500, args.estimates // 3))
        report(out)
        run.write(out, args.json)
    finally:
        sink.destroy_node()
        node.destroy_node()
        rclpy.shutdown()
        del cpub
    return 0


def _yaml(v) -> str:
    return json.dumps(v)


def report(out: dict) -> None:
    for key, title in (('markers_at_marker_rate', f'markers at {out["marker_rate_hz"]:g} Hz'),
                       ('markers_every_estimate', 'markers with every estimate')):
        for cname in CLOCKS:
            r = out[key][cname]
            t = r['total']
            print(
                f'one estimate with all its messages, published ({title}, fields 1 ms apart), '
                f'{cname} time: '
                f'median {t["median_ms"]:.3f} ms, p99 {t["p99_ms"]:.3f} ms ({t["n"]} estimates)'
            )
            print(
                '  stage medians (ms): '
                + ', '.join(f'{k} {v["median_ms"]:.4f}' for k, v in r['stages'].items())
            )
    for gap, r in out['after_idle'].items():
        print(
            f'the same, the thread asleep {float(gap) * 1e3:g} ms before each field: '
            + ', '.join(
                f'{c} median {r[c]["median_ms"]:.3f} ms, p99 {r[c]["p99_ms"]:.3f} ms'
                for c in CLOCKS
            )
        )
    for tol, t in out['tolerances'].items():
        print(
            f'solver_tolerance {tol}: {t["residual_evaluations_per_estimate"]:.2f} residual '
            'evaluations per estimate, '
            f'session CPU median {t["session_cpu"]["median_ms"]:.3f} ms; against 1e-13: contact '
            'forces within '
            f'{t["max_force_change_N"]:.2e} N, shape within {t["max_shape_change_m"]:.2e} m'
        )
    r = out['markers_at_marker_rate']
    print(
        '  serialisation alone (median µs, wall): '
        + ', '.join(f'{k} {v["median_ms"] * 1e3:.1f}' for k, v in r['serialize_each_wall'].items())
    )
    print('  publish (median µs, cpu): ' + ', '.join(
        f'{k} {v["median_ms"] * 1e3:.1f}' for k, v in r['cpu']['publish_each'].items()))


if __name__ == '__main__':
    sys.exit(main())
