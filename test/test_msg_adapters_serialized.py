"""
The lean estimate path.

Serialized message templates, the kept spline operators, the vectorised quaternions and frames give
exactly what the plain constructions give.
"""
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import geometry as geo, serialized
from prb_estimator.core.model import shape
from prb_estimator.core.screw import quaternion_to_rotation, rotation_to_quaternion

RNG = np.random.default_rng(18)


def _pose_values(pose):
    p, q = pose.position, pose.orientation
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def test_path_template_fills_every_pose_and_stamp():
    t = serialized.path_template('prb_base', 25)
    msg, v, stamp = t.check(RNG)
    assert msg.header.frame_id == 'prb_base' and msg.header.stamp == stamp and len(msg.poses) == 25
    for k, ps in enumerate(msg.poses):
        assert ps.header.stamp == stamp and ps.header.frame_id == 'prb_base'
        assert _pose_values(ps.pose) == v[7 * k:7 * k + 7].tolist()


def test_templates_deserialize_to_the_messages_the_constructors_build():
    # (padding bytes between fields are not compared: serializers leave them unspecified)
    stamp = Time(sec=1_700_000_123, nanosec=456_789)
    P = RNG.normal(size=(25, 3))
    R = quaternion_to_rotation(RNG.normal(size=(25, 4)))
    vals = np.hstack([P, rotation_to_quaternion(R)]).ravel()
    ref = geo.np_to_path(P, R, stamp, 'prb_base')
    assert (
        deserialize_message(serialized.path_template('prb_base', 25).fill(stamp, vals), Path)
        == ref
    )
    F, M = RNG.normal(size=3), RNG.normal(size=3)
    assert deserialize_message(
        serialized.wrench_stamped_template('prb_base').fill(stamp, np.r_[F, M]), WrenchStamped
    ) == geo.wrench_stamped(F, M, stamp, 'prb_base')
    assert deserialize_message(
        serialized.pose_stamped_template('world').fill(stamp, vals[:7]), PoseStamped
    ) == geo.pose_stamped(P[0], R[0], stamp, 'world')


def _chain_points(theta, links):
    R, p, pts = np.eye(3), np.zeros(3), [np.zeros(3)]
    for a, ln in zip(np.r_[0.0, theta], links):
        c, s = np.cos(a), np.sin(a)
        R = (
            R
            @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        )
        p = p + ln * R[:, 0]
        pts.append(p)
    return np.array(pts)


def test_kept_spline_operators_reproduce_the_direct_fit():
    pts = _chain_points(RNG.uniform(-0.3, 0.3, 12), np.full(13, 0.082 / 13))
    shape._KEPT.clear()
    direct = shape.resample_curve(pts, 25)                  # first sighting: scipy fit
    shape.resample_curve(pts, 25)                           # second: operators built
    assert shape._KEPT[(len(pts), 25, 8)][1] is not None
    other = pts @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]).T   # same knots, other points
    kept = shape.resample_curve(pts, 25), shape.resample_curve(other, 25)
    np.testing.assert_allclose(kept[0][0], direct[0], atol=1e-15)
    np.testing.assert_allclose(kept[0][1], direct[1], atol=1e-13)
    shape._KEPT.clear()
    np.testing.assert_allclose(kept[1][0], shape.resample_curve(other, 25)[0], atol=1e-15)


def test_chain_shape_is_shape_poses_on_kept_operators():
    links = np.array([0.01, 0.02, 0.03, 0.015, 0.007])
    knots = np.r_[0.0, np.cumsum(links)]
    tilted = quaternion_to_rotation(np.array([0.1, -0.2, 0.3, 0.9]))
    cs = shape.ChainShape(knots, 31, tilted)
    for _ in range(5):
        pts = _chain_points(RNG.uniform(-0.6, 0.6, 4), links) @ tilted.T
        shape._KEPT_CHAIN.clear()
        P, R = shape.shape_poses(pts, 31, tilted)              # the direct scipy fit
        Pc, Rc = cs(pts)
        np.testing.assert_allclose(Pc, P, atol=1e-15)
        np.testing.assert_allclose(Rc, R, atol=1e-12)
    with pytest.raises(ValueError, match='increase strictly'):
        shape.ChainShape([0.0, 0.01, 0.01])


def test_shape_samples_the_chain_at_equal_steps_of_its_own_arc_length():
    # collinear joints with unequal links: the spline in its chord parameter is the line itself,
    # so the samples are exactly L/(n-1) apart and the tangents are the line's direction
    links = np.array([0.01, 0.025, 0.005, 0.03, 0.012])
    L = links.sum()
    d = np.array([2.0, -1.0, 2.0]) / 3.0
    P, R = shape.shape_poses(np.r_[0.0, np.cumsum(links)][:, None] * d, 25)
    np.testing.assert_allclose(P, np.linspace(0.0, L, 25)[:, None] * d, atol=1e-15)
    np.testing.assert_allclose(R[:, :, 0], np.tile(d, (25, 1)), atol=1e-12)
    # a bent chain of 6 equal links, 25 samples: every 4th sample is at a joint's arc length and
    # is that joint (the spline interpolates); the ends are the base and the tip
    links = np.full(6, 0.082 / 6)
    pts = _chain_points(np.array([0.3, -0.2, 0.4, 0.1, -0.5]), links)
    P, R = shape.shape_poses(pts, 25)
    np.testing.assert_allclose(P[::4], pts, atol=1e-15)
    np.testing.assert_allclose(
        np.einsum('nij,nik->njk', R, R), np.tile(np.eye(3), (25, 1, 1)), atol=1e-12
    )
    # a repeated point is dropped, not a zero-length span
    np.testing.assert_allclose(
        shape.shape_poses(np.insert(pts, 3, pts[3], axis=0), 25)[0], P, atol=1e-15
    )


def test_magnetic_field_read_from_its_bytes_as_deserialize_reads_it():
    from msg_adapters import magnetic as mag, time as tm
    from sensor_msgs.msg import MagneticField
    for frame in ('', 'w', 'world', 'abcdefgh', 'coil_frame_with_a_long_name', 'bübchen'):
        B = RNG.normal(size=3) * 1e-2
        stamp_ns = int(RNG.integers(0, 2**31 - 1)) * 1_000_000_000 + int(RNG.integers(0, 10**9))
        msg = mag.np_to_field(B, tm.ns_to_stamp(stamp_ns), frame, covariance=RNG.normal(size=9))
        raw = bytes(serialize_message(msg))
        got_B, got_frame, got_stamp = serialized.magnetic_field_from_cdr(raw)
        back = deserialize_message(raw, MagneticField)
        assert got_B.tolist() == [
            back.magnetic_field.x,
            back.magnetic_field.y,
            back.magnetic_field.z,
        ]
        assert (got_frame, got_stamp) == (frame, stamp_ns)
    raw = bytes(serialize_message(mag.np_to_field([1.0, 2.0, 3.0], tm.ns_to_stamp(7), 'world')))
    for bad in (raw[:10], raw[:40], raw[:4] + b'\xff' * (len(raw) - 4), b''):
        with pytest.raises(ValueError, match='not a sensor_msgs/MagneticField'):
            serialized.magnetic_field_from_cdr(bad)


def test_image_and_path_sizes_read_from_their_bytes_as_deserialize_reads_them():
    from sensor_msgs.msg import Image
    from msg_adapters import image as imgad, time as tm
    for frame, enc, shape_, dtype in (('', 'mono8', (7, 5), np.uint8),
                                      ('cam', 'bgr8', (48, 64, 3), np.uint8),
                                      ('a_long_camera_frame', 'mono16', (3, 9), np.uint16),
                                      ('bübchen', 'rgba8', (2, 3, 4), np.uint8)):
        stamp_ns = int(RNG.integers(0, 2**31 - 1)) * 1_000_000_000 + int(RNG.integers(0, 10**9))
        msg = imgad.numpy_to_image(np.zeros(shape_, dtype), enc, tm.ns_to_stamp(stamp_ns), frame)
        raw = bytes(serialize_message(msg))
        back = deserialize_message(raw, Image)
        assert serialized.image_size_from_cdr(raw) == (
            stamp_ns, back.width, back.height, back.step, len(back.data))
        for cut in (0, 3, 15, 40, len(raw) - 1):          # cut short: not an image
            assert serialized.image_size_from_cdr(raw[:cut]) is None
    for n in (0, 1, 25, 300):
        path = Path(header=geo.header(Time(sec=3, nanosec=4), 'prb_base'),
                    poses=[PoseStamped() for _ in range(n)])
        raw = bytes(serialize_message(path))
        assert serialized.path_length_from_cdr(raw) == n
        assert serialized.header_stamp_from_cdr(raw) == 3_000_000_004


def test_bad_field_bytes_are_a_rejection_not_an_exception():
    from msg_adapters.estimate import feed_field_cdr
    from prb_estimator.core.estimation.rejections import Rejection

    class Session:
        def reject_input(self, name, text, stamp):
            return Rejection('bad_field', f'{name} rejected: {text}', name, stamp)
    rej = feed_field_cdr(Session(), b'\x00\x01\x00\x00abc', 0.0)
    assert isinstance(rej, Rejection) and 'not a sensor_msgs/MagneticField' in rej.text


@pytest.mark.parametrize('axis', range(3))
def test_quaternions_of_half_turns_and_random_rotations(axis):
    half = np.diag([-1.0, -1.0, -1.0])
    half[axis, axis] = 1.0
    q = rotation_to_quaternion(half)
    assert abs(abs(q[axis]) - 1.0) < 1e-15 and q[3] >= 0
    R = quaternion_to_rotation(RNG.normal(size=(50, 4)))
    Q = rotation_to_quaternion(R)
    np.testing.assert_allclose(quaternion_to_rotation(Q), R, atol=1e-14)
    assert np.all(Q[:, 3] >= 0)


def test_executor_option_is_taken_before_ros_args_and_a_bad_name_exits_2(capsys):
    from prb_estimator.ros.node_runner import DEFAULT_EXECUTOR, run_node, take_executor_option
    assert take_executor_option(['x', '--executor', 'events', '--ros-args', '-r', 'a:=b']) == \
        ('events', ['x', '--ros-args', '-r', 'a:=b'])
    assert take_executor_option(['x', '--executor=multi']) == ('multi', ['x'])
    assert take_executor_option(['x', '--ros-args', '--executor', 'y']) == \
        (DEFAULT_EXECUTOR, ['x', '--ros-args', '--executor', 'y'])
    assert run_node(lambda: None, ['x', '--executor', 'fast']) == 2
    assert 'must be one of single, events, multi' in capsys.readouterr().err


def _session_results(n, mode='constraints', step_ns=1_000_000):
    """N estimates of the example scenario, stamps step_ns apart (a slowly turning field)."""
    import json
    from pathlib import Path as P_

    from prb_estimator.ros.bag.replay import load_values
    from prb_estimator.cli import api
    from prb_estimator.core.estimation.session import EstimatorSession, SessionEstimate
    from prb_estimator.core.estimation.settings import settings_from_values
    sc = json.loads(
        (P_(__file__).resolve().parent.parent / 'config/example_scenario.json').read_text()
    )
    ses = EstimatorSession(
        settings_from_values(load_values(None, {**api.scenario_node_values(sc), 'mode': mode}))
    )
    P = np.array([c['position'] for c in sc['contacts']])
    ses.on_constraints(P, np.stack([np.eye(3)] * len(P)), 'prb_base')
    ses.on_gradient(np.reshape(sc['field_gradient'], (3, 3)))
    if mode == 'fused':
        e, kw = api.scenario_estimator(sc)
        ses.on_tracked_shape(e.estimate(**kw).shape_points, 'prb_base', 0, 0.0)
    out = []
    for k in range(n):
        a = 0.01 * k
        res = ses.on_field(
            np.array(sc['field']) * [1, np.cos(a), 1], 'prb_base', 1 + k * step_ns, 0.0
        )
        assert isinstance(res, SessionEstimate), res
        out.append(res)
    return out


@pytest.mark.parametrize('mode', ['constraints', 'fused'])
def test_serialized_estimate_messages_are_the_estimate_messages(mode):
    from msg_adapters.estimate import EstimateMessages, estimate_messages
    from visualization_msgs.msg import MarkerArray
    from std_msgs.msg import Float64MultiArray
    types = {'prb/tip_pose': PoseStamped, 'prb/shape': Path, 'prb/markers': MarkerArray}
    msgs = EstimateMessages(0.0)
    for res in _session_results(3, mode):
        ref = estimate_messages(res, 0.1, markers_too=True)
        got = msgs.serialized(res, 0.1, markers_too=True)
        assert [t for t, _ in got] == [t for t, _ in ref]
        for (topic, data), (_, m) in zip(got, ref):
            cls = types.get(topic, Float64MultiArray if 'covariance' in topic else WrenchStamped)
            assert deserialize_message(data, cls) == deserialize_message(
                serialize_message(m), cls
            ), topic


def test_markers_follow_marker_rate_by_stamp_and_every_other_output_every_estimate():
    from msg_adapters.estimate import EstimateMessages
    msgs = EstimateMessages(1 / 30)                  # 30 Hz markers for 1 kHz estimates
    results = _session_results(100, step_ns=1_000_000)
    topics = [[t for t, _ in msgs.serialized(r, 0.1)] for r in results]
    with_markers = [k for k, ts in enumerate(topics) if 'prb/markers' in ts]
    assert with_markers == [0, 34, 68]                # 1/30 s = 33.3 ms: every 34th 1-ms stamp
    assert all(
        ts[:5]
        == [
            'prb/contact_1/wrench',
            'prb/contact_2/wrench',
            'prb/tip_wrench',
            'prb/tip_pose',
            'prb/shape',
        ]
        for ts in topics
    )
    # an older stamp restarts
    assert 'prb/markers' in [t for t, _ in msgs.serialized(results[0], 0.1)]
    assert all(
        'prb/markers' not in [t for t, _ in msgs.serialized(r, 0.1, markers_too=False)]
        for r in results
    )


def _padding_by_perturbation(raw: bytes, cls) -> list:
    """Return the offsets of the bytes of `raw` that deserialize_message ignores."""
    ref, out = deserialize_message(raw, cls), []
    for i in range(4, len(raw)):
        b = bytearray(raw)
        b[i] ^= 0x5A
        try:
            same = deserialize_message(bytes(b), cls) == ref
        except Exception:           # rclpy raises its own error types for bad bytes
            same = False
        if same:
            out.append(i)
    return out


def assert_serialize_message_bytes(ours: bytes, msg_or_bytes, cls=None):
    """
    Check `ours` against serialize_message's bytes of the same message, byte for byte.

    Every byte but the alignment padding, which serialize_message leaves unwritten (whatever its
    buffer held) and the templates zero.
    """
    theirs = msg_or_bytes if isinstance(msg_or_bytes, bytes) else bytes(
        serialize_message(msg_or_bytes))
    cls = cls or type(msg_or_bytes)
    pad = serialized.padding_offsets(deserialize_message(theirs, cls))
    assert pad[-1] == len(theirs) == len(ours)
    a, b = np.frombuffer(ours, np.uint8).copy(), np.frombuffer(theirs, np.uint8).copy()
    assert not a[pad[:-1]].any()
    a[pad[:-1]] = b[pad[:-1]] = 0
    assert a.tobytes() == b.tobytes()


def test_padding_is_what_deserialization_ignores_and_templates_zero_it():
    from visualization_msgs.msg import MarkerArray
    from msg_adapters.markers import ShapeMarkersTemplate
    for t in (serialized.wrench_stamped_template('prb_base'), serialized.pose_stamped_template(''),
              serialized.path_template('a_frame', 3), serialized.matrix3_template('F_i', 'F_j')):
        raw = bytes(t.buf)
        pad = serialized.padding_offsets(deserialize_message(raw, t.msg_type))
        assert pad[-1] == len(raw) and pad[:-1] == _padding_by_perturbation(raw, t.msg_type)
        assert all(raw[p] == 0 for p in pad[:-1]) and len(pad) > 1
    raw = bytes(ShapeMarkersTemplate('prb_base', 25, 14, 2, True).template.buf)
    pad = serialized.padding_offsets(deserialize_message(raw, MarkerArray))
    assert pad[-1] == len(raw) and all(raw[p] == 0 for p in pad[:-1])


def test_matrix3_template_is_serialize_message_byte_for_byte():
    from msg_adapters import magnetic as mag
    t = serialized.matrix3_template('F_i', 'F_j')
    specials = [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -1e300]
    for k in range(60):
        C = RNG.normal(size=(3, 3)) * 10.0 ** RNG.uniform(-200, 200)
        if k < 3 * len(specials):
            C.flat[k % 9] = specials[k % len(specials)]
        assert_serialize_message_bytes(t.fill(None, C.ravel()),
                                       mag.np_to_matrix3(C, 'F_i', 'F_j'))
    msg, v, stamp = t.check(RNG)
    assert stamp is None and list(msg.data) == v.tolist()
    with pytest.raises(RuntimeError, match='without a header'):
        serialized.CdrTemplate(geo.wrench_stamped(np.zeros(3), np.zeros(3),
                                                  serialized.sentinel_stamp(), 'f'), [],
                               stamped=False)


def test_a_block_of_templates_gives_each_template_s_bytes():
    tpl = [serialized.wrench_stamped_template('prb_base'), serialized.matrix3_template(),
           serialized.pose_stamped_template('w'), serialized.path_template('prb_base', 3),
           serialized.wrench_stamped_template('a_longer_frame')]
    block = serialized.CdrBlock(tpl)
    stamp = Time(sec=1_700_000_001, nanosec=999_999_999)
    values = [RNG.normal(size=t.n_values) for t in tpl]
    block.set_stamp(stamp.sec, stamp.nanosec)
    for slots, v in zip(block.slots, values):
        block.words[slots] = v
    got = block.messages()
    assert got == [t.fill(None if not len(t._sec) else stamp, v) for t, v in zip(tpl, values)]
    assert deserialize_message(got[3], Path).poses[2].header.stamp == stamp


def _with_quaternions(res):
    """Return the session estimate carrying its quaternions (as ChainShape.poses gives them)."""
    import copy
    import dataclasses
    est = copy.copy(res.estimate)
    est.shape_quaternions = rotation_to_quaternion(
        np.concatenate([est.tip_rotation[None], est.shape_frames]))
    return dataclasses.replace(res, estimate=est)


def _estimate_messages_both_ways():
    """Return {compiled: EstimateMessages} of both paths (the pure one only, without numba)."""
    from msg_adapters.estimate import EstimateMessages
    from prb_estimator.core import compiled
    out = {}
    for fast in (True, False):
        with compiled.forced(fast):
            m = EstimateMessages(0.0)
        assert m.compiled == (fast and compiled.available())
        out[m.compiled] = m
    return out


@pytest.mark.parametrize('mode', ['constraints', 'fused'])
def test_estimate_bytes_are_serialize_message_of_the_estimate_messages(mode):
    # byte for byte, padding included, on either path, the quaternions carried or not
    from msg_adapters.estimate import estimate_messages
    from std_msgs.msg import Float64MultiArray
    results = _session_results(3, mode)
    for msgs in _estimate_messages_both_ways().values():
        for res in results:
            ref = estimate_messages(res, 0.1, markers_too=False)
            got = msgs.serialized(_with_quaternions(res), 0.1, markers_too=False)
            assert [t for t, _ in got] == [t for t, _ in ref]
            for (topic, data), (_, m) in zip(got, ref):
                assert_serialize_message_bytes(data, m)
            # the quaternions from the frames: to round-off
            got = msgs.serialized(res, 0.1, markers_too=False)
            for (topic, data), (_, m) in zip(got, ref):
                if topic == 'prb/tip_pose':
                    np.testing.assert_allclose(
                        _pose_values(deserialize_message(data, PoseStamped).pose),
                        _pose_values(m.pose), rtol=0, atol=1e-15)
                elif topic == 'prb/shape':
                    a = serialized.path_from_cdr(data)
                    b = serialized.path_from_cdr(bytes(serialize_message(m)))
                    assert a[0].tolist() == b[0].tolist() and a[2:] == b[2:]
                    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-15)
                else:
                    assert_serialize_message_bytes(data, m)
                    assert isinstance(m, Float64MultiArray) == ('covariance' in topic)


@pytest.mark.parametrize('mode', ['constraints', 'fused'])
def test_compiled_and_pure_estimate_bytes_are_identical(mode):
    both = _estimate_messages_both_ways()
    if len(both) < 2:
        pytest.skip('numba does not import here: the pure path only')
    for res in _session_results(2, mode):
        res_q = _with_quaternions(res)
        assert both[True].serialized(res_q, 0.1, False) == both[False].serialized(res_q, 0.1,
                                                                                  False)
        # values the kernel does not take as they are (integers, read-only, strided): the same
        # bytes, the quaternions to round-off
        est = res.estimate
        est.contact_forces = np.round(est.contact_forces * 100).astype(int)
        est.tip_force = np.array([np.nan, -0.0, np.inf])
        est.shape_points = np.asfortranarray(est.shape_points)
        est.shape_frames = np.asfortranarray(est.shape_frames)
        est.shape_frames.flags.writeable = False
        est.tip_rotation = est.tip_rotation.astype(np.float32)
        got, want = (dict(both[k].serialized(res, 0.1, False)) for k in (True, False))
        assert list(got) == list(want)
        for topic in got:
            if topic == 'prb/tip_pose':
                a, b = (deserialize_message(x[topic], PoseStamped).pose for x in (got, want))
                np.testing.assert_allclose(_pose_values(a), _pose_values(b), rtol=0, atol=1e-15)
            elif topic == 'prb/shape':
                a, b = (serialized.path_from_cdr(x[topic]) for x in (got, want))
                assert a[0].tolist() == b[0].tolist() and a[2:] == b[2:]
                np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-15)
            else:
                assert got[topic] == want[topic], topic
        Q = both[True].quaternions(est.tip_rotation, est.shape_frames)
        np.testing.assert_allclose(
            Q, rotation_to_quaternion(np.concatenate([est.tip_rotation[None], est.shape_frames])),
            rtol=0, atol=1e-15)


def test_estimate_values_that_do_not_fit_are_refused_on_either_path():
    import dataclasses
    res = _with_quaternions(_session_results(1, 'fused')[0])
    est = res.estimate
    for msgs in _estimate_messages_both_ways().values():
        for name, bad in (('shape_quaternions', est.shape_quaternions[1:]),
                          ('tip_moment', np.zeros(4)),
                          ('force_covariance', est.force_covariance[:, :2])):
            odd = dataclasses.replace(est)
            setattr(odd, name, bad)
            odd.shape_quaternions = bad if name == 'shape_quaternions' else est.shape_quaternions
            with pytest.raises(ValueError):
                msgs.serialized(dataclasses.replace(res, estimate=odd), 0.1, False)
        with pytest.raises(ValueError, match='int32'):
            msgs.serialized(dataclasses.replace(res, stamp_ns=2**31 * 10**9), 0.1, False)
