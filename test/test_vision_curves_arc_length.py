"""
measured_arc_length: the length along noisy measured points, unbiased by their density.

Against curves of known length: a noisy chord sum grows with the number of points (2Lσ²/h²),
the measured length stays within about σ of the truth at any density, and points of a curve
free of noise or already far apart keep their plain chord length.
"""
import numpy as np
import pytest

from prb_estimator.core.vision.curves import arc_length, curve_from_curvature, measured_arc_length

L, SIGMA = 0.082, 1e-4


@pytest.mark.parametrize('n', [25, 100, 500, 2000])
def test_the_measured_length_of_a_noisy_curve_does_not_grow_with_its_points(n):
    P, _ = curve_from_curvature(L, [0.0, 8.0, -4.0], n=n)        # a bent curve of length L
    rng = np.random.default_rng(n)
    errors, raw = [], []
    for _ in range(20):
        Q = P + rng.normal(0.0, SIGMA, P.shape)
        errors.append(measured_arc_length(Q, SIGMA)[-1] - L)
        raw.append(arc_length(Q)[-1] - L)
    assert abs(np.mean(errors)) < 1.3 * SIGMA                    # measured 0.35–0.63 σ
    if n >= 500:                                                 # the plain chords: mm off
        assert np.mean(raw) > 20 * SIGMA


def test_clean_or_sparse_points_keep_their_chord_length():
    P, _ = curve_from_curvature(L, [0.0, 8.0, -4.0], n=2000)
    np.testing.assert_array_equal(measured_arc_length(P, 0.0), arc_length(P))
    sparse = P[::200]                                            # 8 mm apart, beyond √(2Lσ)
    np.testing.assert_array_equal(measured_arc_length(sparse, SIGMA), arc_length(sparse))
    s = measured_arc_length(P + 1e-5, SIGMA)
    assert np.all(np.diff(s) >= 0) and s[0] == 0.0
