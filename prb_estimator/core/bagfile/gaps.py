"""
Gaps in a recording: stretches of log time in which streamed topics went silent.

A topic is a stream when it has at least MIN_MESSAGES messages and its median interval is at most
MAX_PERIOD_S (latched topics, parameters and marks are not). A stream is silent where two of its
messages are farther apart than GAP_PERIODS of its median interval and at least MIN_GAP_S, and at
its end when its last message is that far from the end of the recording (a publisher gone for
good). Silences of several topics that cover the same stretch (each overlapping the other by at
least half of the longer one) are one gap: what a lost link or a stopped machine leaves in a bag.
No ROS import here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_MESSAGES = 10
MAX_PERIOD_S = 1.0
GAP_PERIODS = 10.0
MIN_GAP_S = 1.0
# silences of two topics are one gap when they overlap by this share of the longer one
SAME_GAP = 0.5


@dataclass(frozen=True)
class Gap:
    """
    A stretch of log time (ns) in which `topics` were silent.

    `start_ns`: the last message of any of them before it; `end_ns`: the last of their first
    messages after it, None when one of them never came back before the recording's end.
    """

    start_ns: int
    end_ns: int | None
    topics: tuple

    def duration_s(self, bag_end_ns: int) -> float:
        """Return the gap's length in s (to the recording's end when it has none)."""
        end = bag_end_ns if self.end_ns is None else self.end_ns
        return (end - self.start_ns) / 1e9

    def describe(self, bag_start_ns: int, bag_end_ns: int) -> str:
        """Return one line: start and end (s after the recording's start), length, topics."""
        def at(ns):
            return f'{(ns - bag_start_ns) / 1e9:.2f} s'
        end = 'the end of the recording' if self.end_ns is None else at(self.end_ns)
        return (f'gap from {at(self.start_ns)} to {end} ({self.duration_s(bag_end_ns):.2f} s, '
                f'log time {self.start_ns} to '
                f'{"end" if self.end_ns is None else self.end_ns} ns): no '
                + ', '.join(self.topics))


def silences(log_ns, end_ns: int, min_gap_s: float = MIN_GAP_S,
             periods: float = GAP_PERIODS) -> list[tuple[int, int | None]]:
    """
    Return the silent stretches (start, end or None) of one topic's log times (ns).

    [] when the topic is not a stream (fewer than MIN_MESSAGES messages, a median interval above
    MAX_PERIOD_S).
    """
    t = np.sort(np.asarray(log_ns, dtype=np.int64))
    if len(t) < MIN_MESSAGES:
        return []
    dt = np.diff(t)
    typical = float(np.median(dt))
    if typical > MAX_PERIOD_S * 1e9:
        return []
    threshold = max(min_gap_s * 1e9, periods * typical)
    out = [(int(t[k]), int(t[k + 1])) for k in np.flatnonzero(dt > threshold)]
    if end_ns - t[-1] > threshold:
        out.append((int(t[-1]), None))
    return out


def find_gaps(logs: dict, end_ns: int | None = None, min_gap_s: float = MIN_GAP_S,
              periods: float = GAP_PERIODS) -> list[Gap]:
    """
    Return the gaps of a recording, in order of their start.

    `logs`: {topic: log times, ns}; `end_ns`: the recording's end (default: its last message).
    """
    logs = {k: v for k, v in logs.items() if len(v)}
    if not logs:
        return []
    if end_ns is None:
        end_ns = max(int(np.max(v)) for v in logs.values())
    quiet = sorted((s, e, topic) for topic, v in logs.items()
                   for s, e in silences(v, end_ns, min_gap_s, periods))
    groups: list[list] = []             # [start, end (end_ns for None), ended, topics]
    for s, e, topic in quiet:
        stop = end_ns if e is None else e
        for g in groups:
            overlap = min(stop, g[1]) - max(s, g[0])
            if overlap >= SAME_GAP * max(stop - s, g[1] - g[0]):
                g[0], g[1] = min(g[0], s), max(g[1], stop)
                g[2] = g[2] and e is not None
                g[3].append(topic)
                break
        else:
            groups.append([s, stop, e is not None, [topic]])
    return sorted((Gap(int(g[0]), int(g[1]) if g[2] else None, tuple(sorted(set(g[3]))))
                   for g in groups), key=lambda g: g.start_ns)
