"""
The reference rod's additions for the simulated lab's truth.

The tube's distributed weight, a finite (rigid, offset) tip magnet with a tilted dipole, and
compliant fixtures, against small-deflection closed forms (the finite-difference check of the
Jacobian with these loads is in test_rod_cosserat.py).
"""
import numpy as np
import pytest

from prb_estimator.core.rod import Fixture, Rod, TipMagnet, solve

ROD = Rod(0.082, 300e6, 6.836e-13)
L, EI = ROD.length, ROD.EI_y
G0 = np.array([0.0, 0.0, -9.81])


def test_tube_weight_matches_uniform_load_cantilever():
    """
    Small deflection under its own weight q = rho g.

    w(x) = q x^2 (6 L^2 - 4 L x + x^2) / (24 EI).
    """
    q = 1e-4 * EI / L ** 3
    rho = q / 9.81
    heavy = Rod(L, ROD.youngs_modulus, ROD.second_moment, linear_density=rho)
    sol = solve(heavy, gravity=G0, steps=32)
    assert sol.converged.all()
    x = sol.positions[0, :, 0]
    w = -q * x ** 2 * (6 * L ** 2 - 4 * L * x + x ** 2) / (24 * EI)
    assert np.allclose(sol.positions[0, :, 2], w, rtol=0, atol=2e-4 * abs(w[-1]))
    assert sol.tip_position[0, 2] == pytest.approx(-q * L ** 4 / (8 * EI), rel=1e-4)
    # the same as the explicit distributed force, and the base carries the whole weight
    same = solve(ROD, distributed_force=[0, 0, -q], gravity=G0, steps=32)
    assert np.allclose(same.positions, sol.positions, atol=1e-15)
    assert sol.base_force[0] == pytest.approx([0.0, 0.0, q * L], rel=1e-9)


def test_finite_magnet_weight_acts_at_its_centre():
    """
    Hang a tip weight P at a rigid arm a beyond the end.

    w(L) = P L^3/(3EI) + P a L^2/(2EI), slope P L^2/(2EI) + P a L/EI (small deflection); the base
    moment includes the arm.
    """
    P = 1e-4 * EI / L ** 2
    m, a = P / 9.81, 0.004
    sol = solve(ROD, magnet=TipMagnet(0.0, field=np.zeros(3), gradient=np.zeros((3, 3)), offset=a),
                tip_mass=m, gravity=G0, steps=32)
    assert sol.converged.all()
    assert sol.tip_position[0, 2] == pytest.approx(
        -(P * L**3 / (3 * EI) + P * a * L**2 / (2 * EI)), rel=1e-4
    )
    slope = sol.tip_tangent[0, 2] / sol.tip_tangent[0, 0]
    assert slope == pytest.approx(-(P * L ** 2 / (2 * EI) + P * a * L / EI), rel=1e-4)
    # clamp holds m g at L + a
    assert sol.base_moment[0, 1] == pytest.approx(-P * (L + a), rel=1e-4)
    point = solve(ROD, tip_mass=m, gravity=G0, steps=32)
    assert abs(point.tip_position[0, 2]) < abs(sol.tip_position[0, 2])


def test_finite_magnet_in_uniform_field_is_a_pure_moment():
    """No gradient: the offset changes nothing (a couple has no arm)."""
    B = [0.0, 4e-3, 1e-3]
    a = solve(ROD, magnet=TipMagnet(0.176, field=B, gradient=np.zeros((3, 3)), offset=0.004))
    b = solve(ROD, magnet=TipMagnet(0.176, field=B, gradient=np.zeros((3, 3))))
    assert np.allclose(a.positions, b.positions, atol=1e-14)


def test_finite_magnet_field_and_force_at_the_centre_with_tilted_dipole():
    B0 = np.array([1e-3, 3e-3, -1e-3])
    Gm = np.array([[0.02, 0.1, 0.0], [0.1, -0.03, 0.05], [0.0, 0.05, 0.01]])
    x0 = np.array([L, 0.0, 0.0])

    def field_fn(r):
        return B0 + (r - x0) @ Gm.T, np.broadcast_to(Gm, (r.shape[0], 3, 3))

    tilt = np.deg2rad(3.0)
    m_hat = np.array([np.cos(tilt), np.sin(tilt), 0.0])
    a, mu, mass = 0.004, 0.176, 1.5e-3
    sol = solve(
        ROD,
        magnet=TipMagnet(mu, field_fn=field_fn, offset=a, direction=m_hat),
        tip_mass=mass,
        gravity=G0,
    )
    assert sol.converged.all()
    R = sol.tip_rotation[0]
    c = sol.tip_position[0] + a * R[:, 0]
    muv = mu * R @ m_hat
    Bc = B0 + Gm @ (c - x0)
    F = Gm.T @ muv + mass * G0
    assert np.allclose(sol.tip_force[0], F, rtol=1e-10, atol=0)
    assert np.allclose(
        sol.tip_moment[0], np.cross(muv, Bc) + np.cross(a * R[:, 0], F), rtol=1e-10, atol=1e-18
    )
    # whole-body balance about the base: the clamp holds the force at the centre
    Ms = sol.base_moment[0] + np.cross(muv, Bc) + np.cross(c, F)
    assert np.linalg.norm(Ms) < 1e-9 * EI / L


def test_compliant_fixture_is_a_spring_support():
    """
    Tip force P with a spring support (compliance c) at the tip, small deflection.

    The support carries R = P f / (f + c), f = L^3 / (3EI), and yields by c R.
    """
    P = 1e-4 * EI / L ** 2
    f = L ** 3 / (3 * EI)
    c = 0.7 * f
    sol = solve(ROD, [0.0, P, 0.0], fixtures=[Fixture(L, [L, 0.0, 0.0], compliance=c)], steps=32)
    assert sol.converged.all()
    R = P * f / (f + c)
    assert sol.fixture_forces[0, 0, 1] == pytest.approx(-R, rel=1e-4)
    assert sol.fixture_positions[0, 0, 1] == pytest.approx(c * R, rel=1e-4)
    assert sol.fixture_positions[0, 0, 1] == pytest.approx(
        -c * sol.fixture_forces[0, 0, 1], rel=1e-9
    )


@pytest.mark.parametrize(
    'call, match',
    [
        (lambda: Rod(0.05, 1e6, 1e-12, linear_density=-1.0), 'linear_density'),
        (
            lambda: solve(ROD, fixtures=[Fixture(0.03, [0.03, 0, 0], compliance=-1.0)]),
            'compliance',
        ),
        (
            lambda: solve(
                ROD,
                magnet=TipMagnet(0.1, field=np.zeros(3), gradient=np.zeros((3, 3)), offset=-1e-3),
            ),
            'offset',
        ),
        (
            lambda: solve(
                ROD,
                magnet=TipMagnet(
                    0.1, field=np.zeros(3), gradient=np.zeros((3, 3)), direction=[0, 0, 0]
                ),
            ),
            'direction',
        ),
    ],
)
def test_bad_lab_inputs_are_refused(call, match):
    with pytest.raises(ValueError, match=match):
        call()
