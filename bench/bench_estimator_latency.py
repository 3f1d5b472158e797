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

`--mode contact_search`: does the node keep a camera's rate while it searches each tracked shape
for contacts of unknown location? The estimator nodes run as docs/nodes.md ("Contacts of unknown
location") starts them: config/estimator.yaml with `mode: tracked_shape`, `max_contacts: 2`,
`contact_arc_lengths: []` and `prb_set: table1` (the PRB set of the Cosserat rod). To the node
whose turn it is (the echo's too: it answers each `tracker/shape` with a PoseStamped of its stamp
on `echo/shape`) the client publishes, in the same loop as the fields, a tracked shape at
`--shape-rate` Hz (default 15) and fields at the field rate (`--rates`, default 100), both from
frames of the Cosserat rod (bench_contact_search.draw_frame(`--frame-seed`, k, 41), k = 0, 1, …:
0, 1 or 2 contacts): the frame's true shape with 0.1 mm of Gaussian noise per point redrawn per
message (a fixed seed per node), its gradient just before each shape and its field with every
field; the frame changes every `--frame-seconds` (default 2) of a node's own turns, cycling
through `--frames` (default 8), so every node sees the same sequence of settled frames (warm
searches) and changes (a new contact configuration). The estimator answers a tracked shape with
its found contacts (`prb/found_1/state`, one per searched shape, stamped by the field whose
estimate searched it: prb/estimate_inputs says which shape that estimate used). Per node: shapes
sent and answered, latency shape published → answer received (median, p95, max; frame changes
and settled shapes apart; for the estimator also the wait for the field that searches it), the
node's CPU time per shape, the shapes left unanswered and why, the estimator's search rate and
time from its diagnostics; against the echo's. The fields are measured as in the other modes (the
held-equilibrium estimates between shapes). Its JSON goes to
bench/results/bench_estimator_latency_contact.json by default.

Reports, per rate and node: fields sent, answered (per output topic), latency median / p99 /
max, the node process's CPU time per field (/proc: much less sensitive to other load than the
latency), the load average; per estimator node its answered fraction relative to the echo's and
its median and p99 minus the echo's; the kernels each node ran (its environment, its diagnostics'
`kernels` and its log); writes JSON with the machine's reference speed (benchlib.Run).
Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in the domain ROS_DOMAIN_ID of
the environment (88 when it has none).

    .venv/bin/python bench/bench_estimator_latency.py [--rates 100,1000] [--seconds 20]
        [--block 5] [--executor single|events|multi] [--executors single,events]
        [--baseline-root DIR] [--kernels compiled|pure|both]
        [--mode constraints|fused|contact_search] [--shape-rate 30]
        [--frame-seconds 2] [--frames 8] [--frame-seed 0]
        [--json PATH]

    ROS_DOMAIN_ID=84 .venv/bin/python bench/bench_estimator_latency.py --mode contact_search
        --seconds 40 --block 5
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
from geometry_msgs.msg import (  # noqa: E402
    PoseArray, PoseStamped, Vector3Stamped, WrenchStamped,
)
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import MagneticField  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

import benchlib  # noqa: E402
from msg_adapters import estimate_inputs  # noqa: E402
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
MODES = ('constraints', 'fused', 'contact_search')
SHAPE_NOISE = 1e-4          # m, per point and coordinate of the tracked shape
# what each estimator node's diagnostics say, kept in the results
DIAGNOSTIC_KEYS = re.compile(r'kernels|estimates$|rejected_inputs|not_converged|accepted\.|'
                             r'last_rejection|rejected\.|contact_search|contacts_found$')
# contact_search mode: the estimator nodes' parameters over the shipped config file (the command
# line of docs/nodes.md, "Contacts of unknown location", with the PRB set of the Cosserat rod)
CONTACT_SEARCH_PARAMS = {'mode': 'tracked_shape', 'max_contacts': 2, 'contact_arc_lengths': [],
                         'prb_set': 'table1'}
FOUND_STATE = 'prb/found_1/state'   # one per searched shape, stamped by the field it came with
ECHO_SHAPE = 'echo/shape'           # the echo's answer to a tracked shape: the shape's stamp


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
        # contact_search mode (watch_shapes): when each answer to a tracked shape arrived, by the
        # stamp it carries, and (estimator) the tracked shape's stamp each field's estimate used
        self.shape_answers: dict[int, float] = {}
        self.carried: dict[int, int] | None = None

    def watch_shapes(self, client, ns: str, topic: str, typ, inputs: bool) -> None:
        """
        Receive the node's answer to each tracked shape (`topic`, raw) by the stamp it carries.

        `inputs`: the answer carries the stamp of the field whose estimate searched the shape
        (estimator_node's found contacts): prb/estimate_inputs tells which shape that was.
        """
        client.create_subscription(typ, f'/{ns}/{topic}', self._receiver(self.shape_answers),
                                   RELIABLE, raw=True)
        if inputs:
            self.carried = {}
            client.create_subscription(Float64MultiArray, f'/{ns}/{estimate_inputs.TOPIC}',
                                       self._inputs, RELIABLE, raw=True)

    def _inputs(self, raw) -> None:
        rec = estimate_inputs.from_cdr(raw)
        if rec is not None and rec.tracked_shape_stamp_ns is not None:
            self.carried[rec.field_stamp_ns] = rec.tracked_shape_stamp_ns
        self.received_bytes += len(raw)

    def answered_shapes(self) -> dict:
        """Return {shape stamp: (receipt of its answer, the stamp the answer carried)}."""
        out = {}
        for stamp, at in self.shape_answers.items():
            shape = stamp if self.carried is None else self.carried.get(stamp)
            if shape is not None and (shape not in out or at < out[shape][0]):
                out[shape] = (at, stamp)
        return out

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


def await_slot(t0: float, i: int, period: float) -> tuple[int, bool]:
    """
    Wait for slot i of a schedule (t0 + i period, perf_counter s); return (slot, whether due).

    A slot passed by more than a period is skipped: (the next slot from now, False).
    """
    due, now = t0 + i * period, time.perf_counter()
    if due > now:
        time.sleep(due - now)
    elif now - due > period:
        return int((now - t0) / period) + 1, False
    return i, True


def run_block(target: Target, rate_hz: float, seconds: float, sent: dict, feed=None) -> dict:
    """
    Publish fields at rate_hz for `seconds`; the slots the client missed are skipped.

    Slot k is stamped the wall clock at the block's start + k periods (when it is sent), so every
    stamp is unique in the run and inside the node's stamp window. `feed` (a FrameFeed,
    contact_search mode): its tracked shapes too, at its rate between the fields (a shape first
    when both are due: a block starts with one), and the fields are its frame's.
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
    j, shapes, shape_period = 0, [], feed.period if feed is not None else float('inf')
    while True:
        now = time.perf_counter()
        if now - t0 >= seconds:
            break
        if t0 + j * shape_period <= t0 + k * period:      # the tracked shape is due first
            j, due = await_slot(t0, j, shape_period)
            if due:
                shapes.append(feed.publish_shape(target, time.perf_counter() - t0))
                j += 1
            continue
        k, due = await_slot(t0, k, period)
        if not due:
            continue
        # stamps advance like the fields' real time (marker_rate)
        seq = seq0 + k * period_ns
        if feed is None:
            a = 2 * np.pi * k / 500.0
            B = [0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)]
            msg = mag.np_to_field(B, tm.ns_to_stamp(seq), 'world')
        else:
            msg = feed.field(target, seq)
        sent[seq] = time.perf_counter()
        target.pub.publish(msg)
        seqs.append(seq)
        k += 1
    slots = k
    if feed is not None:
        feed.advance(target, seconds)
    steal = benchlib.steal_percent(machine0, benchlib.cpu_times())
    time.sleep(0.5)                         # the last answers
    return {
        'seconds': seconds,
        'seqs': seqs,
        'slots': slots,
        'shapes': shapes,
        'shape_slots': j if feed is not None else 0,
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


def stats_ms(seconds) -> dict:
    """benchlib.stats_ms with the 95th percentile too."""
    out = benchlib.stats_ms(seconds)
    out['p95_ms'] = float(np.percentile(np.asarray(seconds) * 1e3, 95)) if out['n'] else None
    return out


def summarize_shapes(target: Target, blocks: list, feed: FrameFeed, sent: dict) -> dict:
    """
    Return what became of the tracked shapes `blocks` sent to `target` (contact_search mode).

    Answered: the node's answer to that shape arrived (the echo's copy of its stamp; the
    estimator's found contacts of the field whose estimate searched it). Latency: shape published
    → answer received, over all, for the first shape of each frame (`changes`: a new contact
    configuration) and the others (`settled`); for the estimator also shape published → the
    field that searched it published (`field_wait`: the search waits for a field) and that field
    published → answer received. CPU: the node's, over the blocks, per shape sent. `unanswered`:
    how many were frame changes, the first of a turn, and (estimator) never in an estimate's
    inputs (refused, or replaced by a newer shape before a field came: the node behind) or in
    one without an answer.
    """
    shapes = [sh for b in blocks for sh in b['shapes']]
    firsts = {b['shapes'][0][0] for b in blocks if b['shapes']}
    answered = target.answered_shapes()
    used = set(target.carried.values()) if target.carried is not None else None
    lat = {'all': [], 'changes': [], 'settled': []}
    wait, from_field = [], []
    missed = {'changes': 0, 'first_of_turn': 0}
    if used is not None:
        missed.update(never_used=0, used_without_answer=0)
    for stamp, _, change in shapes:
        if stamp not in answered:
            missed['changes'] += change
            missed['first_of_turn'] += stamp in firsts
            if used is not None:
                missed['never_used' if stamp not in used else 'used_without_answer'] += 1
            continue
        at, carrier = answered[stamp]
        d = at - feed.sent[stamp]
        lat['all'].append(d)
        lat['changes' if change else 'settled'].append(d)
        if carrier != stamp and carrier in sent:
            wait.append(sent[carrier] - feed.sent[stamp])
            from_field.append(at - sent[carrier])
    seconds = sum(b['seconds'] for b in blocks)
    n = len(shapes)
    out = {
        'sent': n,
        'slots': sum(b['shape_slots'] for b in blocks),
        'frame_changes': sum(1 for sh in shapes if sh[2]),
        'answered': len(lat['all']),
        'answered_fraction': len(lat['all']) / max(1, n),
        'answered_per_s': len(lat['all']) / max(seconds, 1e-9),
        'latency': stats_ms(lat['all']),
        'latency_changes': stats_ms(lat['changes']),
        'latency_settled': stats_ms(lat['settled']),
        'cpu_ms_per_shape': 1e3 * sum(b['cpu_s'] for b in blocks) / max(1, n),
        'unanswered': missed,
    }
    if wait:
        out['field_wait'] = stats_ms(wait)
        out['latency_from_field'] = stats_ms(from_field)
    rates = [b['diagnostics'].get('contact_search_rate_hz') for b in blocks if 'diagnostics' in b]
    if any(r is not None for r in rates):
        out['diagnostics_contact_search_rate_hz_at_block_ends'] = [
            None if r is None else float(r) for r in rates]
    return out


def print_shapes_row(rate, name, r, v=None):
    L = r['latency']
    lat = 'nothing answered' if not L['n'] else (
        f'latency median {L["median_ms"]:.2f} ms, p95 {L["p95_ms"]:.2f} ms, max '
        f'{L["max_ms"]:.1f} ms (frame changes: median {_ms(r["latency_changes"]["median_ms"])}, '
        f'settled {_ms(r["latency_settled"]["median_ms"])})')
    extra = '' if v is None else (
        f'; against the echo: answered {100 * v["answered_vs_echo"]:.2f} %, median '
        f'{_ms(v["median_difference_ms"])} ms, p95 {_ms(v["p95_difference_ms"])} ms')
    if 'field_wait' in r:
        extra += f'; waiting for a field: median {_ms(r["field_wait"]["median_ms"])} ms'
    if r['answered'] < r['sent']:
        extra += '; unanswered: ' + ', '.join(f'{k} {v}' for k, v in r['unanswered'].items())
    print(
        f'  {rate:6.0f} Hz {name:9s} shapes: sent {r["sent"]} (of {r["slots"]} slots, '
        f'{r["frame_changes"]} frame changes), answered {r["answered"]} '
        f'({100 * r["answered_fraction"]:.2f} %, {r["answered_per_s"]:.2f}/s), {lat}; node CPU '
        f'{r["cpu_ms_per_shape"]:.2f} ms per shape{extra}',
        flush=True,
    )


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


def against_echo(r: dict, echo: dict, percentiles=('p99',)) -> dict:
    """
    Return a node against the echo: answered fraction, median and percentile differences (ms).

    `percentiles`: the latency's keys (p99, p95, max) whose differences are given, as
    `<key>_difference_ms`.
    """
    answered, diff = versus_echo(r, echo)
    both = r['latency']['n'] and echo['latency']['n']
    out = {'answered_vs_echo': answered, 'median_difference_ms': diff}
    for p in percentiles:
        out[f'{p}_difference_ms'] = (r['latency'][f'{p}_ms'] - echo['latency'][f'{p}_ms']) \
            if both else None
    return out


def wait_answers(target: Target, sent: dict, timeout: float = 120.0, feed=None) -> bool:
    """
    Publish fields at 20 Hz until the target answers one (its start-up is over).

    Up to `timeout` s: a node with compiled kernels estimates once they are compiled (or loaded
    from numba's cache). `feed` (contact_search mode): a tracked shape before each field, and
    its frame's field.
    """
    deadline = time.time() + timeout
    while time.time() < deadline:
        seq = max(time.time_ns(), max(sent, default=0) + 1)
        if feed is not None:
            feed.publish_shape(target, 0.0)
            time.sleep(0.005)
        sent[seq] = time.perf_counter()
        target.pub.publish(
            mag.np_to_field([0.0, 0.012, -0.004], tm.ns_to_stamp(seq), 'world') if feed is None
            else feed.field(target, seq))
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


class FrameFeed:
    """
    contact_search mode: the camera and the coils of frames of the Cosserat rod, per node.

    To the node whose turn it is (run_block): its tracked shape at `rate_hz` (the frame's true
    shape with SHAPE_NOISE of fresh Gaussian noise per point and message, from a fixed seed per
    node, stamped by the wall clock, the frame's gradient published just before it) and the
    frame's field with every field. Each node has a clock of its own that runs only during its
    turns: frame int(clock / frame_seconds) of the cycle, so every node sees the same sequence.
    """

    def __init__(self, client, targets, frames: list, rate_hz: float, frame_seconds: float,
                 seed: int = 7):
        self.frames, self.period, self.frame_seconds = frames, 1.0 / rate_hz, frame_seconds
        self.seed = seed
        self.sent: dict[int, float] = {}        # shape stamp → when it was published
        self._last = 0
        self._gradients = [mag.np_to_gradient(f['gradient']) for f in frames]
        for t in targets:
            t.shape_pub = client.create_publisher(PathMsg, f'/{t.ns}/tracker/shape', RELIABLE)
            t.gradient_pub = client.create_publisher(Float64MultiArray,
                                                     f'/{t.ns}/field_gradient', 10)
            self.reset(t)

    def reset(self, t) -> None:
        """Start node `t`'s clock, frames and noise again (after the start-up)."""
        t.clock, t.frame = 0.0, None
        t.noisy = benchlib.NoisyShapes(self.frames[0]['shape'], SHAPE_NOISE, seed=self.seed)

    def advance(self, t, seconds: float) -> None:
        t.clock += seconds

    def publish_shape(self, t, seconds: float) -> tuple[int, int, bool]:
        """
        Publish node `t`'s gradient and tracked shape `seconds` into its turn.

        Return (the shape's stamp, its frame, whether the frame changed with it).
        """
        i = int((t.clock + seconds) // self.frame_seconds) % len(self.frames)
        change = i != t.frame
        if change:
            t.frame, t.noisy.points = i, np.asarray(self.frames[i]['shape'], dtype=float)
        t.gradient_pub.publish(self._gradients[i])
        stamp = self._last = max(time.time_ns(), self._last + 1)
        data = t.noisy.message(stamp)
        self.sent[stamp] = time.perf_counter()
        t.shape_pub.publish(data)
        return stamp, i, change

    def field(self, t, stamp_ns: int):
        """Return the field of node `t`'s frame (that of its last shape), stamped `stamp_ns`."""
        B = self.frames[0 if t.frame is None else t.frame]['field']
        return mag.np_to_field(B, tm.ns_to_stamp(stamp_ns), 'prb_base')


def contact_frames(n: int, seed: int = 0, points: int = 41) -> list:
    """
    Return `n` frames of bench_contact_search.draw_frame(seed, k, points): 0, 1, 2 contacts, ….

    Those the rod was not solved for skipped; each: 'shape', 'field', 'gradient', 'arcs',
    'forces' (and the rest draw_frame gives).
    """
    import bench_contact_search
    out, k = [], 0
    while len(out) < n:
        f = bench_contact_search.draw_frame(seed, k, points)
        if f is not None:
            out.append(f)
        k += 1
        if k > 10 * n:
            raise RuntimeError(f'only {len(out)} of {n} contact frames solved')
    return out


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

    Every estimator_node of `estimators` (estimators_under_test) on the scenario (contact_search:
    config/estimator.yaml with CONTACT_SEARCH_PARAMS), and the echo node (namespace
    `bench_echo`), all with `executor`. `env` and `prefix` as for Bringup.start
    (e.g. a host of prb_estimator.lab.network).
    """
    params = {**api.scenario_node_values(SCENARIO),
              **({'mode': mode} if mode != 'constraints' else {})}
    files = {}
    if mode == 'contact_search':        # the shipped parameters, as docs/nodes.md runs it
        params = dict(CONTACT_SEARCH_PARAMS)
        files = {'params_file': ROOT / 'config/estimator.yaml'}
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
            **files,
            env={**(env or {}), 'PRB_ESTIMATOR_KERNELS': kern},
            **where,
        ).pid
    pids['bench_echo'] = b.start('echo_node', 'bench.echo_node', namespace='bench_echo',
                                 extra_args=extra, env=env, **where).pid
    return pids


def measure(
    executor: str, rates, seconds: float, block: float, domain: int, baseline_root=None,
    kernels=('compiled',), mode: str = 'constraints', shape_rate: float = 30.0,
    nodes: dict | None = None, frames: list | None = None, frame_seconds: float = 2.0,
) -> dict:
    """
    Measure every node at every rate in one bringup; return the results per rate.

    `nodes` (a dict) gets, per node under test, what it ran: its namespace, the kernels its
    environment asked for, what its diagnostics and log said. `frames`, `frame_seconds`: those
    of the contact_search mode (run_client).
    """
    estimators = estimators_under_test(list(kernels), baseline_root)
    with Bringup(domain) as b:
        pids = start_nodes(b, executor, estimators, mode)
        return run_client(executor, rates, seconds, block, estimators, pids, mode, shape_rate,
                          nodes, b.log_text, baseline_root, frames=frames,
                          frame_seconds=frame_seconds)


def run_client(
    executor: str, rates, seconds: float, block: float, estimators: list, pids: dict,
    mode: str = 'constraints', shape_rate: float = 30.0, nodes: dict | None = None,
    log_text=lambda key: '', baseline_root=None, traffic: dict | None = None,
    raw: dict | None = None, frames: list | None = None, frame_seconds: float = 2.0,
) -> dict:
    """
    Measure the running nodes (start_nodes) from this process, the client; results per rate.

    `pids`: the nodes' process ids by namespace (their CPU time from /proc); `log_text(key)`:
    a node's log by its bringup key; `nodes` as for :func:`measure`. `traffic` (a dict) gets
    what the client sent and received over the whole run: fields published, the bytes of one
    serialized field, and the serialized bytes of every output received. `raw` (a dict) gets,
    per rate and node, the fields sent and the latencies (s) of those answered (to pool runs).
    contact_search mode: `frames` (contact_frames) go to the node whose turn it is (FrameFeed),
    each for `frame_seconds` of its turns, with shapes at `shape_rate`; each rate's results
    have `shapes` (summarize_shapes per node) and `shapes_versus_echo`.
    """
    s = SCENARIO
    fused = mode == 'fused'
    searching = mode == 'contact_search'
    rclpy.init()
    client = rclpy.create_node('latency_client')
    echo = Target(client, 'echo', 'bench_echo', {'echo/pose': PoseStamped}, 'echo/pose')
    echo.pid, echo.ns = pids['bench_echo'], 'bench_echo'
    if searching:
        echo.watch_shapes(client, echo.ns, ECHO_SHAPE, PoseStamped, inputs=False)
    targets = [echo]
    counted = {'prb/markers': MarkerArray}
    if fused:
        counted.update({covariance_topic(k + 1): Float64MultiArray
                        for k in range(len(s['contacts']))})
    for name, ns, _, kern in estimators:
        t = Target(client, name, ns, ESTIMATE_TOPICS, LAST, counted)
        t.pid, t.ns, t.kernels = pids[ns], ns, kern
        if searching:
            t.watch_shapes(client, ns, FOUND_STATE, Vector3Stamped, inputs=True)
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
    feed = FrameFeed(client, targets, frames, shape_rate, frame_seconds) if searching else None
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
            if not searching:       # (contact_search: no fixtures; each frame has its gradient)
                cpub.publish(
                    geo.np_to_pose_array(
                        P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0), 'prb_base'
                    )
                )
            while gpub.get_subscription_count() == 0 and time.time() < deadline:
                time.sleep(0.05)
        for _ in range(0 if searching else 3):
            for gpub in gpubs:
                gpub.publish(mag.np_to_gradient(np.reshape(s['field_gradient'], (3, 3))))
            time.sleep(0.1)
        if camera is not None:
            camera.start()
        sent = {}
        for t in targets:
            if not wait_answers(t, sent, feed=feed):
                raise SystemExit(f'{t.name} never answered; log:\n' + log_text(
                    'bench_echo/echo_node' if t is echo else f'{t.ns}/estimator_node'))
            if feed is not None:
                feed.reset(t)
        for t in targets:                             # warm-up at the highest rate
            run_block(t, max(rates), 1.0, sent, feed)
        out = {}
        for rate in rates:
            blocks = {t.name: [] for t in targets}
            n_blocks = max(1, int(round(seconds / block)))
            for _ in range(n_blocks):
                for t in targets:
                    blocks[t.name].append(run_block(t, rate, seconds / n_blocks, sent, feed))
                    if feed is not None and t is not echo:     # its search rate, at the end
                        blocks[t.name][-1]['diagnostics'] = diagnostics.of(t.ns)
            res = {t.name: summarize(t, blocks[t.name], sent, seconds) for t in targets}
            if feed is not None:
                res['shapes'] = {t.name: summarize_shapes(t, blocks[t.name], feed, sent)
                                 for t in targets}
                res['shapes_versus_echo'] = {
                    t.name: against_echo(res['shapes'][t.name], res['shapes']['echo'],
                                         ('p95', 'p99', 'max'))
                    for t in targets[1:]}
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
            if feed is not None:
                for t in targets:
                    print_shapes_row(rate, t.name, res['shapes'][t.name],
                                     res['shapes_versus_echo'].get(t.name))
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
    ap.add_argument('--rates', default=None,
                    help='field rates, Hz (comma separated; default 100,1000, contact_search 100)')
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
                    help="the estimator nodes' mode: constraints (the default), fused or "
                         'contact_search (mode tracked_shape with max_contacts 2)')
    ap.add_argument('--shape-rate', type=float, default=None,
                    help='fused and contact_search modes: Hz of the tracked shape the client '
                         'publishes (default 30; contact_search 15)')
    ap.add_argument('--frame-seconds', type=float, default=2.0,
                    help="contact_search mode: seconds of a node's turns each frame lasts")
    ap.add_argument('--frames', type=int, default=8,
                    help='contact_search mode: frames of the Cosserat rod cycled through')
    ap.add_argument('--frame-seed', type=int, default=0,
                    help='contact_search mode: the seed of bench_contact_search.draw_frame')
    ap.add_argument('--json', default=None,
                    help='where to write the results (default bench/results/'
                         'bench_estimator_latency.json; with --mode fused '
                         'bench_estimator_latency_fused.json, with --mode contact_search '
                         'bench_estimator_latency_contact.json)')
    args = ap.parse_args(argv)
    searching = args.mode == 'contact_search'
    if args.rates is None:
        args.rates = '100' if searching else '100,1000'
    if args.shape_rate is None:
        args.shape_rate = 15.0 if searching else 30.0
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
    if not (args.frame_seconds > 0 and args.frames > 0):
        print('[error] --frame-seconds and --frames must be above 0', file=sys.stderr)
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
    run = benchlib.Run('bench_estimator_latency' + ('_fused' if fused else '_contact' if searching
                                                    else ''),
                       argv if argv is not None else sys.argv[1:], script=__file__)
    domain = int(os.environ['ROS_DOMAIN_ID'])
    results = {'default_executor': DEFAULT_EXECUTOR, 'executors': {}, 'mode': args.mode,
               'kernels': args.kernels, 'nodes': {}}
    if fused or searching:
        results.update({'shape_rate_hz': args.shape_rate, 'shape_noise_m': SHAPE_NOISE})
    frames = None
    if searching:
        frames = contact_frames(args.frames, args.frame_seed)
        results.update({
            'estimator_parameters': {'params_file': 'config/estimator.yaml',
                                     **CONTACT_SEARCH_PARAMS},
            'frame_seconds': args.frame_seconds,
            'frames': [{'draw_frame': [args.frame_seed, int(f['index']), 41],
                        'arc_lengths_mm': [round(1e3 * a, 2) for a in f['arcs']],
                        'forces_mN': [round(1e3 * float(np.linalg.norm(F)), 2)
                                      for F in f['forces']],
                        'field_mT': round(1e3 * float(np.linalg.norm(f['field'])), 2)}
                       for f in frames],
        })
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
            args.shape_rate, results['nodes'][n], frames, args.frame_seconds,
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
