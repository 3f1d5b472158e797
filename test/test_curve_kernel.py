"""
The compiled curve sampling (prb_estimator.core.kernels.curve) against the pure path.

tracked_shape.sample_at_arc_lengths resamples a measured curve's cubic spline and interpolates
its polyline at given arc lengths; the kernel does the same arithmetic without scipy. Checked:

- random smooth curves of 5, 20, 60 and 2000 points, with and without a repeated point, at arc
  lengths inside and beyond the curve's ends (clamped, as np.interp): within 1e-12 of the
  curve's size, the pure path's direct fit and its kept operators alike;
- curves left with three distinct points (scipy's not-a-knot parabola) and with two (natural
  ends: the straight line), unsorted arc lengths, arc lengths in a 2-D array;
- the same errors as the pure path;
- the switch: the kernel runs when the compiled kernels are active at the call, the pure path
  otherwise.

The comparisons are skipped (with the reason) when the compiled kernels are not active
(PRB_ESTIMATOR_KERNELS=pure); the whole module where numba is not installed.
"""
import numpy as np
import pytest

pytest.importorskip('numba')

from prb_estimator.core import compiled  # noqa: E402
from prb_estimator.core.estimation import tracked_shape  # noqa: E402
from prb_estimator.core.kernels import curve  # noqa: E402
from prb_estimator.core.model import shape  # noqa: E402

L = 0.082
TOL = 1e-12
compiled_only = pytest.mark.skipif(
    not compiled.active(), reason='the compiled kernels are not active here: nothing to compare'
)


def smooth_curve(rng, m: int) -> np.ndarray:
    """Return m points along a random smooth 3D curve about L long, roughly along x."""
    t = np.linspace(0.0, 1.0, m)
    a = rng.normal(scale=0.01, size=(3, 4))
    P = np.stack([L * t, np.zeros(m), np.zeros(m)], axis=1)
    for k in range(4):
        P += np.outer(np.sin((k + 1) * 1.3 * t + a[2, k]), [0.1 * a[0, k], a[0, k], a[1, k]])
    return P


def with_repeats(rng, P: np.ndarray) -> np.ndarray:
    """Return P with one point repeated and another doubled within 1e-13 (both dropped)."""
    i, j = sorted(rng.choice(np.arange(1, len(P) - 1), size=2, replace=False))
    near = P[j] + 1e-13 / np.sqrt(3.0)
    return np.concatenate([P[:i + 1], P[i:i + 1], P[i + 1:j + 1], near[None], P[j + 1:]])


def arc_lengths(rng) -> np.ndarray:
    """Return the joints' arc lengths of a chain of 12 links and some beyond either end."""
    return np.concatenate([[-0.01, 0.0], np.cumsum(rng.uniform(0.5, 1.5, 12)) * L / 12,
                           [L + 0.005, 1.0]])


def pure(points, s) -> np.ndarray:
    with compiled.forced(False):
        return tracked_shape.sample_at_arc_lengths(points, s)


def kernel(points, s) -> np.ndarray:
    return curve.sample_at_arc_lengths(points, s, tracked_shape.MAX_ARC_SAMPLES)


def assert_close(got, want, size=L):
    assert got.shape == want.shape
    err = np.abs(got - want).max()
    assert err <= TOL * size, f'{err:.3g} m off the pure path'


@compiled_only
@pytest.mark.parametrize('m', [5, 20, 60, 2000])
@pytest.mark.parametrize('repeated', [False, True])
def test_matches_the_pure_path_on_smooth_curves(m, repeated):
    rng = np.random.default_rng(m + 7 * repeated)
    for _ in range(3):
        P = smooth_curve(rng, m)
        if repeated:
            P = with_repeats(rng, P)
        s = arc_lengths(rng)
        got = kernel(P, s)
        # the pure path fits directly, then (the same knots again) from kept operators
        shape._KEPT.clear()
        for _ in range(3):
            assert_close(got, pure(P, s))


@compiled_only
def test_matches_the_pure_path_on_a_noisy_tracked_curve():
    rng = np.random.default_rng(3)
    P = smooth_curve(rng, 40) + rng.normal(scale=1e-4, size=(40, 3))
    s = arc_lengths(rng)
    assert_close(kernel(P, s), pure(P, s))


@compiled_only
def test_clamps_beyond_the_curve_ends():
    rng = np.random.default_rng(5)
    P = smooth_curve(rng, 20)
    got = kernel(P, np.array([-1.0, -1e-9, 0.0, 0.5, 1.0]))
    np.testing.assert_array_equal(got[:3], np.repeat(P[:1], 3, axis=0))
    np.testing.assert_allclose(got[3:], np.repeat(P[-1:], 2, axis=0), rtol=0, atol=TOL * L)
    assert_close(got, pure(P, np.array([-1.0, -1e-9, 0.0, 0.5, 1.0])))


@compiled_only
def test_three_distinct_points_give_scipys_parabola():
    rng = np.random.default_rng(11)
    P3 = smooth_curve(rng, 3)
    P = np.concatenate([P3[:1], P3[:1], P3[1:2], P3[1:], P3[2:]])      # 6 points, 3 distinct
    s = np.linspace(-0.01, 0.1, 23)
    assert_close(kernel(P, s), pure(P, s))
    # the spline through three knots is one parabola: no cubic term, one quadratic
    Q = np.empty((3, 3))
    u = np.empty(3)
    assert curve.chord_knots(P3, Q, u) == 3
    c = np.empty((4, 2, 3))
    assert curve.spline(u, Q, 3, c)
    assert np.abs(c[0]).max() <= 1e-9 * np.abs(c[1]).max()
    np.testing.assert_allclose(c[1, 0], c[1, 1], rtol=1e-9)


@compiled_only
def test_two_distinct_points_give_the_straight_line():
    a, b = np.array([0.0, 0.001, 0.002]), np.array([0.05, -0.01, 0.03])
    P = np.stack([a, a, b, b, b])
    s = np.array([-0.1, 0.0, 0.01, 0.03, 0.05, 10.0])
    got = kernel(P, s)
    assert_close(got, pure(P, s))
    d = (b - a) / np.linalg.norm(b - a)
    want = a + np.clip(s, 0.0, np.linalg.norm(b - a))[:, None] * d
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@compiled_only
def test_unsorted_and_two_dimensional_arc_lengths():
    rng = np.random.default_rng(13)
    P = smooth_curve(rng, 25)
    s = rng.uniform(-0.01, 0.1, 17)
    assert_close(kernel(P, s), pure(P, s))
    s2 = s[:16].reshape(4, 4)
    assert_close(kernel(P, s2), pure(P, s2))
    s1 = np.array([0.02])
    assert_close(kernel(P, s1), pure(P, s1))


@compiled_only
def test_nan_arc_length_gives_nan():
    P = smooth_curve(np.random.default_rng(17), 10)
    got = kernel(P, np.array([0.01, np.nan, 0.02]))
    assert np.isnan(got[1]).all() and np.isfinite(got[[0, 2]]).all()


@compiled_only
@pytest.mark.parametrize('points, why', [
    (np.zeros((5, 3)), 'two distinct points'),
    (np.zeros((1, 3)), 'two finite 3D points'),
    (np.zeros((4, 2)), 'two finite 3D points'),
    (np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 1.0], [1.0, 2.0, 3.0]]), 'two finite 3D points'),
    (np.array([[0.0, 0.0, 0.0], [np.inf, 1.0, 1.0], [1.0, 2.0, 3.0]]), 'two finite 3D points'),
])
def test_gives_the_pure_paths_errors(points, why):
    s = np.array([0.0, 0.01])
    for f in (kernel, pure):
        with pytest.raises(ValueError, match=why):
            f(points, s)


def test_the_switch_is_read_at_each_call(monkeypatch):
    """Check that the kernel runs under forced(True), the pure path under forced(False)."""
    calls = []

    def fake(points, s, max_samples):
        calls.append(max_samples)
        return np.zeros((len(s), 3))

    monkeypatch.setattr(curve, 'sample_at_arc_lengths', fake)
    P = smooth_curve(np.random.default_rng(19), 12)
    s = np.array([0.0, 0.02])
    with compiled.forced(False):
        assert np.abs(tracked_shape.sample_at_arc_lengths(P, s)).max() > 0.0
    assert not calls
    if compiled.available():
        with compiled.forced(True):
            assert not tracked_shape.sample_at_arc_lengths(P, s).any()
        assert calls == [tracked_shape.MAX_ARC_SAMPLES]


def test_the_module_registers_its_warmer():
    assert curve._warm in compiled.WARMERS
