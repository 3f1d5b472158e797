"""
A process that publishes a known number of messages per topic at a fixed rate, and counts them.

    python test/rate_publisher.py --topics 18 --rate 100 --duration 30 --counts OUT.json \
        --subscriber prb_bag_recorder

Publishes on /rate_test/t<k> (k = 1..topics) the demo's kinds of message (MagneticField,
WrenchStamped, Float64MultiArray, PoseStamped, a 25-pose Path), reliable and depth 10 as the
package's nodes publish, rate × duration messages per topic, each stamped with its send time and
numbered in frame_id (or its first value). It starts once the named subscriber is matched on
every topic and ends once every message is acknowledged (or 30 s have passed), then writes
{topic: messages published} to --counts: the count at the publisher, as publish() was called.
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def _message(kind: int, seq: int, stamp):
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from nav_msgs.msg import Path
    from sensor_msgs.msg import MagneticField
    from std_msgs.msg import Float64MultiArray
    if kind == 0:
        m = MagneticField()
        m.magnetic_field.x = float(seq)
    elif kind == 1:
        m = WrenchStamped()
        m.wrench.force.y = float(seq)
    elif kind == 2:
        return Float64MultiArray(data=[float(seq)] + [0.0] * 8)
    elif kind == 3:
        m = PoseStamped()
        m.pose.orientation.w = 1.0
    else:
        m = Path()
        m.poses = [PoseStamped() for _ in range(25)]
        for p in m.poses:
            p.header.stamp = stamp
    m.header.stamp = stamp
    m.header.frame_id = str(seq)
    return m


def _types():
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from nav_msgs.msg import Path
    from sensor_msgs.msg import MagneticField
    from std_msgs.msg import Float64MultiArray
    return [MagneticField, WrenchStamped, Float64MultiArray, PoseStamped, Path]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--topics', type=int, default=18)
    p.add_argument('--rate', type=float, default=100.0)
    p.add_argument('--duration', type=float, default=30.0)
    p.add_argument('--counts', required=True)
    p.add_argument('--subscriber', default='prb_bag_recorder',
                   help='node name to wait for on every topic before publishing')
    args = p.parse_args(argv)

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node('rate_publisher')
    types = _types()
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [(f'/rate_test/t{k + 1}', k % len(types),
             node.create_publisher(types[k % len(types)], f'/rate_test/t{k + 1}', qos))
            for k in range(args.topics)]

    def matched() -> bool:
        return all(any(i.node_name == args.subscriber
                       for i in node.get_subscriptions_info_by_topic(t)) for t, _, _ in pubs)
    deadline = time.monotonic() + 60
    while not matched():
        if time.monotonic() > deadline:
            print(f'no {args.subscriber} on every topic within 60 s', file=sys.stderr)
            return 1
        rclpy.spin_once(node, timeout_sec=0.1)

    total = int(round(args.rate * args.duration))
    counts = {t: 0 for t, _, _ in pubs}
    sent = {'n': 0}
    clock = node.get_clock()

    def tick():
        if sent['n'] >= total:
            return
        stamp = clock.now().to_msg()
        for t, kind, pub in pubs:
            pub.publish(_message(kind, sent['n'], stamp))
            counts[t] += 1
        sent['n'] += 1
    node.create_timer(1.0 / args.rate, tick)
    t0 = time.monotonic()
    while sent['n'] < total:
        rclpy.spin_once(node, timeout_sec=0.1)
    elapsed = time.monotonic() - t0
    acked = all(pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30)) for _, _, pub in pubs)
    with open(args.counts, 'w') as f:
        json.dump({'counts': counts, 'elapsed_s': elapsed, 'acked': acked}, f)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
