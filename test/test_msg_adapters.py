"""Round trips between numpy and the real ROS message classes."""
import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, WrenchStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from msg_adapters import diagnostics as dg, geometry as geo, magnetic as mag, markers, time as tm
from prb_estimator.core.diagnostics import WARN, Status
from prb_estimator.core.screw import (
    quaternion_to_rotation,
    rotation_to_quaternion,
    rot_x,
    rot_y,
    rot_z,
)

RNG = np.random.default_rng(3)


def random_rotation():
    q = RNG.normal(size=4)
    return quaternion_to_rotation(q / np.linalg.norm(q))


def wire(msg):
    """Through the real CDR serialisation, as DDS would carry it."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_quaternion_round_trip_including_half_turns():
    for R in [random_rotation() for _ in range(50)] + [
        rot_x(np.pi),
        rot_y(np.pi),
        rot_z(np.pi),
        np.eye(3),
    ]:
        np.testing.assert_allclose(
            quaternion_to_rotation(rotation_to_quaternion(R)), R, atol=1e-12
        )
    with pytest.raises(ValueError):
        quaternion_to_rotation([0, 0, 0, 0])


def test_stamp_round_trip():
    for ns in (0, 1, 999_999_999, 1_700_000_000_123_456_789):
        assert tm.stamp_to_ns(wire(tm.ns_to_stamp(ns))) == ns
    assert tm.stamp_to_sec(tm.sec_to_stamp(12.25)) == 12.25


def test_pose_stamped_path_and_pose_array_round_trip():
    stamp = tm.ns_to_stamp(123)
    P = RNG.normal(size=(30, 3))
    R = np.stack([random_rotation() for _ in range(30)])
    ps = wire(geo.pose_stamped(P[0], R[0], stamp, 'prb_base'))
    p0, R0 = geo.pose_to_np(ps.pose)
    np.testing.assert_allclose(p0, P[0])
    np.testing.assert_allclose(R0, R[0], atol=1e-12)
    assert ps.header.frame_id == 'prb_base' and tm.stamp_to_ns(ps.header.stamp) == 123
    path = wire(geo.np_to_path(P, R, stamp, 'prb_base'))
    assert isinstance(path, Path) and len(path.poses) == 30
    P2, R2 = geo.path_to_np(path)
    np.testing.assert_allclose(P2, P)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    arr = wire(geo.np_to_pose_array(P[:2], R[:2], stamp, 'prb_base'))
    assert isinstance(arr, PoseArray)
    P3, R3 = geo.pose_array_to_np(arr)
    np.testing.assert_allclose(P3, P[:2])
    np.testing.assert_allclose(R3, R[:2], atol=1e-12)
    p7, R7 = geo.pose7_to_np([1, 2, 3, 0, 0, np.sin(0.5), np.cos(0.5)])
    np.testing.assert_allclose(R7, rot_z(1.0), atol=1e-12)
    with pytest.raises(ValueError):
        geo.pose7_to_np([1, 2, 3])


def test_wrench_round_trip():
    f, m = RNG.normal(size=3), RNG.normal(size=3)
    msg = wire(geo.wrench_stamped(f, m, tm.ns_to_stamp(5), 'prb_base'))
    assert isinstance(msg, WrenchStamped)
    f2, m2 = geo.wrench_to_np(msg)
    np.testing.assert_array_equal(f2, f)
    np.testing.assert_array_equal(m2, m)


def test_magnetic_field_and_gradient_round_trip():
    B, G = RNG.normal(size=3) * 0.01, RNG.normal(size=(3, 3))
    msg = wire(mag.np_to_field(B, tm.ns_to_stamp(9), 'world'))
    assert isinstance(msg, MagneticField)
    np.testing.assert_array_equal(mag.field_to_np(msg), B)
    g = wire(mag.np_to_gradient(G))
    assert isinstance(g, Float64MultiArray)
    np.testing.assert_array_equal(mag.gradient_to_np(g), G)
    assert g.data[1] == G[0, 1]                                    # row-major dB_i/dx_j
    with pytest.raises(ValueError, match='nine'):
        mag.gradient_to_np(Float64MultiArray(data=[1.0, 2.0]))
    np.testing.assert_array_equal(
        mag.array_to_np(wire(mag.np_to_array([1.5, -2.0], 'coils'))), [1.5, -2.0]
    )


def test_diagnostics_round_trip():
    st = Status(name='est', hardware_id='prb', level=WARN, message='stale field')
    st.add('solve_time_ms', 0.25)
    arr = wire(dg.array_msg([st], tm.ns_to_stamp(1)))
    back = dg.msg_to_status(arr.status[0])
    assert back == Status(name='est', hardware_id='prb', level=WARN, message='stale field',
                          values={'solve_time_ms': '0.25'})


def test_markers_are_well_formed():
    shape = RNG.normal(size=(25, 3))
    arr = wire(markers.shape_markers(tm.ns_to_stamp(1), 'prb_base', shape=shape, joints=shape[:5],
                                     forces=[(shape[3], [0, 0.1, 0])]))
    assert isinstance(arr, MarkerArray)
    types = [m.type for m in arr.markers]
    assert types == [Marker.LINE_STRIP, Marker.SPHERE_LIST, Marker.ARROW]
    assert len(arr.markers[0].points) == 25 and arr.markers[0].scale.x > 0
    assert all(
        m.header.frame_id == 'prb_base' and m.pose.orientation.w == 1.0 for m in arr.markers
    )
    assert len({(m.ns, m.id) for m in arr.markers}) == 3            # unique ids
    a = arr.markers[2]
    assert a.points[1].y - a.points[0].y == pytest.approx(0.01)


def test_header_stamp_from_cdr_reads_the_stamp_of_any_stamped_message():
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message

    from msg_adapters.serialized import header_stamp_from_cdr
    for frame in ('', 'a', 'fixture_1', 'x' * 13):
        m = WrenchStamped()
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = (
            1_797_616_679,
            633_702_398,
            frame,
        )
        assert header_stamp_from_cdr(bytes(serialize_message(m))) == 1_797_616_679_633_702_398
    assert (
        header_stamp_from_cdr(b'\x07\x07' + bytes(20)) is None
        and header_stamp_from_cdr(b'\x00\x01') is None
    )


@pytest.mark.parametrize('n_forces,with_cov', [(0, False), (1, False), (2, True), (3, True)])
def test_markers_template_fills_the_bytes_of_shape_markers(n_forces, with_cov):
    from rclpy.serialization import deserialize_message, serialize_message

    shape, joints = RNG.normal(size=(25, 3)), RNG.normal(size=(10, 3))
    forces = [(RNG.normal(size=3), RNG.normal(size=3)) for _ in range(n_forces)]
    cov = None
    if with_cov:
        A = RNG.normal(size=(n_forces, 3, 3))
        cov = A @ A.transpose(0, 2, 1)
        cov[0, 0, :] = cov[0, :, 0] = 0.0               # a held direction: zero variance
    tpl = markers.ShapeMarkersTemplate('prb_base', 25, 10, n_forces, with_cov)
    for k in range(2):                                 # refilled: nothing of the first fill stays
        stamp = tm.ns_to_stamp(1_234_567_890_123 + k)
        ref = markers.shape_markers(stamp, 'prb_base', shape=shape, joints=joints, forces=forces,
                                    force_scale=0.05, force_covariances=cov)
        got = deserialize_message(tpl.fill(stamp, shape, joints, forces, 0.05, cov), MarkerArray)
        assert got == deserialize_message(serialize_message(ref), MarkerArray)
        shape, joints = shape + 1.0, joints - 1.0
