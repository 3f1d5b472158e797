"""
Bag benchmarks: offline replay speed and the recorder's cost per message.

    .venv/bin/python bench/bench_bag.py [--quick] [--no-record]

Replay: a synthetic bag of N fields (the example scenario with a slowly varying field, so the
warm start works as live) is replayed R times; frames/s (median over runs) and the per-frame
time (median, p99) are set against the baseline of the same run, the bare EstimatorSession loop
on the same fields (no bag, no messages).

Writer: BagWriter.write alone, per message (median, p99).

Record: a publisher process sends WrenchStamped at 1 kHz and nav_msgs/Path (25 poses) at 100 Hz
for a few seconds; this process receives them with (a) BagRecorder, (b) a raw subscription that
drops the bytes (the baseline: what receiving alone costs). Reported: CPU µs per message of this
process (process_time / messages, median over repetitions), its ratio to the baseline, and
messages lost. Uses ROS_DOMAIN_ID 76, loopback discovery.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
DOMAIN = 76
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(DOMAIN)

import numpy as np  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from msg_adapters import geometry as geo, magnetic as mag, time as tm  # noqa: E402
from prb_estimator.cli import api  # noqa: E402
from prb_estimator.ros.bag.replay import load_values, replay, session_from_values  # noqa: E402
from prb_estimator.ros.bag.writer import BagWriter, default_qos  # noqa: E402

SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())


def values():
    return load_values(None, api.scenario_node_values(SCENARIO))


def fields(n):
    return [np.asarray(SCENARIO['field']) * (1.0 + 0.2 * np.sin(k / 20.0)) for k in range(n)]


def make_bag(path, n):
    w = BagWriter(path)
    w.add_topic('/constraints', 'geometry_msgs/msg/PoseArray', [default_qos(True, True, 1)])
    w.add_topic('/field_gradient', 'std_msgs/msg/Float64MultiArray')
    w.add_topic('/field', 'sensor_msgs/msg/MagneticField')
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    t0 = 1_700_000_000_000_000_000
    w.write(
        '/constraints',
        serialize_message(
            geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0), 'prb_base')
        ),
        t0,
    )
    w.write(
        '/field_gradient',
        serialize_message(mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))),
        t0 + 1,
    )
    for k, B in enumerate(fields(n)):
        t = t0 + 10_000_000 * (k + 1)          # 100 Hz, as coil_field_node publishes
        w.write('/field', serialize_message(mag.np_to_field(B, tm.ns_to_stamp(t), 'world')), t)
    w.close()


def bench_replay(n, runs):
    tmp = Path(tempfile.mkdtemp(prefix='bench_bag_'))
    try:
        make_bag(tmp / 'in', n)
        v = values()
        base_fps, base_ft = [], []
        P = np.array([c['position'] for c in SCENARIO['contacts']])
        for _ in range(runs):                  # baseline: the bare estimation step
            ses = session_from_values(v)
            ses.on_constraints(P, np.stack([np.eye(3)] * 2), 'prb_base')
            ses.on_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
            ft = []
            t0 = time.perf_counter()
            for B in fields(n):
                t = time.perf_counter()
                ses.on_field(B, 'world', 0)
                ft.append(time.perf_counter() - t)
            base_fps.append(n / (time.perf_counter() - t0))
            base_ft += ft
        fps, tot, ft_all, rt = [], [], [], []
        for r in range(runs):
            st = replay(tmp / 'in', tmp / f'out{r}', v)
            assert st.estimates == n, st.summary()
            fps.append(st.frames_per_s)
            tot.append(n / st.total_s)
            rt.append(st.realtime_factor)
            ft_all += st.frame_times
        ms = lambda a, q: float(np.percentile(np.asarray(a) * 1e3, q))   # noqa: E731
        print(f'replay, {n} fields at 100 Hz, {runs} runs')
        print(
            f'  baseline EstimatorSession.on_field   : {statistics.median(base_fps):8.1f} '
            'frames/s   '
            f'per frame median {ms(base_ft, 50):.3f} ms, p99 {ms(base_ft, 99):.3f} ms'
        )
        print(f'  replay estimation pass               : {statistics.median(fps):8.1f} frames/s   '
              f'per frame median {ms(ft_all, 50):.3f} ms, p99 {ms(ft_all, 99):.3f} ms   '
              f'(ratio to baseline {statistics.median(fps) / statistics.median(base_fps):.2f})')
        print(f'  replay end to end (read+solve+write) : {statistics.median(tot):8.1f} frames/s   '
              f'= {statistics.median(rt):.1f}x real time for the estimation pass')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


PUBLISHER = r'''
import sys, time, numpy as np, rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Path
sys.path.insert(0, sys.argv[3])
from msg_adapters import geometry as geo, time as tm
seconds, tag = float(sys.argv[1]), sys.argv[2]
rclpy.init()
n = rclpy.create_node('bench_bag_pub')
pw = n.create_publisher(WrenchStamped, '/bench/fixture_1/wrench', 100)
pp = n.create_publisher(Path, '/bench/tracker/shape', 100)
deadline = time.monotonic() + 20
while (pw.get_subscription_count() < 1 or pp.get_subscription_count() < 1) \
            and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(1.0)
P = np.stack([np.linspace(0, 0.08, 25), np.zeros(25), np.zeros(25)], 1)
path = geo.np_to_path(P, np.stack([np.eye(3)] * 25), tm.ns_to_stamp(1), 'prb_base')
w = geo.wrench_stamped([0, 0.1, 0], [0, 0, 0], tm.ns_to_stamp(1), 'fixture_1')
nw = npth = 0
t0 = time.monotonic()
while time.monotonic() - t0 < seconds:
    k = int((time.monotonic() - t0) * 1000)
    while nw <= k:
        pw.publish(w); nw += 1
        if nw % 10 == 0:
            pp.publish(path); npth += 1
    time.sleep(0.0005)
time.sleep(0.5)
print(f'{tag} {nw} {npth}', flush=True)
'''


def bench_record(seconds, reps):
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import SingleThreadedExecutor
    from prb_estimator.ros.bag.record import BagRecorder
    rclpy.init()
    results = {'baseline': [], 'recorder': []}
    loss = {'baseline': [], 'recorder': []}
    tmp = Path(tempfile.mkdtemp(prefix='bench_rec_'))
    try:
        for rep in range(reps):
            for mode in ('baseline', 'recorder'):
                node = rclpy.create_node(f'bench_rec_{mode}_{rep}')
                got = [0]
                rec = None
                if mode == 'recorder':
                    rec = BagRecorder(
                        node,
                        tmp / f'b{rep}',
                        topics=['fixture_{i}/wrench', 'tracker/shape'],
                        namespace='bench',
                    )
                else:
                    def cb(_data):
                        got[0] += 1
                    node.create_subscription(
                        WrenchStamped, '/bench/fixture_1/wrench', cb, 100, raw=True
                    )
                    node.create_subscription(PathMsg, '/bench/tracker/shape', cb, 100, raw=True)
                ex = SingleThreadedExecutor()
                ex.add_node(node)
                pub = subprocess.Popen(
                    [sys.executable, '-c', PUBLISHER, str(seconds), mode, str(ROOT)],
                    stdout=subprocess.PIPE,
                    env=dict(os.environ),
                    text=True,
                )
                # spin until the publisher reports; count CPU only while messages flow
                c0 = None
                n_before = 0
                while pub.poll() is None:
                    ex.spin_once(timeout_sec=0.01)
                    n = got[0] if rec is None else sum(rec.counts.values())
                    if c0 is None and n > 0:
                        c0, n_before = time.process_time(), n
                t_end = time.monotonic() + 0.3
                while time.monotonic() < t_end:
                    ex.spin_once(timeout_sec=0.01)
                c1 = time.process_time()
                n = got[0] if rec is None else sum(rec.counts.values())
                out = pub.stdout.read().split()
                sent = int(out[1]) + int(out[2])
                if rec is not None:
                    rec.close()
                ex.remove_node(node)
                node.destroy_node()
                if c0 is None:
                    raise SystemExit(f'{mode}: nothing received')
                results[mode].append((c1 - c0) / max(1, n - n_before) * 1e6)
                loss[mode].append(sent - n)
        print(
            f'record, WrenchStamped 1 kHz + Path(25) 100 Hz for {seconds:.0f} s, {reps} '
            'repetitions'
        )
        b, r = statistics.median(results['baseline']), statistics.median(results['recorder'])
        print(
            f'  baseline raw subscription (drop)     : {b:7.1f} µs CPU per message, lost '
            f'{loss["baseline"]}'
        )
        print(
            f'  BagRecorder (mcap, flush every 1 s)  : {r:7.1f} µs CPU per message, lost '
            f'{loss["recorder"]} '
            f'(ratio {r / b:.2f}; overhead {r - b:.1f} µs per message)'
        )
    finally:
        rclpy.try_shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def bench_writer(n):
    """Time the bag writer alone: what the recorder adds per message besides the callback."""
    tmp = Path(tempfile.mkdtemp(prefix='bench_w_'))
    try:
        w = BagWriter(tmp / 'w')
        w.add_topic('/w', 'geometry_msgs/msg/WrenchStamped')
        w.add_topic('/p', 'nav_msgs/msg/Path')
        d = serialize_message(geo.wrench_stamped([0, 1, 0], [0, 0, 0], tm.ns_to_stamp(1), 'f'))
        P = np.stack([np.linspace(0, 0.08, 25), np.zeros(25), np.zeros(25)], 1)
        dp = serialize_message(
            geo.np_to_path(P, np.stack([np.eye(3)] * 25), tm.ns_to_stamp(1), 'prb_base')
        )
        out = {}
        for topic, data in (('/w', d), ('/p', dp)):
            ts = []
            for k in range(n):
                t = time.perf_counter()
                w.write(topic, data, k)
                ts.append(time.perf_counter() - t)
            out[topic] = (len(data), np.median(ts) * 1e6, np.percentile(ts, 99) * 1e6)
        w.close()
        print('bag writer alone (mcap, in memory until a chunk fills or flushes)')
        for name, topic in (('WrenchStamped', '/w'), ('Path (25 poses)', '/p')):
            b, med, p99 = out[topic]
            print(f'  {name:16s} {b:5d} B: median {med:.1f} µs, p99 {p99:.1f} µs per message')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--no-record', action='store_true')
    a = ap.parse_args()
    bench_replay(200 if a.quick else 1000, 2 if a.quick else 3)
    bench_writer(2000 if a.quick else 20000)
    if not a.no_record:
        bench_record(2.0 if a.quick else 4.0, 1 if a.quick else 3)


if __name__ == '__main__':
    main()
