"""Reference rod against closed-form beam solutions (small deflection, circular arc, elastica)."""
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

from prb_estimator.core.rod import PAPER_ROD, Rod, solve

ROD = PAPER_ROD
L, EI = ROD.length, ROD.EI_y


def tip_angle(sol, plane='xy'):
    t = sol.tip_tangent[0]
    return np.arctan2(t[1], t[0]) if plane == 'xy' else np.arctan2(t[2], t[0])


def bisshopp_drucker(alpha):
    """
    Return the elastica tip of a cantilever under a dead tip force.

    Tip (x, y) / L of a cantilever under a dead tip force perpendicular to the undeformed axis,
    alpha = F L^2 / EI (Bisshopp & Drucker 1945): sqrt(alpha) = K(k) - F(phi1, k),
    sin(phi1) = 1 / (k sqrt 2); x/L = sqrt(2 (2k^2 - 1) / alpha),
    y/L = 1 - 2 / sqrt(alpha) (E(k) - E(phi1, k)). scipy takes the parameter m = k^2.
    """
    def length_eq(k):
        phi1 = np.arcsin(1.0 / (k * np.sqrt(2.0)))
        return ellipk(k * k) - ellipkinc(phi1, k * k) - np.sqrt(alpha)
    k = brentq(length_eq, 1.0 / np.sqrt(2.0) + 1e-14, 1.0 - 1e-14, xtol=1e-15)
    phi1 = np.arcsin(1.0 / (k * np.sqrt(2.0)))
    x = np.sqrt(2.0 * (2.0 * k * k - 1.0) / alpha)
    y = 1.0 - 2.0 / np.sqrt(alpha) * (ellipe(k * k) - ellipeinc(phi1, k * k))
    return x, y


@pytest.mark.parametrize('axis', [1, 2])
def test_small_deflection_tip_force(axis):
    F = 1e-4 * EI / L ** 2                       # alpha = 1e-4: linear theory to ~1e-8
    f = np.zeros(3)
    f[axis] = F
    sol = solve(ROD, f)
    assert sol.converged.all()
    delta = F * L ** 3 / (3 * EI)
    assert sol.tip_position[0, axis] == pytest.approx(delta, rel=1e-6)
    ang = tip_angle(sol, 'xy' if axis == 1 else 'xz')
    assert ang == pytest.approx(F * L ** 2 / (2 * EI), rel=1e-6)
    other = 3 - axis
    assert abs(sol.tip_position[0, other]) < 1e-12 * L


def test_small_deflection_tip_moment():
    M = 1e-4 * EI / L
    sol = solve(ROD, None, [0.0, 0.0, M])        # M_z bends towards +y
    assert sol.tip_position[0, 1] == pytest.approx(M * L ** 2 / (2 * EI), rel=1e-6)
    sol = solve(ROD, None, [0.0, M, 0.0])        # M_y bends towards -z
    assert sol.tip_position[0, 2] == pytest.approx(-M * L ** 2 / (2 * EI), rel=1e-6)


def test_small_deflection_distributed_load():
    q = 1e-4 * EI / L ** 3                       # N/m
    sol = solve(ROD, distributed_force=[0.0, 0.0, -q])
    assert sol.tip_position[0, 2] == pytest.approx(-q * L ** 4 / (8 * EI), rel=1e-6)


def test_anisotropic_section_uses_right_stiffness():
    rod = Rod(L, ROD.youngs_modulus, 4e-14, second_moment_z=9e-14)
    F = 1e-9
    sy = solve(rod, [0.0, F, 0.0])               # bending in the xy plane: about z -> EI_z
    sz = solve(rod, [0.0, 0.0, F])
    assert sy.tip_position[0, 1] == pytest.approx(F * L ** 3 / (3 * rod.EI_z), rel=1e-5)
    assert sz.tip_position[0, 2] == pytest.approx(F * L ** 3 / (3 * rod.EI_y), rel=1e-5)


@pytest.mark.parametrize('turns', [0.1, 0.5, 0.75])
def test_pure_moment_gives_circular_arc(turns):
    M = 2 * np.pi * turns * EI / L               # tip rotation 2 pi turns
    R = EI / M
    sol = solve(ROD, None, [0.0, 0.0, M], steps=256)
    assert sol.converged.all()
    phi = L / R
    expect = np.array([R * np.sin(phi), R * (1 - np.cos(phi)), 0.0])
    assert np.allclose(sol.tip_position[0], expect, atol=1e-8 * L)
    # every node on the circle of radius EI/M centred at (0, R, 0), at its arc length
    p = sol.positions[0]
    assert np.allclose(np.linalg.norm(p - [0.0, R, 0.0], axis=1), R, atol=1e-8 * L)
    assert np.allclose(np.unwrap(np.arctan2(p[:, 0], R - p[:, 1])), sol.s / R, atol=1e-7)
    assert np.allclose(sol.internal_moment[0], [0.0, 0.0, M], atol=1e-12 * M)


def test_half_circle():
    M = np.pi * EI / L
    sol = solve(ROD, None, [0.0, 0.0, M], steps=256)
    assert np.allclose(sol.tip_position[0], [0.0, 2 * L / np.pi, 0.0], atol=1e-8 * L)
    assert np.allclose(sol.tip_tangent[0], [-1.0, 0.0, 0.0], atol=1e-8)


@pytest.mark.parametrize('alpha', [1.0, 2.0, 5.0, 10.0])
def test_large_deflection_elastica(alpha):
    F = alpha * EI / L ** 2
    sol = solve(ROD, [0.0, F, 0.0], steps=128)
    assert sol.converged.all()
    x, y = bisshopp_drucker(alpha)
    assert sol.tip_position[0, 0] / L == pytest.approx(x, abs=1e-7)
    assert sol.tip_position[0, 1] / L == pytest.approx(y, abs=1e-7)
    assert abs(sol.tip_position[0, 2]) < 1e-12


def test_rk4_error_drops_as_h4():
    alpha = 5.0
    x, y = bisshopp_drucker(alpha)
    errs = []
    for steps in (16, 32, 64):
        sol = solve(ROD, [0.0, alpha * EI / L ** 2, 0.0], steps=steps)
        errs.append(np.hypot(sol.tip_position[0, 0] / L - x, sol.tip_position[0, 1] / L - y))
    for coarse, fine in zip(errs, errs[1:]):
        assert 12.0 < coarse / fine < 20.0      # 2^4 = 16


def test_pure_torsion_leaves_rod_straight():
    Mx = 0.3 * ROD.GJ / L
    sol = solve(ROD, None, [Mx, 0.0, 0.0])
    assert np.allclose(sol.positions[0, :, 1:], 0.0, atol=1e-14)
    assert np.allclose(sol.positions[0, :, 0], sol.s, atol=1e-14)
    phi = Mx * L / ROD.GJ
    c, s = np.cos(phi), np.sin(phi)
    assert np.allclose(sol.tip_rotation[0], [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-10)
    # G = E / (2 (1 + nu)), J = 2 I
    assert ROD.GJ == pytest.approx(ROD.youngs_modulus / (2 * 1.4) * 2 * ROD.second_moment)


def test_rotations_stay_orthonormal_and_tangent_is_dr_ds():
    sol = solve(ROD, [2e-3, -3e-3, 4e-3], [0.0, 2e-4, -1e-4])
    R = sol.rotations[0]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-9)
    # dr/ds (central differences on the uniform grid) equals the tangent d1
    p, s = sol.positions[0], sol.s
    drds = (p[2:] - p[:-2]) / (s[2:] - s[:-2])[:, None]
    assert np.allclose(drds, R[1:-1, :, 0], atol=1e-3)
    # arc length is preserved (inextensible)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert seg.sum() == pytest.approx(L, rel=1e-4)


def test_isotropic_centerline_does_not_depend_on_torsion_stiffness():
    """
    For an isotropic rod the twist m .

    d1 is conserved and does not feed back into the centerline: the tip position is independent of
    GJ (Poisson's ratio); the frame is not.
    """
    F, M = [2e-3, -3e-3, 4e-3], [1e-4, 2e-4, -1e-4]
    a = solve(Rod(L, ROD.youngs_modulus, ROD.second_moment, poisson=0.0), F, M)
    b = solve(Rod(L, ROD.youngs_modulus, ROD.second_moment, poisson=0.5), F, M)
    assert np.allclose(a.positions, b.positions, atol=1e-13)
    assert not np.allclose(a.tip_rotation, b.tip_rotation, atol=1e-6)
    # the conserved twist: m . d1 is the same all along the rod
    twist = np.einsum('nc,nc->n', a.internal_moment[0], a.rotations[0, :, :, 0])
    assert np.allclose(twist, twist[-1], atol=1e-12 * EI / L)
