"""End-to-end latency of estimator_node over DDS (issue 4).

The node runs in its own process; this process publishes `field` (stamped with a sequence
number) at a fixed rate and receives `prb/contact_2/wrench` (the last contact wrench of an
estimate). Latency = receipt time − publish time of the field with the same stamp. Reports
median, p99, max and messages lost, first at 100 Hz, then at increasing rates to find the
highest rate it sustains (≥ 99 % of fields answered).

    .venv/bin/python bench/bench_estimator_latency.py [--seconds 60] [--rates 200,400,800,1600]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '88')

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray, WrenchStamped  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import MagneticField  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from msg_adapters import geometry as geo, magnetic as mag, time as tm  # noqa: E402
from prb_estimator.bringup import Bringup  # noqa: E402
from prb_estimator.cli import api  # noqa: E402

SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def timer_jitter(rate_hz: float, seconds: float) -> np.ndarray:
    """Baseline for this machine: periods of a bare sleep loop at rate_hz (no ROS), in ms."""
    period, t0 = 1.0 / rate_hz, time.perf_counter()
    stamps, k = [], 0
    while time.perf_counter() - t0 < seconds:
        delay = t0 + k * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        stamps.append(time.perf_counter())
        k += 1
    return np.diff(stamps) * 1e3


def run_rate(node, pub, rate_hz: float, seconds: float, received: dict, sent: dict, seq0: int):
    """Publish fields at rate_hz for `seconds`; returns the sequence numbers used. A slot the
    publisher itself missed (the process was not scheduled) is skipped, not sent late in a
    burst, so the estimator never sees more than rate_hz."""
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    k = 0
    seqs = []
    while True:
        target = t0 + k * period
        now = time.perf_counter()
        if now - t0 > seconds:
            break
        if target > now:
            time.sleep(target - now)
        elif now - target > period:
            k = int((now - t0) / period) + 1
            continue
        seq = seq0 + k
        seqs.append(seq)
        a = 2 * np.pi * k / 500.0
        B = [0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)]
        msg = mag.np_to_field(B, tm.ns_to_stamp(seq), 'world')
        sent[seq] = time.perf_counter()
        pub.publish(msg)
        k += 1
    time.sleep(0.5)  # let the last answers arrive
    return seqs


def summarize(label, seqs, sent, received, slots=None):
    lat = np.array([received[s] - sent[s] for s in seqs if s in received]) * 1e3
    lost = sum(1 for s in seqs if s not in received)
    n = len(seqs)
    if lat.size == 0:
        print(f'{label}: nothing received of {n}')
        return 0.0
    skipped = '' if slots is None else f' (of {slots} slots; {slots - n} skipped by the stalled publisher)'
    print(f'{label}: sent {n}{skipped}, answered {lat.size}, lost {lost} ({100 * lost / n:.2f} %), latency median '
          f'{np.median(lat):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms')
    return lat.size / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rates', default='200,400,800,1600')
    ap.add_argument('--rate-seconds', type=float, default=10.0)
    args = ap.parse_args(argv)
    domain = int(os.environ['ROS_DOMAIN_ID'])
    s = SCENARIO
    params = api.scenario_node_values(s)
    with Bringup(domain) as b:
        b.start('estimator_node', 'prb_estimator.nodes.estimator_node', namespace='bench', params=params)
        rclpy.init()
        node = rclpy.create_node('latency_bench')
        received, sent = {}, {}

        def on_wrench(msg):
            received[tm.stamp_to_ns(msg.header.stamp)] = time.perf_counter()
        node.create_subscription(WrenchStamped, '/bench/prb/contact_2/wrench', on_wrench, 100)
        diag = {}

        def on_diag(msg):
            for st in msg.status:
                if 'bench/estimator_node' in st.name:
                    diag.update({kv.key: int(kv.value) for kv in st.values if kv.key in ('estimates', 'coalesced_inputs')})
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
        pub = node.create_publisher(MagneticField, '/bench/field', 10)
        gpub = node.create_publisher(Float64MultiArray, '/bench/field_gradient', 10)
        cpub = node.create_publisher(PoseArray, '/bench/constraints', LATCHED)
        ex = rclpy.executors.SingleThreadedExecutor()
        ex.add_node(node)
        spin = threading.Thread(target=ex.spin, daemon=True)
        spin.start()
        P = np.array([c['position'] for c in s['contacts']])
        cpub.publish(geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0), 'prb_base'))
        deadline = time.time() + 20
        while (pub.get_subscription_count() == 0 or gpub.get_subscription_count() == 0) and time.time() < deadline:
            time.sleep(0.05)
        gpub.publish(mag.np_to_gradient(np.reshape(s['field_gradient'], (3, 3))))
        time.sleep(1.0)
        # warm-up
        run_rate(node, pub, 50, 1.0, received, sent, 10_000_000)
        jit = timer_jitter(100, min(10.0, args.seconds))
        print(f'baseline, this machine: a bare 100 Hz sleep loop (no ROS) has periods median {np.median(jit):.2f} ms, '
              f'p99 {np.percentile(jit, 99):.2f} ms, max {jit.max():.2f} ms (scheduling stalls bound every latency here)')
        c0 = dict(diag)
        seqs = run_rate(node, pub, 100, args.seconds, received, sent, 1)
        summarize(f'100 Hz for {args.seconds:.0f} s', seqs, sent, received, seqs[-1] - seqs[0] + 1 if seqs else 0)
        time.sleep(1.2)
        print(f'  estimator diagnostics over that run: estimates +{diag.get("estimates", 0) - c0.get("estimates", 0)}, '
              f'coalesced +{diag.get("coalesced_inputs", 0) - c0.get("coalesced_inputs", 0)} (newest field taken)')
        best = 100
        seq0 = 20_000_000
        for r in [float(v) for v in args.rates.split(',') if v]:
            seqs = run_rate(node, pub, r, args.rate_seconds, received, sent, seq0)
            seq0 += 10_000_000
            if summarize(f'{r:.0f} Hz for {args.rate_seconds:.0f} s', seqs, sent, received,
                         seqs[-1] - seqs[0] + 1 if seqs else 0) >= 0.99:
                best = r
            else:
                break
        print(f'highest rate sustained (>= 99 % answered): {best:.0f} Hz')
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
