"""
`tip_controller_node` in its own process, a test client in this one, over real DDS.

The command is the model's inverse statics (in world), carries the measurement's stamp, and a stale
measurement holds the field.
"""
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from sensor_msgs.msg import MagneticField

from graph import (diag_value, publish_until, spin_for, spin_until, stamp_ns, wait_for_stamp_span,
                   wait_for_subscribers)
from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.ros.bringup import Bringup
from prb_estimator.core.control.tip import TipStatics, inverse_statics
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.model.params import TABLE1, RodSpec
from prb_estimator.core.screw import quaternion_to_rotation

pytestmark = pytest.mark.graph

NS = '/ctl_test'
# prb_base in world: shifted and turned 90° about z (so world and base vectors differ)
BASE_POSE = [-0.08, 0.01, 0.0, 0.0, 0.0, 0.5 ** 0.5, 0.5 ** 0.5]
R_BASE = quaternion_to_rotation(np.array(BASE_POSE[3:]))
P_BASE = np.array(BASE_POSE[:3])
PARAMS = {
    'prb_set': 'table1',
    'contact_arc_lengths': [],
    'base_pose': BASE_POSE,
    'gravity': [0.0, 0.0, -9.81],
    'stale_timeout': 0.4,
    'max_field_rate': 0.0,
    'ki': 0.5,
    'rate': 50.0,
    'diagnostics_period': 0.2,
    # zero error → no correction: the command is the feed-forward itself
    'feedback': 'integral',
    'tolerance': 1e-4,
}


def model() -> TipStatics:
    # gravity in prb_base = Rᵀ g_world (R is about z: unchanged)
    return TipStatics(
        ManipulatorConfig(
            RodSpec(0.082, 300e6, 6.836e-13),
            TABLE1,
            (),
            0.176,
            1.52e-3,
            tuple(R_BASE.T @ [0.0, 0.0, -9.81]),
        )
    )


def surface_point(y, z):
    return inverse_statics(
        model(), np.array([0.08, y, z]), 0.02, weights=(0, 1, 1), tolerance=1e-7
    ).tip


@pytest.fixture(scope='module')
def controller(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('ctl')) as b:
        b.start(
            'tip_controller_node',
            'prb_estimator.ros.nodes.tip_controller_node',
            namespace=NS.strip('/'),
            params=PARAMS,
        )
        yield b


class Client:
    def __init__(self, node):
        self.node = node
        self.fields, self.forces, self.diag = [], [], []
        node.create_subscription(MagneticField, f'{NS}/field_command', self.fields.append, 50)
        node.create_subscription(Vector3Stamped, f'{NS}/force_command', self.forces.append, 50)
        node.create_subscription(
            DiagnosticArray,
            '/diagnostics',
            lambda m: self.diag.extend(s for s in m.status if 'ctl_test' in s.name),
            50,
        )
        self.pub_target = node.create_publisher(PointStamped, f'{NS}/target_tip', 10)
        self.pub_meas = node.create_publisher(PoseStamped, f'{NS}/tracker/tip_pose', 10)

    def target(self, p_base, frame='prb_base'):
        self.pub_target.publish(
            geo.point_stamped(p_base, self.node.get_clock().now().to_msg(), frame)
        )

    def measure(self, p_base, stamp_ns=None):
        """Return the measured tip, sent in world (the node converts with base_pose)."""
        stamp = (
            self.node.get_clock().now().to_msg() if stamp_ns is None else tm.ns_to_stamp(stamp_ns)
        )
        self.pub_meas.publish(geo.pose_stamped(R_BASE @ p_base + P_BASE, R_BASE, stamp, 'world'))

    def last_status(self):
        return self.diag[-1] if self.diag else None


def test_command_is_the_inverse_statics_and_a_stale_measurement_holds_it(controller, rclpy_node):
    c = Client(rclpy_node)
    assert wait_for_subscribers(rclpy_node, c.pub_target) and wait_for_subscribers(
        rclpy_node, c.pub_meas
    )
    target = surface_point(0.004, -0.006)
    # nothing is commanded before a measurement arrives: once the node reports the target taken
    # and still waits for a measurement, no field has come
    assert publish_until(
        rclpy_node,
        lambda: c.target(target),
        lambda: int(diag_value(c.diag, 'targets', 0)) >= 1
        and 'waiting for measurement' in c.last_status().message,
    )
    assert not c.fields
    stamp = rclpy_node.get_clock().now().nanoseconds
    for _ in range(10):                                   # the tip is on the target: zero error
        c.target(target)
        c.measure(target, stamp_ns=stamp)
        spin_for(rclpy_node, 0.05)
    assert spin_until(rclpy_node, lambda: len(c.fields) > 5, 5), controller.log_text(
        'ctl_test/tip_controller_node'
    )
    msg = c.fields[-1]
    assert msg.header.frame_id == 'world'
    assert tm.stamp_to_ns(c.fields[0].header.stamp) > stamp            # stamped when computed
    assert all(
        tm.stamp_to_ns(b.header.stamp) > tm.stamp_to_ns(a.header.stamp)
        for a, b in zip(c.fields, c.fields[1:])
    )
    B_world = mag.field_to_np(msg)
    B_base = R_BASE.T @ B_world
    # the model tip at the commanded field is the target (a forward solve, independent of the node)
    np.testing.assert_allclose(model().tip(B_base), target, atol=3e-5)
    assert 0.001 < np.linalg.norm(B_world) < 0.02
    assert c.forces and c.forces[-1].header.frame_id == 'world'
    np.testing.assert_allclose(geo.vector3_to_np(c.forces[-1].vector), 0.0, atol=0)

    # the measurement stops; a new target arrives: the field is held, the diagnostics say so
    assert spin_until(rclpy_node, lambda: c.diag and 'stale' in c.last_status().message, 5)
    st = c.last_status()
    assert st.level[0] == 1 and 'holding' in st.message
    n0 = len(c.fields)
    new = surface_point(-0.004, -0.002)
    c.target(new)
    assert wait_for_stamp_span(rclpy_node, c.fields, n0, 0.6)      # 0.6 s of the node's stamps
    held = [mag.field_to_np(m) for m in c.fields[n0:]]
    # still commanding (the coil watchdog stays fed)
    assert len(held) > 15
    # exactly the last command before it went stale
    assert all(np.array_equal(h, B_world) for h in held)

    # the measurement returns: the new target is commanded
    for _ in range(10):
        c.measure(new)
        spin_for(rclpy_node, 0.05)
    assert spin_until(
        rclpy_node,
        lambda: c.last_status() is not None and c.last_status().message == 'tracking',
        5,
    )
    tracking_ns = rclpy_node.get_clock().now().nanoseconds
    # a command stamped 0.2 s after the node said 'tracking' (the node's clock, not this wait's)
    assert spin_until(rclpy_node, lambda: stamp_ns(c.fields[-1]) >= tracking_ns + 200_000_000, 10)
    B_new = R_BASE.T @ mag.field_to_np(c.fields[-1])
    np.testing.assert_allclose(model().tip(B_new), new, atol=3e-5)


def test_bad_input_is_rejected_with_a_diagnostic(controller, rclpy_node):
    c = Client(rclpy_node)
    assert wait_for_subscribers(rclpy_node, c.pub_target)
    c.target(np.array([0.08, 0.0, 0.0]), frame='camera_top_optical')
    assert spin_until(
        rclpy_node, lambda: any('camera_top_optical' in s.message for s in c.diag), 5
    )
    c.target(np.array([np.nan, 0.0, 0.0]))
    assert spin_until(rclpy_node, lambda: any('NaN' in s.message for s in c.diag), 5)
    assert not controller.dead()


def test_an_unreachable_target_is_reported_with_the_remaining_error(controller, rclpy_node):
    """
    Command a target beyond b_max, the tip measured where the model gets closest.

    The field stays at its limit and diagnostics say 'target unreachable' with the measured
    remaining error.
    """
    c = Client(rclpy_node)
    assert wait_for_subscribers(rclpy_node, c.pub_target) and wait_for_subscribers(
        rclpy_node, c.pub_meas
    )
    far = np.array([0.050, 0.060, 0.0])                   # 15 mm beyond what 20 mT reaches
    closest = inverse_statics(model(), far, 0.02, tolerance=1e-4)
    assert not closest.reachable and closest.limited
    remaining = np.linalg.norm(far - closest.tip)

    def reported():
        c.target(far)
        c.measure(closest.tip)
        spin_for(rclpy_node, 0.05)
        st = c.last_status()
        return st is not None and 'target unreachable (field at its limit' in st.message
    assert spin_until(rclpy_node, reported, 10), [s.message for s in c.diag[-3:]]
    st = c.last_status()
    values = {kv.key: kv.value for kv in st.values}
    assert st.level[0] == 1                                               # WARN
    assert float(values['remaining_error_mm']) == pytest.approx(remaining * 1e3, rel=1e-3)
    assert f'{remaining * 1e3:.3f} mm' in st.message
    assert np.linalg.norm(mag.field_to_np(c.fields[-1])) <= 0.02 * (1 + 1e-9)
