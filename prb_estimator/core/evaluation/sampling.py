"""
Time series of a recorded topic and their values at given times.

Times are integer nanoseconds: a series has its log (receipt) times and its header stamps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Series:
    """One topic as arrays: log times (n,), stamps (n,), values (n, ...) or a list (shapes)."""

    topic: str
    log: np.ndarray
    stamp: np.ndarray
    values: object

    def __len__(self):
        return len(self.log)


def latest_index(log: np.ndarray, t: np.ndarray, max_age_ns: int | None) -> np.ndarray:
    """Return the index of the latest entry with log ≤ t for each t (-1: none, or too old)."""
    if len(log) == 0:
        return np.full(len(t), -1)
    i = np.searchsorted(log, t, side='right') - 1
    if max_age_ns is not None:
        ok = i >= 0
        i[ok & (t - log[np.maximum(i, 0)] > max_age_ns)] = -1
    return i


def sample_latest(s: Series | None, t: np.ndarray, max_age_ns) -> np.ndarray:
    """Return the (len(t), 3) latest vectors of a vector series at times t (NaN where none)."""
    out = np.full((len(t), 3), np.nan)
    if s is None:
        return out
    i = latest_index(s.log, t, max_age_ns)
    out[i >= 0] = s.values[i[i >= 0]]
    return out


def sample_mean(s: Series | None, t: np.ndarray, window: int, max_age_ns) -> np.ndarray:
    """Return the (len(t), 3) mean of the last `window` samples with log ≤ t, within max_age."""
    out = np.full((len(t), 3), np.nan)
    if s is None or len(s) == 0:
        return out
    csum = np.vstack([np.zeros(3), np.cumsum(s.values, axis=0)])
    hi = np.searchsorted(s.log, t, side='right')
    for k, (h, tk) in enumerate(zip(hi, t)):
        lo = max(0, h - window)
        if max_age_ns is not None:
            lo = max(lo, int(np.searchsorted(s.log, tk - max_age_ns, side='left')))
        if h > lo:
            out[k] = (csum[h] - csum[lo]) / (h - lo)
    return out


def by_stamp(s: Series | None) -> Series | None:
    """Return the series ordered and indexed by its header stamps instead of its log times."""
    if s is None or len(s) == 0:
        return s
    k = np.argsort(s.stamp, kind='stable')
    return Series(s.topic, s.stamp[k], s.stamp[k], np.asarray(s.values)[k])


def sample_shapes(s: Series | None, t: np.ndarray, max_age_ns) -> list:
    """Return the latest shape of a shape series at each time t (None where none)."""
    if s is None:
        return [None] * len(t)
    i = latest_index(s.log, t, max_age_ns)
    return [s.values[j] if j >= 0 else None for j in i]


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
