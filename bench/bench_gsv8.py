"""
Benchmark the GSV-8 parser, k3d40_node's CPU use and its reconnect time.

GSV-8 benchmarks: parser throughput against a naive byte-by-byte parser (same run), the
k3d40_node's CPU use at 1 kHz from the emulator, and its reconnect time after unplug/replug.

    .venv/bin/python bench/bench_gsv8.py [--quick] [--no-node]

Uses ROS_DOMAIN_ID (51 when unset) and loopback discovery.
"""
from __future__ import annotations

import argparse
import os
import random
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prb_estimator.core.gsv8 import protocol as P  # noqa: E402

DOMAIN = int(os.environ.get('ROS_DOMAIN_ID', '51'))   # a concurrent run elsewhere uses its own


# --------------------------------------------------------------------- naive baseline
class NaiveParser:
    """
    Byte-by-byte state machine with a per-byte CRC update.

    The straightforward way to write it.
    """

    def __init__(self):
        self.state = 0
        self.frame = bytearray()
        self.need = 0
        self.frames = []

    def feed(self, data):
        out = []
        for b in data:
            if self.state == 0:
                if b == 0xAA:
                    self.frame = bytearray([b])
                    self.state = 1
            elif self.state == 1:
                self.frame.append(b)
                self.hdr = b
                self.state = 2
            elif self.state == 2:
                self.frame.append(b)
                crc = (self.hdr >> 4) & 3 == 3
                if self.hdr >> 6 == 0:
                    size = {1: 2, 2: 3, 3: 4}.get((b >> 4) & 7, 0)
                    self.need = 4 + ((self.hdr & 15) + 1) * size + (2 if crc else 0)
                else:
                    self.need = 4 + (self.hdr & 15) + (1 if crc else 0)
                self.state = 3
            else:
                self.frame.append(b)
                if len(self.frame) == self.need:
                    self.state = 0
                    fr = bytes(self.frame)
                    if fr[-1] != 0x85:
                        continue
                    if (self.hdr >> 4) & 3 == 3:
                        crc = 0xFFFF
                        for x in fr[1:-1]:
                            crc ^= x
                            for _ in range(8):
                                crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
                        if crc != 0:
                            continue
                    n = (self.hdr & 15) + 1
                    out.append(struct.unpack('>%df' % n, fr[3:3 + 4 * n]))
        return out


def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))]


def bench_parser(n_frames: int, repeats: int) -> None:
    rnd = random.Random(1)
    frames = [
        P.encode_measurement([rnd.uniform(-3, 3) for _ in range(3)], P.FLOAT32, checksum=True)
        for _ in range(n_frames)
    ]
    stream = b''.join(frames)
    print(f'parser: {n_frames} frames of 3-channel float32 + CRC-16 ({len(frames[0])} bytes), '
          f'median / p99 over {repeats} repeats')
    P.StreamParser().feed(frames[0])          # build the CRC word table outside the timing
    short = stream[:len(frames[0]) * max(1000, n_frames // 20)]       # the naive parser is slow
    variants = [('StreamParser, 4096-byte reads', P.StreamParser, 4096, stream),
                ('StreamParser,   64-byte reads', P.StreamParser, 64, stream),
                ('StreamParser,   18-byte reads', P.StreamParser, 18, stream),
                ('naive byte-by-byte, 4096-byte reads', NaiveParser, 4096, short)]
    rates = {v[0]: [] for v in variants}
    for _ in range(repeats):                 # interleaved, so machine load hits all alike
        for name, make, chunk, data in variants:
            p = make()
            t = time.perf_counter()
            n = 0
            for k in range(0, len(data), chunk):
                n += len(p.feed(data[k:k + chunk]))
            dt = time.perf_counter() - t
            assert n == len(data) // len(frames[0]), (name, n)
            rates[name].append(n / dt)
    med = {k: statistics.median(v) for k, v in rates.items()}
    for name, *_ in variants:
        # p99 of the time per frame = the 1st percentile of the rate
        print(f'  {name:38s} {med[name]:12,.0f} frames/s (p99 {_pct(rates[name], 1):12,.0f})')
    fast, naive = med[variants[0][0]], med[variants[-1][0]]
    print(f'  ratio StreamParser/naive (4096-byte reads): {fast / naive:.1f}x; '
          f'target >= 50,000 frames/s: {"met" if fast >= 50000 else "NOT met"}')


# --------------------------------------------------------------------------- node CPU
def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')   # utime + stime


def bench_node(seconds: float, replugs: int) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from geometry_msgs.msg import WrenchStamped

    from prb_estimator.ros.bringup import Bringup
    from prb_estimator.core.gsv8.emulator import Gsv8Emulator

    tmp = tempfile.TemporaryDirectory(prefix='bench_gsv8_')
    emu = Gsv8Emulator(link=os.path.join(tmp.name, 'gsv8'), rate=1000.0, checksum=True, channels=3)
    emu.set_forces([0.5, -1.0, 2.0])
    emu.start()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node('bench_gsv8_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    arrivals = []
    node.create_subscription(
        WrenchStamped,
        '/bench/wrench',
        lambda m: arrivals.append(time.monotonic()),
        QoSProfile(depth=1000),
    )

    def spin(sec):
        t_end = time.monotonic() + sec
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.01)

    try:
        with Bringup(DOMAIN, log_dir=tmp.name) as b:
            proc = b.start(
                'k3d40',
                'prb_estimator.ros.nodes.k3d40_node',
                namespace='bench',
                params={'port': emu.path, 'data_timeout': 0.5, 'reconnect_interval': 0.1},
            )
            t_end = time.monotonic() + 20
            while not arrivals and time.monotonic() < t_end:
                spin(0.1)
            if not arrivals:
                print('node: no messages; log:\n' + b.log_text('bench/k3d40'))
                return
            spin(1.0)
            n0, c0, w0 = len(arrivals), _cpu_seconds(proc.pid), time.monotonic()
            spin(seconds)
            n1, c1, w1 = len(arrivals), _cpu_seconds(proc.pid), time.monotonic()
            print(
                'node at 1 kHz (3-ch float32 + CRC, one WrenchStamped per frame, one '
                'subscriber): '
                f'CPU {100 * (c1 - c0) / (w1 - w0):.1f} % of one core over {w1 - w0:.1f} s; '
                f'{(n1 - n0) / (w1 - w0):.0f} msgs/s received'
            )
            times = []
            for _ in range(replugs):
                emu.unplug()
                spin(0.5)
                t_replug = time.monotonic()
                emu.replug()
                k = len(arrivals)
                t_end = t_replug + 10
                while len(arrivals) == k and time.monotonic() < t_end:
                    ex.spin_once(timeout_sec=0.005)
                if len(arrivals) > k:
                    times.append(arrivals[k] - t_replug)
                spin(0.5)
            if times:
                print(f'reconnect (replug -> first wrench message) over {len(times)} replugs: '
                      f'median {statistics.median(times):.3f} s, max {max(times):.3f} s '
                      f'(reconnect_interval 0.1 s)')
            else:
                print('reconnect: no message after replug')
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        emu.close()
        tmp.cleanup()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--no-node', action='store_true')
    a = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(DOMAIN)
    bench_parser(5000 if a.quick else 50000, 5 if a.quick else 11)
    if not a.no_node:
        bench_node(3.0 if a.quick else 10.0, 2 if a.quick else 5)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
