"""Graph test of sim_rig_node with obstacles: the node in its own process, a client here."""
import numpy as np
import pytest
import rclpy  # a pinned dependency: a broken install must fail here, not skip
from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from graph import spin_until
from msg_adapters.geometry import vector3_to_np
from prb_estimator.core.coils.inverse import CurrentSolver
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.ros.bringup import Bringup

pytestmark = pytest.mark.graph

NODE = 'prb_estimator.ros.nodes.sim_rig_node'
SLOTS = 3


def test_sim_rig_node_publishes_the_obstacle_contacts(ros_domain_id, tmp_path):
    params = {'obstacles': 'wall', 'obstacle_seed': 1, 'obstacle_slots': SLOTS,
              'camera_rate': 1.0, 'pty_dir': str(tmp_path / 'pty')}
    coils = load_coil_config().dipole_model()
    # the field the layout of seed 1 was designed at (its design step of the contact sequence)
    from prb_estimator.core.sim import obstacle_layout as lay
    from prb_estimator.core.sim.rig import RigConfig, SimRig
    rig = SimRig(RigConfig(steps=16), coils)
    layout = lay.place_obstacles(rig, 1, 'wall')
    field = lay.contact_sequence()[layout.info['design_steps'][0]].field
    tip = rig.R @ rig._rest_centre + rig.p
    currents = CurrentSolver(coils, 20.0).solve(field, tip).currents
    with Bringup(ros_domain_id, log_dir=tmp_path) as b:
        b.start('sim_rig_node', NODE, params=params)
        ctx = Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node('sim_obstacles_client', context=ctx)
        try:
            got = {j: {'wrench': [], 'point': [], 'arc_length': []} for j in range(1, SLOTS + 1)}
            for j in got:
                for kind, typ in (('wrench', WrenchStamped), ('point', PointStamped),
                                  ('arc_length', Vector3Stamped)):
                    node.create_subscription(typ, f'sim/obstacle_contact_{j}/{kind}',
                                             lambda m, j=j, k=kind: got[j][k].append(m), 50)
            markers = []
            node.create_subscription(MarkerArray, 'sim/obstacles', markers.append, QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))
            pub = node.create_publisher(Float64MultiArray, 'coil_currents', 10)
            assert spin_until(node, lambda: markers and got[1]['arc_length'], 90.0), \
                b.log_text('sim_rig_node')
            assert [m.type for m in markers[-1].markers] == [Marker.CUBE]
            # at rest: no contact in any slot
            assert vector3_to_np(got[1]['arc_length'][-1].vector)[2] == 0.0

            def touching():
                pub.publish(Float64MultiArray(data=[float(c) for c in currents]))
                return any(vector3_to_np(m.vector)[2] == 1.0 for m in got[1]['arc_length'])
            assert spin_until(node, touching, 60.0), b.log_text('sim_rig_node')
            s = next(m for m in got[1]['arc_length'] if m.vector.z == 1.0)
            stamp = (s.header.stamp.sec, s.header.stamp.nanosec)
            assert 0.0 < s.vector.x <= 0.082 + 1e-9 and s.vector.y == 0.0
            assert spin_until(node, lambda: any(
                (w.header.stamp.sec, w.header.stamp.nanosec) == stamp for w in got[1]['wrench'])
                and any((p.header.stamp.sec, p.header.stamp.nanosec) == stamp
                        for p in got[1]['point']), 10.0)
            w = next(w for w in got[1]['wrench']
                     if (w.header.stamp.sec, w.header.stamp.nanosec) == stamp)
            f = vector3_to_np(w.wrench.force)
            assert w.header.frame_id == 'prb_base'
            assert 0.004 < np.linalg.norm(f) < 0.08                   # designed ~19 mN
            assert np.all(vector3_to_np(w.wrench.torque) == 0.0)
            wall = layout.obstacles[0]
            assert np.allclose(f / np.linalg.norm(f), wall.normal, atol=1e-6)
            # the other slots hold no contact: zeros
            for j in range(2, SLOTS + 1):
                assert spin_until(node, lambda j=j: got[j]['wrench'], 10.0)
                assert np.all(vector3_to_np(got[j]['wrench'][-1].wrench.force) == 0.0)
            assert not any(np.isnan(vector3_to_np(m.vector)).any()
                           for j in got for m in got[j]['arc_length'])
        finally:
            node.destroy_node()
            rclpy.shutdown(context=ctx)
