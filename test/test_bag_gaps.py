"""Check the gaps a recording's report names: their start, end and the topics missing."""
import numpy as np

from prb_estimator.core.bagfile.gaps import MIN_GAP_S, Gap, find_gaps, silences

S = 1_000_000_000


def stream(rate_hz: float, start_s: float, end_s: float, jitter_s: float = 0.0, seed: int = 0):
    """Return the log times (ns) of a stream at `rate_hz` from start_s to end_s."""
    t = np.arange(start_s, end_s, 1.0 / rate_hz)
    t = t + np.random.default_rng(seed).uniform(0, jitter_s, len(t))
    return np.sort((t * S).astype(np.int64))


def without(t, lo_s: float, hi_s: float):
    return t[(t < lo_s * S) | (t >= hi_s * S)]


def test_one_link_down_is_one_gap_naming_every_topic_it_silenced():
    field = without(stream(100, 0, 30), 10, 13.5)
    sensor = without(stream(100, 0, 30, seed=1), 10.02, 13.49)
    camera = stream(15, 0, 30)
    gaps = find_gaps({'/field': field, '/fixture_1/wrench': sensor, '/camera/info': camera})
    assert len(gaps) == 1
    g = gaps[0]
    assert g.topics == ('/field', '/fixture_1/wrench')
    assert abs(g.start_ns / S - 10.0) < 0.02 and abs(g.end_ns / S - 13.5) < 0.02
    assert abs(g.duration_s(30 * S) - 3.5) < 0.05


def test_a_topic_gone_for_good_is_a_gap_to_the_end_beside_a_shorter_one():
    gone = stream(100, 0, 5)                          # its machine vanished at 5 s
    camera = without(stream(15, 0, 40), 12, 16)       # another machine's link down 4 s
    field = stream(100, 0, 40)
    gaps = find_gaps({'/fixture_2/wrench': gone, '/tracker/shape': camera, '/field': field})
    assert [g.topics for g in gaps] == [('/fixture_2/wrench',), ('/tracker/shape',)]
    assert gaps[0].end_ns is None and abs(gaps[0].duration_s(int(field[-1])) - 35.0) < 0.1
    assert gaps[1].end_ns is not None
    text = gaps[0].describe(0, int(field[-1]))
    assert 'to the end of the recording' in text and '/fixture_2/wrench' in text
    assert text.startswith('gap from 4.99 s')


def test_jitter_latched_and_sparse_topics_make_no_gap():
    jittery = stream(100, 0, 20, jitter_s=0.3)                # a loaded machine's stalls
    latched = np.array([1 * S, 2 * S])                         # a latched topic: two messages
    marks = stream(0.5, 0, 20)                                 # every 2 s: not a stream
    assert find_gaps({'/a': jittery, '/latched': latched, '/marks': marks}) == []
    assert silences(stream(100, 0, 20), 20 * S + int(0.9 * MIN_GAP_S * S)) == []


def test_gap_threshold_follows_a_slow_stream_period():
    slow = without(stream(2, 0, 60), 20, 23)          # 2 Hz: 3 s is six periods, not a gap
    assert find_gaps({'/slow': slow}) == []
    assert find_gaps({'/slow': without(stream(2, 0, 60), 20, 28)}) == [
        Gap(int(19.5 * S), 28 * S, ('/slow',))]


def test_empty_recording_has_no_gaps():
    assert find_gaps({}) == [] and find_gaps({'/a': np.array([], dtype=np.int64)}) == []
