"""
Diagnostic status records without rclpy (the pure half of diagnostic_updater).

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
        """
        Keep the worst level.

        Join messages of the worst level (diagnostic_updater semantics).
        """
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


@dataclass
class _Reason:
    level: int
    message: str
    count: int = 0            # rejections of this reason since start
    last: float = -math.inf   # time of the newest one
    logged: float = -math.inf  # time of the last log line
    unlogged: int = 0         # rejections since that log line


class RejectionLog:
    """
    Rejected inputs, told truthfully.

    Each rejection raises the diagnostic summary to its level for `hold` seconds after the newest
    one of its reason and names that reason (every reason separately, so a later, milder one never
    hides an earlier one), and log lines are throttled per reason (one line per `log_period`
    seconds and reason, saying how many were not logged). Pure: the caller passes the clock
    (monotonic seconds). A node keeps one.
    """

    def __init__(self, hold: float = 5.0, log_period: float = 2.0, max_reasons: int = 64):
        self.hold, self.log_period, self.max_reasons = (
            float(hold),
            float(log_period),
            int(max_reasons),
        )
        self._reasons: dict[str, _Reason] = {}
        self.total = 0

    def record(self, reason: str, message: str, level: int = WARN, now: float = 0.0) -> str | None:
        """
        Note one rejection and return the log line to write now, or None while throttled.

        `reason`: a short stable key such as 'bad_gradient'; `message`: the one-line text.
        """
        r = self._reasons.get(reason)
        if r is None:
            if len(self._reasons) >= self.max_reasons:      # forget the stalest reason
                del self._reasons[min(self._reasons, key=lambda k: self._reasons[k].last)]
            r = self._reasons[reason] = _Reason(int(level), str(message))
        r.level, r.message = int(level), str(message)
        r.count += 1
        r.last = now
        self.total += 1
        if now - r.logged < self.log_period:
            r.unlogged += 1
            return None
        line = f'[{reason}] {message}' + (f' ({r.unlogged} more not logged)' if r.unlogged else '')
        r.logged, r.unlogged = now, 0
        return line

    def active(self, now: float) -> list[tuple[str, int, str, int]]:
        """(reason, level, message, count) of the reasons rejected within the hold, worst first."""
        out = [
            (k, r.level, r.message, r.count)
            for k, r in self._reasons.items()
            if now - r.last <= self.hold
        ]
        return sorted(out, key=lambda e: -e[1])

    def count(self, reason: str) -> int:
        r = self._reasons.get(reason)
        return 0 if r is None else r.count

    def report(self, st: Status, now: float, shown=()) -> None:
        """
        Merge every active reason into `st`'s summary and add the counts per reason.

        Reasons in `shown` are already in it and are left out.
        """
        st.add('rejected_total', self.total)
        for k, r in self._reasons.items():
            st.add(f'rejected.{k}', r.count)
        for k, level, message, _ in self.active(now):
            if k in shown:
                continue
            ago = now - self._reasons[k].last
            st.merge_summary(
                level, f'{message} (rejected {ago:.1f} s ago)' if ago >= 0.05 else message
            )
