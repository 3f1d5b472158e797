"""Check ForceProcessor: F = C·u on the channels, tare, low-pass, decimation, stamps."""
import math

import numpy as np
import pytest

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.force import ForceProcessor, check_calibration, check_channels

C = np.array([[16.3, 0.4, -0.3], [-0.35, 16.7, 0.2], [0.2, -0.5, 16.0]])


def frames(U, status=0xB0):
    return [gsv8.MeasurementFrame(tuple(float(x) for x in u), status) for u in U]


def test_calibration_and_channel_mapping():
    rng = np.random.default_rng(0)
    U8 = rng.normal(0, 0.2, (10, 8))
    p = ForceProcessor(C, [5, 2, 8])
    _, F = p.process(frames(U8), 10**12)
    np.testing.assert_allclose(F, U8[:, [4, 1, 7]] @ C.T, rtol=1e-12)


def test_stamps_spread_back_and_strictly_increasing():
    p = ForceProcessor(C, [1, 2, 3])
    p.set_frame_rate(1000.0)
    t, _ = p.process(frames(np.zeros((4, 3))), 10**12)
    np.testing.assert_array_equal(t, 10**12 - np.array([3, 2, 1, 0]) * 1_000_000)
    t2, _ = p.process(frames(np.zeros((3, 3))), 10**12 + 500_000)      # overlaps: spread evenly
    assert t2[0] > t[-1] and np.all(np.diff(t2) > 0) and t2[-1] == 10**12 + 500_000


def _feed_at(p, u, rate, n, t0_ns=10**12, batch=3):
    """N frames of u at `rate` frames/s, read in batches (stamps spread back from each read)."""
    for k in range(0, n, batch):
        m = min(batch, n - k)
        p.process(frames(np.tile(u, (m, 1))), t0_ns + int((k + m - 1) * 1e9 / rate))


@pytest.mark.parametrize('rate, want', [(100.0, 5), (200.0, 10)])
def test_tare_averages_over_a_duration_at_any_rate(rate, want):
    p = ForceProcessor(C, [1, 2, 3])
    p.set_frame_rate(rate)
    u = np.array([0.05, -0.1, 0.2])
    p.begin_tare(0.05)                                               # 50 ms
    _feed_at(p, u, rate, want)                                       # exactly the window: not done
    assert not p._tare_done.is_set()
    _feed_at(p, u, rate, 3, t0_ns=10**12 + int(want * 1e9 / rate))   # past the window: done
    ok, off, n = p.finish_tare(0.1)
    assert ok and n == want
    np.testing.assert_allclose(off, C @ u)
    _, F = p.process(frames([u + [0.01, 0, 0]]), 2 * 10**12)
    np.testing.assert_allclose(F[0], C @ [0.01, 0, 0], atol=1e-12)


def test_tare_times_out_without_samples():
    p = ForceProcessor(C, [1, 2, 3])
    p.begin_tare(1.0)
    ok, off, n = p.finish_tare(0.05)
    assert not ok and n == 0 and np.all(off == 0)
    with pytest.raises(ValueError):
        p.begin_tare(0.0)


def test_values_beyond_the_input_range_are_implausible():
    p = ForceProcessor(C, [1, 2, 3], input_range_mvv=3.5)
    lim = 1.05 * 3.5 * 1.05
    # the device's limit and a bit more
    ok = [[3.675, -3.675, 0.0], [lim * 0.999, 0.0, 0.0]]
    bad = [[lim * 1.01, 0, 0], [0, -1e30, 0], [0, 0, float('inf')], [0, 0, float('nan')]]
    t, F = p.process(frames(ok + bad), 1)
    assert len(t) == 2 and p.invalid == 4
    np.testing.assert_allclose(F, np.asarray(ok) @ C.T)
    p7 = ForceProcessor(C, [1, 2, 3], input_range_mvv=7.0)            # 2.5 V excitation: wider
    assert len(p7.process(frames([[7.0, 0, 0]]), 1)[0]) == 1
    with pytest.raises(ValueError, match='input_range_mvv'):
        ForceProcessor(C, [1, 2, 3], input_range_mvv=0.0)


def test_lowpass_step_response_is_first_order():
    fs, fc = 1000.0, 20.0
    p = ForceProcessor(np.eye(3), [1, 2, 3], cutoff_hz=fc)
    p.set_frame_rate(fs)
    p.process(frames([[0, 0, 0]]), 0)                                # initialises at 0
    k = np.arange(1, 101)
    _, F = p.process(frames(np.ones((100, 3))), 100 * 1_000_000)
    a = 1 - math.exp(-2 * math.pi * fc / fs)
    np.testing.assert_allclose(F[:, 0], 1 - (1 - a) ** k, rtol=1e-12)
    # time constant: 63 % after 1/(2π fc) s
    i63 = np.argmax(F[:, 0] >= 1 - math.exp(-1))
    assert abs((i63 + 1) / fs - 1 / (2 * math.pi * fc)) < 1.5 / fs


def test_decimation_means_at_the_publish_rate():
    # ramp to 999
    p = ForceProcessor(np.eye(3), [1, 2, 3], publish_rate=50.0, input_range_mvv=1000.0)
    p.set_frame_rate(1000.0)
    x = np.arange(1000, dtype=float)
    out_t, out_f = [], []
    for k in range(0, 1000, 7):                                   # reads of 7 frames
        t_ns = (k + 6) * 1_000_000 + 10**12
        t, F = p.process(frames(np.c_[x[k:k + 7], x[k:k + 7], x[k:k + 7]][:len(x[k:k + 7])]), t_ns)
        out_t += list(t)
        out_f += list(F[:, 0])
    assert 49 <= len(out_t) <= 50
    d = np.diff(out_t) * 1e-9
    np.testing.assert_allclose(d, 0.02, atol=1.5e-3)
    # each output is the mean of the 20 inputs that led up to its stamp
    for t, f in zip(out_t[1:], out_f[1:]):
        j = (t - 10**12) // 1_000_000
        assert f == pytest.approx(x[j - 19:j + 1].mean(), abs=0.51)


def test_bad_frames_counted_not_published():
    p = ForceProcessor(C, [1, 2, 3])
    fs = frames([[0.1, 0.2, 0.3]], status=0xB1)                     # saturated
    fs += [gsv8.MeasurementFrame((float('nan'), 0.0, 0.0), 0xB0)]
    fs += [gsv8.MeasurementFrame((0.1, 0.2), 0xB0)]                   # too few channels
    t, F = p.process(fs, 1)
    assert len(t) == 0 and p.saturated == 1 and p.invalid == 1 and p.missing_channel == 1


@pytest.mark.parametrize(
    'bad', [[1.0] * 8, [0.0] * 9, [1, 2, 3, 2, 4, 6, 0, 0, 1], [float('inf')] + [1.0] * 8]
)
def test_bad_calibration_refused(bad):
    with pytest.raises(ValueError, match='calibration_matrix'):
        check_calibration(bad)


@pytest.mark.parametrize('bad', [[1, 2], [1, 1, 2], [0, 1, 2], [1, 2, 9]])
def test_bad_channels_refused(bad):
    with pytest.raises(ValueError, match='channels'):
        check_channels(bad)


def test_confirmation_drops_a_spike_and_keeps_a_ramp():
    p = ForceProcessor(np.eye(3), [1, 2, 3], confirm_tolerance_n=0.01)
    p.set_frame_rate(1000.0)
    # 4 mN per frame < 10 mN
    ramp = np.c_[np.arange(20) * 0.004, np.zeros(20), np.zeros(20)]
    spiked = ramp.copy()
    # one corrupted frame
    spiked[10, 0] += 0.5
    t, F = p.process(frames(ramp[:7]), 10**12)
    t2, F2 = p.process(frames(ramp[7:]), 10**12 + 13 * 10**6)
    assert len(F) + len(F2) == 19 and p.unconfirmed == 0                        # the newest waits
    np.testing.assert_allclose(np.vstack((F, F2)), ramp[:19])
    assert np.all(np.diff(np.r_[t, t2]) > 0)
    q = ForceProcessor(np.eye(3), [1, 2, 3], confirm_tolerance_n=0.01)
    _, G = q.process(frames(spiked), 10**12)
    # the spike and the frame before it
    assert q.unconfirmed == 2 and len(G) == 17
    assert np.abs(G[:, 0] - np.delete(ramp[:19, 0], [9, 10])).max() < 1e-12
