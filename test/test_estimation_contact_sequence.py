"""
Contacts over time on real estimates: estimator_node's ContactFinder, frame by frame.

The truth is the Cosserat reference rod of bench/bench_contact_search.py (the 82 mm catheter, its
magnet, the field, point loads pushing normal to the deformed tube) at the camera's rate. Each
frame the tracked shape is the truth's centreline at 41 points with N(0, 0.1 mm) noise drawn
anew; ContactFinder (what estimator_node runs with max_contacts) searches it for 0..2 contacts,
warm-started from the live tracks, and its ContactTracker follows them.

The sequence (90 frames, 6 s): contact A at 30 mm, alone and static for 40 frames (its force
noise measured there), then contact B at 60 mm (30 mm from A) present for 16 frames, then A
slides 10 mm distally over 20 frames and rests there. Forces of 35 mN (A) and 30 mN (B), which
the single-frame search finds in every frame (two contacts 30 mm apart are at the edge of what
one frame resolves: their arc lengths scatter by 1–5 mm).
"""
import copy
import sys
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core.estimation.contact_finder import ContactFinder
from prb_estimator.core.estimation.contact_tracking import Detection
from prb_estimator.core.estimation.fused import Measurements
from prb_estimator.core.evaluation.rod_frames import nominal_config

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

DT = 1.0 / 15.0                                 # s: the camera's rate
SIGMA = 1e-4                                    # m: the tracked shape's noise per coordinate
POINTS = 41
FIELD = 8e-3 * np.array([0.1, 0.6, 0.8]) / np.linalg.norm([0.1, 0.6, 0.8])     # T
GRADIENT = np.array([[0.02, 0.01, 0.0], [0.01, -0.03, 0.01], [0.0, 0.01, 0.01]])  # T/m

FRAMES = 90
A_START, A_END = 0.030, 0.040                   # m: contact A's arc length before and after
SLIDE = (60, 80)                                # A slides from frame 60 to frame 80 (20 frames)
A_FORCE, A_PHI = 0.035, 0.6                     # N, rad in the tube's normal plane
B_ARC, B_FORCE, B_PHI = 0.060, 0.030, 2.2
B_ON, B_OFF = 40, 56                            # B present in frames [B_ON, B_OFF)
SETTLE = 8                                      # frames before the static force noise counts


def a_arc(k: int) -> float:
    """Return contact A's true arc length in frame k (m)."""
    f = np.clip((k - SLIDE[0]) / (SLIDE[1] - SLIDE[0]), 0.0, 1.0)
    return A_START + f * (A_END - A_START)


def truth_contacts(k: int):
    """Return the true (arcs, magnitudes, angles) of frame k, base to tip."""
    arcs, mags, phis = [a_arc(k)], [A_FORCE], [A_PHI]
    if B_ON <= k < B_OFF:
        arcs, mags, phis = arcs + [B_ARC], mags + [B_FORCE], phis + [B_PHI]
    return np.array(arcs), np.array(mags), np.array(phis)


def make_frames(seed: int = 0):
    """Return the sequence's frames: the truth's contacts and a noisy tracked shape each."""
    import bench_contact_search as bench
    rng = np.random.default_rng(seed)
    frames, cache, guess = [], {}, None
    for k in range(FRAMES):
        arcs, mags, phis = truth_contacts(k)
        key = tuple(np.round(arcs, 9))
        if key not in cache:
            truth = bench.solve_truth(arcs, mags, phis, FIELD, GRADIENT, points=POINTS,
                                      guess=guess)
            assert truth is not None, f'the rod of frame {k} did not converge'
            cache[key] = truth
            guess = truth['solution']
        truth = cache[key]
        frames.append(dict(time=k * DT, arcs=arcs, forces=truth['forces'],
                           tracked=truth['shape'] + rng.normal(0.0, SIGMA, truth['shape'].shape)))
    return frames


def run_sequence(frames, max_contacts: int = 2):
    """
    Run the frame loop of estimator_node with max_contacts: ContactFinder on each tracked shape.

    Its search (warm-started from the live tracks), then its tracker. Return per frame
    dict(detections, result): the Detections given to the tracker and its FrameResult (the
    confirmed tracks then, the onsets and releases of that frame).
    """
    finder = ContactFinder(nominal_config(()), max_contacts)
    out = []
    for fr in frames:
        u = finder.update(Measurements(FIELD, GRADIENT, tracked_shape=fr['tracked'],
                                       shape_sigma=SIGMA), fr['time'])
        dets = [Detection(c.arc_length, c.arc_length_sigma, c.force, c.force_covariance,
                          c.point) for c in u.search.contacts]
        # a copy: the tracker goes on updating its Track objects in later frames
        out.append(dict(detections=dets, result=copy.deepcopy(u.frame)))
    return out


def nearest(items, s, arc):
    """Return the item whose arc length (by `arc`) is nearest s, None if there is none."""
    return min(items, key=lambda x: abs(arc(x) - s)) if items else None


@pytest.fixture(scope='module')
def sequence():
    frames = make_frames()
    return frames, run_sequence(frames)


def measure(frames, run):
    """Return the sequence's figures against the truth (what the test asserts on)."""
    a_ids, a_err, b_ids, fake = [], [], set(), []
    onset = release = None
    raw, tracked = [], []
    for k, (fr, r) in enumerate(zip(frames, run)):
        tracks = r['result'].tracks
        sA = fr['arcs'][0]
        a = nearest(tracks, sA, lambda t: t.arc_length)
        if a is not None and abs(a.arc_length - sA) < 5e-3:
            a_ids.append(a.id)
            a_err.append(a.arc_length - sA)
            if SETTLE <= k < B_ON:
                d = nearest(r['detections'], sA, lambda x: x.arc_length)
                tracked.append(a.force - fr['forces'][0])
                raw.append(d.force - fr['forces'][0])
        else:
            a_ids.append(None)
            a_err.append(np.nan)
        for t in tracks:
            if a is not None and t.id == a.id:
                continue
            if abs(t.arc_length - B_ARC) < 5e-3:
                b_ids.add(t.id)
                if t.id in r['result'].onsets and onset is None:
                    onset = k
            else:
                fake.append((k, t.id, t.arc_length))
        for i in r['result'].releases:
            if i in b_ids and release is None:
                release = k
    raw, tracked = np.array(raw), np.array(tracked)
    return dict(a_ids=a_ids, a_err=np.array(a_err), b_ids=b_ids, fake=fake, onset=onset,
                release=release, raw_std=raw.std(axis=0), tracked_std=tracked.std(axis=0),
                n_static=len(raw))


def test_a_static_then_sliding_contact_and_a_second_that_comes_and_goes(sequence):
    frames, run = sequence
    m = measure(frames, run)
    # onset and release of B within 3 frames of the truth's (measured 1 frame late each: the
    # tracker confirms on the 2nd consecutive detection and releases on the 2nd miss)
    assert m['onset'] is not None and 0 <= m['onset'] - B_ON <= 3
    assert m['release'] is not None and 0 <= m['release'] - B_OFF <= 3
    assert len(m['b_ids']) == 1
    # A keeps one identity from its onset (frame 1) to the end, through B and the slide
    ids = m['a_ids'][1:]
    assert None not in ids and len(set(ids)) == 1
    # the tracked arc length follows the sliding truth with a lag (measured: 1.80 mm behind on
    # average over the slide at 7.5 mm/s, at most 2.6 mm; seeds 1 and 2: 1.68 and 1.25 mm) and
    # is back on it once A rests (measured at most 0.61 mm off from 5 frames after the slide;
    # seeds 1 and 2: 0.99 and 0.46 mm)
    slide = m['a_err'][SLIDE[0] + 1:SLIDE[1] + 1]
    after = m['a_err'][SLIDE[1] + 5:]
    assert -3.5e-3 < np.mean(slide) < 0.0
    assert np.max(np.abs(slide)) < 5e-3
    assert np.max(np.abs(after)) < 1.7e-3
    # the static contact's force noise: tracked at least 2× below the single-frame detections'
    # in y and z of prb_base (the lateral directions of the tube along x; measured 3.2× and
    # 3.4×, single-frame 3.3 and 2.2 mN, tracked 1.0 and 0.7 mN; seeds 1 and 2: 3.1–4.9×)
    ratio = m['raw_std'][1:] / m['tracked_std'][1:]
    assert m['n_static'] == B_ON - SETTLE
    assert np.all(ratio >= 2.0)
    # no confirmed track that is not a true contact
    assert m['fake'] == []
