"""
`estimator_node` in `mode.

Fused` in its own process, over real DDS: contact wrenches and their force covariances
(prb/contact_<i>/force_covariance, 9 values, N²) equal the pure fused estimator's on the same
inputs, the markers draw the 2σ ellipsoids, and a tracked shape that stops arriving is dropped
(fixtures and field only) instead of blocking the estimates.
"""
import json
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from graph import (diag_value, publish_until, spin_for, spin_until, wait_for_kernels_warm,
                   wait_for_subscribers)
from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.ros.bringup import Bringup
from prb_estimator.cli import api

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
NS = '/fused_test'
SIGMA_C, SIGMA_S = 0.2e-3, 0.1e-3
UNCERTAINTY = {
    'shape_offset_sigma': 0.5e-3,
    'shape_rotation_sigma': 5e-3,
    'field_sigma': 0.02,
    'stiffness_sigma': 0.03,
}


def tracked_shape():
    """Return a measured shape: the positions-only estimate's, with 0.1 mm noise."""
    est, kw = api.scenario_estimator(SCENARIO)
    P = est.estimate(**kw).shape_points
    return P + np.random.default_rng(0).normal(0.0, SIGMA_S, P.shape)


@pytest.fixture(scope='module')
def estimator(ros_domain_id, tmp_path_factory):
    params = {
        **api.scenario_node_values(SCENARIO),
        'diagnostics_period': 0.2,
        'mode': 'fused',
        'constraint_sigma': SIGMA_C,
        'shape_sigma': SIGMA_S,
        'tracked_shape_timeout': 1.0,
        **UNCERTAINTY,
        'max_stamp_age': 0.0,
    }  # fixed stamps far behind the node's clock
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('fused')) as b:
        b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace=NS.strip('/'),
            params=params,
        )
        yield b


def test_fused_node_publishes_forces_and_covariances(estimator, rclpy_node):
    node = rclpy_node
    wr, cov, mk = {1: [], 2: []}, {1: [], 2: []}, []
    for i in (1, 2):
        node.create_subscription(WrenchStamped, f'{NS}/prb/contact_{i}/wrench', wr[i].append, 10)
        node.create_subscription(
            Float64MultiArray, f'{NS}/prb/contact_{i}/force_covariance', cov[i].append, 10
        )
    node.create_subscription(MarkerArray, f'{NS}/prb/markers', mk.append, 10)
    pub_field = node.create_publisher(MagneticField, f'{NS}/field', 10)
    pub_grad = node.create_publisher(Float64MultiArray, f'{NS}/field_gradient', 10)
    pub_con = node.create_publisher(PoseArray, f'{NS}/constraints', LATCHED)
    pub_shape = node.create_publisher(PathMsg, f'{NS}/tracker/shape', 10)
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    pub_con.publish(
        geo.np_to_pose_array(P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0), 'prb_base')
    )
    shape = tracked_shape()
    # (the shape goes stale after tracked_shape_timeout: sent once the node estimates)
    wait_for_kernels_warm(node, NS)
    assert wait_for_subscribers(node, pub_field) and wait_for_subscribers(node, pub_shape)
    diag = []
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 50)

    def accepted(key) -> int:
        return int(
            diag_value(
                [s for a in diag for s in a.status if NS.strip('/') in s.name],
                f'accepted.{key}',
                0,
            )
        )
    grad = mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
    path = geo.np_to_path(shape, np.stack([np.eye(3)] * len(shape)), tm.ns_to_stamp(5), 'prb_base')
    # gradient and shape until the node's diagnostics count them (both best effort or volatile)
    assert publish_until(
        node,
        lambda: (pub_grad.publish(grad), pub_shape.publish(path)),
        lambda: min(accepted(k) for k in ('constraints', 'field_gradient', 'tracked_shape')) >= 1,
    )
    field = mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(42), 'world')
    assert publish_until(
        node,
        lambda: pub_field.publish(field),
        lambda: all(wr[i] and cov[i] for i in (1, 2)) and mk,
    ), estimator.log_text('fused_test/estimator_node')
    s = json.loads(json.dumps(SCENARIO))
    for c in s['contacts']:
        c['position_sigma'] = SIGMA_C
    s['tracked_shape'] = {'points': shape.tolist(), 'sigma': SIGMA_S}
    fe, meas = api.scenario_fused(s)
    for k, v in UNCERTAINTY.items():
        setattr(meas, k, v)
    ref = fe.estimate(meas)
    assert ref.converged
    for i in (1, 2):
        f, _ = geo.wrench_to_np(wr[i][-1])
        np.testing.assert_allclose(f, ref.contact_forces[i - 1], atol=1e-8)
        C = mag.array_to_np(cov[i][-1])
        assert C.size == 9
        np.testing.assert_allclose(
            C.reshape(3, 3), ref.force_covariance[i - 1], rtol=1e-5, atol=1e-15
        )
        assert C.reshape(3, 3)[1, 1] > 0
    spheres = [m for m in mk[-1].markers if m.type == Marker.SPHERE]
    assert len(spheres) == 2 and all(0 < m.color.a < 1 for m in spheres)
    # the session scales (node defaults: estimated) and the forces' conditioning on /diagnostics
    mine = lambda: [st for a in diag for st in a.status if NS.strip('/') in st.name]  # noqa: E731
    assert spin_until(node, lambda: diag_value(mine(), 'stiffness_error') is not None, 10)
    eps, eps_sd = ref.stiffness_error
    assert float(diag_value(mine(), 'stiffness_error')) == pytest.approx(eps, abs=1e-4)
    assert float(diag_value(mine(), 'stiffness_error_sigma')) == pytest.approx(eps_sd, abs=1e-4)
    assert float(diag_value(mine(), 'force_conditioning')) >= 1.0
    reset = node.create_client(Trigger, f'{NS}/estimator_node/reset_session_scales')
    assert reset.wait_for_service(timeout_sec=10)
    future = reset.call_async(Trigger.Request())
    assert spin_until(node, future.done, 10) and future.result().success
    # the shape stops arriving: once it is older than tracked_shape_timeout the estimate uses the
    # fixtures alone, whose covariance is larger (fields keep coming until that shows)

    def grown():
        pub_field.publish(mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(43), 'world'))
        spin_for(node, 0.1)
        return len(cov[1]) and mag.array_to_np(cov[1][-1])[4] > 2 * ref.force_covariance[0][1, 1]
    assert spin_until(node, grown, 30)
    assert not estimator.dead()
