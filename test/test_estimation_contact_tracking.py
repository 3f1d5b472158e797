"""
ContactTracker: contacts followed over frames (prb_estimator.core.estimation.contact_tracking).

Synthetic detections with known noise at the camera's rate: a static contact's force noise
falls below the single-frame noise, a sliding contact keeps its identity, onsets and releases
come within the stated frames, a one-frame false alarm never becomes a contact.
"""
import numpy as np
import pytest

from prb_estimator.core.estimation.contact_tracking import (ContactTracker, Detection,
                                                            TrackerSettings)

DT = 1.0 / 15.0                         # the camera's rate
SIG_S, SIG_F = 1.0e-3, 2.0e-3           # single-frame noise: arc length m, force N per axis


def detect(rng, s, F, sig_s=SIG_S, sig_f=SIG_F):
    """Return a detection of the contact (s, F) with the single-frame noise."""
    F = np.asarray(F, dtype=float)
    return Detection(s + rng.normal(0.0, sig_s), sig_s, F + rng.normal(0.0, sig_f, 3),
                     np.eye(3) * sig_f ** 2)


def test_a_static_contact_is_smoothed_below_the_single_frame_noise():
    rng = np.random.default_rng(1)
    tr = ContactTracker()
    F = np.array([0.0, 0.015, -0.008])
    raw, est = [], []
    for k in range(150):
        d = detect(rng, 0.040, F)
        res = tr.update([d], k * DT)
        raw.append(d.force)
        if k >= 30 and res.tracks:                  # past the filter's settling
            assert len(res.tracks) == 1
            est.append(res.tracks[0].force)
    raw, est = np.array(raw[30:]), np.array(est)
    assert len(est) == 120 and {t.id for t in tr.tracks} == {1}
    ratio = np.std(raw[:, 1:] - F[1:], axis=0) / np.std(est[:, 1:] - F[1:], axis=0)
    assert np.all(ratio >= 2.0)                      # measured 2.8–2.9
    # the stated sigma covers the scatter: larger by the process noise a static contact does not
    # have (measured 1.4×)
    sd = np.sqrt(np.diag(tr.tracks[0].force_covariance))[1:]
    np.testing.assert_allclose(sd / np.std(est[:, 1:] - F[1:], axis=0), 1.4, atol=0.4)


def test_a_sliding_contact_keeps_its_identity():
    rng = np.random.default_rng(2)
    tr = ContactTracker()
    ids, errors = set(), []
    for k in range(60):                             # 10 mm in 4 s
        s = 0.030 + 0.010 * min(k, 60) / 60
        res = tr.update([detect(rng, s, [0.0, 0.02, 0.0])], k * DT)
        for t in res.tracks:
            ids.add(t.id)
            errors.append(abs(t.arc_length - s))
    assert ids == {1}
    assert np.mean(errors) < 0.9e-3                  # measured 0.43 mm


def test_onset_and_release_within_the_stated_frames():
    rng = np.random.default_rng(3)
    tr = ContactTracker(TrackerSettings(confirm_hits=2, release_misses=2))
    onset = release = None
    for k in range(40):
        present = 10 <= k < 25
        res = tr.update([detect(rng, 0.050, [0.0, 0.0, 0.02])] if present else [], k * DT)
        if res.onsets:
            onset = k
        if res.releases:
            release = k
    assert onset == 11 and release == 26             # one frame after each change


def test_a_one_frame_false_alarm_is_never_a_contact():
    rng = np.random.default_rng(4)
    tr = ContactTracker()
    for k in range(20):
        dets = [detect(rng, 0.030, [0.0, 0.02, 0.0])]
        if k == 8:
            dets.append(detect(rng, 0.065, [0.0, -0.01, 0.0]))
        res = tr.update(dets, k * DT)
        assert len(res.tracks) <= 1 and not (k > 1 and res.onsets)


def test_two_contacts_keep_apart_and_a_jump_restarts_the_state():
    rng = np.random.default_rng(5)
    tr = ContactTracker()
    for k in range(30):
        F2 = [0.0, 0.01, 0.0] if k < 20 else [0.0, 0.04, 0.0]     # pressed harder at once
        res = tr.update([detect(rng, 0.025, [0.0, 0.02, 0.0]), detect(rng, 0.060, F2)],
                        k * DT)
    assert [t.id for t in res.tracks] == [1, 2]
    assert abs(res.tracks[1].force[1] - 0.04) < 3 * SIG_F       # followed the jump at once


def test_bad_input_is_refused():
    tr = ContactTracker()
    good = Detection(0.03, 1e-3, np.zeros(3), np.eye(3) * 1e-6)
    with pytest.raises(ValueError, match='finite'):
        tr.update([Detection(np.nan, 1e-3, np.zeros(3), np.eye(3))], 0.0)
    with pytest.raises(ValueError, match='positive'):
        tr.update([Detection(0.03, 0.0, np.zeros(3), np.eye(3))], 0.0)
    tr.update([good], 1.0)
    with pytest.raises(ValueError, match='back'):
        tr.update([good], 0.5)
    with pytest.raises(ValueError, match='confirm_hits'):
        TrackerSettings(confirm_hits=0)


def _after_a_load_step(seed: int, load_change: float):
    """Return (|error| N, |error| / its stated σ) of a track 2 frames after its force jumps."""
    rng = np.random.default_rng(seed)
    tr = ContactTracker()
    F0 = np.array([0.0, 0.016, -0.012])
    for k in range(47):
        F = F0 if k < 45 else 1.3 * F0                  # the load, and the force, up 30 %
        res = tr.update([detect(rng, 0.040, F)], k * DT, load_change if k == 45 else 0.0)
    t = res.tracks[0]
    e = float(np.linalg.norm(t.force - F))
    return e, e / float(np.sqrt(np.trace(t.force_covariance)))


def test_a_force_follows_a_change_of_the_load_that_presses_it():
    # the load up 30 % at frame 45: told so, the track takes the new force at once; not told,
    # its random walk lags it with a covariance that does not cover the lag
    told = np.array([_after_a_load_step(seed, 0.3) for seed in range(10)])
    blind = np.array([_after_a_load_step(seed, 0.0) for seed in range(10)])
    assert np.mean(told[:, 0]) < 0.8 * np.mean(blind[:, 0])      # measured 0.58
    assert np.mean(told[:, 1]) < 1.5 < np.mean(blind[:, 1])      # measured 0.95 and 2.4
    with pytest.raises(ValueError, match='load_change'):
        ContactTracker().update([], 0.0, -0.1)
    with pytest.raises(ValueError, match='load_following'):
        TrackerSettings(load_following=-1.0)
