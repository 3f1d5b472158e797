"""`HeartbeatGate`, the coil node's foot pedal: open only while newer heartbeats keep coming."""
import pytest

from prb_estimator.core.coils.heartbeat import HeartbeatGate


def test_not_required_is_always_open():
    g = HeartbeatGate(False, 0.1)
    assert g.closed_because(0.0) == '' and g.closed_because(1e6) == ''


def test_open_only_within_the_timeout_of_the_last_heartbeat():
    g = HeartbeatGate(True, 0.25)
    assert g.closed_because(0.0) == 'no heartbeat received yet'
    assert g.beat(1.0, 100) is None
    assert g.closed_because(1.0) == '' and g.closed_because(1.25) == ''
    assert 'no heartbeat for more than' in g.closed_because(1.2501)
    assert g.lapses == 1 and g.closed_because(2.0) and g.lapses == 1     # one lapse per closing
    assert g.beat(2.0, 200) is None and g.closed_because(2.1) == ''


def test_a_stuck_or_replayed_heartbeat_does_not_count():
    g = HeartbeatGate(True, 0.25)
    assert g.beat(0.0, 500) is None
    assert 'not newer' in g.beat(0.2, 500) and 'not newer' in g.beat(0.3, 400)
    assert g.closed_because(0.3) != '' and g.refused == 2 and g.beats == 1


def test_bad_timeout_refused():
    with pytest.raises(ValueError):
        HeartbeatGate(True, 0.0)
