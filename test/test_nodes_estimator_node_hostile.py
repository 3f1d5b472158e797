"""
estimator_node in its own process against an unfriendly publisher on its domain, over real DDS.

A 1e300 T field, a tracked shape of 100 001 points and a field stamped 1e8 s in the past are
published among good inputs: each is refused with its reason on /diagnostics, nothing non-finite
or beyond the plausibility limits is published, and the estimates come back with the next good
field.
"""
import json
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from graph import (diag_value, publish_until, spin_until, wait_for_kernels_warm,
                   wait_for_subscribers)
from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.cli import api
from prb_estimator.core.estimation import plausibility as lim
from prb_estimator.ros.bringup import Bringup
from test_estimation_plausibility import path_bytes

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = 'hostile_test'
DEADLINE = 60.0                 # s for an event: generous on a loaded machine


@pytest.fixture(scope='module')
def estimator(ros_domain_id, tmp_path_factory):
    params = {**api.scenario_node_values(SCENARIO), 'diagnostics_period': 0.2, 'mode': 'fused',
              'tracked_shape_timeout': 5.0}
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('hostile')) as b:
        b.start('estimator_node', 'prb_estimator.ros.nodes.estimator_node', namespace=NS,
                params=params)
        yield b


def reference_shape():
    est, kw = api.scenario_estimator(SCENARIO)
    return est.estimate(**kw).shape_points


def test_hostile_inputs_are_refused_and_estimates_resume(estimator, rclpy_node):
    node = rclpy_node
    wrenches, tips, shapes, diag = {1: [], 2: []}, [], [], []
    for i in (1, 2):
        node.create_subscription(WrenchStamped, f'/{NS}/prb/contact_{i}/wrench',
                                 wrenches[i].append, 50)
    node.create_subscription(WrenchStamped, f'/{NS}/prb/tip_wrench', tips.append, 50)
    node.create_subscription(PathMsg, f'/{NS}/prb/shape', shapes.append, 50)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 100)
    pub_field = node.create_publisher(MagneticField, f'/{NS}/field', 10)
    pub_grad = node.create_publisher(Float64MultiArray, f'/{NS}/field_gradient', 10)
    pub_con = node.create_publisher(PoseArray, f'/{NS}/constraints', LATCHED)
    pub_shape = node.create_publisher(PathMsg, f'/{NS}/tracker/shape', 10)

    def statuses():
        return [s for a in diag for s in a.status if 'estimator' in s.name and NS in s.name]

    def count(key) -> int:
        return int(diag_value(statuses(), key, 0))

    def now_ns() -> int:
        return time.time_ns()               # the node's clock: system time on this host

    def field(B, stamp):
        return mag.np_to_field(B, tm.ns_to_stamp(stamp), 'world')

    def log() -> str:
        return estimator.log_text(f'{NS}/estimator_node')

    def estimated(stamp) -> bool:
        return any(tm.stamp_to_ns(w.header.stamp) == stamp for w in wrenches[1])

    P = np.array([c['position'] for c in SCENARIO['contacts']])
    pub_con.publish(geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0),
                                         'prb_base'))
    wait_for_kernels_warm(node, NS)        # (the shape goes stale while the node warms up)
    assert wait_for_subscribers(node, pub_field, timeout=DEADLINE)
    assert wait_for_subscribers(node, pub_shape, timeout=DEADLINE)
    grad = mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
    shape = reference_shape()

    def good_shape():
        return geo.np_to_path(shape, np.stack([np.eye(3)] * len(shape)), tm.ns_to_stamp(now_ns()),
                              'prb_base')
    assert publish_until(node, lambda: (pub_grad.publish(grad), pub_shape.publish(good_shape())),
                         lambda: min(count(f'accepted.{k}') for k in
                                     ('constraints', 'field_gradient', 'tracked_shape')) >= 1,
                         DEADLINE), log()
    s0 = now_ns()
    assert publish_until(node, lambda: pub_field.publish(field(SCENARIO['field'], s0)),
                         lambda: estimated(s0), DEADLINE), log()

    # the hostile inputs, each until its rejection is counted on /diagnostics
    bad_stamps = []

    def bad_field(B, behind_ns=0):
        bad_stamps.append(now_ns() - behind_ns)
        pub_field.publish(field(B, bad_stamps[-1]))
    huge = path_bytes(100_001, now_ns())
    for key, send in (('rejected.implausible_field', lambda: bad_field([0.0, 1e300, 0.0])),
                      ('rejected.implausible_tracked_shape', lambda: pub_shape.publish(huge)),
                      ('rejected.stamp_out_of_window',              # 1e8 s in the past
                       lambda: bad_field(SCENARIO['field'], 10**17))):
        assert publish_until(node, send, lambda: count(key) >= 1, DEADLINE, 2.0), \
            (key, log())
    # the reasons' texts: in the summary (the shape's WARN under the field's ERROR: in the log)
    messages = ' | '.join(s.message for s in statuses())
    assert 'max_field' in messages and 'max_stamp_age' in messages, messages
    assert spin_until(node, lambda: 'max_shape_points' in messages + log(), DEADLINE), log()

    # good inputs again: estimates come back
    pub_shape.publish(good_shape())
    s1 = now_ns()
    assert publish_until(node, lambda: pub_field.publish(field(SCENARIO['field'], s1)),
                         lambda: estimated(s1), DEADLINE), log()
    assert spin_until(node, lambda: tips and shapes, DEADLINE)

    # nothing from the hostile inputs, nothing non-finite or beyond the limits was published
    stamps = {tm.stamp_to_ns(w.header.stamp) for i in (1, 2) for w in wrenches[i]}
    assert not stamps & set(bad_stamps)
    reach = lim.MAX_EXTENT * SCENARIO['length']
    tip_limit = SCENARIO['dipole_moment'] * lim.MAX_GRADIENT + 1.0        # N, weight and all
    for w in [w for i in (1, 2) for w in wrenches[i]] + tips:
        f, m = geo.wrench_to_np(w)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(m))
        assert np.linalg.norm(f) < tip_limit
    for msg in shapes:
        Q, _ = geo.path_to_np(msg)
        assert np.all(np.isfinite(Q)) and np.linalg.norm(Q, axis=1).max() <= reach
    assert not estimator.dead()
