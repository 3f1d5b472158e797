"""The worker that processes the newest items: its mailbox's depth, what it drops and counts."""
import threading

import pytest

from prb_estimator.ros.latest_worker import LatestWorker


def _run(depth: int, items: int) -> tuple[list, int]:
    """Put `items` items while the handler holds the first; return what it processed, coalesced."""
    started, release, done = threading.Event(), threading.Event(), threading.Event()
    seen = []

    def handler(item):
        seen.append(item)
        if item == 0:
            started.set()
            release.wait(10.0)
        if item == items - 1:
            done.set()
    w = LatestWorker(handler, 'test_worker', depth=depth)
    w.put(0)
    assert started.wait(10.0)
    for k in range(1, items):
        w.put(k)
    release.set()
    assert done.wait(10.0)
    w.stop()
    return seen, w.coalesced


def test_one_slot_takes_the_newest_and_counts_the_rest():
    assert _run(1, 4) == ([0, 3], 2)


def test_two_slots_ride_out_a_burst_of_two_and_drop_the_oldest_beyond():
    assert _run(2, 3) == ([0, 1, 2], 0)
    assert _run(2, 5) == ([0, 3, 4], 2)


def test_skipped_items_are_counted_and_a_bad_depth_refused():
    seen, errors = [], []
    w = LatestWorker(seen.append, 'test_worker', errors.append)
    w.put('a', skipped=3)
    w.stop()
    assert w.coalesced == 3
    with pytest.raises(ValueError, match='depth must be at least 1'):
        LatestWorker(seen.append, 'test_worker', depth=0)
