"""
The latency benchmark's baseline.

A node that does nothing but answer each `field` message with a PoseStamped carrying the field's
stamp on `echo/pose`, with the estimator's QoS (sensor data in, reliable out) and the same node
main loop (run_node, the same executor), so the bench measures what DDS, rclpy and the machine cost
before any estimation. Each `tracker/shape` (nav_msgs/Path, taken as bytes like estimator_node
does, reliable) is answered likewise on `echo/shape`: a PoseStamped of the shape's stamp.
    .venv/bin/python -m bench.echo_node [--executor NAME] --ros-args -r __ns:=/bench_echo
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa: E402
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from sensor_msgs.msg import MagneticField  # noqa: E402

from msg_adapters.serialized import header_stamp_from_cdr  # noqa: E402
from msg_adapters.time import ns_to_stamp  # noqa: E402

from prb_estimator.ros.executors import ESTIMATOR_EXECUTOR  # noqa: E402
from prb_estimator.ros.node_runner import run_node  # noqa: E402

RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)


class EchoNode(Node):
    def __init__(self):
        super().__init__('echo_node')
        self.pub = self.create_publisher(PoseStamped, 'echo/pose', RELIABLE)
        self.out = PoseStamped()
        self.out.header.frame_id = 'prb_base'
        self.out.pose.orientation.w = 1.0
        self.create_subscription(MagneticField, 'field', self.on_field, qos_profile_sensor_data)
        self.shape_pub = self.create_publisher(PoseStamped, 'echo/shape', RELIABLE)
        self.shape_out = PoseStamped()
        self.shape_out.header.frame_id = 'prb_base'
        self.shape_out.pose.orientation.w = 1.0
        self.create_subscription(PathMsg, 'tracker/shape', self.on_shape, RELIABLE, raw=True)

    def on_field(self, msg: MagneticField) -> None:
        self.out.header.stamp = msg.header.stamp
        self.pub.publish(self.out)

    def on_shape(self, raw: bytes) -> None:
        stamp = header_stamp_from_cdr(raw)
        if stamp is not None:
            self.shape_out.header.stamp = ns_to_stamp(stamp)
            self.shape_pub.publish(self.shape_out)


def main(args=None) -> int:
    # the estimator's, like for like
    return run_node(EchoNode, args, default_executor=ESTIMATOR_EXECUTOR)


if __name__ == '__main__':
    raise SystemExit(main())
