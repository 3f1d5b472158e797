"""
Approximate-time pairing of two message streams.

A stand-in for message_filters' ApproximateTimeSynchronizer with two inputs; pure Python.

A message is paired with the message of the other stream whose stamp is nearest, if within
``slop``; pairs are emitted in time order. Everything older than an emitted pair can no longer
be paired and is dropped (counted). Queues are bounded (oldest dropped, counted). A stamp jump
backwards by more than ``reset_after`` (a bag restarted, simulated time reset) clears the queues.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field


@dataclass
class SyncStats:
    pairs: int = 0
    dropped: list = field(default_factory=lambda: [0, 0])   # per stream: never paired
    resets: int = 0
    last_dt_ns: int = 0                                      # |stamp difference| of the last pair


class ApproxTimeSync:
    """Pair two streams: add(stream, stamp_ns, msg) → [(stamp_ns_0, msg_0, stamp_ns_1, msg_1)]."""

    def __init__(self, slop: float, queue_size: int = 5, reset_after: float = 1.0):
        if slop < 0:
            raise ValueError('slop must be >= 0')
        if queue_size < 1:
            raise ValueError('queue_size must be >= 1')
        self.slop_ns = int(round(slop * 1e9))
        self.queue_size = int(queue_size)
        self.reset_ns = int(round(reset_after * 1e9))
        self.queues = (deque(), deque())
        self.stats = SyncStats()
        self._last_pair_ns = None

    def reset(self) -> None:
        for k in (0, 1):
            self.stats.dropped[k] += len(self.queues[k])
            self.queues[k].clear()
        self._last_pair_ns = None

    def add(self, stream: int, stamp_ns: int, msg) -> list:
        if stream not in (0, 1):
            raise ValueError('stream must be 0 or 1')
        stamp_ns = int(stamp_ns)
        q = self.queues[stream]
        newest = max([x[0] for x in self.queues[0]] + [x[0] for x in self.queues[1]]
                     + ([self._last_pair_ns] if self._last_pair_ns is not None else []),
                     default=None)
        if newest is not None and stamp_ns < newest - self.reset_ns:
            self.stats.resets += 1
            self.reset()
        if self._last_pair_ns is not None and stamp_ns <= self._last_pair_ns - self.slop_ns:
            self.stats.dropped[stream] += 1          # too old to pair in order
            return []
        # keep each queue sorted by stamp (out-of-order arrival is allowed)
        i = len(q)
        while i > 0 and q[i - 1][0] > stamp_ns:
            i -= 1
        q.insert(i, (stamp_ns, msg))
        while len(q) > self.queue_size:
            q.popleft()
            self.stats.dropped[stream] += 1
        return self._emit()

    def _emit(self) -> list:
        out = []
        q0, q1 = self.queues
        while q0 and q1:
            # best pair overall: minimal |Δt| over the two queues (small queues: brute force),
            # among the pairs that keep the output in order (ending no earlier than the last pair)
            best, last = None, self._last_pair_ns
            for i, (t0, _) in enumerate(q0):
                for j, (t1, _) in enumerate(q1):
                    d = abs(t0 - t1)
                    if (best is None or d < best[0]) and (last is None or max(t0, t1) >= last):
                        best = (d, i, j)
            d, i, j = best if best is not None else (self.slop_ns + 1, 0, 0)
            if d > self.slop_ns:
                # nothing pairs now; messages that can never pair are dropped: an entry older than
                # the other queue's oldest by more than slop would only pair with older messages
                dropped = False
                for k, (qa, qb) in enumerate(((q0, q1), (q1, q0))):
                    while qa and qb and qa[0][0] < qb[0][0] - self.slop_ns:
                        qa.popleft()
                        self.stats.dropped[k] += 1
                        dropped = True
                if not dropped:
                    break
                continue
            t0, m0 = q0[i]
            t1, m1 = q1[j]
            for _ in range(i):
                q0.popleft()
                self.stats.dropped[0] += 1
            for _ in range(j):
                q1.popleft()
                self.stats.dropped[1] += 1
            q0.popleft()
            q1.popleft()
            self.stats.pairs += 1
            self.stats.last_dt_ns = d
            self._last_pair_ns = max(t0, t1)
            out.append((t0, m0, t1, m1))
        return out
