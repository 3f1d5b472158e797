"""
`QoS` as ROS 2 users expect.

A third-party `constraints` publisher with default QoS (volatile) never reaches estimator_node's
transient-local subscription, and the node says so on /diagnostics (ERROR naming topic, policy and
fix); with the documented qos_overrides setting the same publisher connects.
"""
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray

import numpy as np

from msg_adapters import geometry as geo, time as tm
from prb_estimator.ros.bringup import Bringup
from prb_estimator.core.parameters.files import config_path

from graph import spin_until

pytestmark = pytest.mark.graph

OVERRIDE = {'qos_overrides': {'/qos_b/constraints': {'subscription': {'durability': 'volatile'}}}}


def test_default_qos_constraints_publisher(ros_domain_id, rclpy_node, tmp_path):
    statuses = {}
    rclpy_node.create_subscription(DiagnosticArray, '/diagnostics',
                                   lambda m: statuses.update({s.name: s for s in m.status}), 50)
    pubs = {
        ns: rclpy_node.create_publisher(PoseArray, f'/{ns}/constraints', 10)
        for ns in ('qos_a', 'qos_b')
    }
    P = np.array([[0.03, 0.0, 0.0], [0.06, 0.0, 0.0]])
    msg = geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0), 'prb_base')
    with Bringup(ros_domain_id, tmp_path / 'logs') as b:
        cfg = config_path('estimator.yaml')
        b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace='qos_a',
            params_file=cfg,
            params={'diagnostics_period': 0.2},
        )
        b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace='qos_b',
            params_file=cfg,
            params={'diagnostics_period': 0.2, **OVERRIDE},
        )

        def qos(ns):
            return statuses.get(f'{ns}/estimator_node: estimator')

        def constraints_age(ns):
            st = statuses.get(f'{ns}/estimator_node: estimator')
            return (
                None
                if st is None
                else {kv.key: kv.value for kv in st.values}.get('constraints_age_s')
            )

        def published_until(cond, timeout=30.0):
            """Publish (volatile: only subscribers matched by then get it) until cond() holds."""
            for _ in range(int(timeout / 0.5)):
                for pub in pubs.values():
                    pub.publish(msg)
                if spin_until(rclpy_node, cond, 0.5):
                    return True
            return False

        # without the override: no connection, and an ERROR that names topic, policy and the fix
        assert published_until(
            lambda: qos('qos_a') is not None and qos('qos_a').level == DiagnosticStatus.ERROR
        ), (statuses.keys(), b.log_text('qos_a/estimator_node')[-2000:])
        text = qos('qos_a').message
        assert any(
            kv.key == 'incompatible QoS: durability on /qos_a/constraints'
            for kv in qos('qos_a').values
        )
        assert (
            '/qos_a/constraints' in text and 'durability' in text and 'transient_local' in text
        ), text
        assert 'qos_overrides./qos_a/constraints.subscription.durability' in text, text
        assert constraints_age('qos_a') == 'never'
        assert 'QoS incompatible with this subscription' in b.log_text('qos_a/estimator_node')
        # with qos_overrides./qos_b/constraints.subscription.durability: volatile it connects
        assert published_until(lambda: constraints_age('qos_b') not in (None, 'never')), \
            b.log_text('qos_b/estimator_node')[-2000:]
        assert 'incompatible' not in qos('qos_b').message, qos('qos_b').message
        assert not b.dead()
