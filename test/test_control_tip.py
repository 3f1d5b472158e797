"""
Tip statics for control.

The IFT Jacobians against finite differences of the equilibrium, and inverse statics against
forward solves.
"""
import numpy as np
import pytest

from prb_estimator.core.control.tip import (
    TipStatics,
    damped_pinv,
    inverse_statics,
    tip_field_jacobian,
)
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.params import TABLE1, RodSpec
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity

ROD = RodSpec(0.082, 300e6, 6.836e-13)
FIXTURES = [np.array([0.0299, 0.0008, -0.0010]), np.array([0.0597, 0.0015, -0.0035])]


def statics(fixtures: bool) -> TipStatics:
    arcs = (0.03, 0.06) if fixtures else ()
    cfg = ManipulatorConfig(ROD, TABLE1, arcs, 0.176, 1.52e-3, (0.0, 0.0, -9.81))
    return TipStatics(cfg, FIXTURES if fixtures else ())


def fd_tip(st, B, G, F, h):
    """Central differences of the equilibrium tip (cold solves) w.r.t. p = (B, G, F)."""
    p0 = np.concatenate([B, G.ravel(), F])
    out = np.zeros((3, 15))
    for k in range(15):
        hk = h[k]
        tips = []
        for sgn in (1.0, -1.0):
            p = p0.copy()
            p[k] += sgn * hk
            tips.append(st.tip(p[:3], p[3:12].reshape(3, 3), p[12:], x0=None))
        out[:, k] = (tips[0] - tips[1]) / (2 * hk)
    return out


@pytest.mark.parametrize('fixtures', [False, True])
def test_tip_jacobian_matches_finite_differences(fixtures):
    st = statics(fixtures)
    rng = np.random.default_rng(3)
    B = np.array([0.0012, 0.0041, -0.0027])
    G = rng.normal(0.0, 0.05, (3, 3))
    F = np.array([0.002, -0.0015, 0.003])
    jac = st.jacobian(B, G, F)
    h = np.concatenate([np.full(3, 1e-6), np.full(9, 1e-4), np.full(3, 1e-5)])
    num = fd_tip(st, B, G, F, h)
    for name, sl in (('field', slice(0, 3)), ('gradient', slice(3, 12)), ('force', slice(12, 15))):
        ana = np.hstack([jac.d_field, jac.d_gradient, jac.d_force])[:, sl]
        scale = np.abs(ana).max()
        assert scale > 0
        np.testing.assert_allclose(num[:, sl], ana, rtol=0, atol=2e-5 * scale, err_msg=name)


def test_actuation_sensitivity_matches_residual_differences():
    """
    Check ∂g/∂(B, G, F) of the residual against its differences.

    ∂g/∂(B, G, F) of the equilibrium residual at fixed unknowns, against differences of
    Equilibrium.evaluate (with fixtures: reaction unknowns present, fixture rows independent of p).
    """
    st = statics(True)
    B, G, F = (
        np.array([0.002, -0.003, 0.001]),
        np.full((3, 3), 0.02),
        np.array([0.001, 0.0, -0.002]),
    )
    sol = st.solve(B, G, F)
    x = sol.x[0]
    sens = EquilibriumSensitivity(st.chain, st.loads(B, G, F), x)
    dg, mu = sens.d_actuation()[0], sens.dipole()[0]
    p0 = np.concatenate([B, G.ravel(), F])

    def g(p):
        eq = Equilibrium(st.chain, st.loads(p[:3], p[3:12].reshape(3, 3), p[12:]))
        r = eq.evaluate((x / eq.col_scale)[None], jacobian=False)[0][0]
        return r / eq.row_scale                                     # unscaled residual
    num = np.zeros_like(dg)
    for k in range(15):
        e = np.zeros(15)
        e[k] = 1e-6
        num[:, k] = (g(p0 + e) - g(p0 - e)) / 2e-6
    np.testing.assert_allclose(num, dg, atol=1e-9 * np.abs(dg).max() + 1e-15, rtol=1e-6)
    assert np.all(dg[st.chain.n_dof:] == 0)                        # fixture rows: no actuation
    assert np.isclose(np.linalg.norm(mu), 0.176)


@pytest.mark.parametrize('fixtures', [False, True])
def test_field_along_the_dipole_does_not_move_the_tip(fixtures):
    """
    M = μ × B.

    The field component along μ exerts no torque, so ∂tip/∂B μ̂ = 0, and adding it leaves the
    equilibrium where it is.
    """
    st = statics(fixtures)
    B = np.array([0.0, 0.003, 0.002])
    jac = st.jacobian(B)
    u = jac.dipole / np.linalg.norm(jac.dipole)
    assert np.linalg.norm(jac.d_field @ u) < 1e-9 * np.linalg.norm(jac.d_field)
    assert np.linalg.matrix_rank(jac.d_field, tol=1e-6 * np.linalg.norm(jac.d_field)) == 2
    np.testing.assert_allclose(st.tip(B + 0.004 * u), jac.tip, atol=1e-9)


def test_jacobian_rejects_bad_input():
    st = statics(False)
    with pytest.raises(ValueError, match='unknowns'):
        tip_field_jacobian(st.chain, st.loads(np.zeros(3)), np.zeros(5))      # wrong size
    no_magnet = st._builder.loads((), tip_force=np.zeros(3))
    with pytest.raises(ValueError, match='magnetic'):
        tip_field_jacobian(st.chain, no_magnet, np.zeros(st.chain.n_dof))


def test_stability_of_the_straight_rod_in_an_antiparallel_field():
    """
    Without gravity, a field along −x keeps the straight rod in equilibrium.

    The magnet's potential μ B cos φ_tip softens the total tip angle, so it buckles when μ B Σ
    1/K_j > 1 in the weaker plane (η or θ joints): B_c = 1 / (μ Σ 1/K_j). Along +x it only
    stiffens.
    """
    cfg = ManipulatorConfig(ROD, TABLE1, (), 0.176, 0.0, (0.0, 0.0, 0.0))
    st = TipStatics(cfg)
    K = st.chain.stiffness
    B_c = min(1.0 / (0.176 * np.sum(1.0 / K[0::2])), 1.0 / (0.176 * np.sum(1.0 / K[1::2])))
    x0 = np.zeros(st.chain.n_dof)
    for factor, stable in ((0.99, True), (1.01, False)):
        jac = tip_field_jacobian(st.chain, st.loads(np.array([-factor * B_c, 0.0, 0.0])), x0)
        assert jac.stable is stable, factor
    assert tip_field_jacobian(st.chain, st.loads(np.array([5 * B_c, 0.0, 0.0])), x0).stable
    # and inverse statics only returns stable solutions for reachable targets
    res = inverse_statics(statics(True), statics(True).tip(np.array([0.0, 0.006, 0.004])), 0.02)
    assert res.reachable and res.stable


def test_damped_pinv_drops_the_null_direction():
    J = np.diag([2.0, 1.0, 0.0])
    P = damped_pinv(J, damping=0.0)
    np.testing.assert_allclose(P, np.diag([0.5, 1.0, 0.0]), atol=1e-12)


@pytest.mark.parametrize('fixtures', [False, True])
def test_inverse_statics_reaches_reachable_targets(fixtures):
    """
    Targets made by forward solves at random fields.

    The field found puts the tip (solved again from scratch by an independent model) on the target,
    within |B| ≤ b_max.
    """
    st = statics(fixtures)
    check = statics(fixtures)
    rng = np.random.default_rng(11)
    b_max = 0.012
    for _ in range(4):
        d = rng.normal(size=3)
        B_true = d / np.linalg.norm(d) * rng.uniform(0.002, 0.009)
        target = check.tip(B_true, x0=None)
        res = inverse_statics(st, target, b_max, tolerance=1e-5)
        assert res.reachable, res.message
        assert np.linalg.norm(res.field) <= b_max * (1 + 1e-9)
        tip = check.tip(res.field, x0=None)
        assert np.linalg.norm(tip - target) < 1e-5
        # the field is normal to the dipole (the smallest field for that tip)
        assert abs(res.field @ res.jacobian.dipole) < 1e-9 * np.linalg.norm(res.field) * 0.176


def test_inverse_statics_reports_unreachable_targets():
    st = statics(False)
    # beyond the field limit: a tip 15 mm aside needs ~5 mT; allow 1 mT
    target = st.tip(np.array([0.0, 0.006, 0.0]))
    res = inverse_statics(st, target, 0.001)
    assert not res.reachable and res.limited
    assert np.linalg.norm(res.field) <= 0.001 * (1 + 1e-9)
    assert res.error > 1e-3 and 'limit' in res.message
    # off the reachable surface: a reachable tip moved 1 mm along the surface normal
    B = np.array([0.0, 0.002, 0.003])
    jac = st.jacobian(B)
    U, s, _ = np.linalg.svd(jac.d_field)
    # the tip cannot move this way with the field
    normal = U[:, 2]
    res = inverse_statics(st, jac.tip + 1e-3 * normal, 0.02, tolerance=1e-4)
    assert not res.reachable and not res.limited
    # the closest point is (about) the surface point
    assert 0.95e-3 < res.error < 1.0e-3 + 1e-5
    assert 'off the reachable surface' in res.message
    # farther than the manipulator is long
    res = inverse_statics(st, np.array([0.1, 0.0, 0.0]), 0.02)
    assert not res.reachable and res.error > 0.015


def test_inverse_statics_with_weights_puts_x_on_the_surface():
    st = statics(False)
    res = inverse_statics(
        st, np.array([0.0, 0.004, -0.006]), 0.02, weights=(0, 1, 1), tolerance=1e-6
    )
    assert res.reachable
    np.testing.assert_allclose(res.tip[1:], [0.004, -0.006], atol=1e-6)
    assert 0.079 < res.tip[0] < 0.082
    # the whole point is reachable
    again = inverse_statics(statics(False), res.tip, 0.02, tolerance=1e-6)
    assert again.reachable


def test_inverse_statics_rejects_bad_input():
    st = statics(False)
    for bad in ([np.nan, 0, 0], [0.08, 0.0]):
        with pytest.raises(ValueError):
            inverse_statics(st, bad, 0.02)
    with pytest.raises(ValueError):
        inverse_statics(st, [0.08, 0.0, 0.0], -1.0)
    with pytest.raises(ValueError):
        inverse_statics(st, [0.08, 0.0, 0.0], 0.02, weights=(0, 0, 0))
