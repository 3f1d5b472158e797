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
rates, which back-to-back fields hide), and beside it the floor of the same node after the same
sleep: the field's input and every message of one kept estimate serialised and published, with no
estimate (what the handler would cost after idling if its session, solve and shape cost
nothing). Each on two clocks: wall time, and this thread's CPU time (time.thread_time: the cost
itself, which other processes taking the CPU do not inflate; the figure to read on a loaded
machine). Field stamps follow the wall clock (the node's stamp window).

`--kernels compiled|pure|both`: the estimate kernels (prb_estimator.core.compiled); `both` builds
two nodes, one inside compiled.forced(True) and one inside compiled.forced(False), and gives each
field to one and then the other (every call into a node made with its own choice), so that both see
the same moments of the machine; the figures of each, and a table of both at the end.

`--mode fused`: the node in the fused mode (fixtures from the constraints with constraint_sigma,
the tracked shape with shape_sigma), fields 10 ms apart (100 Hz) and a tracked shape (the shape
the positions-only session estimates for the scenario, 0.1 mm of noise per point redrawn per
message) given to the node's tracker/shape callback before every 3rd field (33 Hz); the fields
that came with a new shape and the fields between shapes are reported apart, and the shape's own
callback. The covariances are a stage of their own on the pure path only (the compiled path
computes them within its solve's one call). No tolerance study in this mode. Its JSON goes to
bench/results/bench_estimate_path_fused.json by default.

    .venv/bin/python bench/bench_estimate_path.py [--estimates 3000] [--tolerances 1e-9 1e-7]
        [--idle-gaps 0.009] [--kernels compiled|pure|both] [--mode constraints|fused]
        [--json PATH]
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
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

import benchlib  # noqa: E402
from msg_adapters import geometry as geo, magnetic as mag, serialized, time as tm  # noqa: E402
from msg_adapters.estimate import FEED, covariance_topic  # noqa: E402
from prb_estimator.ros.bag.replay import load_values  # noqa: E402
from prb_estimator.cli import api  # noqa: E402
from prb_estimator.core import compiled  # noqa: E402
from prb_estimator.core.model import equilibrium  # noqa: E402
from prb_estimator.ros.nodes.estimator_node import EstimatorNode  # noqa: E402
from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate  # noqa: E402
from prb_estimator.core.estimation.settings import settings_from_values  # noqa: E402

SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
OUTPUTS = {'prb/contact_1/wrench': WrenchStamped, 'prb/contact_2/wrench': WrenchStamped,
           'prb/tip_wrench': WrenchStamped, 'prb/tip_pose': PoseStamped, 'prb/shape': PathMsg,
           'prb/markers': MarkerArray}
FIELD_PERIOD_MS = {'constraints': 1.0, 'fused': 10.0}     # fused: a 100 Hz field
SHAPE_EVERY = 3                 # fused: a new tracked shape before every 3rd field (33 Hz)
SHAPE_NOISE = 1e-4              # m, per point and coordinate
NEW, BETWEEN = 'with_new_shape', 'between_shapes'
# the targets for the in-process estimate, ms median after a 9 ms idle gap
TARGETS_MS = {('constraints', None): 0.4, ('fused', NEW): 1.0, ('fused', BETWEEN): 0.4}


# wall time, and the CPU time of this thread (what the estimate costs; other processes taking the
# CPU in between do not count: the figure to read on a loaded machine)
CLOCKS = {'wall': time.perf_counter, 'cpu': time.thread_time}

# stage → where its calls are: attribute paths from a node's session (per node); what does not
# exist in a node is not timed
STAGE_HOOKS = {
    'solve': ('mode.estimator.solver.solve', 'mode.estimator.solver.solve_warm_compiled',
              'mode.fused.estimate'),
    'shape': ('mode.estimator._shape.poses', 'mode.fused._shape.poses'),
    # the pure path's covariances (the compiled path computes them in its solve's one call)
    'covariance': ('mode.fused._result',),
}


class StageTimers:
    """
    While entered: the exclusive time (on `clock`) of each stage's hooked calls.

    A call's time is its own, less that of the hooked calls made inside it (the fused solve's
    result, its shape), so the stages add up to the time spent in them; `calls` counts them (a
    stage whose code ran no hooked call is not timed apart: its time is in the session's).
    """

    def __init__(self, session, clock, stages):
        self.clock, self.spent = clock, dict.fromkeys(stages, 0.0)
        self.calls = dict.fromkeys(stages, 0)
        self._hooks, self._open = [], []
        for stage in stages:
            for where in STAGE_HOOKS.get(stage, ()):
                *path, name = where.split('.')
                owner = session
                for a in path:
                    owner = getattr(owner, a, None)
                if owner is not None and callable(getattr(owner, name, None)):
                    self._hooks.append((stage, owner, name))

    def _wrap(self, stage, fn):
        def timed(*a, **kw):
            self._open.append(0.0)
            t = self.clock()
            try:
                return fn(*a, **kw)
            finally:
                dt = self.clock() - t
                self.spent[stage] += dt - self._open.pop()
                self.calls[stage] += 1
                if self._open:
                    self._open[-1] += dt
        return timed

    def __enter__(self):
        self.spent = dict.fromkeys(self.spent, 0.0)
        self.calls = dict.fromkeys(self.calls, 0)
        self._saved = []
        for stage, owner, name in self._hooks:
            own = name in vars(owner)
            fn = getattr(owner, name)
            self._saved.append((owner, name, own, vars(owner).get(name)))
            setattr(owner, name, self._wrap(stage, fn))
        return self

    def __exit__(self, *exc):
        for owner, name, own, fn in reversed(self._saved):
            if own:
                setattr(owner, name, fn)
            else:
                delattr(owner, name)
        return False


class _Placed(Node):
    """Mixed in between a node class and Node: the node in `bench_namespace`."""

    bench_namespace = '/'

    def __init__(self, node_name, **kwargs):
        super().__init__(node_name, namespace=self.bench_namespace, **kwargs)


class Variant:
    """
    One EstimatorNode built with one choice of kernels.

    Every call into it runs inside compiled.forced(its choice) (`using`), so that what the node
    builds later (templates, estimators) makes the same choice.
    """

    def __init__(self, kernels: str, namespace: str):
        self.kernels, self.flag, self.namespace = kernels, kernels == 'compiled', namespace
        with self.using():
            self.warm_up_s = compiled.warm_up()
            self.described = compiled.describe()
            cls = type('EstimatorNode', (EstimatorNode, _Placed), {'bench_namespace': namespace})
            self.node = cls()
        # what the node says it runs (its diagnostics' `kernels`), where it says it
        self.in_use = getattr(self.node, 'kernels_in_use', None)

    def using(self):
        return compiled.forced(self.flag)


def field_values(n: int):
    """N fields (T) of a slow sweep, one per ms."""
    for k in range(n):
        a = 2 * np.pi * k / 500.0
        yield [0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)]


def fields(n: int, stamps):
    """
    N serialized MagneticField messages, stamped by `stamps` (benchlib.WallStamps).

    What the node's raw subscription hands it.
    """
    for B in field_values(n):
        yield bytes(serialize_message(mag.np_to_field(B, tm.ns_to_stamp(stamps()), 'world')))


def tolerance_study(tolerances, n: int) -> dict:
    """
    For each solver_tolerance.

    The session (the node's core, no messages) on the same n fields: residual evaluations per
    estimate, CPU time per estimate (median), and the largest change of any contact force (N) and
    any shape point (m) against a 1e-13 solve of the same field. Residual evaluations are counted
    where the session calls Equilibrium.residual_scalar: the compiled kernels take the same steps
    in one call, so with them the count comes from a second run on the pure path (said by
    `residual_evaluations_counted_on`).
    """
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    evals = [0]
    residual = getattr(equilibrium.Equilibrium, 'residual_scalar', None)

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
        per = evals[0] / n if residual is not None and evals[0] else None
        return np.array(forces), np.array(shapes), per, cpu[n // 10:]

    if residual is not None:
        equilibrium.Equilibrium.residual_scalar = counted
    try:
        F0, S0, _, _ = run(1e-13)
        out = {}
        for tol in tolerances:
            F, S, per, cpu = run(tol)
            counted_on = 'these kernels'
            if per is None and residual is not None:
                with compiled.forced(False):
                    per = run(tol)[2]
                counted_on = 'pure'
            out[f'{tol:g}'] = {
                'residual_evaluations_per_estimate': per,
                'residual_evaluations_counted_on': counted_on,
                'session_cpu': benchlib.stats_ms(cpu),
                'max_force_change_N': float(np.abs(F - F0).max()),
                'max_shape_change_m': float(np.linalg.norm(S - S0, axis=-1).max()),
            }
    finally:
        if residual is not None:
            equilibrium.Equilibrium.residual_scalar = residual
    return out


class Feed:
    """
    The fields (and, fused, the tracked shapes) the nodes get, in one order for all variants.

    Field j goes to every variant in turn; in the fused mode a new tracked shape goes to each
    variant's tracker/shape callback before its field j when j is a multiple of SHAPE_EVERY.
    """

    def __init__(self, mode: str, shapes: benchlib.NoisyShapes | None):
        self.mode, self.shapes = mode, shapes
        self.period_ns = int(round(FIELD_PERIOD_MS[mode] * 1e6))

    def classes(self) -> tuple:
        return (NEW, BETWEEN) if self.mode == 'fused' else (None,)

    def run(self, variants, n: int, clock, idle: float = 0.0, staged: bool = False) -> dict:
        """
        Feed n fields; per variant the handler times (and stage times) per class of field.

        Per variant: {'total': {cls: [s]}, 'stages': {cls: {stage: [s]}}, 'publish_each':
        {cls: {topic: [s]}}, 'shape_callback': [s], 'rejected': count}. `staged`: the stages
        timed on every other field (the whole handler on the others); `idle`: the thread asleep
        that long before each field (after the variant's shape callback), the fields' stamps then
        one idle gap apart.
        """
        stamps = benchlib.WallStamps(int(round(idle * 1e9)) if idle else self.period_ns)
        stages = stage_names(self.mode)
        out = {}
        for v in variants:
            out[v.kernels] = {
                'total': {c: [] for c in self.classes()},
                'stages': {c: {k: [] for k in stages} for c in self.classes()},
                'publish_each': {c: {} for c in self.classes()},
                'shape_callback': [],
                'rejected': 0,
            }
            v.timers = StageTimers(v.node.session, clock, [k for k in stages if k in STAGE_HOOKS])
        for j, msg in enumerate(fields(n, stamps)):
            cls, shape = None, None
            if self.mode == 'fused':
                cls = NEW if j % SHAPE_EVERY == 0 else BETWEEN
                if cls == NEW:
                    shape = self.shapes.message(time.time_ns())
            for v in variants:
                r = out[v.kernels]
                with v.using():
                    if shape is not None:
                        t = clock()
                        v.node.on_tracked_shape(shape)
                        r['shape_callback'].append(clock() - t)
                    if idle:
                        time.sleep(idle)
                    if not staged or j % 2 == 0:
                        n_est = v.node.session.counters.estimates
                        t = clock()
                        v.node._process(msg, time.monotonic())
                        dt = clock() - t
                        if v.node.session.counters.estimates == n_est:
                            r['rejected'] += 1
                        else:
                            r['total'][cls].append(dt)
                    elif not _stages_once(v.node, msg, clock, r['stages'][cls],
                                          r['publish_each'][cls], v.timers):
                        r['rejected'] += 1
        return out


def stage_names(mode: str) -> tuple:
    return STAGES + (('covariance',) if mode == 'fused' else ())


def _stats_of(times: dict) -> dict:
    return {k: benchlib.stats_ms(v) for k, v in times.items()}


def measure(variants, feed: Feed, n: int) -> dict:
    """
    Time node._process and its stages on alternate fields, on each clock, per variant.

    The whole of node._process and its stages, on alternate fields (n each, so both see the same
    moments of a machine whose speed drifts), on each clock; in the fused mode apart for the
    fields with a new shape and those between shapes, and the shape's callback.
    """
    out = {v.kernels: {} for v in variants}
    for cname, clock in CLOCKS.items():
        runs = feed.run(variants, 2 * n, clock, staged=True)
        for v in variants:
            r = runs[v.kernels]
            per_class = {
                c: {
                    'total': benchlib.stats_ms(r['total'][c]),
                    'stages': _stats_of(r['stages'][c]),
                    'publish_each': _stats_of(r['publish_each'][c]),
                }
                for c in feed.classes()
            }
            o = out[v.kernels]
            if feed.mode == 'fused':
                for c, figures in per_class.items():
                    o.setdefault(c, {})[cname] = figures
                o.setdefault('tracked_shape_callback', {})[cname] = benchlib.stats_ms(
                    r['shape_callback'])
            else:
                o[cname] = per_class[None]
            o.setdefault('rejected', {})[cname] = r['rejected']
    for v in variants:
        with v.using():
            node = v.node
            res = node.session.on_field(
                serialized.magnetic_field_from_cdr(next(fields(1, benchlib.WallStamps(1))))[0],
                'world', 5, time.monotonic()
            )
            per_msg = {}
            # each message's serialisation alone (markers forced due)
            for _ in range(min(n, 500)):
                node.messages._last_markers_ns = None
                for topic, dt in _each_message(node, res):
                    per_msg.setdefault(topic, []).append(dt)
        out[v.kernels]['serialize_each_wall'] = _stats_of(per_msg)
    return out


def after_idle(variants, feed: Feed, gaps, n: int) -> dict:
    """
    Time the whole handler on n fields per idle gap and clock, per variant.

    The whole handler on n fields with the thread asleep `gap` s before each, per gap and clock
    (markers at the node's marker_rate; the fields' stamps one gap apart); in the fused mode apart
    for the fields with a new shape and those between shapes.
    """
    out = {v.kernels: {} for v in variants}
    for gap in gaps:
        for cname, clock in CLOCKS.items():
            runs = feed.run(variants, n, clock, idle=gap)
            for v in variants:
                r, o = runs[v.kernels], out[v.kernels].setdefault(f'{gap:g}', {})
                if feed.mode == 'fused':
                    for c in feed.classes():
                        o.setdefault(c, {})[cname] = benchlib.stats_ms(r['total'][c])
                    o.setdefault('tracked_shape_callback', {})[cname] = benchlib.stats_ms(
                        r['shape_callback'])
                else:
                    o[cname] = benchlib.stats_ms(r['total'][None])
    return out


def messages_floor_after_idle(variants, gaps, n: int) -> dict:
    """
    Time the floor under the whole handler after idling: its input and messages, no estimate.

    Per gap and clock, n times: the thread asleep `gap` s, then the field's bytes converted and
    every output of one kept estimate serialised and published by the node's own _publish (the
    markers at its marker_rate), as the handler does after its estimate: what the node costs
    after idling when the session, solve and shape cost nothing.
    """
    out = {v.kernels: {} for v in variants}
    msg = next(fields(1, benchlib.WallStamps(1)))
    for v in variants:
        with v.using():
            node = v.node
            res = node.session.last
            if res is None:
                continue
            for gap in gaps:
                for cname, clock in CLOCKS.items():
                    times = []
                    for _ in range(n):
                        time.sleep(gap)
                        t = clock()
                        serialized.magnetic_field_from_cdr(msg)
                        node._publish(res)
                        times.append(clock() - t)
                    out[v.kernels].setdefault(f'{gap:g}', {})[cname] = benchlib.stats_ms(times)
    return out


STAGES = ('input', 'session', 'solve', 'shape', 'messages', 'publish', 'prepare')


def _stages_once(node: EstimatorNode, msg: bytes, clock, stages: dict, per_pub: dict,
                 timers: StageTimers) -> bool:
    """
    One field through the node's stages, called in its order on its own objects, each timed.

    False (nothing timed) when the session gave no estimate for it.
    """
    with timers:
        t0 = clock()
        B, frame, stamp = serialized.magnetic_field_from_cdr(msg)
        frame = frame or 'world'
        t1 = clock()
        res = node.session.on_field(B, frame, stamp, time.monotonic(), node._clock_ns())
        t2 = clock()
    if not isinstance(res, SessionEstimate):
        return False
    hooked = timers.spent
    stages['input'].append(t1 - t0)
    for k, dt in hooked.items():
        if timers.calls[k]:
            stages[k].append(dt)
    stages['session'].append(t2 - t1 - sum(hooked.values()))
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
    return True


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
    cov = getattr(est, 'force_covariance', None)
    if cov is not None:
        t = time.perf_counter()
        for k in range(len(est.contact_forces)):
            bytes(serialize_message(mag.np_to_matrix3(cov[k], 'F_i', 'F_j')))
        out.append(('force covariances (all contacts)', time.perf_counter() - t))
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
    benchlib.add_kernels_argument(ap)
    ap.add_argument('--mode', default='constraints',
                    help="the node's mode: constraints (the default) or fused")
    ap.add_argument('--json', default=None,
                    help='where to write the results (default bench/results/bench_estimate_path'
                         '.json; with --mode fused bench_estimate_path_fused.json)')
    args = ap.parse_args(argv)
    kernels = benchlib.kernels_list(args.kernels)
    if kernels is None:
        print(f'[error] --kernels {args.kernels!r} is not one of compiled, pure, both',
              file=sys.stderr)
        return 2
    if args.mode not in FIELD_PERIOD_MS:
        print(f'[error] --mode {args.mode!r} is not one of {", ".join(FIELD_PERIOD_MS)}',
              file=sys.stderr)
        return 2
    if args.estimates < 10:
        print(f'[error] --estimates {args.estimates}: at least 10', file=sys.stderr)
        return 2
    fused = args.mode == 'fused'
    name = 'bench_estimate_path' + ('_fused' if fused else '')
    run = benchlib.Run(name, argv if argv is not None else sys.argv[1:], script=__file__)
    params = {**api.scenario_node_values(SCENARIO), 'mode': args.mode}
    rclpy.init(args=['bench', '--ros-args'] +
               [a for k, v in params.items() for a in ('-p', f'{k}:={_yaml(v)}')])
    variants = [Variant(k, f'/bench_path_{k}') for k in kernels]
    sink = rclpy.create_node('estimate_sink', namespace='/bench_path')
    outputs = dict(OUTPUTS)
    if fused:
        outputs.update({covariance_topic(k + 1): Float64MultiArray
                        for k in range(len(SCENARIO['contacts']))})
    for v in variants:
        for topic, typ in outputs.items():
            sink.create_subscription(typ, f'{v.namespace}/{topic}', lambda _m: None, RELIABLE)
    shapes = benchlib.NoisyShapes(benchlib.scenario_shape(SCENARIO), SHAPE_NOISE, seed=7) \
        if fused else None
    feed = Feed(args.mode, shapes)
    try:
        deadline = time.time() + 20
        pubs = [p for v in variants for p in
                v.node.pub_contacts + v.node.pub_covariances + [v.node.pub_shape,
                                                                v.node.pub_markers]]
        while any(p.get_subscription_count() == 0 for p in pubs) and time.time() < deadline:
            time.sleep(0.05)
        P = np.array([c['position'] for c in SCENARIO['contacts']])
        for v in variants:
            with v.using():
                FEED['constraints'](
                    v.node.session,
                    geo.np_to_pose_array(P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0),
                                         'prb_base'),
                    time.monotonic(),
                )
                FEED['field_gradient'](
                    v.node.session,
                    mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3))),
                    time.monotonic(),
                )
        warm = feed.run(variants, 200, time.perf_counter)            # warm-up
        for v in variants:
            if warm[v.kernels]['rejected']:
                print(f'[error] {v.kernels}: {warm[v.kernels]["rejected"]} of 200 warm-up fields '
                      f'not estimated ({_counters(v.node)})', file=sys.stderr)
                return 1
        n = args.estimates
        period = FIELD_PERIOD_MS[args.mode]
        marker_rate = variants[0].node.values['marker_rate']
        per = {v.kernels: {'kernels_described': v.described, 'kernels_node': v.in_use,
                           'warm_up_s': v.warm_up_s} for v in variants}
        for k, r in measure(variants, feed, n).items():
            per[k]['markers_at_marker_rate'] = r
        for k, r in after_idle(variants, feed, args.idle_gaps, max(300, n // 10)).items():
            per[k]['after_idle'] = r
        for k, r in messages_floor_after_idle(variants, args.idle_gaps,
                                              max(300, n // 10)).items():
            per[k]['messages_floor_after_idle'] = r
        for v in variants:
            with v.using():
                v.node.set_parameters([Parameter('marker_rate', value=0.0)])
        for k, r in measure(variants, feed, max(500, n // 3)).items():
            per[k]['markers_every_estimate'] = r
        if not fused:
            for v in variants:
                with v.using():
                    per[v.kernels]['tolerances'] = tolerance_study(args.tolerances,
                                                                   max(500, n // 3))
        for v in variants:
            per[v.kernels]['session_counters'] = _counters(v.node)
        primary = kernels[0]
        out = {'mode': args.mode, 'marker_rate_hz': marker_rate, 'field_period_ms': period,
               'solver_tolerance': variants[0].node.values['solver_tolerance'],
               'kernels': primary, 'kernels_compared': kernels, 'by_kernels': per,
               **per[primary]}
        if fused:
            out.update({'shape_every_fields': SHAPE_EVERY, 'shape_noise_m': SHAPE_NOISE,
                        'shape_rate_hz': 1e3 / (period * SHAPE_EVERY)})
        report(out)
        run.write(out, args.json)
    finally:
        sink.destroy_node()
        for v in variants:
            v.node.destroy_node()
        rclpy.shutdown()
    return 0


def _counters(node) -> dict:
    c = node.session.counters
    return {'fields': c.fields, 'estimates': c.estimates, 'by_reason': dict(c.by_reason),
            'accepted': dict(c.accepted)}


def _yaml(v) -> str:
    return json.dumps(v)


def _ms(r: dict | None) -> str:
    return '-' if not r or not r.get('n') else f'{r["median_ms"]:.3f}'


def report(out: dict) -> None:
    fused = out['mode'] == 'fused'
    classes = (NEW, BETWEEN) if fused else (None,)
    label = {NEW: 'fields with a new shape', BETWEEN: 'fields between shapes', None: ''}
    period = out['field_period_ms']
    for kern, p in out['by_kernels'].items():
        print(f'[{kern}] kernels: {p["kernels_described"]} (warm-up {p["warm_up_s"]:.2f} s)')
        for key, title in (('markers_at_marker_rate', f'markers at {out["marker_rate_hz"]:g} Hz'),
                           ('markers_every_estimate', 'markers with every estimate')):
            for c in classes:
                for cname in CLOCKS:
                    r = p[key][c][cname] if fused else p[key][cname]
                    t = r['total']
                    what = f', {label[c]}' if c else ''
                    print(
                        f'[{kern}] one estimate with all its messages, published ({title}, fields '
                        f'{period:g} ms apart{what}), {cname} time: '
                        f'median {_ms(t)} ms, p99 {t["p99_ms"] or float("nan"):.3f} ms '
                        f'({t["n"]} estimates)'
                    )
                    print('  stage medians (ms): ' + ', '.join(
                        f'{k} {_ms(v)}' for k, v in r['stages'].items()))
            if fused:
                s = p[key]['tracked_shape_callback']
                print(f'[{kern}]   the tracked shape\'s callback: ' + ', '.join(
                    f'{c} median {_ms(s[c])} ms' for c in CLOCKS))
        for gap, r in p['after_idle'].items():
            for c in classes:
                rc = r[c] if fused else r
                what = f' ({label[c]})' if c else ''
                print(
                    f'[{kern}] the same, the thread asleep {float(gap) * 1e3:g} ms before each '
                    f'field{what}: ' + ', '.join(
                        f'{cl} median {_ms(rc[cl])} ms, p99 {rc[cl]["p99_ms"] or float("nan"):.3f}'
                        ' ms' for cl in CLOCKS)
                )
        for gap, r in p.get('messages_floor_after_idle', {}).items():
            print(f'[{kern}] the floor after {float(gap) * 1e3:g} ms asleep: the field\'s input '
                  'and every message of one kept estimate, published, no estimate: ' + ', '.join(
                      f'{cl} median {_ms(r[cl])} ms' for cl in CLOCKS))
        for tol, t in p.get('tolerances', {}).items():
            per = t['residual_evaluations_per_estimate']
            on = '' if t['residual_evaluations_counted_on'] == 'these kernels' else \
                f' (counted on the {t["residual_evaluations_counted_on"]} path)'
            print(
                f'[{kern}] solver_tolerance {tol}: '
                f'{"uncounted" if per is None else f"{per:.2f}"} residual evaluations per '
                f'estimate{on}, session CPU median {t["session_cpu"]["median_ms"]:.3f} ms; '
                f'against 1e-13: contact forces within {t["max_force_change_N"]:.2e} N, shape '
                f'within {t["max_shape_change_m"]:.2e} m'
            )
        r = p['markers_at_marker_rate']
        cpu = r[NEW]['cpu'] if fused else r['cpu']
        print('  serialisation alone (median µs, wall): ' + ', '.join(
            f'{k} {v["median_ms"] * 1e3:.1f}' for k, v in r['serialize_each_wall'].items()))
        print('  publish (median µs, cpu): ' + ', '.join(
            f'{k} {v["median_ms"] * 1e3:.1f}' for k, v in cpu['publish_each'].items()))
        rej = {k: v for k, v in r['rejected'].items() if v}
        if rej:
            print(f'[{kern}] fields not estimated (not timed): {rej}; session: '
                  f'{p["session_counters"]}')
    table(out)


def table(out: dict) -> None:
    """Print stage × kernels (× class of field): medians, ms, markers at marker_rate."""
    fused = out['mode'] == 'fused'
    classes = (NEW, BETWEEN) if fused else (None,)
    short = {NEW: 'new shape', BETWEEN: 'between', None: ''}
    cols = [(k, c) for k in out['by_kernels'] for c in classes]
    heads = [f'{k} {short[c]}'.strip() for k, c in cols]
    rows = []

    def cell(k, c, path):
        r = out['by_kernels'][k]
        for key in path(c):
            r = r.get(key) if isinstance(r, dict) else None
        return _ms(r)

    def at(c, *keys):
        return ('markers_at_marker_rate',) + ((c,) if c else ()) + keys

    rows.append(('whole handler, cpu', lambda c: at(c, 'cpu', 'total')))
    rows.append(('whole handler, wall', lambda c: at(c, 'wall', 'total')))
    for gap in next(iter(out['by_kernels'].values()))['after_idle']:
        rows.append((f'after {float(gap) * 1e3:g} ms idle, cpu',
                     lambda c, g=gap: ('after_idle', g) + ((c,) if c else ()) + ('cpu',)))
        rows.append((f'after {float(gap) * 1e3:g} ms idle, wall',
                     lambda c, g=gap: ('after_idle', g) + ((c,) if c else ()) + ('wall',)))
        rows.append((f'messages floor after {float(gap) * 1e3:g} ms idle, cpu',
                     lambda c, g=gap: ('messages_floor_after_idle', g, 'cpu')))
    for s in stage_names(out['mode']):
        rows.append((f'  {s}, cpu', lambda c, s=s: at(c, 'cpu', 'stages', s)))
    if fused:
        rows.append(('tracked shape callback, cpu',
                     lambda c: ('markers_at_marker_rate', 'tracked_shape_callback', 'cpu')))
    rows.append(('markers every estimate, cpu',
                 lambda c: ('markers_every_estimate',) + ((c,) if c else ()) + ('cpu', 'total')))
    width = max(len(r[0]) for r in rows) + 2
    colw = max(12, *(len(h) + 2 for h in heads))
    print(f'stage medians, ms ({out["mode"]} mode, markers at {out["marker_rate_hz"]:g} Hz; '
          'stages on alternate fields):')
    print(' ' * width + ''.join(h.rjust(colw) for h in heads))
    for title, path in rows:
        print(title.ljust(width) + ''.join(cell(k, c, path).rjust(colw) for k, c in cols))
    for (mode, c), target in TARGETS_MS.items():
        if mode != out['mode']:
            continue
        for gap in next(iter(out['by_kernels'].values()))['after_idle']:
            if abs(float(gap) - 0.009) > 1e-9:
                continue
            got = ', '.join(
                f'{k} {cell(k, c, lambda c: ("after_idle", gap) + ((c,) if c else ()) + ("cpu",))}'
                for k in out['by_kernels'])
            print(f'target{" (" + short[c] + ")" if c else ""}: ≤ {target:g} ms median after '
                  f'9 ms idle; cpu medians: {got}')


if __name__ == '__main__':
    sys.exit(main())
