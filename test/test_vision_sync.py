"""Approximate-time pairing of the two camera streams (prb_estimator.core.vision.sync)."""
import pytest
from hypothesis import given, settings, strategies as st

from prb_estimator.core.vision.sync import ApproxTimeSync

MS = 1_000_000


def test_exact_and_near_stamps_pair_far_ones_do_not():
    s = ApproxTimeSync(slop=0.005)
    assert s.add(0, 100 * MS, 'a0') == []
    assert s.add(1, 100 * MS, 'b0') == [(100 * MS, 'a0', 100 * MS, 'b0')]
    assert s.add(0, 133 * MS, 'a1') == []
    assert s.add(1, 137 * MS, 'b1') == [(133 * MS, 'a1', 137 * MS, 'b1')]      # 4 ms apart
    assert s.add(0, 166 * MS, 'a2') == []
    assert s.add(1, 180 * MS, 'b2') == []                                        # 14 ms: no pair
    assert s.stats.pairs == 2
    # the next top image pairs with b2; a2 can never pair and is counted as dropped
    assert s.add(0, 181 * MS, 'a3') == [(181 * MS, 'a3', 180 * MS, 'b2')]
    assert s.stats.dropped == [1, 0]


def test_nearest_partner_wins_and_older_unpaired_are_dropped():
    s = ApproxTimeSync(slop=0.010, queue_size=5)
    s.add(1, 95 * MS, 'b_old')
    s.add(1, 101 * MS, 'b_near')
    out = s.add(0, 100 * MS, 'a')
    assert out == [(100 * MS, 'a', 101 * MS, 'b_near')]
    assert s.stats.dropped == [0, 1]                                            # b_old skipped


def test_one_stream_losing_frames():
    s = ApproxTimeSync(slop=0.004, queue_size=3)
    pairs = []
    for k in range(100):
        t = k * 33 * MS
        pairs += s.add(0, t + (k % 3) * MS, ('top', k))
        if k % 4 != 0:                                  # the side camera loses every 4th frame
            pairs += s.add(1, t, ('side', k))
    assert len(pairs) == 75
    assert all(a[1] == b[1] for _, a, _, b in pairs)    # always the matching frame
    assert all(abs(t0 - t1) <= 4 * MS for t0, _, t1, _ in pairs)
    assert s.stats.dropped[0] >= 24 and s.stats.dropped[1] == 0


def test_out_of_order_arrival_bounded_queue_and_reset():
    s = ApproxTimeSync(slop=0.002, queue_size=2, reset_after=0.1)
    for k in range(5):
        s.add(0, (10 + k) * 10 * MS, k)                 # side stream silent: queue stays bounded
    assert len(s.queues[0]) == 2 and s.stats.dropped[0] == 3
    assert s.add(1, 140 * MS, 'b') == [(140 * MS, 4, 140 * MS, 'b')]
    # a late image (older than the last pair) cannot be paired in order
    assert s.add(1, 100 * MS, 'late') == [] and s.stats.dropped[1] == 1
    # out-of-order arrival within the queue still pairs by stamp
    s.add(0, 180 * MS, 'a180')
    s.add(0, 170 * MS, 'a170')
    assert s.add(1, 170 * MS, 'b170') == [(170 * MS, 'a170', 170 * MS, 'b170')]
    # time jumps back by more than reset_after (bag restart): queues cleared, pairing resumes
    assert s.add(0, 1 * MS, 'r0') == [] and s.stats.resets == 1
    assert s.add(1, 1 * MS, 'r1') == [(1 * MS, 'r0', 1 * MS, 'r1')]


def test_bad_arguments():
    with pytest.raises(ValueError):
        ApproxTimeSync(slop=-1)
    with pytest.raises(ValueError):
        ApproxTimeSync(slop=0.01, queue_size=0)
    with pytest.raises(ValueError):
        ApproxTimeSync(slop=0.01).add(2, 0, None)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.integers(0, 400)), min_size=1, max_size=60),
       st.integers(0, 20), st.integers(1, 6))
def test_pairing_invariants(events, slop_ms, qsize):
    s = ApproxTimeSync(slop=slop_ms * 1e-3, queue_size=qsize, reset_after=10.0)
    pairs, seen = [], set()
    for k, (stream, t) in enumerate(events):
        pairs += s.add(stream, t * MS, (stream, k))
    for t0, m0, t1, m1 in pairs:
        assert abs(t0 - t1) <= slop_ms * MS
        assert m0[0] == 0 and m1[0] == 1
        assert m0 not in seen and m1 not in seen
        seen |= {m0, m1}
    ends = [max(t0, t1) for t0, _, t1, _ in pairs]
    assert ends == sorted(ends)
    queued = len(s.queues[0]) + len(s.queues[1])
    assert 2 * len(pairs) + sum(s.stats.dropped) + queued == len(events)
