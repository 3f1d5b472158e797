"""
The estimator session (prb_estimator.core.estimation.session) driven directly, without ROS.

Frame conversion, rejection rules with reason codes, staleness, modes (and a plugged-in one),
reconfiguration; and the one-session claim: the same messages fed as the node feeds them and
replayed from a bag give identical estimate messages.
"""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path as Path_
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import geometry as geo, magnetic as mag, time as tm
from msg_adapters.estimate import FEED, estimate_messages
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.replay import load_values, replay
from prb_estimator.ros.bag.writer import BagWriter
from prb_estimator.cli import api
from prb_estimator.core.estimation.frames import BasePose
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.screw import quaternion_to_rotation
from prb_estimator.core.estimation.modes import MODES, EstimationMode, register_mode
from prb_estimator.core.estimation.rejections import Reason, Rejection
from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate
from prb_estimator.core.estimation.settings import settings_from_values

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
P_FIX = np.array([c['position'] for c in SCENARIO['contacts']])
EYE2 = np.stack([np.eye(3)] * 2)
B0, G0 = np.array(SCENARIO['field']), np.reshape(SCENARIO['field_gradient'], (3, 3))
Q_BASE = np.array([0.1, -0.2, 0.3, 0.9])            # a tilted, shifted base pose
POSE7 = [0.01, -0.02, 0.03, *(Q_BASE / np.linalg.norm(Q_BASE))]


def values(**over):
    return load_values(None, {**api.scenario_node_values(SCENARIO), **over})


def session(**over) -> EstimatorSession:
    return EstimatorSession(settings_from_values(values(**over)))


def estimate(ses, B=B0, frame='prb_base', stamp=1, received=0.0):
    res = ses.on_field(B, frame, stamp, received)
    assert isinstance(res, SessionEstimate), res
    return res.estimate


def test_constraints_mode_is_the_paper_estimate():
    """
    Check the session's estimate against the direct solve.

    The session's estimate equals the scenario's direct FixtureForceEstimator solve (prb_base),
    at the session's solver options.
    """
    ses = session()
    assert ses.on_constraints(P_FIX, EYE2, 'prb_base', 0, 0.0) is None
    assert ses.on_gradient(G0.ravel(), 0, 0.0) is None
    est, kw = api.scenario_estimator(SCENARIO)
    est = FixtureForceEstimator(est.config, ses.settings.options)
    ref = est.estimate(**kw)
    e = estimate(ses)
    np.testing.assert_allclose(e.contact_forces, ref.contact_forces, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e.shape_points, ref.shape_points, rtol=0, atol=1e-12)


def test_world_inputs_are_converted_with_the_base_pose():
    """
    Check that world-frame inputs with a tilted base give the prb_base estimate.

    Constraints, field and gradient given in world with a tilted base give the estimate of the
    same inputs given in prb_base (x_w = R x_b + p, G_w = R G_b Rᵀ); the gradient takes the frame
    of the field it is used with.
    """
    base = BasePose.from_pose7(POSE7)
    R, p = base.rotation, base.position
    np.testing.assert_allclose(R, quaternion_to_rotation(np.asarray(POSE7[3:])), atol=1e-15)
    ref = session(base_pose=POSE7)
    ref.on_constraints(P_FIX, EYE2, 'prb_base')
    ref.on_gradient(G0)
    e_ref = estimate(ref)
    ses = session(base_pose=POSE7)
    ses.on_constraints(P_FIX @ R.T + p, R @ EYE2, 'world')
    ses.on_gradient(R @ G0 @ R.T)
    e = estimate(ses, R @ B0, 'world')
    np.testing.assert_allclose(
        e.contact_forces,
        e_ref.contact_forces,
        rtol=0,
        atol=1e-9 * np.abs(e_ref.contact_forces).max(),
    )
    np.testing.assert_allclose(e.tip_position, e_ref.tip_position, rtol=0, atol=1e-12)


def test_each_field_uses_the_gradient_and_frame_it_comes_with():
    """
    Check that the gradient in prb_base is kept between fields (one gradient message serves many).

    A new gradient, or a field in the other frame, is used from the next field on, as by a fresh
    session.
    """
    base = BasePose.from_pose7(POSE7)
    R = base.rotation
    G1 = G0 + np.array([[0.02, 0.0, -0.01], [0.0, -0.03, 0.0], [-0.01, 0.0, 0.01]])

    def fresh(G, B, frame):
        ses = session(base_pose=POSE7)
        ses.on_constraints(P_FIX, EYE2, 'prb_base')
        ses.on_gradient(G)
        return estimate(ses, B, frame)
    ses = session(base_pose=POSE7)
    ses.on_constraints(P_FIX, EYE2, 'prb_base')
    ses.on_gradient(R @ G0 @ R.T)
    steps = [
        (R @ G0 @ R.T, R @ B0, 'world'),
        (R @ G1 @ R.T, R @ B0, 'world'),
        (None, B0, 'prb_base'),
    ]
    for G, B, frame in steps:
        if G is not None and G is not steps[0][0]:
            ses.on_gradient(G)
        got = estimate(ses, B, frame)
        ref = fresh(R @ G1 @ R.T if G is None else G, B, frame)
        # warm-started against a cold solve: both to the solver's tolerance (2e-8 N apart here)
        np.testing.assert_allclose(got.contact_forces, ref.contact_forces, rtol=0, atol=5e-8)
    change = (
        fresh(R @ G0 @ R.T, R @ B0, 'world').contact_forces
        - fresh(R @ G1 @ R.T, R @ B0, 'world').contact_forces
    )
    assert np.abs(change).max() > 2e-3                   # the new gradient matters (4.7e-3 N)


def test_rejections_carry_reason_and_follow_the_rules():
    ses = session()
    r = ses.on_field(B0, 'prb_base', 5, 0.0)
    assert (
        isinstance(r, Rejection)
        and r.reason is Reason.WAITING
        and 'constraints' in r.text
        and r.stamp_ns == 5
    )
    ses.on_constraints(P_FIX, EYE2, 'prb_base')
    ses.on_gradient(G0)
    good = estimate(ses)
    assert ses.problem is None
    # bad field values and frames: rejected, with a one-line reason
    for B, frame, why in (
        (np.array([np.nan, 0, 0]), 'prb_base', 'NaN'),
        (B0, 'camera', "unknown frame 'camera'"),
        (np.zeros(2), 'prb_base', 'NaN'),
    ):
        r = ses.on_field(B, frame, 7)
        assert r.reason is Reason.BAD_FIELD and why in r.text and '\n' not in r.text
        assert ses.problem is r
    # a rejected gradient keeps the previous one
    assert ses.on_gradient([1.0] * 8).reason is Reason.BAD_GRADIENT
    assert ses.on_gradient([np.inf] * 9).code == 'bad_gradient'
    np.testing.assert_array_equal(estimate(ses).contact_forces, good.contact_forces)
    # constraints: wrong count, unreachable, unknown frame, NaN → rejected and cleared
    for P, R, frame, why in ((P_FIX[:1], EYE2[:1], 'prb_base', 'contact_arc_lengths has 2'),
                             (P_FIX * 3, EYE2, 'prb_base', 'unreachable'),
                             (P_FIX, EYE2, 'map', 'unknown frame'),
                             (P_FIX * np.nan, EYE2, 'prb_base', 'NaN')):
        r = ses.on_constraints(P, R, frame, 3)
        assert r.reason is Reason.BAD_CONSTRAINTS and why in r.text, r.text
        assert ses.on_field(B0, 'prb_base', 8).reason is Reason.WAITING
        ses.on_constraints(P_FIX, EYE2, 'prb_base')
    # an empty constraints array: no fixture in place, a free manipulator of the whole length
    ses.on_constraints(np.zeros((0, 3)), np.zeros((0, 3, 3)), 'prb_base')
    free = estimate(ses)
    assert (
        free.contact_forces.shape == (0, 3)
        and np.linalg.norm(free.tip_position - good.tip_position) > 1e-3
    )
    c = ses.counters
    assert (
        c.rejected_inputs == 1 + 3 + 2 + 4 * 2
        and c.by_reason['bad_constraints'] == 4
        and c.estimates == 3
    )


def test_not_converged_is_a_rejection_with_the_estimate():
    ses = session(solver_max_iterations=1, solver_tolerance=1e-14)
    ses.on_constraints(P_FIX, EYE2, 'prb_base')
    r = ses.on_field(B0 * 5, 'prb_base', 1)
    assert r.reason is Reason.NOT_CONVERGED and r.estimate is not None and not r.estimate.converged
    assert ses.counters.not_converged == 1 and ses.counters.rejected_inputs == 0


def test_tracked_shape_mode_needs_a_fresh_shape():
    truth = api.scenario_estimator(SCENARIO)
    ref = truth[0].estimate(**truth[1])
    ses = session(mode='tracked_shape', tracked_shape_timeout=0.5)
    assert ses.on_field(B0, 'prb_base', 1, 0.0).reason is Reason.WAITING
    assert (
        ses.on_tracked_shape(np.full((25, 3), np.nan), 'prb_base').reason
        is Reason.BAD_TRACKED_SHAPE
    )
    assert (
        ses.on_tracked_shape(ref.shape_points[:3], 'prb_base').reason is Reason.BAD_TRACKED_SHAPE
    )
    ses.on_tracked_shape(ref.shape_points, 'prb_base', 1, received=10.0)
    ses.on_gradient(G0)
    assert ses.on_field(B0, 'prb_base', 2, received=10.6).reason is Reason.STALE_TRACKED_SHAPE
    e = estimate(ses, received=10.4)
    np.testing.assert_allclose(
        e.contact_forces, ref.contact_forces, atol=2e-3 * np.abs(ref.contact_forces).max()
    )
    assert set(ses.ages(11.0)) == {'field', 'field_gradient', 'constraints', 'tracker/shape'}


def test_fused_mode_drops_a_stale_shape_and_needs_one_input():
    """
    Fused: waiting with neither constraints nor a shape.

    A stale shape is forgotten (estimate from the fixtures alone, as with no shape at all), not a
    rejection; covariances come out.
    """
    truth = api.scenario_estimator(SCENARIO)
    ref = truth[0].estimate(**truth[1])
    ses = session(mode='fused', tracked_shape_timeout=0.5)
    assert ses.on_field(B0, 'prb_base', 1, 0.0).reason is Reason.WAITING
    ses.on_gradient(G0)
    ses.on_constraints(P_FIX, EYE2, 'prb_base', 0, 0.0)
    no_shape = estimate(ses, received=0.1)
    ses.on_tracked_shape(ref.shape_points, 'prb_base', 1, received=10.0)
    with_shape = estimate(ses, received=10.4)
    assert with_shape.force_covariance.shape == (2, 3, 3)
    stale = estimate(ses, received=10.6)
    assert ses.tracked is None
    np.testing.assert_allclose(stale.contact_forces, no_shape.contact_forces, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match='shape_sigma'):
        settings_from_values({**values(mode='fused'), 'shape_sigma': 0.0})


def test_reconfiguration_applies_between_estimates():
    ses = session()
    ses.on_constraints(P_FIX, EYE2, 'prb_base')
    ses.on_gradient(G0)
    e1 = estimate(ses)
    stiffer = values(youngs_modulus=2 * SCENARIO['youngs_modulus'])
    ses.reconfigure(settings_from_values(stiffer))
    # not before the next field
    assert ses.config.rod.youngs_modulus == SCENARIO['youngs_modulus']
    e2 = estimate(ses)
    fresh = EstimatorSession(settings_from_values(stiffer))
    fresh.on_constraints(P_FIX, EYE2, 'prb_base')
    fresh.on_gradient(G0)
    np.testing.assert_allclose(
        e2.contact_forces, estimate(fresh).contact_forces, rtol=1e-9, atol=1e-12
    )
    assert np.linalg.norm(e2.contact_forces - e1.contact_forces) > 0.1 * np.linalg.norm(
        e1.contact_forces
    )
    # contacts moved so that the held constraints no longer fit: rejected, then waiting
    ses.reconfigure(settings_from_values(values(contact_arc_lengths=[0.02, 0.04])))
    r = ses.on_field(B0, 'prb_base', 3)
    assert r.reason is Reason.WAITING
    assert ses.counters.by_reason['constraints_do_not_fit_model'] == 1


def test_a_mode_plugs_in():
    """
    Check that a new mode is a strategy registered by name.

    The session runs it with its frames and rules.
    """
    class Echo(EstimationMode):
        name = 'echo_test'

        def waiting_for(self, inputs):
            return None if inputs.constraints is not None else 'waiting for constraints'

        def estimate(self, inputs, field, gradient):
            est = MODES['constraints'](self.settings).estimate(inputs, field, gradient)
            est.message = f'echo {field.tolist()}'
            return est
    register_mode(Echo)
    try:
        ses = EstimatorSession(
            dataclasses.replace(settings_from_values(values(base_pose=POSE7)), mode='echo_test')
        )
        assert ses.on_field(B0, 'prb_base', 1).reason is Reason.WAITING
        ses.on_constraints(P_FIX, EYE2, 'prb_base')
        R = BasePose.from_pose7(POSE7).rotation
        e = estimate(ses, R @ B0, 'world')
        assert e.message == f'echo {(R.T @ (R @ B0)).tolist()}'
    finally:
        del MODES['echo_test']
    with pytest.raises(ValueError, match='mode must be one of'):
        dataclasses.replace(settings_from_values(values()), mode='echo_test')


def test_fed_live_and_replayed_from_a_bag_give_identical_messages(tmp_path):
    """
    Check that the node's path and `prb bag replay` give equal messages.

    The node's path (each message through FEED into one session, receipt time = arrival) and
    `prb bag replay` of a bag holding those messages produce equal messages: one session, no copy.
    Includes a gradient change, a rejected gradient and re-sent constraints between fields.
    """
    v = values()
    stamp0 = 1_700_000_000_000_000_000
    con = geo.np_to_pose_array(P_FIX, EYE2, tm.ns_to_stamp(stamp0), 'prb_base')
    msgs = [('constraints', con), ('field_gradient', mag.np_to_gradient(G0))]
    for k in range(8):
        if k == 3:
            msgs.append(('field_gradient', mag.np_to_gradient(1.5 * G0)))
        if k == 5:
            bad = mag.np_to_gradient(G0)
            bad.data = bad.data[:7]
            msgs += [('field_gradient', bad), ('constraints', con)]
        B = B0 * (1 + 0.05 * k) + [0, 0, 5e-4 * np.sin(k)]
        msgs.append(
            ('field', mag.np_to_field(B, tm.ns_to_stamp(stamp0 + k * 10_000_000), 'world'))
        )
    # live: the node's callbacks
    ses = EstimatorSession(settings_from_values(v))
    live, rejections = [], []
    for i, (kind, m) in enumerate(msgs):
        res = FEED[kind](ses, m, stamp0 * 1e-9 + i * 1e-3)
        if isinstance(res, SessionEstimate):
            live += [
                (t, serialize_message(x))
                for t, x in estimate_messages(res, v['marker_force_scale'], False)
            ]
        elif res is not None:
            rejections.append(res.code)
    assert rejections == ['bad_gradient']
    # offline: the same messages in a bag
    w = BagWriter(tmp_path / 'in')
    types = {
        'field': 'sensor_msgs/msg/MagneticField',
        'field_gradient': 'std_msgs/msg/Float64MultiArray',
        'constraints': 'geometry_msgs/msg/PoseArray',
    }
    for t, ty in types.items():
        w.add_topic(f'/{t}', ty)
    for i, (kind, m) in enumerate(msgs):
        w.write(f'/{kind}', serialize_message(m), stamp0 + i * 1_000_000)
    w.close()
    stats = replay(tmp_path / 'in', tmp_path / 'out', v)
    assert stats.estimates == 8 and stats.rejected == 1
    est_topics = {
        '/prb/contact_1/wrench',
        '/prb/contact_2/wrench',
        '/prb/tip_wrench',
        '/prb/tip_pose',
        '/prb/shape',
    }
    with BagReader(tmp_path / 'out') as r:
        offline = [(t.lstrip('/'), data) for t, _ty, _log, data in r.raw(sorted(est_topics))]
    assert len(offline) == len(live) == 8 * 5
    # compare the messages (CDR padding bytes are not defined), every field exactly, per topic in
    # order
    types = {'prb/shape': Path_, 'prb/tip_pose': PoseStamped}

    def decoded(seq, topic):
        out = [
            deserialize_message(d, types.get(topic, WrenchStamped)) for t, d in seq if t == topic
        ]
        return sorted(out, key=lambda m: tm.stamp_to_ns(m.header.stamp))
    for topic in est_topics:
        a, b = decoded(live, topic.lstrip('/')), decoded(offline, topic.lstrip('/'))
        assert len(a) == 8 and a == b, topic
