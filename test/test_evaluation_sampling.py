"""
Sampling of series whose values are made on first use (prb_estimator.core.evaluation.sampling).

A lazy series with unusable entries (None) samples as the same series without those entries,
holding its values in an array, and makes only the values a sample needs.
"""
import numpy as np

from prb_estimator.core.evaluation.sampling import (LazyValues, Series, any_usable, by_stamp,
                                                    latest_usable, sample_latest, sample_mean,
                                                    sample_shapes, usable)

MS = 1_000_000


def series(rng, n=200):
    """
    Return a lazy series with unusable entries and the same series without them, as arrays.

    Also the list of the indices made so far and the indices of the usable entries.
    """
    log = np.cumsum(rng.integers(1, 20, n)) * MS
    stamp = log - rng.integers(0, 30, n) * MS
    V = rng.normal(size=(n, 3))
    bad = rng.random(n) < 0.3
    made = []

    def load(k):
        made.append(k)
        return None if bad[k] else V[k]
    lazy = Series('t', log, stamp, LazyValues(n, load))
    keep = ~bad
    eager = Series('t', log[keep], stamp[keep], V[keep])
    return lazy, eager, made, np.flatnonzero(keep)


def test_lazy_series_sample_as_the_series_without_unusable_entries():
    rng = np.random.default_rng(4)
    for _ in range(5):
        lazy, eager, _, kept = series(rng)
        t = np.sort(rng.integers(0, int(lazy.log[-1]) + 50 * MS, 40))
        for age in (None, 15 * MS, 60 * MS):
            ie = latest_usable(eager, t, age)
            np.testing.assert_array_equal(latest_usable(lazy, t, age),
                                          np.where(ie >= 0, kept[np.maximum(ie, 0)], -1))
            np.testing.assert_array_equal(sample_latest(lazy, t, age),
                                          sample_latest(eager, t, age))
            for window in (1, 3, 5):
                np.testing.assert_allclose(sample_mean(lazy, t, window, age),
                                           sample_mean(eager, t, window, age),
                                           rtol=1e-12, atol=1e-15)
            a, b = sample_shapes(lazy, t, age), sample_shapes(eager, t, age)
            assert [x is None for x in a] == [x is None for x in b]
            assert all(np.array_equal(x, y) for x, y in zip(a, b) if x is not None)
        ls, es = by_stamp(lazy), by_stamp(eager)
        np.testing.assert_array_equal(sample_latest(ls, t, 20 * MS), sample_latest(es, t, 20 * MS))
        np.testing.assert_allclose(sample_mean(ls, t, 4, 40 * MS), sample_mean(es, t, 4, 40 * MS),
                                   rtol=1e-12, atol=1e-15)
        u = usable(lazy)
        np.testing.assert_array_equal(u.log, eager.log)
        np.testing.assert_array_equal(np.array([u.values.get(k) for k in range(len(u))]),
                                      eager.values)


def test_only_the_sampled_values_are_made():
    rng = np.random.default_rng(5)
    lazy, _, made, _ = series(rng, n=5000)
    t = lazy.log[[1000, 3000, 4500]]
    sample_mean(lazy, t, 5, None)
    sample_latest(lazy, t, None)
    assert len(set(made)) < 40               # the windows before three times, not 5000
    assert made.count(made[0]) == 1          # each made once
    assert any_usable(lazy) and not any_usable(Series('e', lazy.log[:0], lazy.log[:0],
                                                      LazyValues(0, None)))
