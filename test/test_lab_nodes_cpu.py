"""
Check the faster paths of the simulated lab's nodes against the methods they replace.

Undistortion by Newton's method against the fixed-point iteration and the round trip through
distort, the RK4 right-hand side's tangent against finite differences, the renderer's reused
rasterisation against a fresh render, and the rig's answer to unchanged currents.
"""
import numpy as np
import pytest

from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.rod import cosserat
from prb_estimator.core.sim.rig import RigConfig, SimRig
from prb_estimator.core.vision import curves
from prb_estimator.core.vision.camera import PinholeCamera, load_stereo_cameras, optical_rotation
from prb_estimator.core.vision.renderer import Effects, Renderer

LENSES = [('plumb_bob', (-0.1, 0.05, 0.0, 0.0, 0.0)),
          ('plumb_bob', (-0.3, 0.1, 1e-3, -2e-3, 0.01)),
          ('plumb_bob', (0.25, -0.05, -1e-3, 1e-3, 0.0)),
          ('rational_polynomial', (0.2, -0.1, 1e-3, 2e-3, 0.01, 0.05, 0.01, 1e-3))]


def camera(model, D):
    R = optical_rotation(forward=[0.1, 0.2, -1.0], down=[0.0, -1.0, 0.0])
    return PinholeCamera(K=[[600, 0.0, 320], [0, 605, 240], [0, 0, 1]], width=640, height=480,
                         D=D, distortion_model=model, R=R, t=[0.01, 0.02, 0.3])


@pytest.mark.parametrize('model,D', LENSES)
def test_undistort_inverts_distort(model, D):
    cam = camera(model, D)
    x = np.random.default_rng(1).uniform(-0.6, 0.6, (5000, 2))
    xd = cam.distort(x)
    assert np.abs(cam.undistort_normalized(xd) - x).max() < 1e-12
    # the fixed-point iteration it replaces gives the same points
    assert np.abs(cam.undistort_normalized(xd)
                  - cam.undistort_normalized_fixed_point(xd)).max() < 1e-12
    # a few points (iterated on floats) as many (vectorised), and shapes kept
    for k in (1, 2, 4):
        assert np.abs(cam.undistort_normalized(xd[:k]) - x[:k]).max() < 1e-12
    assert cam.undistort_normalized(xd[0]).shape == (2,)
    assert cam.undistort_normalized(xd.reshape(50, 100, 2)).shape == (50, 100, 2)
    assert cam.undistort_normalized(np.zeros((0, 2))).shape == (0, 2)
    uv = cam.normalized_to_pixels(xd[:300])
    assert np.abs(cam.undistort_pixels(uv) - cam.normalized_to_pixels(x[:300])).max() < 1e-9


def test_undistort_of_non_finite_points_is_not_finite():
    cam = camera(*LENSES[0])
    out = cam.undistort_normalized(np.array([[np.nan, 0.1], [0.1, 0.2]]))
    assert np.isnan(out[0]).any() and np.all(np.isfinite(out[1]))
    assert np.isnan(cam.undistort_normalized(np.array([np.inf, 0.0]))).any()


def test_undistort_follows_distortion_set_after_construction():
    cam = camera('plumb_bob', (0.0,) * 5)
    cam.D[:5] = LENSES[1][1]                 # as the simulated lab sets its lenses
    x = np.array([[0.3, -0.2]])
    assert np.abs(cam.undistort_normalized(cam.distort(x)) - x).max() < 1e-12


def test_rod_rhs_tangent_matches_finite_differences():
    rod = cosserat.Rod(0.074, 3e7, 4.9e-13, linear_density=0.002)
    fx = [cosserat.Fixture(0.03, (0.03, 1e-3, -2e-3))]
    prob, _ = cosserat._build(rod, None, None, (), fx, None, None, 0.001, (0, 0, -9.81), 16)
    rng = np.random.default_rng(4)
    B = 3
    Y = rng.normal(size=(18, B))
    T = rng.normal(size=(18, prob.nu, B))
    f0, t0 = prob.rhs(Y, T)
    assert np.array_equal(prob.rhs(Y, None)[0], f0)
    for j in range(prob.nu):
        h = 1e-6
        fp, _ = prob.rhs(Y + h * T[:, j], None)
        fm, _ = prob.rhs(Y - h * T[:, j], None)
        assert np.abs((fp - fm) / (2 * h) - t0[:, j]).max() < 1e-6 * max(1.0, np.abs(t0).max())


def test_rod_solution_from_warm_start_matches_cold():
    rod = cosserat.Rod(0.074, 3e7, 4.9e-13)
    fx = [cosserat.Fixture(0.03, (0.03, 1e-3, -2e-3)), cosserat.Fixture(0.06, (0.06, 0.0, 1e-3))]
    mag = cosserat.TipMagnet(0.17, field=[0.005, 0.003, -0.002], gradient=np.zeros((3, 3)))
    cold = cosserat.solve(rod, fixtures=fx, magnet=mag, tip_mass=0.001, steps=16, tol=1e-10)
    mag2 = cosserat.TipMagnet(0.17, field=[0.00501, 0.003, -0.002], gradient=np.zeros((3, 3)))
    ref = cosserat.solve(rod, fixtures=fx, magnet=mag2, tip_mass=0.001, steps=16, tol=1e-10)
    warm = cosserat.solve(rod, fixtures=fx, magnet=mag2, tip_mass=0.001, steps=16, tol=1e-10,
                          initial_guess=cold)
    assert cold.converged.all() and warm.converged.all()
    assert np.abs(warm.tip_position - ref.tip_position).max() < 1e-10
    assert np.abs(warm.fixture_forces - ref.fixture_forces).max() < 1e-9


def test_renderer_reused_rasterisation_gives_the_same_images():
    top, side = load_stereo_cameras(
        __import__('pathlib').Path(__file__).resolve().parent.parent
        / 'config/stereo_tracker.yaml')
    shapes = [curves.planar_arc(0.08, 1.0, 0.8), curves.cantilever_like(0.082, 0.015, -0.01)]
    r = Renderer([top, side])
    fx = Effects(noise_sigma=2.0, blur_sigma=0.6, seed=5)
    for C in shapes + shapes[:1] + shapes[:1]:           # misses, then hits of the tube's slot
        got = r.render(C, fx)
        fresh = Renderer([top, side]).render(C, fx)
        for a, b in zip(got, fresh):
            assert np.array_equal(a, b)
    # a camera changed in place is not served from the old rasterisation
    side.t[1] += 0.002
    got = r.render(shapes[0], fx)
    fresh = Renderer([top, side]).render(shapes[0], fx)
    assert all(np.array_equal(a, b) for a, b in zip(got, fresh))


def test_rig_answers_unchanged_currents_with_its_state():
    rig = SimRig(RigConfig(base_position=(-0.08, 0.0, 0.0), steps=16),
                 load_coil_config().dipole_model())
    cur = np.array([1.0, -0.5, 0.3, 0.0, 0.2, -0.1])
    first = rig.step(cur)
    assert first.converged
    assert rig.step(cur.copy()) is first
    other = rig.step(cur + 1e-3)
    assert other is not first and other.converged
    back = rig.step(cur)
    assert np.abs(back.tip_position - first.tip_position).max() < 2e-5
