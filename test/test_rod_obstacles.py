"""Reference rod against rigid obstacles: gaps, contacts, fixture balance, release, frames."""
import numpy as np
import pytest

from prb_estimator.core.model import catheter
from prb_estimator.core.rod import cosserat as rm
from prb_estimator.core.rod import obstacles as ob

ROD = ob.catheter_rod()
LOADS = dict(tip_mass=catheter.MAGNET_MASS, gravity=ob.GRAVITY, steps=32)
R = catheter.TUBE_RADIUS
TOL = ob.GAP_TOL


def _magnet(bz):
    return rm.TipMagnet(catheter.DIPOLE_MOMENT, field=[0.0, 0.0, bz], gradient=np.zeros((3, 3)))


def _fd_check(obstacle, points, h=1e-7):
    g = obstacle.gradient(points)
    assert np.allclose(np.linalg.norm(g, axis=1), 1.0)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (obstacle.distance(points + e) - obstacle.distance(points - e)) / (2 * h)
        assert np.allclose(fd, g[:, i], atol=1e-6)


def test_wall_and_ring_gaps_and_normals_against_differences():
    rng = np.random.default_rng(0)
    wall = ob.Wall([0.01, 0.002, -0.003], [0.2, -1.0, 0.3])
    pts = rng.uniform(-0.02, 0.02, (50, 3))
    _fd_check(wall, pts)
    # the signed distance of a plane and the tube's gap
    assert np.allclose(wall.gap(pts, R), (pts - wall.point) @ wall.normal - R)
    ring = ob.Ring([0.04, 0.001, -0.002], [1.0, 0.1, -0.2], 2e-3, rim_radius=0.5e-3)
    # points around the rim (inside the hole, beyond it, off the plane), not on the axis
    pts = ring.centre + rng.uniform(-4e-3, 4e-3, (200, 3))
    pts = pts[np.abs(ring.distance(pts) + ring.rim_radius) > 1e-4]
    _fd_check(ring, pts)
    # on the plane, inside the hole: the gap is the radial clearance to the rim
    a = ring.axis
    perp = np.cross(a, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    p = ring.centre + 0.5e-3 * perp
    assert ring.gap(p, R) == pytest.approx(2e-3 - 0.5e-3 - R, abs=1e-12)
    assert np.allclose(ring.gradient(p), -perp)
    assert ring.normal_curvature(p, a) == pytest.approx(1.0 / (1.5e-3 + 0.5e-3), rel=1e-4)


def test_wall_contact_at_the_end_balances_a_fixture():
    wall = ob.Wall([0.0, 0.0, 0.010], [0.0, 0.0, -1.0])       # a ceiling 10 mm above the clamp
    res = ob.solve_with_obstacles(ROD, [wall], magnet=_magnet(0.010), **LOADS)
    assert res.converged and res.n_contacts == 1
    c = res.contacts[0]
    assert c.at_end and c.arc_length == pytest.approx(ROD.length)
    assert abs(c.gap) <= TOL and res.min_gap >= -TOL
    assert 1e-3 < c.magnitude < 0.02                           # measured 5.7 mN
    assert np.allclose(c.force, c.magnitude * wall.normal, atol=1e-9)
    assert res.solution.tip_position[0, 2] == pytest.approx(0.010 - R, abs=TOL)
    # a fixture holding the contact point, free within the wall's plane along the tangent
    t = res.solution.tip_tangent[0]
    free = t - (t @ wall.normal) * wall.normal
    fx = rm.solve(ROD, fixtures=[rm.Fixture(c.arc_length, c.point, free_axis=free)],
                  magnet=_magnet(0.010), initial_guess=None, **LOADS)
    F = fx.fixture_forces[0, 0]
    assert F @ wall.normal == pytest.approx(c.magnitude, rel=1e-5)
    other = np.cross(wall.normal, free / np.linalg.norm(free))
    assert abs(F @ other) < 1e-7 * c.magnitude / 1e-3
    assert np.allclose(fx.positions, res.solution.positions, atol=1e-8)


def test_ring_contact_inside_balances_a_fixture():
    fr = ob.contact_frame([1, 1], 1, 'ring')
    res = fr.result
    assert res.converged and fr.n_contacts == 1
    c = fr.contacts[0]
    assert not c.at_end and 0.015 <= c.arc_length <= 0.072 and c.magnitude > 0
    assert abs(c.gap) <= TOL and res.min_gap >= -TOL
    i = int(np.argmin(np.abs(res.solution.s - c.arc_length)))
    t = res.solution.rotations[0, i][:, 0]
    assert abs(c.normal @ t) < 1e-4                             # the gap is least there
    ring = fr.obstacles[0]
    s = np.linspace(c.arc_length - 3e-3, c.arc_length + 3e-3, 61)
    assert ring.gap(res.solution.sample(s)[0], R).min() >= -TOL
    mag = rm.TipMagnet(catheter.DIPOLE_MOMENT, field=fr.field, gradient=fr.gradient)
    fx = rm.solve(ROD, fixtures=[rm.Fixture(c.arc_length, c.point, free_axis=t)], magnet=mag,
                  **LOADS)
    F = fx.fixture_forces[0, 0]
    assert F @ c.normal == pytest.approx(c.magnitude, rel=1e-5)
    assert abs(F @ np.cross(t, c.normal)) < 1e-6
    assert np.allclose(F, c.force, atol=1e-6)


def test_no_obstacle_in_reach_gives_the_free_solution():
    far = ob.Wall([0.0, 0.0, 0.2], [0.0, 0.0, -1.0])
    res = ob.solve_with_obstacles(ROD, [far], magnet=_magnet(0.008), **LOADS)
    free = rm.solve(ROD, magnet=_magnet(0.008), **LOADS)
    assert res.converged and res.n_contacts == 0 and res.min_gap > 0.1
    assert np.allclose(res.solution.positions, free.positions, atol=1e-10)
    none = ob.solve_with_obstacles(ROD, [], magnet=_magnet(0.008), **LOADS)
    assert none.converged and none.n_contacts == 0
    assert np.allclose(none.solution.positions, free.positions, atol=1e-10)


def test_ring_the_tube_passes_through_without_touching():
    rest = rm.solve(ROD, **LOADS)
    s = 0.050
    p = rest.sample([s])[0, 0]
    t = rest.rotations[0, int(np.argmin(np.abs(rest.s - s)))][:, 0]
    ring = ob.Ring(p, t, R + 1.5e-3)
    res = ob.solve_with_obstacles(ROD, [ring], magnet=_magnet(0.0005), **LOADS)
    assert res.converged and res.n_contacts == 0
    assert 0 < res.min_gap < 1.5e-3
    # the drawer's frames without a contact
    fr = ob.contact_frame([0, 0], 0, 'ring')
    assert fr.n_contacts == 0 and fr.result.converged and fr.result.min_gap > 0


def test_contact_releases_as_the_field_is_reduced():
    """The tip pressed on a ceiling: λ falls with the field to zero, then the tube lifts off."""
    wall = ob.Wall([0.0, 0.0, 0.010], [0.0, 0.0, -1.0])
    fields = (0.010, 0.009, 0.0085, 0.0081, 0.0080, 0.0075)
    out = [ob.solve_with_obstacles(ROD, [wall], magnet=_magnet(bz), **LOADS) for bz in fields]
    assert all(r.converged for r in out)
    lam = np.array([r.contacts[0].magnitude if r.n_contacts else 0.0 for r in out])
    assert [r.n_contacts for r in out] == [1, 1, 1, 1, 0, 0]
    assert np.all(np.diff(lam[:4]) < 0)
    assert 3e-3 < lam[0] < 12e-3                   # measured 5.7 mN
    assert 0 < lam[3] < 0.2e-3                     # just before lift-off (measured 0.09 mN)
    # λ is close to linear in the field: its lift-off field extrapolated from two loads
    slope = (lam[1] - lam[2]) / (fields[1] - fields[2])
    lift = fields[2] - lam[2] / slope
    assert fields[4] < lift < fields[3]
    # lifted off: a small gap (measured 0.17 mm, then 1.4 mm), growing as the field falls
    assert 0 < out[4].min_gap < 0.4e-3 and out[4].min_gap < out[5].min_gap < 3e-3


@pytest.mark.parametrize('n, seed, kind', [(0, [3, 0], 'mixed'), (1, [1, 1], 'ring'),
                                           (2, [2, 2], 'mixed')])
def test_contact_frames_in_their_ranges(n, seed, kind):
    spec = ob.ContactFrameSpec()
    fr = ob.contact_frame(seed, n, kind, spec=spec)
    assert fr.n_contacts == n and fr.result.converged
    assert fr.tracked.shape == (spec.shape_points, 3)
    noise = fr.tracked - fr.shape
    assert 0.5 * spec.shape_sigma < noise.std() < 2 * spec.shape_sigma
    for c in fr.contacts:
        assert spec.first <= c.arc_length <= spec.last
        assert spec.force_range[0] <= c.magnitude <= spec.force_range[1]
        assert abs(c.gap) <= spec.tol
    if n == 2:
        assert np.diff(fr.arc_lengths)[0] >= spec.min_separation
    assert np.linalg.norm(fr.field) <= spec.field_max
    again = ob.contact_frame(seed, n, kind, spec=spec)
    assert np.array_equal(again.tracked, fr.tracked)
    d = fr.to_dict()
    assert len(d['contacts']) == n and len(d['obstacles']) == max(n, 1)
