"""
Time series of a recorded topic and their values at given times.

Times are integer nanoseconds: a series has its log (receipt) times and its header stamps. Its
values are an array, a list, or :class:`LazyValues` made on first use (a bag's messages decoded
only where a sample needs them); a lazy value may turn out unusable (None: a message that cannot
be decoded, a path too short), and the sampling then takes the entry before it, as if the
unusable one were not in the series.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class LazyValues:
    """
    The values of a series, each made on first use by `load(k)` and kept.

    `load(k)` returns the value of entry k, or None when that entry holds no usable value.
    """

    def __init__(self, n: int, load):
        self._n, self._load, self._made = int(n), load, {}

    def __len__(self):
        return self._n

    def get(self, k: int):
        """Return the value of entry k (None: not usable)."""
        k = int(k)
        if k not in self._made:
            self._made[k] = self._load(k)
        return self._made[k]

    def take(self, order) -> 'LazyValues':
        """Return the values in the order of the entries `order` (a view, made on first use)."""
        order = np.asarray(order, dtype=np.int64)
        return LazyValues(len(order), lambda j: self.get(order[j]))

    def __getitem__(self, k):
        return self.get(k)


@dataclass
class Series:
    """One topic as arrays: log times (n,), stamps (n,), values (n, ...) or a list (shapes)."""

    topic: str
    log: np.ndarray
    stamp: np.ndarray
    values: object

    def __len__(self):
        return len(self.log)


def _lazy(s: Series | None) -> bool:
    return s is not None and isinstance(s.values, LazyValues)


def value(s: Series, k: int):
    """Return the value of entry k of a series (None: not usable)."""
    return s.values.get(k) if isinstance(s.values, LazyValues) else s.values[k]


def latest_index(log: np.ndarray, t: np.ndarray, max_age_ns: int | None) -> np.ndarray:
    """Return the index of the latest entry with log ≤ t for each t (-1: none, or too old)."""
    if len(log) == 0:
        return np.full(len(t), -1)
    i = np.searchsorted(log, t, side='right') - 1
    if max_age_ns is not None:
        ok = i >= 0
        i[ok & (t - log[np.maximum(i, 0)] > max_age_ns)] = -1
    return i


def latest_usable(s: Series | None, t: np.ndarray, max_age_ns: int | None) -> np.ndarray:
    """
    Return the index of the latest usable entry with log ≤ t for each t (-1: none, or too old).

    As :func:`latest_index` over the series without its unusable entries.
    """
    t = np.asarray(t, dtype=np.int64)
    if s is None:
        return np.full(len(t), -1)
    if not _lazy(s):
        return latest_index(s.log, t, max_age_ns)
    i = latest_index(s.log, t, None)
    for k in range(len(i)):
        j = int(i[k])
        while j >= 0 and s.values.get(j) is None:
            j -= 1
        if j >= 0 and max_age_ns is not None and t[k] - s.log[j] > max_age_ns:
            j = -1
        i[k] = j
    return i


def usable(s: Series | None) -> Series | None:
    """Return the series without its unusable entries (every lazy value is made)."""
    if not _lazy(s):
        return s
    keep = np.array([s.values.get(k) is not None for k in range(len(s))], dtype=bool)
    idx = np.flatnonzero(keep)
    return Series(s.topic, s.log[idx], s.stamp[idx], s.values.take(idx))


def any_usable(s: Series | None) -> bool:
    """Whether the series holds a usable entry (lazy values are made until one is found)."""
    if s is None or len(s) == 0:
        return False
    if not _lazy(s):
        return True
    return any(s.values.get(k) is not None for k in range(len(s)))


def sample_latest(s: Series | None, t: np.ndarray, max_age_ns) -> np.ndarray:
    """Return the (len(t), 3) latest vectors of a vector series at times t (NaN where none)."""
    out = np.full((len(t), 3), np.nan)
    if s is None:
        return out
    i = latest_usable(s, t, max_age_ns)
    if _lazy(s):
        for k in np.flatnonzero(i >= 0):
            out[k] = s.values.get(i[k])
    else:
        out[i >= 0] = s.values[i[i >= 0]]
    return out


def sample_mean(s: Series | None, t: np.ndarray, window: int, max_age_ns) -> np.ndarray:
    """Return the (len(t), 3) mean of the last `window` samples with log ≤ t, within max_age."""
    out = np.full((len(t), 3), np.nan)
    if s is None or len(s) == 0:
        return out
    if _lazy(s):
        return _sample_mean_lazy(s, np.asarray(t, dtype=np.int64), window, max_age_ns, out)
    csum = np.vstack([np.zeros(3), np.cumsum(s.values, axis=0)])
    hi = np.searchsorted(s.log, t, side='right')
    for k, (h, tk) in enumerate(zip(hi, t)):
        lo = max(0, h - window)
        if max_age_ns is not None:
            lo = max(lo, int(np.searchsorted(s.log, tk - max_age_ns, side='left')))
        if h > lo:
            out[k] = (csum[h] - csum[lo]) / (h - lo)
    return out


def _sample_mean_lazy(s: Series, t, window: int, max_age_ns, out) -> np.ndarray:
    """:func:`sample_mean` of a lazy series: the last `window` usable values before each t."""
    hi = np.searchsorted(s.log, t, side='right')
    for k, (h, tk) in enumerate(zip(hi, t)):
        lo = 0
        if max_age_ns is not None:
            lo = int(np.searchsorted(s.log, tk - max_age_ns, side='left'))
        got, j = [], int(h) - 1
        while j >= lo and len(got) < window:
            v = s.values.get(j)
            if v is not None:
                got.append(v)
            j -= 1
        if got:
            out[k] = np.mean(got[::-1], axis=0)
    return out


def by_stamp(s: Series | None) -> Series | None:
    """Return the series ordered and indexed by its header stamps instead of its log times."""
    if s is None or len(s) == 0:
        return s
    k = np.argsort(s.stamp, kind='stable')
    values = s.values.take(k) if _lazy(s) else np.asarray(s.values)[k]
    return Series(s.topic, s.stamp[k], s.stamp[k], values)


def sample_shapes(s: Series | None, t: np.ndarray, max_age_ns) -> list:
    """Return the latest shape of a shape series at each time t (None where none)."""
    if s is None:
        return [None] * len(t)
    i = latest_usable(s, t, max_age_ns)
    return [value(s, j) if j >= 0 else None for j in i]


def latencies(out: Series | None, fields: Series | None) -> np.ndarray:
    """
    Return the latency of each estimate, s.

    Its log time minus the log time of the latest field with the same stamp received before it
    (NaN when none).
    """
    if out is None or fields is None or len(out) == 0:
        return np.zeros(0)
    by_stamp = {}
    for st, lg in zip(fields.stamp.tolist(), fields.log.tolist()):
        by_stamp.setdefault(st, []).append(lg)
    lat = np.full(len(out), np.nan)
    for k, (st, lg) in enumerate(zip(out.stamp.tolist(), out.log.tolist())):
        logs = by_stamp.get(st)
        if logs:
            j = np.searchsorted(logs, lg, side='right') - 1
            if j >= 0:
                lat[k] = (lg - logs[j]) * 1e-9
    return lat
