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
machine's speed drifts between runs by more than many changes save). Field stamps follow the wall
clock (the nodes' stamp window): one period apart within a block, unique per field.

`--kernels compiled|pure|both`: the estimate kernels of estimator_node (PRB_ESTIMATOR_KERNELS in
its environment); `both` runs two estimator_node processes, `estimator` with the compiled kernels
and `estimator_pure` with the pure ones, taking turns with the echo (and a baseline) in the same
blocks. `--mode fused`: the estimator nodes run with `mode: fused` (the fixtures from the
constraints with constraint_sigma, the tracked shape with shape_sigma) and the client is also the
camera: from a thread of its own it publishes a tracked shape (nav_msgs/Path in prb_base on
`<ns>/tracker/shape`, stamped by the wall clock) to every estimator node at `--shape-rate` Hz
throughout the run, the shape the positions-only session estimates for the scenario, with 0.1 mm of
Gaussian noise per point redrawn per message (fixed seed); the echo gets the same fields. Its JSON
goes to bench/results/bench_estimator_latency_fused.json by default.

Reports, per rate and node: fields sent, answered (per output topic), latency median / p99 /
max, the node process's CPU time per field (/proc: much less sensitive to other load than the
latency), the load average; per estimator node its answered fraction relative to the echo's and
its median and p99 minus the echo's; the kernels each node ran (its environment, its diagnostics'
`kernels` and its log); writes JSON.

    .venv/bin/python bench/bench_estimator_latency.py [--rates 100,1000] [--seconds 20]
        [--block 5] [--executor single|events|multi] [--executors single,events]
        [--baseline-root DIR] [--kernels compiled|pure|both] [--mode constraints|fused]
        [--shape-rate 30]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import re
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
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray, PoseStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import MagneticField  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

import benchlib  # noqa: E402
from msg_adapters import geometry as geo, magnetic as mag, time as tm  # noqa: E402
from msg_adapters.estimate import covariance_topic  # noqa: E402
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
MODES = ('constraints', 'fused')
SHAPE_NOISE = 1e-4          # m, per point and coordinate of the tracked shape
# what each estimator node's diagnostics say, kept in the results
DIAGNOSTIC_KEYS = re.compile(r'kernels|estimates$|rejected_inputs|not_converged|accepted\.|'
                             r'last_rejection')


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
        self.received_bytes = 0             # serialized bytes of every output received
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

    def _receiver(self, store):
        def cb(raw):
            store[stamp_of(raw)] = time.perf_counter()
            self.received_bytes += len(raw)
        return cb

    def _counter(self, topic):
        def cb(raw):
            self.counts[topic] += 1
            self.received_bytes += len(raw)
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


def run_block(target: Target, rate_hz: float, seconds: float, sent: dict) -> dict:
    """
    Publish fields at rate_hz for `seconds`; the slots the client missed are skipped.

    Slot k is stamped the wall clock at the block's start + k periods (when it is sent), so every
    stamp is unique in the run and inside the node's stamp window.
    """
    period = 1.0 / rate_hz
    period_ns = int(round(1e9 / rate_hz))
    counts0 = dict(target.counts)
    load0 = os.getloadavg()[0]
    cpu0 = cpu_seconds(target.pid)
    threads0 = thread_cpu_seconds(target.pid)
    machine0 = benchlib.cpu_times()
    seq0 = max(time.time_ns(), max(sent, default=0) + period_ns)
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


def latencies(target: Target, blocks: list, sent: dict) -> np.ndarray:
    """Return, in seconds and in send order, how long each answered field of `blocks` took."""
    last = target.received[target.last]
    return np.array([last[s] - sent[s] for b in blocks for s in b['seqs'] if s in last])


def summarize(target: Target, blocks: list, sent: dict, seconds: float) -> dict:
    seqs = [s for b in blocks for s in b['seqs']]
    lat = latencies(target, blocks, sent)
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


def against_echo(r: dict, echo: dict) -> dict:
    """Return a node against the echo: answered fraction, median and p99 differences (ms)."""
    answered, diff = versus_echo(r, echo)
    both = r['latency']['n'] and echo['latency']['n']
    return {
        'answered_vs_echo': answered,
        'median_difference_ms': diff,
        'p99_difference_ms': (r['latency']['p99_ms'] - echo['latency']['p99_ms']) if both
        else None,
    }


def wait_answers(target: Target, sent: dict, timeout: float = 120.0) -> bool:
    """
    Publish fields at 20 Hz until the target answers one (its start-up is over).

    Up to `timeout` s: a node with compiled kernels estimates once they are compiled (or loaded
    from numba's cache).
    """
    deadline = time.time() + timeout
    while time.time() < deadline:
        seq = max(time.time_ns(), max(sent, default=0) + 1)
        sent[seq] = time.perf_counter()
        target.pub.publish(mag.np_to_field([0.0, 0.012, -0.004], tm.ns_to_stamp(seq), 'world'))
        time.sleep(0.05)
        if target.received[target.last]:
            return True
    return False


class Camera:
    """
    The tracked shape as a camera sends it, to every fused node, from a thread of its own.

    At `rate_hz` (the slots it missed skipped), the same message to every node, stamped by the wall
    clock when it is sent (benchlib.NoisyShapes: the noise redrawn per message).
    """

    def __init__(self, client, namespaces, shapes: benchlib.NoisyShapes, rate_hz: float):
        self.pubs = [client.create_publisher(PathMsg, f'/{ns}/tracker/shape', RELIABLE)
                     for ns in namespaces]
        self.shapes, self.period = shapes, 1.0 / rate_hz
        self.sent, self.seconds = 0, 0.0
        self._running = threading.Event()
        self._thread = threading.Thread(target=self._run, name='camera', daemon=True)

    def start(self) -> None:
        self._running.set()
        self._thread.start()

    def stop(self) -> None:
        if self._running.is_set():
            self._running.clear()
            self._thread.join()

    def _run(self) -> None:
        t0, k = time.perf_counter(), 0
        while self._running.is_set():
            self.seconds = time.perf_counter() - t0
            now = time.perf_counter()
            due = t0 + k * self.period
            if due > now:
                time.sleep(due - now)
            elif now - due > self.period:
                k = int((now - t0) / self.period) + 1
                continue
            msg = self.shapes.message(time.time_ns())
            for pub in self.pubs:
                pub.publish(msg)
            self.sent += 1
            k += 1


class DiagnosticsWatch:
    """The newest values each node's statuses on /diagnostics gave (kernels, counters)."""

    def __init__(self, client):
        self.values: dict[str, dict] = {}
        client.create_subscription(DiagnosticArray, '/diagnostics', self._on, 10)

    def _on(self, msg) -> None:
        for st in msg.status:
            self.values.setdefault(st.name, {}).update({kv.key: kv.value for kv in st.values})

    def of(self, ns: str, node: str = 'estimator_node') -> dict:
        """Return the kept keys of the statuses of node `ns`/`node`."""
        out = {}
        for name, vals in self.values.items():
            if name.startswith(f'{ns}/{node}:'):
                out.update({k: v for k, v in vals.items() if DIAGNOSTIC_KEYS.search(k)})
        return out


def estimators_under_test(kernels: list, baseline_root=None) -> list:
    """
    Return (name, namespace, source root, kernels) of each estimator_node to measure.

    `estimator` runs the first kernels asked for; any other is `estimator_<kernels>`; the baseline
    runs the first ones too.
    """
    out = [('estimator', 'bench', None, kernels[0])]
    out += [(f'estimator_{k}', f'bench_{k}', None, k) for k in kernels[1:]]
    if baseline_root:
        out.append(('baseline', 'bench_base', baseline_root, kernels[0]))
    return out


def start_nodes(b: Bringup, executor: str, estimators: list, mode: str = 'constraints',
                env: dict | None = None, prefix: list | None = None) -> dict:
    """
    Start the nodes under test in bringup `b`; return their process ids by namespace.

    Every estimator_node of `estimators` (estimators_under_test) on the scenario, and the echo
    node (namespace `bench_echo`), all with `executor`. `env` and `prefix` as for Bringup.start
    (e.g. a host of prb_estimator.lab.network).
    """
    params = {**api.scenario_node_values(SCENARIO),
              **({'mode': mode} if mode != 'constraints' else {})}
    extra = ['--executor', executor]
    where = {'prefix': prefix} if prefix else {}
    pids = {}
    for _, ns, root, kern in estimators:
        pids[ns] = b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace=ns,
            params=params,
            extra_args=extra,
            source_root=root,
            env={**(env or {}), 'PRB_ESTIMATOR_KERNELS': kern},
            **where,
        ).pid
    pids['bench_echo'] = b.start('echo_node', 'bench.echo_node', namespace='bench_echo',
                                 extra_args=extra, env=env, **where).pid
    return pids


def measure(
    executor: str, rates, seconds: float, block: float, domain: int, baseline_root=None,
    kernels=('compiled',), mode: str = 'constraints', shape_rate: float = 30.0,
    nodes: dict | None = None,
) -> dict:
    """
    Measure every node at every rate in one bringup; return the results per rate.

    `nodes` (a dict) gets, per node under test, what it ran: its namespace, the kernels its
    environment asked for, what its diagnostics and log said.
    """
    estimators = estimators_under_test(list(kernels), baseline_root)
    with Bringup(domain) as b:
        pids = start_nodes(b, executor, estimators, mode)
        return run_client(executor, rates, seconds, block, estimators, pids, mode, shape_rate,
                          nodes, b.log_text, baseline_root)


def run_client(
    executor: str, rates, seconds: float, block: float, estimators: list, pids: dict,
    mode: str = 'constraints', shape_rate: float = 30.0, nodes: dict | None = None,
    log_text=lambda key: '', baseline_root=None, traffic: dict | None = None,
    raw: dict | None = None,
) -> dict:
    """
    Measure the running nodes (start_nodes) from this process, the client; results per rate.

    `pids`: the nodes' process ids by namespace (their CPU time from /proc); `log_text(key)`:
    a node's log by its bringup key; `nodes` as for :func:`measure`. `traffic` (a dict) gets
    what the client sent and received over the whole run: fields published, the bytes of one
    serialized field, and the serialized bytes of every output received. `raw` (a dict) gets,
    per rate and node, the fields sent and the latencies (s) of those answered (to pool runs).
    """
    s = SCENARIO
    fused = mode == 'fused'
    rclpy.init()
    client = rclpy.create_node('latency_client')
    echo = Target(client, 'echo', 'bench_echo', {'echo/pose': PoseStamped}, 'echo/pose')
    echo.pid = pids['bench_echo']
    targets = [echo]
    counted = {'prb/markers': MarkerArray}
    if fused:
        counted.update({covariance_topic(k + 1): Float64MultiArray
                        for k in range(len(s['contacts']))})
    for name, ns, _, kern in estimators:
        t = Target(client, name, ns, ESTIMATE_TOPICS, LAST, counted)
        t.pid, t.ns, t.kernels = pids[ns], ns, kern
        targets.append(t)
    diagnostics = DiagnosticsWatch(client)
    gpubs = [
        client.create_publisher(Float64MultiArray, f'/{t.ns}/field_gradient', 10)
        for t in targets[1:]
    ]
    cpubs = [
        client.create_publisher(PoseArray, f'/{t.ns}/constraints', LATCHED)
        for t in targets[1:]
    ]
    camera = Camera(
        client, [t.ns for t in targets[1:]],
        benchlib.NoisyShapes(benchlib.scenario_shape(s), SHAPE_NOISE, seed=7), shape_rate,
    ) if fused else None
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
        if camera is not None:
            camera.start()
        sent = {}
        for t in targets:
            if not wait_answers(t, sent):
                raise SystemExit(f'{t.name} never answered; log:\n' + log_text(
                    'bench_echo/echo_node' if t is echo else f'{t.ns}/estimator_node'))
        for t in targets:                             # warm-up at the highest rate
            run_block(t, max(rates), 1.0, sent)
        out = {}
        for rate in rates:
            blocks = {t.name: [] for t in targets}
            n_blocks = max(1, int(round(seconds / block)))
            for _ in range(n_blocks):
                for t in targets:
                    blocks[t.name].append(run_block(t, rate, seconds / n_blocks, sent))
            res = {t.name: summarize(t, blocks[t.name], sent, seconds) for t in targets}
            if raw is not None:
                raw[f'{rate:g}'] = {t.name: {
                    'sent': res[t.name]['sent'],
                    'latency_s': latencies(t, blocks[t.name], sent).tolist()} for t in targets}
            e, m = res['echo'], res['estimator']
            res['versus_echo'] = {t.name: against_echo(res[t.name], e) for t in targets[1:]}
            res['estimator_answered_vs_echo'], diff = versus_echo(m, e)
            if diff is not None:
                res['median_difference_ms'] = diff
                res['p99_difference_ms'] = res['versus_echo']['estimator']['p99_difference_ms']
            for t in targets:
                print_row(rate, t.name, res[t.name])
            for t in targets[1:]:
                v = res['versus_echo'][t.name]
                # (the baseline's own code decides whether it has compiled kernels)
                src = f' ({baseline_root}, PRB_ESTIMATOR_KERNELS={t.kernels})' \
                    if t.name == 'baseline' else f' ({t.kernels} kernels)'
                print(
                    f'  {rate:6.0f} Hz: {t.name}{src} answered '
                    f'{100 * v["answered_vs_echo"]:.2f} % of what the echo answered; median '
                    f'difference {_ms(v["median_difference_ms"])} ms, p99 difference '
                    f'{_ms(v["p99_difference_ms"])} ms',
                    flush=True,
                )
            for t in targets[2:]:
                o = res[t.name]
                if not (m['latency']['n'] and o['latency']['n']):
                    continue
                if t.name == 'baseline':
                    res['baseline_median_difference_ms'] = \
                        res['versus_echo']['baseline']['median_difference_ms']
                print(
                    f'  {rate:6.0f} Hz: estimator − {t.name}: median '
                    f'{m["latency"]["median_ms"] - o["latency"]["median_ms"]:+.3f} ms, p99 '
                    f'{m["latency"]["p99_ms"] - o["latency"]["p99_ms"]:+.3f} ms, node CPU per '
                    f'field {m["cpu_ms_per_field"] - o["cpu_ms_per_field"]:+.3f} ms',
                    flush=True,
                )
            out[f'{rate:g}'] = res
        if nodes is not None:
            time.sleep(1.2)                            # a diagnostics period after the last
            for t in targets[1:]:
                key = f'{t.ns}/estimator_node'
                nodes[t.name] = {
                    'namespace': t.ns,
                    'kernels_env': t.kernels,
                    'kernels_diagnostics': diagnostics.of(t.ns).get('kernels'),
                    'diagnostics': diagnostics.of(t.ns),
                    'kernels_log': [ln.strip() for ln in log_text(key).splitlines()
                                    if 'kernels' in ln][:3],
                }
            if camera is not None:
                nodes['camera'] = {'shapes_sent': camera.sent, 'rate_hz': shape_rate,
                                   'rate_sent_hz': camera.sent / max(camera.seconds, 1e-9)}
        if traffic is not None:
            traffic.update({
                'fields_published': len(sent),
                'field_bytes': len(serialize_message(mag.np_to_field(
                    [0.0, 0.012, -0.004], tm.ns_to_stamp(time.time_ns()), 'world'))),
                'received_bytes': sum(t.received_bytes for t in targets),
            })
    finally:
        if camera is not None:
            camera.stop()
        spinning.clear()
        spin.join()
        ex.shutdown()
        client.destroy_node()
        rclpy.shutdown()
    return out


def _ms(v) -> str:
    return 'nan' if v is None else f'{v:.3f}'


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
    benchlib.add_kernels_argument(ap)
    ap.add_argument('--mode', default='constraints',
                    help="the estimator nodes' mode: constraints (the default) or fused")
    ap.add_argument('--shape-rate', type=float, default=30.0,
                    help='fused mode: Hz of the tracked shape the client publishes')
    ap.add_argument('--json', default=None,
                    help='where to write the results (default bench/results/'
                         'bench_estimator_latency.json; with --mode fused '
                         'bench_estimator_latency_fused.json)')
    args = ap.parse_args(argv)
    from prb_estimator.ros.executors import ESTIMATOR_EXECUTOR as DEFAULT_EXECUTOR, EXECUTORS
    names = (args.executors.split(',') if args.executors else [args.executor or DEFAULT_EXECUTOR])
    for n in names:
        if n not in EXECUTORS:
            print(f'[error] executor {n!r} is not one of {", ".join(EXECUTORS)}', file=sys.stderr)
            return 2
    kernels = benchlib.kernels_list(args.kernels)
    if kernels is None:
        print(f'[error] --kernels {args.kernels!r} is not one of compiled, pure, both',
              file=sys.stderr)
        return 2
    if args.mode not in MODES:
        print(f'[error] --mode {args.mode!r} is not one of {", ".join(MODES)}', file=sys.stderr)
        return 2
    if not args.shape_rate > 0:
        print(f'[error] --shape-rate {args.shape_rate:g}: must be above 0 Hz', file=sys.stderr)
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
    fused = args.mode == 'fused'
    run = benchlib.Run('bench_estimator_latency' + ('_fused' if fused else ''),
                       argv if argv is not None else sys.argv[1:], script=__file__)
    domain = int(os.environ['ROS_DOMAIN_ID'])
    results = {'default_executor': DEFAULT_EXECUTOR, 'executors': {}, 'mode': args.mode,
               'kernels': args.kernels, 'nodes': {}}
    if fused:
        results.update({'shape_rate_hz': args.shape_rate, 'shape_noise_m': SHAPE_NOISE})
    if args.baseline_root:
        results['baseline_root'] = str(Path(args.baseline_root).resolve())
        results['baseline_commit'] = benchlib.git_commit(args.baseline_root)
    for n in names:
        print(
            f'executor {n}: {args.seconds:g} s per rate and node in blocks of {args.block:g} s; '
            f'{args.mode} mode; estimator kernels {", ".join(kernels)}',
            flush=True,
        )
        results['nodes'][n] = {}
        results['executors'][n] = measure(
            n, rates, args.seconds, args.block, domain, args.baseline_root, kernels, args.mode,
            args.shape_rate, results['nodes'][n],
        )
        for name, info in results['nodes'][n].items():
            if 'kernels_env' in info:
                print(f'  {name}: PRB_ESTIMATOR_KERNELS={info["kernels_env"]}; diagnostics: '
                      f'kernels {info["kernels_diagnostics"]}; '
                      + ', '.join(f'{k} {v}' for k, v in info['diagnostics'].items()
                                  if k != 'kernels'), flush=True)
    run.write(results, args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
