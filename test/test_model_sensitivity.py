"""
The one equilibrium sensitivity (implicit function theorem, model/sensitivity.py).

Every ∂G/∂p against central differences of the residual at fixed unknowns, and every dx/dp against
central differences of converged solves, batched, with fixtures and a magnetic tip.
"""
import numpy as np
import pytest

from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Fixture, Loads, MagneticTip
from prb_estimator.core.model.solvers import SolverOptions, solve
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1, PRBParams
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity, SingularEquilibrium

TIGHT = SolverOptions(tol=1e-13, max_iter=50)
SEGS = [0.04, 0.04, 0.03]
CHAIN = Chain(TABLE1, SEGS, PAPER_FEA_ROD.EI)
HELD = np.array([[0.0, 0], [1, 0], [0, 1]])


def loads_of(p=None, lam=None, fixtures=True):
    """
    Two load cases.

    A magnet (field, gradient) with a tip force p = (B, G, F), contact forces HELD λ at load points
    0 and 1, and (optionally) a fixture at load point 1.
    """
    p = (
        np.array(
            [
                [0, 0.01, 0.005, 0.05, 0, 0.01, 0, -0.1, 0, 0.02, 0, 0.05, 0, 1e-3, -1e-3],
                [0.004, -0.006, 0.003, 0, 0.03, 0, -0.02, 0.04, 0, 0, 0, -0.03, 5e-4, 0, 1e-3],
            ]
        )
        if p is None
        else p
    )
    lam = np.array([[2e-3, -1e-3, 0, 0], [-1e-3, 0, 1e-3, 5e-4]]) if lam is None else lam
    F = np.zeros((2, 3, 3))
    F[:, 0] = lam[:, :2] @ HELD.T
    F[:, 1] = lam[:, 2:] @ HELD.T
    F[:, 2] = p[:, 12:]
    mag = MagneticTip(
        p[:, :3], p[:, 3:12].reshape(2, 3, 3), 0.0176, 3e-4, direction=(0.995, 0.0995, 0.0)
    )  # tilted
    fix = (
        [Fixture(2, np.array([[0.108, 0.004, -0.003], [0.109, -0.002, 0.002]]))]
        if fixtures
        else []
    )
    return Loads(forces=F, moments=np.zeros((2, 3, 3)), magnet=mag, fixtures=fix)


def unscaled_residual(chain, loads, x):
    eq = Equilibrium(chain, loads)
    return eq.evaluate(x / eq.col_scale, jacobian=False)[0] / eq.row_scale


def solved(chain, loads, x0=None):
    s = solve(chain, loads, x0=x0, options=TIGHT)
    assert s.converged.all()
    return s


@pytest.fixture(scope='module')
def base():
    ld = loads_of()
    s = solved(CHAIN, ld)
    return ld, s, EquilibriumSensitivity(CHAIN, ld, s.x)


def p0():
    ld = loads_of()
    return np.concatenate(
        [ld.magnet.field, ld.magnet.gradient.reshape(2, 9), ld.forces[:, 2]], axis=1
    )


def lam0():
    ld = loads_of()
    return np.concatenate([ld.forces[:, 0, 1:], ld.forces[:, 1, 1:]], axis=1)


def test_residual_derivatives_match_differences(base):
    """∂G/∂p (actuation) and ∂G/∂λ (point forces) against residual differences at fixed x."""
    ld, s, sens = base
    x = s.x
    h = 1e-7
    for name, ana, vary, v0 in (('actuation', sens.d_actuation(), lambda v: loads_of(p=v), p0()),
                                ('point forces', sens.d_point_forces([0, 1], [HELD, HELD]),
                                 lambda v: loads_of(lam=v), lam0())):
        num = np.zeros_like(ana)
        for k in range(v0.shape[1]):
            e = np.zeros_like(v0)
            e[:, k] = h
            num[..., k] = (
                unscaled_residual(CHAIN, vary(v0 + e), x)
                - unscaled_residual(CHAIN, vary(v0 - e), x)
            ) / (2 * h)
        np.testing.assert_allclose(
            num, ana, rtol=1e-6, atol=1e-9 * np.abs(ana).max(), err_msg=name
        )
        assert np.all(ana[:, CHAIN.n_dof:] == 0), name            # fixture rows do not feel loads


def _finite_magnet_loads(p=None, q=None):
    """
    Return one case with a finite magnet, a fixture and the tube's weight.

    The magnet's centre is 4 mm beyond the tip with the field given at 8 mm, tilted, with mass;
    p = (B, G, F at the tip), q = (|μ|, t_y, t_z, m).
    """
    from prb_estimator.core.estimation.config import dipole_direction
    from prb_estimator.core.model.loads import link_weights
    p = (
        np.array([0.002, 0.01, 0.005, 0.05, 0, 0.01, 0, -0.1, 0, 0.02, 0, 0.05, 0, 1e-3, -1e-3])
        if p is None
        else p
    )
    q = np.array([0.0176, 0.03, -0.02, 3e-4]) if q is None else q
    F = np.zeros((3, 3))
    F[2] = p[12:]
    mag = MagneticTip(p[:3], p[3:12].reshape(3, 3), q[0], q[3], np.array([0.5, -1.0, -9.7]),
                      direction=dipole_direction(q[1], q[2]), offset=0.004, field_offset=0.008)
    return Loads(
        forces=F,
        moments=np.zeros((3, 3)),
        magnet=mag,
        fixtures=[Fixture(2, np.array([0.108, 0.004, -0.003]))],
        point_forces=link_weights(CHAIN, 0.05, np.array([0.5, -1.0, -9.7])),
    )


def test_finite_magnet_derivatives_match_differences():
    """
    ∂G/∂(B, G, F) and ∂G/∂(|μ|, t_y, t_z, m) of a finite, tilted magnet with the tube's weight.

    Against residual differences at fixed x.
    """
    ld = _finite_magnet_loads()
    x = solved(CHAIN, ld).x
    sens = EquilibriumSensitivity(CHAIN, ld, x)
    p, q = np.array(
        [0.002, 0.01, 0.005, 0.05, 0, 0.01, 0, -0.1, 0, 0.02, 0, 0.05, 0, 1e-3, -1e-3]
    ), np.array([0.0176, 0.03, -0.02, 3e-4])
    for name, ana, vary, v0, h in (
        ('actuation', sens.d_actuation()[0], lambda v: _finite_magnet_loads(p=v), p, 1e-7),
        ('magnet', sens.d_magnet()[0], lambda v: _finite_magnet_loads(q=v), q, 1e-7),
    ):
        num = np.zeros_like(ana)
        for k in range(v0.size):
            e = np.zeros_like(v0)
            e[k] = h * max(1.0, abs(v0[k]))
            num[:, k] = (unscaled_residual(CHAIN, vary(v0 + e), x)[0]
                         - unscaled_residual(CHAIN, vary(v0 - e), x)[0]) / (2 * e[k])
        np.testing.assert_allclose(
            num, ana, rtol=1e-6, atol=1e-9 * np.abs(ana).max(), err_msg=name
        )
        assert np.all(ana[CHAIN.n_dof:] == 0), name


def test_solution_derivatives_match_solves(base):
    """Dx/dp and dx/dλ (Θ and the fixture reaction) and d(joint points)/dp against re-solves."""
    ld, s, sens = base
    for name, dx, vary, v0, h in (
        (
            'actuation',
            sens.wrt_actuation(),
            lambda v: loads_of(p=v),
            p0(),
            np.r_[np.full(3, 1e-6), np.full(9, 1e-4), np.full(3, 1e-5)],
        ),
        (
            'point forces',
            sens.wrt_point_forces([0, 1], [HELD, HELD]),
            lambda v: loads_of(lam=v),
            lam0(),
            np.full(4, 1e-5),
        ),
    ):
        dpts = np.einsum('bpki,biq->bpkq', sens.point_jacobian(), dx[:, :CHAIN.n_dof])
        for k in range(v0.shape[1]):
            e = np.zeros_like(v0)
            e[:, k] = h[k]
            sp, sm = solved(CHAIN, vary(v0 + e), s.x), solved(CHAIN, vary(v0 - e), s.x)
            np.testing.assert_allclose(
                dx[..., k],
                (sp.x - sm.x) / (2 * h[k]),
                rtol=1e-4,
                atol=1e-6 * np.abs(dx[..., k]).max() + 1e-12,
                err_msg=f'{name} {k}',
            )
            np.testing.assert_allclose(
                dpts[..., k],
                (sp.kin.joints - sm.kin.joints) / (2 * h[k]),
                atol=1e-6 * np.abs(dpts[..., k]).max() + 1e-12,
                err_msg=f'{name} {k}',
            )
    np.testing.assert_allclose(
        sens.tip_lever(), np.swapaxes(sens.point_jacobian()[:, -1], 1, 2), atol=1e-15
    )


def test_parameter_residual_derivative_matches_differences(base):
    """∂G/∂q (γ through the link lengths, k through the stiffnesses) at fixed x."""
    ld, s, sens = base
    q0 = np.concatenate([TABLE1.gamma, TABLE1.k_eta, TABLE1.k_theta])
    nl = TABLE1.n_links
    ana = sens.d_parameters()
    h = 1e-7

    def G(q):
        ch = Chain(
            PRBParams(tuple(q[:nl]), tuple(q[nl:2 * nl - 1]), tuple(q[2 * nl - 1:])),
            SEGS,
            PAPER_FEA_ROD.EI,
        )
        return unscaled_residual(ch, ld, s.x)
    # Σγ = 1: move γ along e_i − e_last (the k directions are free)
    V = np.eye(q0.size)[[i for i in range(q0.size) if i != nl - 1]]
    V[:nl - 1, nl - 1] = -1.0
    num = np.stack([(G(q0 + h * v) - G(q0 - h * v)) / (2 * h) for v in V], axis=-1)
    np.testing.assert_allclose(num, ana @ V.T, rtol=1e-5, atol=1e-8 * np.abs(ana).max())


def test_rejects_bad_input_and_singular_points():
    ld = loads_of(fixtures=False)
    with pytest.raises(ValueError, match='unknowns'):
        EquilibriumSensitivity(CHAIN, ld, np.zeros(5))
    with pytest.raises(ValueError, match='magnetic'):
        EquilibriumSensitivity(
            CHAIN, Loads(forces=np.zeros((3, 3))), np.zeros(CHAIN.n_dof)
        ).d_actuation()
    # a straight rod in the antiparallel buckling field μ B Σ 1/K = 1: ∂G/∂Θ is singular in one
    # plane
    K = CHAIN.stiffness
    Bc = 1.0 / (0.0176 * np.sum(1.0 / K[1::2]))
    crit = Loads(
        magnet=MagneticTip(np.array([-Bc, 0, 0]), np.zeros((3, 3)), 0.0176, 0.0, np.zeros(3))
    )
    sens = EquilibriumSensitivity(CHAIN, crit, np.zeros(CHAIN.n_dof))
    with pytest.raises(SingularEquilibrium):
        sens.wrt_actuation()
    assert np.all(np.isfinite(sens.wrt_actuation(singular='lstsq')))
