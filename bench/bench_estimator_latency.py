"""
End-to-end latency of estimator_node over DDS against an echo node, like for like.

Both nodes run in their own processes (the echo node, bench/echo_node.py, answers each field with a
PoseStamped of the same stamp and does nothing else). One client process (spinning the nodes'
executor, in a thread of spin_once calls: the EventsExecutor's spin() would keep the interpreter
from the publishing thread) publishes `field` (stamped like real time: one period apart, unique per
field) at a fixed rate to one node at a time and receives, as raw CDR bytes (no deserialisation in
the client), every output that node publishes: the echo's pose; the estimator's contact wrenches,
tip wrench, tip pose, shape and markers. Latency = receipt of the estimate's last full-rate output
(prb/shape) − publish time of its field. The two nodes take turns in short blocks (echo, estimator,
echo, …) so that both see the same machine load. A slot the client itself missed (not scheduled in
time) is skipped, not sent late in a burst. `--baseline-root DIR` adds a third node to the turns:
estimator_node run from another checkout (e.g. `git worktree add DIR <commit>`), on the same
scenario and client, so that a change is compared with the code before it in the same run (the
machine's speed drifts between runs by more than many changes save).

Reports, per rate and node: fields sent, answered (per output topic), latency median / p99 /
max, the node process's CPU time per field (/proc: much less sensitive to other load than the
latency), the load average; the estimator's answered fraction relative to the echo's; writes JSON.

    .venv/bin/python bench/bench_estimator_latency.py [--rates 100,1000] [--seconds 20]
        [--block 5] [--executor single|events|multi] [--executors single,events]
        [--baseline-root DIR]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '88')

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import MagneticField  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

import benchlib  # noqa: E402
from msg_adapters import geometry as geo, magnetic as mag, time as tm  # noqa: E402
from prb_estimator.ros.bringup import Bringup  # noqa: E402
from prb_estimator.cli import api  # noqa: E402
from prb_estimator.ros.executors import make_executor  # noqa: E402

SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
RELIABLE = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
ESTIMATE_TOPICS = {
    'prb/contact_1/wrench': WrenchStamped,
    'prb/contact_2/wrench': WrenchStamped,
    'prb/tip_wrench': WrenchStamped,
    'prb/tip_pose': PoseStamped,
    'prb/shape': PathMsg,
}
LAST = 'prb/shape'          # published last of an estimate's full-rate outputs
_STAMP = struct.Struct('<iI')


def stamp_of(raw: bytes) -> int:
    """Header stamp (ns) of a serialized stamped message: right after the 4-byte CDR header."""
    sec, nsec = _STAMP.unpack_from(raw, 4)
    return sec * 1_000_000_000 + nsec


class Target:
    """One node under test: where its fields go and which of its outputs arrive when."""

    def __init__(
        self, client, name: str, ns: str, outputs: dict, last: str, counted: dict | None = None
    ):
        self.name, self.last = name, last
        self.pub = client.create_publisher(MagneticField, f'/{ns}/field', 10)
        self.received = {t: {} for t in outputs}
        self.counts = {t: 0 for t in (counted or {})}
        for topic, typ in outputs.items():
            client.create_subscription(
                typ, f'/{ns}/{topic}', self._receiver(self.received[topic]), RELIABLE, raw=True
            )
        for topic, typ in (counted or {}).items():
            client.create_subscription(
                typ, f'/{ns}/{topic}', self._counter(topic), RELIABLE, raw=True
            )
        self.runs = []
        self.pid = None

    @staticmethod
    def _receiver(store):
        def cb(raw):
            store[stamp_of(raw)] = time.perf_counter()
        return cb

    def _counter(self, topic):
        def cb(raw):
            self.counts[topic] += 1
        return cb


_TICK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process `pid` so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def thread_cpu_seconds(pid: int) -> dict:
    """
    `CPU` seconds of process `pid` per kind of thread.

    'executor' (the main thread, which spins the node and, in estimator_node, makes every estimate
    in the field's callback), 'dds' (Fast DDS's own threads, named dds.*), 'other' (any other
    thread).
    """
    out = {'executor': 0.0, 'dds': 0.0, 'other': 0.0}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/comm') as f:
                name = f.read().strip()
            with open(f'/proc/{pid}/task/{tid}/stat') as f:
                fields = f.read().rsplit(')', 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue                        # a thread that ended in between
        kind = 'executor' if int(tid) == pid else 'dds' if name.startswith('dds.') else 'other'
        out[kind] += (int(fields[11]) + int(fields[12])) / _TICK
    return out


def run_block(target: Target, rate_hz: float, seconds: float, sent: dict, seq0: int) -> dict:
    """Publish fields at rate_hz for `seconds`; the slots the client missed are skipped."""
    period = 1.0 / rate_hz
    period_ns = int(round(1e9 / rate_hz))
    counts0 = dict(target.counts)
    load0 = os.getloadavg()[0]
    cpu0 = cpu_seconds(target.pid)
    threads0 = thread_cpu_seconds(target.pid)
    machine0 = benchlib.cpu_times()
    t0 = time.perf_counter()
    k, seqs, slots = 0, [], 0
    while True:
        now = time.perf_counter()
        if now - t0 >= seconds:
            break
        target_t = t0 + k * period
        if target_t > now:
            time.sleep(target_t - now)
        elif now - target_t > period:
            k = int((now - t0) / period) + 1
            continue
        # stamps advance like the fields' real time (marker_rate)
        seq = seq0 + k * period_ns
        a = 2 * np.pi * k / 500.0
        B = [0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)]
        msg = mag.np_to_field(B, tm.ns_to_stamp(seq), 'world')
        sent[seq] = time.perf_counter()
        target.pub.publish(msg)
        seqs.append(seq)
        k += 1
    slots = k
    steal = benchlib.steal_percent(machine0, benchlib.cpu_times())
    time.sleep(0.5)                         # the last answers
    return {
        'seqs': seqs,
        'slots': slots,
        'loadavg_1min': [load0, os.getloadavg()[0]],
        'steal_percent': steal,
        'cpu_s': cpu_seconds(target.pid) - cpu0,
        'thread_cpu_s': {k: v - threads0[k] for k, v in thread_cpu_seconds(target.pid).items()},
        'counted': {t: target.counts[t] - counts0[t] for t in target.counts},
    }


def summarize(target: Target, blocks: list, sent: dict, seconds: float) -> dict:
    seqs = [s for b in blocks for s in b['seqs']]
    last = target.received[target.last]
    lat = np.array([last[s] - sent[s] for s in seqs if s in last])
    answered = {t: sum(1 for s in seqs if s in r) for t, r in target.received.items()}
    out = {
        'sent': len(seqs),
        'slots': sum(b['slots'] for b in blocks),
        'answered': answered,
        'answered_fraction': answered[target.last] / max(1, len(seqs)),
        'latency': benchlib.stats_ms(lat),
        'cpu_ms_per_field': 1e3 * sum(b['cpu_s'] for b in blocks) / max(1, len(seqs)),
        'thread_cpu_ms_per_field': {
            k: 1e3 * sum(b['thread_cpu_s'][k] for b in blocks) / max(1, len(seqs))
            for k in blocks[0]['thread_cpu_s']
        },
        'loadavg_1min': [
            round(min(b['loadavg_1min'][0] for b in blocks), 2),
            round(max(b['loadavg_1min'][1] for b in blocks), 2),
        ],
    }
    steals = [b['steal_percent'] for b in blocks if b['steal_percent'] is not None]
    if steals:
        # per block: the host's share of the CPU
        out['host_steal_percent'] = [min(steals), max(steals)]
    if target.counts:
        n = sum(b['counted'][t] for b in blocks for t in b['counted'])
        out['counted_per_s'] = {
            t: sum(b['counted'][t] for b in blocks) / seconds for t in target.counts
        }
        out['counted_total'] = n
    return out


def print_row(rate, name, r):
    L = r['latency']
    lat = (
        'nothing answered'
        if not L['n']
        else f'latency median {L["median_ms"]:.3f} ms, p99 {L["p99_ms"]:.3f} ms, max '
             f'{L["max_ms"]:.2f} ms'
    )
    extra = ''
    if 'counted_per_s' in r:
        extra = '; ' + ', '.join(f'{t} {v:.1f}/s' for t, v in r['counted_per_s'].items())
    print(
        f'  {rate:6.0f} Hz {name:9s}: sent {r["sent"]} (of {r["slots"]} slots), answered '
        f'{100 * r["answered_fraction"]:.2f} %, {lat}; node CPU {r["cpu_ms_per_field"]:.3f} ms '
        'per field sent '
        f'({", ".join(f"{k} {v:.3f}" for k, v in r["thread_cpu_ms_per_field"].items())}); '
        f'load {r["loadavg_1min"]}; host steal {r.get("host_steal_percent", "unknown")} %{extra}',
        flush=True,
    )


def versus_echo(r: dict, echo: dict) -> tuple[float, float | None]:
    """
    Return a node's summary against the echo's.

    (fraction of what the echo answered that it answered, its latency median minus the echo's, ms,
    or None when either answered nothing).
    """
    answered = r['answered_fraction'] / max(echo['answered_fraction'], 1e-12)
    both = r['latency']['n'] and echo['latency']['n']
    return answered, (r['latency']['median_ms'] - echo['latency']['median_ms']) if both else None


def wait_answers(target: Target, sent: dict, seq0: int, timeout: float = 30.0) -> bool:
    """Publish fields at 20 Hz until the target answers one (its start-up is over)."""
    deadline = time.time() + timeout
    k = 0
    while time.time() < deadline:
        seq = seq0 + k * 50_000_000
        sent[seq] = time.perf_counter()
        target.pub.publish(mag.np_to_field([0.0, 0.012, -0.004], tm.ns_to_stamp(seq), 'world'))
        time.sleep(0.05)
        if target.received[target.last]:
            return True
        k += 1
    return False


def measure(
    executor: str, rates, seconds: float, block: float, domain: int, baseline_root=None
) -> dict:
    s = SCENARIO
    params = api.scenario_node_values(s)
    extra = ['--executor', executor]
    estimators = [('estimator', 'bench', None)] + (
        [('baseline', 'bench_base', baseline_root)] if baseline_root else []
    )
    with Bringup(domain) as b:
        for _, ns, root in estimators:
            b.start(
                'estimator_node',
                'prb_estimator.ros.nodes.estimator_node',
                namespace=ns,
                params=params,
                extra_args=extra,
                source_root=root,
            )
        b.start('echo_node', 'bench.echo_node', namespace='bench_echo', extra_args=extra)
        rclpy.init()
        client = rclpy.create_node('latency_client')
        echo = Target(client, 'echo', 'bench_echo', {'echo/pose': PoseStamped}, 'echo/pose')
        echo.pid = b.procs['bench_echo/echo_node'].pid
        targets = [echo]
        for name, ns, _ in estimators:
            t = Target(client, name, ns, ESTIMATE_TOPICS, LAST, {'prb/markers': MarkerArray})
            t.pid, t.ns = b.procs[f'{ns}/estimator_node'].pid, ns
            targets.append(t)
        gpubs = [
            client.create_publisher(Float64MultiArray, f'/{t.ns}/field_gradient', 10)
            for t in targets[1:]
        ]
        cpubs = [
            client.create_publisher(PoseArray, f'/{t.ns}/constraints', LATCHED)
            for t in targets[1:]
        ]
        ex = make_executor(executor)       # the client spins like the nodes it measures
        ex.add_node(client)
        spinning = threading.Event()
        spinning.set()

        def spin():
            while spinning.is_set():
                ex.spin_once(timeout_sec=0.1)
        spin = threading.Thread(target=spin, daemon=True)
        spin.start()
        try:
            P = np.array([c['position'] for c in s['contacts']])
            deadline = time.time() + 30
            for gpub, cpub in zip(gpubs, cpubs):
                cpub.publish(
                    geo.np_to_pose_array(
                        P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0), 'prb_base'
                    )
                )
                while gpub.get_subscription_count() == 0 and time.time() < deadline:
                    time.sleep(0.05)
            for _ in range(3):
                for gpub in gpubs:
                    gpub.publish(mag.np_to_gradient(np.reshape(s['field_gradient'], (3, 3))))
                time.sleep(0.1)
            sent = {}
            block_ns = 10 ** 13                           # stamp range of one block (10 000 s)
            seq0 = block_ns
            for t in targets:
                if not wait_answers(t, sent, seq0):
                    raise SystemExit(f'{t.name} never answered; log:\n' + b.log_text(
                        'bench_echo/echo_node' if t is echo else f'{t.ns}/estimator_node'))
                seq0 += block_ns
            for t in targets:                             # warm-up at the highest rate
                run_block(t, max(rates), 1.0, sent, seq0)
                seq0 += block_ns
            out = {}
            for rate in rates:
                blocks = {t.name: [] for t in targets}
                n_blocks = max(1, int(round(seconds / block)))
                for _ in range(n_blocks):
                    for t in targets:
                        blocks[t.name].append(run_block(t, rate, seconds / n_blocks, sent, seq0))
                        seq0 += block_ns
                res = {t.name: summarize(t, blocks[t.name], sent, seconds) for t in targets}
                e, m = res['echo'], res['estimator']
                res['estimator_answered_vs_echo'], diff = versus_echo(m, e)
                if diff is not None:
                    res['median_difference_ms'] = diff
                for t in targets:
                    print_row(rate, t.name, res[t.name])
                print(
                    f'  {rate:6.0f} Hz: estimator answered '
                    f'{100 * res["estimator_answered_vs_echo"]:.2f} % of what '
                    'the echo answered; median difference '
                    f'{diff if diff is not None else float("nan"):.3f} ms',
                    flush=True,
                )
                base = res.get('baseline')
                if base is not None:
                    answered, diff = versus_echo(base, e)
                    if diff is not None and m['latency']['n']:
                        res['baseline_median_difference_ms'] = diff
                        print(
                            f'  {rate:6.0f} Hz: baseline ({baseline_root}) answered '
                            f'{100 * answered:.2f} % of what '
                            f'the echo answered; median difference {diff:.3f} ms; estimator − '
                            'baseline '
                            f'{m["latency"]["median_ms"] - base["latency"]["median_ms"]:+.3f} ms, '
                            'node CPU per '
                            f'field {m["cpu_ms_per_field"] - base["cpu_ms_per_field"]:+.3f} ms',
                            flush=True,
                        )
                out[f'{rate:g}'] = res
        finally:
            spinning.clear()
            spin.join()
            ex.shutdown()
            client.destroy_node()
            rclpy.shutdown()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', default='100,1000', help='field rates, Hz (comma separated)')
    ap.add_argument('--seconds', type=float, default=20.0, help='per rate and node')
    ap.add_argument('--block', type=float, default=5.0, help='seconds of one turn of a node')
    ap.add_argument(
        '--executor', default=None, help="executor of both nodes (default: estimator_node's)"
    )
    ap.add_argument(
        '--executors',
        default=None,
        help='compare executors: comma-separated names, each measured in its own bringup',
    )
    ap.add_argument(
        '--baseline-root',
        default=None,
        help='a checkout of this project (e.g. a git worktree of an older commit) whose '
             'estimator_node '
        'takes turns with this one in the same run',
    )
    benchlib.add_json_argument(ap, 'bench_estimator_latency')
    args = ap.parse_args(argv)
    from prb_estimator.ros.executors import ESTIMATOR_EXECUTOR as DEFAULT_EXECUTOR, EXECUTORS
    names = (args.executors.split(',') if args.executors else [args.executor or DEFAULT_EXECUTOR])
    for n in names:
        if n not in EXECUTORS:
            print(f'[error] executor {n!r} is not one of {", ".join(EXECUTORS)}', file=sys.stderr)
            return 2
    rates = [float(r) for r in args.rates.split(',') if r]
    if (
        args.baseline_root
        and not (Path(args.baseline_root) / 'prb_estimator/ros/nodes/estimator_node.py').is_file()
    ):
        print(
            f'[error] --baseline-root {args.baseline_root}: no '
            'prb_estimator/ros/nodes/estimator_node.py there',
            file=sys.stderr,
        )
        return 2
    run = benchlib.Run('bench_estimator_latency', argv if argv is not None else sys.argv[1:])
    domain = int(os.environ['ROS_DOMAIN_ID'])
    results = {'default_executor': DEFAULT_EXECUTOR, 'executors': {}}
    if args.baseline_root:
        results['baseline_root'] = str(Path(args.baseline_root).resolve())
        results['baseline_commit'] = benchlib.git_commit(args.baseline_root)
    for n in names:
        print(
            f'executor {n}: {args.seconds:g} s per rate and node in blocks of {args.block:g} s',
            flush=True,
        )
        results['executors'][n] = measure(
            n, rates, args.seconds, args.block, domain, args.baseline_root
        )
    run.write(results, args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
