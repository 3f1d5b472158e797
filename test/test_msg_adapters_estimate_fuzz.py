"""
Fuzz campaign over the estimator's inputs, through the same feeds as estimator_node.

Hypothesis draws messages of each input topic within and beyond the plausibility limits (finite,
huge, non-finite and tiny values, wrong frames, odd stamps, wrong counts, truncated or random
bytes) and feeds them to an EstimatorSession the way the node does (serialized where the node
subscribes raw).  After each drawn input a good field is fed.  Properties:

- nothing non-finite is ever estimated, the tip wrench stays within what the field and gradient
  limits allow, and the shape stays within the tube's reach of the clamp;
- every input gets an answer (an estimate, a rejection with a one-line reason, or nothing for
  an accepted non-field input), never an exception;
- the session keeps answering: the good field after a drawn input is estimated unless the
  drawn input replaced a standing input (fixtures, gradient, shape) with one the session
  accepted.

The profile ``ci`` draws a fixed few hundred inputs per topic; ``HYPOTHESIS_PROFILE=explore``
draws fresh ones, a few thousand per topic.  ``PRB_FUZZ_REPORT=FILE`` writes the counts.
"""
import json
import math
import os
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from hypothesis import HealthCheck, given, settings, strategies as st
from nav_msgs.msg import Path as PathMsg
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from msg_adapters.estimate import (FEED, feed_field_cdr, feed_tracked_shape_cdr)
from prb_estimator.cli import api
from prb_estimator.core.estimation.rejections import Rejection
from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate
from prb_estimator.core.estimation.settings import settings_from_values
from prb_estimator.ros.bag.replay import load_values

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
L = SCENARIO['length']
NOW_S = 1_800_000_000
NOW = NOW_S * 10**9
EXPLORE = os.environ.get('HYPOTHESIS_PROFILE') == 'explore'
FUZZ = settings(max_examples=3000 if EXPLORE else 150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
COUNTS: dict = {}

# floats from ordinary through huge to non-finite
ANY_FLOAT = st.one_of(st.floats(-0.05, 0.05), st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([0.0, -0.0, 1e300, -1e300, 5e-324, float('nan'),
                                       float('inf'), 1e9, 0.2, 100.0]))
FRAMES = st.sampled_from(['', 'world', 'prb_base'] * 3 + ['camera', 'wörld', ' ' * 3, 'x' * 300])
STAMPS = st.one_of(st.tuples(st.integers(NOW_S - 5, NOW_S), st.integers(0, 999_999_999)),
                   st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 999_999_999)),
                   st.sampled_from([(NOW_S - 10**8, 0), (NOW_S + 10**6, 0), (0, 0)]))


def values(mode):
    return load_values(None, {**api.scenario_node_values(SCENARIO), 'mode': mode})


def stamp(sec_nsec) -> Time:
    return Time(sec=sec_nsec[0], nanosec=sec_nsec[1])


def field_msg(B, frame='prb_base', st_=(NOW_S, 0)) -> MagneticField:
    m = MagneticField()
    m.header.frame_id, m.header.stamp = frame, stamp(st_)
    m.magnetic_field.x, m.magnetic_field.y, m.magnetic_field.z = (float(v) for v in B)
    return m


def poses(points) -> list:
    out = []
    for p in points:
        ps = PoseStamped()
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in p)
        ps.pose.orientation.w = 1.0
        out.append(ps)
    return out


def reference():
    est, kw = api.scenario_estimator(SCENARIO)
    return est.estimate(**kw).shape_points


SHAPE = reference()


def restore_constraints(ses):
    pa = PoseArray()
    pa.header.frame_id = 'prb_base'
    for c in SCENARIO['contacts']:
        p = Pose()
        p.position.x, p.position.y, p.position.z = (float(v) for v in c['position'])
        p.orientation.w = 1.0
        pa.poses.append(p)
    assert FEED['constraints'](ses, pa, 0.0) is None


def restore_gradient(ses):
    assert FEED['field_gradient'](ses, Float64MultiArray(
        data=[float(v) for v in np.ravel(SCENARIO['field_gradient'])]), 0.0) is None


def restore_shape(ses):
    path = PathMsg()
    path.header.frame_id, path.header.stamp = 'prb_base', stamp((NOW_S, 0))
    path.poses = poses(SHAPE)
    assert FEED['tracker/shape'](ses, path, 0.0, NOW) is None


def ready(mode) -> EstimatorSession:
    """Return a session with the scenario's fixtures, gradient and (fused) tracked shape."""
    ses = EstimatorSession(settings_from_values(values(mode)))
    restore_constraints(ses)
    restore_gradient(ses)
    if mode == 'fused':
        restore_shape(ses)
    return ses


SESSIONS = {}


def session(mode) -> EstimatorSession:
    if mode not in SESSIONS:
        SESSIONS[mode] = ready(mode)
    return SESSIONS[mode]


def check(result, topic):
    """Assert an answer is plausible; count it."""
    c = COUNTS.setdefault(topic, {'tried': 0, 'estimated': 0, 'rejected': 0, 'accepted': 0,
                                  'worst_tip_force_N': 0.0, 'worst_reach_over_L': 0.0})
    c['tried'] += 1
    if isinstance(result, Rejection):
        c['rejected'] += 1
        why = c.setdefault('reasons', {})
        why[result.reason.name] = why.get(result.reason.name, 0) + 1
        assert result.text and '\n' not in result.text, result
        return
    if result is None:
        c['accepted'] += 1
        return
    assert isinstance(result, SessionEstimate), result
    c['estimated'] += 1
    e = result.estimate
    for name in ('contact_forces', 'tip_force', 'tip_moment', 'shape_points', 'joint_positions'):
        v = np.asarray(getattr(e, name), dtype=float)
        assert np.all(np.isfinite(v)), (name, v)
    tip = float(np.linalg.norm(e.tip_force))
    assert tip <= LIMITS['tip_force'], tip
    reach = float(np.max(np.linalg.norm(np.asarray(e.shape_points), axis=1))) / L
    assert reach <= 1.0 + 1e-6, reach
    c['worst_tip_force_N'] = max(c['worst_tip_force_N'], tip)
    c['worst_reach_over_L'] = max(c['worst_reach_over_L'], reach)


def ses_limits():
    v = values('constraints')
    m = abs(float(v['dipole_moment']))
    g = float(np.linalg.norm(v['gravity']))
    # |F| = |G m| <= sigma_max(G) |m| (the gradient limit), plus the magnet's weight
    return {'tip_force': v['max_gradient'] * m + v['magnet_mass'] * g + 1e-9}


LIMITS = ses_limits()


def good_field(ses):
    return FEED['field'](ses, field_msg(SCENARIO['field']), 0.0, NOW)


def after(ses, result, topic, restore=None):
    """
    Check the answer to a drawn input, then that good input is estimated again.

    A field is followed by the good field at once. A standing input (fixtures, gradient, shape)
    that the session took or refused may leave it without a usable one: the good field then
    gets an answer (an estimate or a rejection), and after the good standing input is fed
    again (`restore`) the good field is estimated.
    """
    check(result, topic)
    follow = good_field(ses)
    check(follow, 'good field after ' + topic)
    if restore is not None:
        restore(ses)
        follow = good_field(ses)
    assert isinstance(follow, SessionEstimate), follow


PLAUSIBLE_FIELD = st.tuples(*[st.floats(-0.12, 0.12)] * 3)


@pytest.mark.parametrize('mode', ['constraints', 'fused'])
@FUZZ
@given(B=st.one_of(PLAUSIBLE_FIELD, st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT)),
       frame=FRAMES, st_=STAMPS, raw=st.booleans())
def test_fields(mode, B, frame, st_, raw):
    ses = session(mode)
    msg = field_msg(B, frame, st_)
    res = feed_field_cdr(ses, serialize_message(msg), 0.0, NOW) if raw else \
        FEED['field'](ses, msg, 0.0, NOW)
    after(ses, res, 'field')


@FUZZ
@given(data=st.binary(max_size=200))
def test_field_bytes(data):
    ses = session('constraints')
    after(ses, feed_field_cdr(ses, data, 0.0, NOW), 'field bytes')


@FUZZ
@given(values_=st.one_of(st.lists(ANY_FLOAT, max_size=12),
                         st.lists(st.floats(-4.0, 4.0), min_size=9, max_size=9)),
       offset=st.sampled_from([0, 0, 0, 1, 3]))
def test_gradients(values_, offset):
    ses = ready('constraints')
    msg = Float64MultiArray(data=[float(v) for v in values_])
    msg.layout.data_offset = offset
    res = FEED['field_gradient'](ses, msg, 0.0, NOW)
    after(ses, res, 'field_gradient', restore=restore_gradient)


@FUZZ
@given(points=st.one_of(
    st.lists(st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), max_size=4),
    st.tuples(st.floats(-0.002, 0.002), st.floats(-0.002, 0.002)).map(
        lambda d: [np.add(c['position'], [0.0, d[0], d[1]]) for c in SCENARIO['contacts']])),
       quats=st.lists(st.tuples(ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT), max_size=4),
       frame=FRAMES)
def test_constraints(points, quats, frame):
    ses = ready('constraints')
    pa = PoseArray()
    pa.header.frame_id = frame
    for k, p in enumerate(points):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        q = quats[k] if k < len(quats) else (0.0, 0.0, 0.0, 1.0)
        (pose.orientation.x, pose.orientation.y, pose.orientation.z,
         pose.orientation.w) = (float(v) for v in q)
        pa.poses.append(pose)
    res = FEED['constraints'](ses, pa, 0.0, NOW)
    after(ses, res, 'constraints', restore=restore_constraints)


def shapes():
    """Tracked shapes: the true one perturbed, scaled, shifted, reversed, shuffled or random."""
    noise = st.one_of(st.floats(0.0, 0.0005), st.floats(0.0, 0.01))
    kind = st.sampled_from(['noisy', 'scaled', 'shifted', 'reversed', 'shuffled', 'random',
                            'short', 'nonfinite'])
    return st.tuples(kind, noise, st.floats(-1.0, 10.0), st.integers(0, 2**32 - 1))


def make_shape(kind, noise, factor, seed):
    rng = np.random.default_rng(seed)
    P = SHAPE + rng.normal(0.0, noise, SHAPE.shape)
    if kind == 'scaled':
        P = P * factor
    elif kind == 'shifted':
        P = P + factor * 0.01 * rng.normal(size=3)
    elif kind == 'reversed':
        P = P[::-1]
    elif kind == 'shuffled':
        P = P[rng.permutation(len(P))]
    elif kind == 'random':
        P = rng.normal(0.0, abs(factor) * 0.05 + 1e-9, (int(rng.integers(0, 80)), 3))
    elif kind == 'short':
        P = P[:int(rng.integers(0, 5))]
    elif kind == 'nonfinite':
        P = P.copy()
        P[int(rng.integers(len(P))), int(rng.integers(3))] = rng.choice([np.nan, np.inf, 1e300])
    return P


@FUZZ
@given(shape=shapes(), frame=FRAMES, st_=STAMPS, raw=st.booleans())
def test_tracked_shapes(shape, frame, st_, raw):
    ses = ready('fused')
    path = PathMsg()
    path.header.frame_id, path.header.stamp = frame, stamp(st_)
    path.poses = poses(make_shape(*shape))
    res = feed_tracked_shape_cdr(ses, serialize_message(path), 0.0, NOW) if raw else \
        FEED['tracker/shape'](ses, path, 0.0, NOW)
    after(ses, res, 'tracker/shape', restore=restore_shape)


@FUZZ
@given(data=st.binary(max_size=400))
def test_tracked_shape_bytes(data):
    ses = session('fused')
    after(ses, feed_tracked_shape_cdr(ses, data, 0.0, NOW), 'tracker/shape bytes')


def test_zz_report_counts():
    """Write the campaign's counts where PRB_FUZZ_REPORT says (after the campaign above)."""
    out = os.environ.get('PRB_FUZZ_REPORT')
    assert all(c['tried'] > 0 for c in COUNTS.values()) or not COUNTS
    if out:
        Path(out).write_text(json.dumps(COUNTS, indent=2, sort_keys=True))
    assert all(math.isfinite(c['worst_tip_force_N']) for c in COUNTS.values())
