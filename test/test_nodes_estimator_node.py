"""`estimator_node` in its own process, a test client in this one, over real DDS."""
import json
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray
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


def node_params():
    # the stamps are fixed values far behind the node's clock: no stamp window
    return {**api.scenario_node_values(SCENARIO), 'diagnostics_period': 0.2, 'max_stamp_age': 0.0}


@pytest.fixture(scope='module')
def estimator(ros_domain_id, tmp_path_factory):
    with Bringup(ros_domain_id, tmp_path_factory.mktemp('est')) as b:
        b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace='est_test',
            params=node_params(),
        )
        yield b


class Client:
    def __init__(self, node, ns='/est_test'):
        self.node = node
        self.wrenches = {1: [], 2: []}
        self.diag, self.markers, self.shapes, self.tips = [], [], [], []
        for i in (1, 2):
            node.create_subscription(
                WrenchStamped, f'{ns}/prb/contact_{i}/wrench', self.wrenches[i].append, 10
            )
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, 50)
        node.create_subscription(MarkerArray, f'{ns}/prb/markers', self.markers.append, 10)
        node.create_subscription(PathMsg, f'{ns}/prb/shape', self.shapes.append, 10)
        node.create_subscription(PoseStamped, f'{ns}/prb/tip_pose', self.tips.append, 10)
        self.pub_field = node.create_publisher(MagneticField, f'{ns}/field', 10)
        self.pub_grad = node.create_publisher(Float64MultiArray, f'{ns}/field_gradient', 10)
        self.pub_con = node.create_publisher(PoseArray, f'{ns}/constraints', LATCHED)
        # fields before it are refused (kernels_warming): the tests count rejections
        wait_for_kernels_warm(node, ns)

    def send_scenario(self):
        """Constraints and gradient, each until the node's diagnostics count it as accepted."""
        P = np.array([c['position'] for c in SCENARIO['contacts']])
        assert wait_for_subscribers(self.node, self.pub_field) and wait_for_subscribers(
            self.node, self.pub_grad
        )
        for key, pub, msg in (
            (
                'constraints',
                self.pub_con,
                geo.np_to_pose_array(
                    P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0), 'prb_base'
                ),
            ),
            (
                'field_gradient',
                self.pub_grad,
                mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3))),
            ),
        ):
            n0 = self.count(f'accepted.{key}')
            assert publish_until(
                self.node,
                lambda: pub.publish(msg),
                lambda: self.count(f'accepted.{key}', False) > n0,
            ), key

    def count(self, key, wait: bool = True) -> int:
        """
        Return a counter of the node's newest diagnostics.

        `wait`: wait for a first status, so that it exists.
        """
        assert not wait or spin_until(self.node, self.estimator_diag, 10)
        return int(diag_value(self.estimator_diag(), key, 0))

    def estimate_of(self, B, stamp_ns) -> bool:
        """Publish the field (again if the best-effort one is lost) until its estimate comes."""
        msg = mag.np_to_field(B, tm.ns_to_stamp(stamp_ns), 'world')
        return publish_until(
            self.node,
            lambda: self.pub_field.publish(msg),
            lambda: any(tm.stamp_to_ns(w.header.stamp) == stamp_ns for w in self.wrenches[1]),
        )

    def estimator_diag(self):
        return [
            s
            for a in self.diag
            for s in a.status
            if 'estimator' in s.name and 'est_test' in s.name
        ]


def test_contact_wrenches_equal_prb_estimate(estimator, rclpy_node):
    c = Client(rclpy_node)
    c.send_scenario()
    assert c.estimate_of(SCENARIO['field'], 1_234_567_890_123), estimator.log_text(
        'est_test/estimator_node'
    )
    assert spin_until(rclpy_node, lambda: c.wrenches[2] and c.shapes and c.markers and c.tips, 15)
    est, kwargs = api.scenario_estimator(SCENARIO)
    ref = est.estimate(**kwargs)
    for i in (1, 2):
        w = c.wrenches[i][-1]
        f, m = geo.wrench_to_np(w)
        np.testing.assert_allclose(f, ref.contact_forces[i - 1], atol=1e-9, rtol=1e-7)
        assert np.all(m == 0) and w.header.frame_id == 'prb_base'
        assert tm.stamp_to_ns(w.header.stamp) == 1_234_567_890_123          # the field's stamp
    shape = c.shapes[-1]
    assert len(shape.poses) >= 25 and tm.stamp_to_ns(shape.header.stamp) == 1_234_567_890_123
    P, _ = geo.path_to_np(shape)
    np.testing.assert_allclose(P[-1], ref.tip_position, atol=1e-9)
    np.testing.assert_allclose(geo.pose_to_np(c.tips[-1].pose)[0], ref.tip_position, atol=1e-9)
    mk = c.markers[-1].markers
    assert [m.type for m in mk] == [
        Marker.LINE_STRIP,
        Marker.SPHERE_LIST,
        Marker.ARROW,
        Marker.ARROW,
    ]
    assert all(m.header.frame_id == 'prb_base' for m in mk) and len(mk[0].points) >= 25


def test_bad_input_gives_a_diagnostic_and_no_wrench(estimator, rclpy_node):
    """
    Check that bad input gives a diagnostic and no wrench.

    Each bad input is waited for as an event (its diagnostic, or a good estimate after it from the
    same worker), never as silence after a sleep.
    """
    c = Client(rclpy_node)
    c.send_scenario()
    assert c.estimate_of(SCENARIO['field'], 76)
    c.pub_field.publish(mag.np_to_field([np.nan, 0.01, 0.0], tm.ns_to_stamp(77), 'world'))
    assert spin_until(
        rclpy_node,
        lambda: any('NaN' in s.message and s.level[0] == 2 for s in c.estimator_diag()),
        10,
    )
    # a constraints array that does not match contact_arc_lengths: refused, and nothing estimated
    n0 = c.count('rejected.bad_constraints')
    c.pub_con.publish(
        geo.np_to_pose_array(
            np.zeros((1, 3)) + [0.03, 0, 0], np.eye(3)[None], tm.ns_to_stamp(0), 'prb_base'
        )
    )
    assert spin_until(rclpy_node, lambda: c.count('rejected.bad_constraints', False) > n0, 10)
    assert any('contact_arc_lengths' in s.message for s in c.estimator_diag())
    w0 = c.count('rejected.waiting_for_input')
    bad = mag.np_to_field([0.0, 0.01, 0.0], tm.ns_to_stamp(78), 'world')
    assert publish_until(
        rclpy_node,
        lambda: c.pub_field.publish(bad),
        lambda: c.count('rejected.waiting_for_input', False) > w0,
    )
    # the node keeps running: good input again gives estimates; the worker handled 77 and 78 before
    # 79
    c.send_scenario()
    assert c.estimate_of(SCENARIO['field'], 79)
    assert not {77, 78} & {tm.stamp_to_ns(w.header.stamp) for w in c.wrenches[1]}
    assert not estimator.dead()


def test_each_rejection_sets_the_summary_level_and_names_its_reason(estimator, rclpy_node):
    """
    Check that a rejected gradient reaches the summary (WARN) even while estimates go on.

    A rejected constraints message stays the ERROR it is once fields arrive (not replaced by
    'waiting for constraints'); a NaN field is an ERROR; each clears only after its hold.
    """
    c = Client(rclpy_node)
    c.send_scenario()
    stamp = [100]

    def field():
        stamp[0] += 1
        c.pub_field.publish(mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(stamp[0]), 'world'))
        return stamp[0]

    def summary_after(pred, timeout=10):
        """Return the first estimator status published from now on that satisfies pred."""
        start = len(c.diag)
        found = []
        spin_until(
            rclpy_node,
            lambda: found
            or found.extend(
                s
                for a in c.diag[start:]
                for s in a.status
                if 'estimator' in s.name and 'est_test' in s.name and pred(s)
            ),
            timeout,
        )
        return found[0] if found else None

    n = field()
    assert spin_until(
        rclpy_node, lambda: any(tm.stamp_to_ns(w.header.stamp) == n for w in c.wrenches[1]), 10
    )
    c.pub_grad.publish(Float64MultiArray(data=[0.0] * 8))                  # eight values: refused
    spin_for(rclpy_node, 0.2)
    # estimates go on (old gradient)
    n = field()
    assert spin_until(
        rclpy_node, lambda: any(tm.stamp_to_ns(w.header.stamp) == n for w in c.wrenches[1]), 10
    )
    st = summary_after(lambda s: 'field_gradient rejected' in s.message)
    assert st is not None and st.level[0] == 1, 'a rejected gradient is a WARN in the summary'
    # unreachable constraints: ERROR, and still the named ERROR while fields keep arriving
    c.pub_con.publish(
        geo.np_to_pose_array(
            np.array([[0.0, 0.04, 0.0], [0.06, 0.0, 0.0]]),
            np.stack([np.eye(3)] * 2),
            tm.ns_to_stamp(0),
            'prb_base',
        )
    )
    for _ in range(5):
        field()
        spin_for(rclpy_node, 0.1)
    st = summary_after(lambda s: s.level[0] == 2 and 'unreachable' in s.message)
    assert st is not None, [s.message for s in c.estimator_diag()[-3:]]
    assert 'waiting for constraints' in st.message or 'constraints rejected' in st.message
    vals = {kv.key: kv.value for kv in st.values}
    assert (
        int(vals['rejected.bad_constraints']) >= 1 and int(vals['rejected.waiting_for_input']) >= 1
    )
    # a NaN field: ERROR naming it
    c.pub_field.publish(mag.np_to_field([np.nan, 0.0, 0.0], tm.ns_to_stamp(999), 'world'))
    assert summary_after(lambda s: s.level[0] == 2 and 'NaN' in s.message) is not None
    # good inputs again: estimates at once, the summary back to OK once every hold has passed
    c.send_scenario()
    n = field()
    assert spin_until(
        rclpy_node, lambda: any(tm.stamp_to_ns(w.header.stamp) == n for w in c.wrenches[1]), 10
    )
    start, t_good = len(c.diag), time.monotonic()
    ok = []
    while not ok and time.monotonic() - t_good < 12:        # fields keep coming (not stale)
        field()
        spin_for(rclpy_node, 0.1)
        ok = [
            s for a in c.diag[start:] for s in a.status if 'est_test' in s.name and s.level[0] == 0
        ]
    assert ok and ok[0].message == 'estimating', [s.message for s in c.estimator_diag()[-3:]]
    assert time.monotonic() - t_good > 3.0, 'the hold kept the summary raised for a while'
