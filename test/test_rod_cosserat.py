"""Reference rod: equilibrium, symmetry, fixtures, magnetic tip load, batching, Jacobian, input."""
import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.optimize import brentq

from prb_estimator.core.rod import PAPER_ROD, Fixture, PointLoad, Rod, TipMagnet, solve
from prb_estimator.core.rod.cosserat import _build

ROD = PAPER_ROD
L, EI = ROD.length, ROD.EI_y
LONG = Rod(0.110, 350e6, 4.91e-14)     # the paper's 110 mm multi-load manipulator (Fig. 4)


def test_mirror_symmetry_xz_plane():
    rng = np.random.default_rng(3)
    F = rng.uniform(-4e-3, 4e-3, (4, 3))
    M = rng.uniform(-2.5e-4, 2.5e-4, (4, 3))
    S = np.diag([1.0, -1.0, 1.0])                 # reflection y -> -y
    a = solve(ROD, F, M)
    b = solve(ROD, F @ S, -(M @ S))               # a moment is a pseudo-vector: M' = det(S) S M
    assert a.converged.all() and b.converged.all()
    assert np.allclose(b.positions, a.positions @ S, atol=1e-12)
    assert np.allclose(b.rotations, S @ a.rotations @ S, atol=1e-10)


def test_rotating_loads_about_axis_rotates_shape():
    """Isotropic rod: loads rotated about x give the rotated shape."""
    F, M = np.array([1e-3, 3e-3, -2e-3]), np.array([0.0, 1e-4, 2e-4])
    c, s = np.cos(0.7), np.sin(0.7)
    Q = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    a = solve(ROD, F, M)
    b = solve(ROD, Q @ F, Q @ M)
    assert np.allclose(b.tip_position[0], Q @ a.tip_position[0], atol=1e-12)


def _total_equilibrium(sol, point_loads, q, L_rod):
    """Sum of forces and of moments about the origin on the whole rod (should vanish)."""
    Fsum = sol.base_force[0] + sol.tip_force[0] + sol.fixture_forces[0].sum(axis=0)
    Msum = sol.base_moment[0] + sol.tip_moment[0] + np.cross(sol.tip_position[0], sol.tip_force[0])
    Msum += np.cross(sol.fixture_positions[0], sol.fixture_forces[0]).sum(axis=0)
    for pl in point_loads:
        k = int(np.argmin(np.abs(sol.s - pl.arc_length)))
        f = np.asarray(pl.force)
        Fsum += f
        Msum += np.cross(sol.positions[0, k], f) + (
            0 if pl.moment is None else np.asarray(pl.moment)
        )
    Fsum += q * L_rod
    Msum += np.cross(simpson(sol.positions[0], x=sol.s, axis=0), q)
    return Fsum, Msum


def test_static_equilibrium_with_all_load_kinds():
    pls = [
        PointLoad(0.030, [0.0, 5.15e-3, 0.0]),
        PointLoad(0.070, [0.0, 0.0, 4.91e-3], [0, 0, 2e-5]),
    ]
    fixes = [Fixture(0.050, [0.050, 0.004, -0.002]), Fixture(0.090, [0.090, -0.003, 0.006])]
    q = np.array([0.0, 0.01, -0.02])            # N/m
    sol = solve(LONG, [0.0, 0.0, -1e-3], [0.0, 1e-4, -1e-4], point_loads=pls, fixtures=fixes,
                distributed_force=q, steps=128)
    assert sol.converged.all()
    Fs, Ms = _total_equilibrium(sol, pls, q, LONG.length)
    Fscale = 1e-2
    assert np.linalg.norm(Fs) < 1e-12 * Fscale
    assert np.linalg.norm(Ms) < 1e-7 * Fscale * LONG.length   # Simpson over r(s) for q
    # the clamp's reaction equals minus the internal wrench at the base
    assert np.allclose(sol.base_force[0], -sol.internal_force[0, 0])
    assert np.allclose(sol.base_moment[0], -sol.internal_moment[0, 0])


def test_internal_force_is_sum_of_distal_loads():
    pls = [PointLoad(0.02, [0.0, 1e-3, 0.0]), PointLoad(0.035, [1e-3, 0.0, 2e-3])]
    sol = solve(ROD, [0.0, -1e-3, 0.0], None, point_loads=pls)
    n = sol.internal_force[0]
    s = sol.s
    inner = s < 0.02 - 1e-12
    assert np.allclose(n[inner], [1e-3, 0.0, 2e-3], atol=1e-15)
    mid = (s > 0.02 + 1e-12) & (s < 0.035 - 1e-12)
    assert np.allclose(n[mid], [1e-3, -1e-3, 2e-3], atol=1e-15)
    outer = s > 0.035 + 1e-12
    assert np.allclose(n[outer], [0.0, -1e-3, 0.0], atol=1e-15)


def test_propped_cantilever_reaction():
    """Small deflection: clamped beam, force P at mid-span, tip held laterally: R = 5P/16."""
    P = 1e-4 * EI / L ** 2
    sol = solve(ROD, point_loads=[PointLoad(L / 2, [0.0, P, P])],
                fixtures=[Fixture(L, [L, 0.0, 0.0])])
    assert sol.converged.all()
    assert np.allclose(
        sol.fixture_forces[0, 0], [0.0, -5 * P / 16, -5 * P / 16], rtol=1e-6, atol=0
    )


def test_fixture_imposed_tip_displacement():
    delta = 1e-5 * L
    sol = solve(ROD, fixtures=[Fixture(L, [0.0, 0.0, delta])])     # the target's x is ignored
    assert sol.tip_position[0, 2] == pytest.approx(delta, rel=1e-12)
    assert sol.fixture_forces[0, 0, 2] == pytest.approx(3 * EI * delta / L ** 3, rel=1e-5)


def test_large_deflection_fixtures_hold_lateral_position_only():
    targets = [[0.0, 0.010, -0.005], [0.0, -0.004, 0.012]]
    fixes = [Fixture(0.080, targets[1]), Fixture(0.040, targets[0])]   # any order
    sol = solve(LONG, [0.0, 2e-3, 0.0], [0.0, 2e-4, 0.0], fixtures=fixes)
    assert sol.converged.all()
    for i, fx in enumerate(fixes):
        k = int(np.argmin(np.abs(sol.s - fx.arc_length)))
        assert sol.s[k] == pytest.approx(fx.arc_length)
        assert np.allclose(sol.positions[0, k, 1:], np.asarray(fx.target)[1:], atol=1e-12)
        assert np.allclose(sol.fixture_positions[0, i], sol.positions[0, k])
        assert sol.fixture_forces[0, i, 0] == 0.0        # slides freely along x
    # the fixtures work: the held points are far from where the free rod would be
    free = solve(LONG, [0.0, 2e-3, 0.0], [0.0, 2e-4, 0.0],   # same grid, no fixture
                 point_loads=[PointLoad(fx.arc_length, [0.0, 0.0, 0.0]) for fx in fixes])
    assert np.linalg.norm(free.positions[0, :, 1:] - sol.positions[0, :, 1:], axis=1).max() > 5e-3


def test_fixture_with_tilted_free_axis():
    a = np.array([1.0, 0.3, -0.2])
    a /= np.linalg.norm(a)
    target = np.array([0.03, 0.004, 0.003])
    sol = solve(ROD, [0.0, 1e-3, -1e-3], fixtures=[Fixture(0.03, target, free_axis=a)])
    assert sol.converged.all()
    d = sol.fixture_positions[0, 0] - target
    assert np.linalg.norm(d - (d @ a) * a) < 1e-12        # on the line through target along a
    assert abs(sol.fixture_forces[0, 0] @ a) < 1e-15       # reaction perpendicular to a


def test_magnet_in_uniform_field():
    """
    Dipole along the tip tangent in a uniform field B e_y.

    No force, moment mu t x B; the rod is an arc with tip angle theta = (mu B L / EI) cos(theta).
    """
    mu, B = 0.176, 4e-3
    sol = solve(ROD, magnet=TipMagnet(mu, field=[0.0, B, 0.0]))
    assert sol.converged.all()
    t = sol.tip_tangent[0]
    assert np.allclose(sol.tip_moment[0], mu * np.cross(t, [0.0, B, 0.0]), atol=1e-18)
    assert np.allclose(sol.tip_force[0], 0.0)
    c = mu * B * L / EI
    theta = brentq(lambda th: th - c * np.cos(th), 0.0, np.pi / 2)
    assert np.arctan2(t[1], t[0]) == pytest.approx(theta, abs=1e-9)
    assert np.allclose(sol.internal_moment[0, -1], sol.tip_moment[0], atol=1e-16)


def test_magnet_gradient_force_and_weight():
    mu, m, g = 0.176, 1.52e-3, np.array([0.0, 0.0, -9.81])
    Bv = np.array([1e-3, 2e-3, -1e-3])
    G = np.array([[0.02, 0.05, 0.0], [0.05, -0.01, 0.03], [0.0, 0.03, -0.01]])
    sol = solve(ROD, magnet=TipMagnet(mu, field=Bv, gradient=G), tip_mass=m, gravity=g)
    assert sol.converged.all()
    t = sol.tip_tangent[0]
    assert np.allclose(sol.tip_force[0], G.T @ (mu * t) + m * g, rtol=1e-12, atol=0)
    assert np.allclose(sol.tip_moment[0], np.cross(mu * t, Bv), rtol=1e-12, atol=0)
    # equilibrium at the tip: the internal wrench there equals the applied one
    assert np.allclose(sol.internal_force[0, -1], sol.tip_force[0], atol=1e-15)
    # and the whole rod balances
    Fs = sol.base_force[0] + sol.tip_force[0]
    Ms = sol.base_moment[0] + sol.tip_moment[0] + np.cross(sol.tip_position[0], sol.tip_force[0])
    assert np.linalg.norm(Fs) < 1e-9 * EI / L ** 2 and np.linalg.norm(Ms) < 1e-9 * EI / L


def test_magnet_field_callback_evaluated_at_solved_tip():
    mu = 0.176
    B0 = np.array([0.0, 3e-3, 1e-3])
    G0 = np.array([[0.0, 0.1, 0.0], [0.1, 0.0, 0.05], [0.0, 0.05, 0.0]])
    x0 = np.array([L, 0.0, 0.0])

    def field_fn(r):
        return B0 + (r - x0) @ G0.T, np.broadcast_to(G0, (r.shape[0], 3, 3))

    sol = solve(ROD, magnet=TipMagnet(mu, field_fn=field_fn))
    assert sol.converged.all()
    t, p = sol.tip_tangent[0], sol.tip_position[0]
    Btip = B0 + G0 @ (p - x0)
    assert np.allclose(sol.tip_moment[0], np.cross(mu * t, Btip), rtol=1e-12, atol=0)
    assert np.allclose(sol.tip_force[0], G0.T @ (mu * t), rtol=1e-12, atol=0)
    # the same as a constant field equal to the solved tip field
    c = solve(ROD, magnet=TipMagnet(mu, field=Btip, gradient=G0))
    assert np.allclose(c.tip_position, sol.tip_position, atol=1e-12)


def test_batched_equals_one_at_a_time():
    rng = np.random.default_rng(7)
    B = 5
    F = rng.uniform(-4e-3, 4e-3, (B, 3))
    M = rng.uniform(-2.5e-4, 2.5e-4, (B, 3))
    P = rng.uniform(-3e-3, 3e-3, (B, 3))
    T = np.c_[np.zeros(B), rng.uniform(-5e-3, 5e-3, (B, 2))]
    kw = dict(steps=32)
    batch = solve(LONG, F, M, point_loads=[PointLoad(0.03, P)], fixtures=[Fixture(0.07, T)],
                  chunk_size=2, **kw)
    for i in range(B):
        one = solve(LONG, F[i], M[i], point_loads=[PointLoad(0.03, P[i])],
                    fixtures=[Fixture(0.07, T[i])], **kw)
        assert np.allclose(one.positions[0], batch.positions[i], atol=1e-13)
        assert np.allclose(one.fixture_forces[0], batch.fixture_forces[i], atol=1e-15)
    assert batch.converged.all()


def test_warm_start_converges_immediately():
    F, M = [1e-3, 2e-3, -3e-3], [0.0, 1e-4, 2e-4]
    first = solve(ROD, F, M, fixtures=[Fixture(0.03, [0, 0.001, 0.002])])
    again = solve(ROD, F, M, fixtures=[Fixture(0.03, [0, 0.001, 0.002])], initial_guess=first)
    assert again.iterations[0] == 0 and again.converged.all()
    assert np.allclose(again.tip_position, first.tip_position)


def test_continuation_follows_loading_branch():
    """
    Check that continuation reaches a large dead tip force on the elastica.

    A large dead tip force (alpha = 40) is reached by continuation on the elastica branch
    (tip angle below 90 deg), not on a looped equilibrium.
    """
    sol = solve(ROD, [0.0, 40 * EI / L ** 2, 0.0], steps=48)
    assert sol.converged.all()
    assert sol.tip_position[0, 0] > 0 and sol.tip_tangent[0, 0] > 0
    # the internal moment along the elastica under a dead tip force is (r_L - r) x F >= 0 in z
    assert np.all(sol.internal_moment[0, :, 2] >= -1e-12)


def _paper_loads():
    rod = Rod(0.08, 350e6, 4.91e-14, second_moment_z=6e-14)
    G0 = np.array([[0.1, 0.2, 0.0], [0.2, -0.3, 0.05], [0.0, 0.05, 0.2]])
    return _build(rod, [1e-3, 2e-3, -1e-3], [1e-5, 2e-4, -1e-4],
                  [PointLoad(0.02, [0, 1e-3, 0], [0, 0, 1e-5])],
                  [Fixture(0.03, [0.03, 0.002, 0.001]),
                   Fixture(0.06, [0.06, -0.003, 0.002], free_axis=[1, 0.2, 0.1])],
                  [0, 0, -0.01], TipMagnet(0.176, field=[2e-3, 4e-3, -3e-3], gradient=G0),
                  1.5e-3, (0, 0, -9.81), 16)[0]


def _lab_loads():
    """
    Return the simulated lab's truth.

    Tube weight, compliant fixtures, a finite tilted magnet whose field is evaluated at its centre
    (constant G here, so the Jacobian is exact: no neglected dG).
    """
    rod = Rod(0.08, 350e6, 4.91e-14, linear_density=2e-3)
    Gm = np.array([[0.1, 0.2, 0.0], [0.2, -0.3, 0.05], [0.0, 0.05, 0.2]])

    def field_fn(r):
        return np.array([2e-3, 4e-3, -3e-3]) + r @ Gm.T, np.broadcast_to(Gm, (r.shape[0], 3, 3))

    return _build(
        rod,
        None,
        None,
        [],
        [
            Fixture(0.03, [0.03, 0.002, 0.001], compliance=0.01),
            Fixture(0.06, [0.06, -0.003, 0.002], compliance=0.002),
        ],
        None,
        TipMagnet(0.176, field_fn=field_fn, offset=0.004, direction=[0.99, 0.05, -0.03]),
        1.5e-3,
        (0, 0, -9.81),
        16,
    )[0]


@pytest.mark.parametrize('problem', [_paper_loads, _lab_loads])
def test_analytic_jacobian_matches_finite_differences(problem):
    prob = problem()
    x = prob.straight_guess() + 0.3 * np.random.default_rng(1).standard_normal((1, prob.nu))
    _, J, _ = prob.shoot(x)
    h = 1e-6
    for j in range(prob.nu):
        e = np.zeros_like(x)
        e[0, j] = h
        col = (prob.shoot(x + e, False)[0] - prob.shoot(x - e, False)[0])[0] / (2 * h)
        assert np.allclose(J[0, :, j], col, atol=1e-6 * np.abs(J).max())


@pytest.mark.parametrize('call, match', [
    (lambda: Rod(-1.0, 1e6, 1e-12), 'length'),
    (lambda: Rod(0.05, 1e6, 1e-12, poisson=0.7), 'poisson'),
    (lambda: solve(ROD, np.zeros((3, 2))), 'tip_force'),
    (lambda: solve(ROD, np.zeros((3, 3)), np.zeros((4, 3))), 'batch'),
    (lambda: solve(ROD, [np.nan, 0, 0]), 'non-finite'),
    (lambda: solve(ROD, fixtures=[Fixture(0.0, [0, 0, 0])]), 'fixture arc length'),
    (lambda: solve(ROD, point_loads=[PointLoad(0.06, [0, 1, 0])]), 'outside'),
    (lambda: solve(ROD, steps=0), 'steps'),
    (lambda: solve(ROD, fixtures=[Fixture(0.02, [0, 0, 0], free_axis=[0, 0, 0])]), 'free_axis'),
])
def test_bad_input_is_refused_clearly(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_sample_interpolates_between_nodes():
    F, M = [1e-3, -3e-3, 2e-3], [0.0, 2e-4, 1e-4]
    q = np.array([0.0071, 0.0199, 0.0333, 0.05])
    coarse = solve(ROD, F, M, steps=32)
    exact = solve(ROD, F, M, steps=32, point_loads=[PointLoad(s, [0.0, 0.0, 0.0]) for s in q])
    at = [int(np.argmin(np.abs(exact.s - s))) for s in q]
    # the knots change the grid slightly; both are converged to ~1e-10 L at 32 steps
    assert np.allclose(coarse.sample(q)[0], exact.positions[0, at], atol=1e-9 * L)
    with pytest.raises(ValueError):
        coarse.sample([0.06])
