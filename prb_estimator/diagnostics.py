"""Diagnostic status records without rclpy (the pure half of diagnostic_updater).

Nodes fill a :class:`Status` per task; :mod:`msg_adapters.diagnostics` turns it into
diagnostic_msgs/DiagnosticStatus.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


@dataclass
class Status:
    """One diagnostic task's result: level, message and key/value pairs."""

    name: str
    hardware_id: str = ''
    level: int = OK
    message: str = ''
    values: dict = field(default_factory=dict)

    def summary(self, level: int, message: str) -> None:
        self.level, self.message = int(level), str(message)

    def merge_summary(self, level: int, message: str) -> None:
        """Keep the worst level; join messages of the worst level (diagnostic_updater semantics)."""
        level = int(level)
        if level > self.level:
            self.level, self.message = level, str(message)
        elif level == self.level and message:
            self.message = f'{self.message}; {message}' if self.message else str(message)

    def add(self, key: str, value) -> None:
        if isinstance(value, float):
            value = f'{value:.6g}'
        self.values[str(key)] = str(value)


class RateMeter:
    """Event rate over a sliding time window (seconds)."""

    def __init__(self, window: float = 2.0, maxlen: int = 100000):
        self.window = float(window)
        self._t = collections.deque(maxlen=maxlen)

    def tick(self, t: float) -> None:
        self._t.append(float(t))

    def rate(self, now: float) -> float:
        while self._t and self._t[0] < now - self.window:
            self._t.popleft()
        if len(self._t) < 2:
            return 0.0
        span = max(now - self._t[0], 1e-9)
        return len(self._t) / span if span > 0 else 0.0


class Stats:
    """Running summary (count, last, mean, max) of a scalar such as a solve time."""

    def __init__(self, maxlen: int = 1000):
        self._x = collections.deque(maxlen=maxlen)
        self.count = 0
        self.last = math.nan

    def add(self, x: float) -> None:
        self._x.append(float(x))
        self.last = float(x)
        self.count += 1

    def mean(self) -> float:
        return sum(self._x) / len(self._x) if self._x else math.nan

    def max(self) -> float:
        return max(self._x) if self._x else math.nan

    def percentile(self, q: float) -> float:
        if not self._x:
            return math.nan
        xs = sorted(self._x)
        return xs[min(len(xs) - 1, int(round(q / 100.0 * (len(xs) - 1))))]
