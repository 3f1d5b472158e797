"""
The heartbeat gate's window: a stamp counts only within `window` s of the node's clock.

One heartbeat stamped far in the future must not make every later real one "not newer".
"""
import math

import pytest

from prb_estimator.core.coils.heartbeat import OUTSIDE_WINDOW, STALE_STAMP, HeartbeatGate

S = 1_000_000_000                                   # ns per s
CLOCK = 1_700_000_000 * S                           # the node's clock at the first heartbeat


def test_a_far_future_stamp_is_refused_and_does_not_lock_out_the_real_ones():
    g = HeartbeatGate(True, 0.25, window=2.0)
    why = g.beat(0.0, CLOCK + 3600 * S, CLOCK)
    assert why is not None and 'ahead of' in why and 'heartbeat_window' in why
    assert g.last_refusal == OUTSIDE_WINDOW and g.outside_window == 1 and g.beats == 0
    assert g.closed_because(0.0) == 'no heartbeat received yet'
    assert g.beat(0.1, CLOCK + 100_000_000, CLOCK + 100_000_000) is None    # the real one counts
    assert g.closed_because(0.1) == '' and g.beats == 1


def test_a_far_past_or_unset_stamp_is_refused():
    g = HeartbeatGate(True, 0.25, window=2.0)
    assert 'behind' in g.beat(0.0, CLOCK - 10 * S, CLOCK)
    assert 'behind' in g.beat(0.0, 0, CLOCK)                                # an unset stamp
    assert g.refused == 2 and g.outside_window == 2 and g.closed_because(0.0)


def test_a_stamp_just_inside_the_window_holds_later_ones_off_for_at_most_the_window():
    g = HeartbeatGate(True, 0.25, window=2.0)
    assert g.beat(0.0, CLOCK + int(1.9 * S), CLOCK) is None                 # inside: accepted
    assert g.beat(0.5, CLOCK + S // 2, CLOCK + S // 2) is not None          # not newer
    assert g.last_refusal == STALE_STAMP
    # once the clock has passed that stamp, the real heartbeats are newer again
    t = 2.0
    assert g.beat(t, CLOCK + int(t * S), CLOCK + int(t * S)) is None


def test_stamps_are_compared_with_the_clock_either_way_up_to_the_window():
    g = HeartbeatGate(True, 1.0, window=0.5)
    assert g.beat(0.0, CLOCK - int(0.4 * S), CLOCK) is None                 # sender behind
    assert g.beat(0.1, CLOCK + int(0.4 * S), CLOCK) is None                 # sender ahead
    assert g.beat(0.2, CLOCK + int(0.6 * S), CLOCK) is not None
    assert g.last_refusal == OUTSIDE_WINDOW


def test_without_a_window_every_newer_stamp_counts():
    g = HeartbeatGate(True, 0.25)
    assert g.window is None and g.beat(0.0, 10**18) is None                 # no clock needed


def test_a_window_needs_the_clock_and_must_be_positive():
    with pytest.raises(ValueError):
        HeartbeatGate(True, 0.25, window=2.0).beat(0.0, CLOCK)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            HeartbeatGate(True, 0.25, window=bad)
