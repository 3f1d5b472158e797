"""Physics and consistency of the PRB model core."""
import numpy as np
import pytest

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Fixture, Loads, MagneticTip, link_weights
from prb_estimator.core.model.solvers import (
    SolverOptions,
    WarmSolver,
    _quasi_newton,
    solve,
    solve_tip_loads,
)
from prb_estimator.core.model.params import (
    PAPER_FEA_ROD as ROD,
    TABLE1,
    TABLE3,
    PRBParams,
    RodSpec,
)
from prb_estimator.core.model.shape import resample_curve, shape_error

EI, L = ROD.EI, ROD.length
RNG = np.random.default_rng(7)


def tip(forces, moments, params=TABLE1, rod=ROD):
    sol = solve_tip_loads(params, rod, forces, moments)
    assert np.all(sol.converged)
    return sol.kin.tip


# -- Euler–Bernoulli and the exact arc --------------------------------------------------------
# The Table 1 PRB reproduces small-deflection beam theory to within its modelling error, which is
# about 1.5 % for a tip force (the fitted joints stand in for a continuous curvature) and 0.2 %
# for a tip moment; the test allows 2 % and 0.5 %.
@pytest.mark.parametrize('axis', [1, 2])
def test_small_tip_force_matches_euler_bernoulli(axis):
    F = 1e-5
    f = np.zeros(3)
    f[axis] = F
    p = tip([f], [np.zeros(3)])[0]
    delta = F * L ** 3 / (3 * EI)
    assert p[axis] == pytest.approx(delta, rel=0.02)
    assert abs(p[3 - axis]) < 1e-9 * L


def test_small_tip_moment_matches_euler_bernoulli():
    M = 1e-7
    p = tip([np.zeros(3)], [[0.0, 0.0, M]])[0]           # +Mz bends the tip towards +y
    assert p[1] == pytest.approx(M * L ** 2 / (2 * EI), rel=0.005)
    p = tip([np.zeros(3)], [[0.0, M, 0.0]])[0]           # +My bends the tip towards −z
    assert p[2] == pytest.approx(-M * L ** 2 / (2 * EI), rel=0.005)


@pytest.mark.parametrize('phi', [0.5, np.pi / 2, np.pi])
def test_pure_moment_gives_circular_arc(phi):
    # An exact rod under a tip moment M bends into an arc of radius EI/M. The four-link PRB is a
    # polygon approximation: its tip stays within 2 % of L of the arc's end up to a half circle.
    M = phi * EI / L
    p = tip([np.zeros(3)], [[0.0, -M, 0.0]])[0]
    rho = EI / M
    exact = np.array([rho * np.sin(phi), 0.0, rho * (1 - np.cos(phi))])
    assert np.linalg.norm(p - exact) < 0.02 * L


def test_mirror_symmetry_in_y():
    f = RNG.uniform(-4e-3, 4e-3, (20, 3))
    m = RNG.uniform(-2.5e-4, 2.5e-4, (20, 3))
    m[:, 0] = 0
    # reflection y → −y: forces flip y, moments (pseudo) flip x, z
    mirror = np.array([1.0, -1.0, 1.0])
    p = tip(f, m)
    pm = tip(f * mirror, m * -mirror)
    np.testing.assert_allclose(pm, p * mirror, atol=1e-12)


def test_lengths_and_stiffness_scale():
    # Dimensionless parameters (Eq. 16–18): doubling L at the same load parameter FL²/EI doubles
    # the shape; doubling EI at the same load halves small deflections.
    f = np.array([[0.0, 2e-3, 1e-3]])
    rod2 = RodSpec(2 * L, ROD.youngs_modulus, ROD.second_moment)
    np.testing.assert_allclose(
        tip(f / 4, [np.zeros(3)], rod=rod2), 2 * tip(f, [np.zeros(3)]), rtol=1e-9, atol=1e-12
    )


# -- Jacobians against finite differences -----------------------------------------------------
def test_space_jacobian_is_the_adjoint_construction():
    ch = Chain(TABLE1, [0.03, 0.02], EI)
    th = RNG.normal(size=(1, ch.n_dof)) * 0.4
    np.testing.assert_allclose(
        ch.space_jacobian(ch.forward_kinematics(th))[0],
        ch.space_jacobian_adjoint(th[0]),
        atol=1e-14,
    )


def test_space_jacobian_matches_finite_differences_of_the_tip():
    ch = Chain(TABLE1, [0.05], EI)
    th = RNG.normal(size=(1, 6)) * 0.4
    kin = ch.forward_kinematics(th)
    J = ch.space_jacobian(kin)[0]
    p = kin.tip[0]
    eps = 1e-7
    for i in range(6):
        tp, tm = th.copy(), th.copy()
        tp[0, i] += eps
        tm[0, i] -= eps
        dp = (ch.forward_kinematics(tp).tip[0] - ch.forward_kinematics(tm).tip[0]) / (2 * eps)
        v, w = J[:3, i], J[3:, i]
        # spatial twist → point velocity
        np.testing.assert_allclose(dp, v + np.cross(w, p), atol=1e-8)


def test_joint_torques_are_jacobian_transpose_wrench():
    ch = Chain(TABLE1, [0.05], EI)
    th = RNG.normal(size=(1, 6)) * 0.4
    kin = ch.forward_kinematics(th)
    F, M = RNG.normal(size=(1, 1, 3)) * 1e-3, RNG.normal(size=(1, 1, 3)) * 1e-4
    tau, _ = ch.joint_torques(kin, F, M)
    W = np.concatenate([F[0, 0], M[0, 0] + np.cross(kin.tip[0], F[0, 0])])   # Eq. 13
    np.testing.assert_allclose(tau[0], ch.space_jacobian(kin)[0].T @ W, atol=1e-18)  # Eq. 14


def _fd_jacobian(eq, z, eps=1e-7):
    num = np.zeros((eq.n_unknowns, eq.n_unknowns))
    for i in range(eq.n_unknowns):
        zp, zm = z.copy(), z.copy()
        zp[0, i] += eps
        zm[0, i] -= eps
        num[:, i] = (eq.evaluate(zp, False)[0][0] - eq.evaluate(zm, False)[0][0]) / (2 * eps)
    return num


@pytest.mark.parametrize('n_links', [4, 6])
def test_equilibrium_jacobian_matches_finite_differences(n_links):
    params = (
        TABLE1
        if n_links == 4
        else PRBParams.symmetric_n(6, [0.1, 0.2, 0.2], [2.0, 3.0, 4.0], [2.1, 3.1, 4.1])
    )
    ch = Chain(params, [0.03, 0.03, 0.022], 2e-4)
    loads = Loads(
        forces=RNG.normal(size=(3, 3)) * 1e-3,
        moments=RNG.normal(size=(3, 3)) * 1e-5,
        magnet=MagneticTip(
            np.array([0.01, 0.02, -0.005]), RNG.normal(size=(3, 3)) * 0.1, 0.176, 0.4e-3
        ),
        fixtures=[
            Fixture(0, np.array([0.03, 0.002, -0.001])),
            Fixture(1, np.array([0.06, 0.004, 0.001])),
        ],
    )
    eq = Equilibrium(ch, loads)
    z = RNG.normal(size=(1, eq.n_unknowns)) * 0.3
    J = eq.evaluate(z)[1][0]
    np.testing.assert_allclose(J, _fd_jacobian(eq, z), atol=2e-8 * np.abs(J).max())


@pytest.mark.parametrize('n_links', [4, 6])
def test_equilibrium_jacobian_with_a_finite_magnet_and_the_tube_weight(n_links):
    """
    Check the Jacobian with the simulated lab's loads.

    The magnet's centre 4 mm beyond the tip (its force and weight act there, the field there from
    B, G given at the tube end 8 mm beyond the tip) and the tube's weight at the joint points: the
    analytic Jacobian against central differences.
    """
    params = (
        TABLE1
        if n_links == 4
        else PRBParams.symmetric_n(6, [0.1, 0.2, 0.2], [2.0, 3.0, 4.0], [2.1, 3.1, 4.1])
    )
    ch = Chain(params, [0.03, 0.03, 0.014], 2e-4)
    # its own stream: the module RNG feeds the tests below
    rng = np.random.default_rng(15)
    g = np.array([0.3, -2.0, -9.5])
    loads = Loads(
        forces=rng.normal(size=(3, 3)) * 1e-3,
        moments=rng.normal(size=(3, 3)) * 1e-5,
        magnet=MagneticTip(
            np.array([0.01, 0.02, -0.005]),
            rng.normal(size=(3, 3)) * 0.1,
            0.176,
            1.5e-3,
            g,
            direction=(0.999, 0.03, -0.0332),
            offset=0.004,
            field_offset=0.008,
        ),
        fixtures=[
            Fixture(0, np.array([0.03, 0.002, -0.001])),
            Fixture(1, np.array([0.06, 0.004, 0.001])),
        ],
        point_forces=link_weights(ch, 2e-3 * 50, g),
    )  # × 50: a weight the test sees
    eq = Equilibrium(ch, loads)
    z = rng.normal(size=(1, eq.n_unknowns)) * 0.3
    J = eq.evaluate(z)[1][0]
    np.testing.assert_allclose(J, _fd_jacobian(eq, z), atol=2e-8 * np.abs(J).max())
    # the plain-float path: same residual
    r_s = eq.residual_scalar(z[0].tolist())[0]
    np.testing.assert_allclose(r_s, eq.evaluate(z, False)[0][0], rtol=1e-10, atol=1e-13)


def test_link_weights_carry_the_tube_weight_and_its_moment():
    ch = Chain(TABLE1, [0.03, 0.03, 0.022], 2e-4)
    W = link_weights(ch, 2e-3, (0.0, 0.0, -9.81))
    np.testing.assert_allclose(W.sum(axis=0), [0, 0, -9.81 * 2e-3 * 0.082], rtol=1e-12)
    # straight: moment about the base
    P = ch.forward_kinematics(np.zeros((1, ch.n_dof))).joints[0]
    np.testing.assert_allclose(
        np.cross(P, W).sum(axis=0)[1], 9.81 * 2e-3 * 0.082**2 / 2, rtol=1e-12
    )
    assert link_weights(ch, 0.0, (0, 0, -9.81)) is None


def test_uniform_weight_cantilever_deflects_like_wL4_over_8EI():
    """
    Bend a clamped tube under its own weight w per length, small deflection.

    The tip deflection is w L⁴ / (8 EI) (Euler–Bernoulli). The Table 1 PRB of one segment is fitted
    to tip loads, not to a distributed one, so it is compared within 5 %; the Cosserat rod with the
    same weight within 0.5 %.
    """
    from prb_estimator.core.rod import cosserat as rm
    L, EI, rho = 0.082, 300e6 * 6.836e-13, 2.03e-3
    g = np.array([0.0, 0.0, -9.81])
    w = rho * 9.81
    exact = w * L ** 4 / (8 * EI)
    for nseg in (1, 3):
        ch = Chain(TABLE1, np.full(nseg, L / nseg), EI)
        sol = solve(ch, Loads(point_forces=link_weights(ch, rho, g)))
        assert sol.converged[0]
        assert abs(-sol.kin.tip[0, 2] / exact - 1) < 0.05, (nseg, -sol.kin.tip[0, 2], exact)
    rod = rm.solve(rm.Rod(L, 300e6, 6.836e-13, linear_density=rho), gravity=g, steps=64)
    assert abs(-rod.tip_position[0, 2] / exact - 1) < 0.005


def test_finite_magnet_is_a_rigid_extension_under_its_weight():
    """
    Zero field, the magnet's weight m g acting h beyond the tip of a clamped chain.

    The same as a tip force m g and moment h x_tip × m g (small deflection: δ = mg L³/3EI + mg h
    L²/2EI).
    """
    L, EI, m, h = 0.074, 300e6 * 6.836e-13, 1.52e-3, 0.004
    g = np.array([0.0, 0.0, -9.81])
    ch = Chain(TABLE1, [L], EI)
    a = solve(ch, Loads(magnet=MagneticTip(np.zeros(3), np.zeros((3, 3)), 0.176, m, g, offset=h)))
    # the moment turns with the tip: fixed at a's tip axis
    x_tip = a.kin.tip_frame[0][:, 0]
    b = solve(ch, Loads(forces=(m * g)[None], moments=np.cross(h * x_tip, m * g)[None]))
    np.testing.assert_allclose(a.kin.tip[0], b.kin.tip[0], atol=1e-10)
    delta = m * 9.81 * (L ** 3 / (3 * EI) + h * L ** 2 / (2 * EI))
    assert abs(-a.kin.tip[0, 2] / delta - 1) < 0.05


# -- fixtures -----------------------------------------------------------------------------------
def _three_segment():
    cfg = ManipulatorConfig(
        rod=RodSpec(0.082, 3e8, 6.836e-13),
        params=TABLE3,
        contact_arc_lengths=(0.03, 0.06),
        dipole_moment=0.176,
        magnet_mass=1.5e-3,
        gravity=(0.0, 0.0, -9.81),
    )
    contacts = [np.array([0.0299, 0.0015, -0.001]), np.array([0.0597, 0.004, -0.0015])]
    return cfg, contacts


def test_fixtures_hold_the_shape_and_reactions_reproduce_it():
    cfg, contacts = _three_segment()
    est = FixtureForceEstimator(cfg).estimate(
        contacts, field=[0.0, 0.012, -0.004], gradient=np.diag([0.05, -0.1, 0.05])
    )
    assert est.converged
    kin_pts = FixtureForceEstimator(cfg).chain.load_point_index
    for k, c in enumerate(contacts):
        P = est.joint_positions[kin_pts[k]]
        np.testing.assert_allclose(P[1:], c[1:], atol=1e-9)      # held laterally
        assert est.contact_forces[k][0] == 0.0                   # free to slide along x
    # Feed the reactions back as known loads (no fixtures): the same shape.
    chain = Chain(cfg.params, cfg.segment_lengths, cfg.rod.EI)
    F = np.zeros((3, 3))
    F[:2] = est.contact_forces
    F[2] = est.tip_force
    M = np.zeros((3, 3))
    M[2] = est.tip_moment
    sol = solve(chain, Loads(forces=F, moments=M))
    assert sol.converged[0]
    np.testing.assert_allclose(sol.kin.joints[0], est.joint_positions, atol=1e-9)


def test_unreachable_fixture_is_refused():
    cfg, contacts = _three_segment()
    with pytest.raises(ValueError, match='unreachable'):
        FixtureForceEstimator(cfg).estimate(
            [np.array([0.0, 0.05, 0.0]), contacts[1]], field=[0, 0.01, 0]
        )


def test_nonconvergence_is_reported_not_hidden():
    cfg, contacts = _three_segment()
    chain = Chain(cfg.params, cfg.segment_lengths, cfg.rod.EI)
    loads = FixtureForceEstimator(cfg).loads(contacts, field=[0.0, 0.05, -0.02])
    sol = solve(chain, loads, options=SolverOptions(max_iter=1, continuation_steps=1))
    assert not sol.converged[0]
    assert sol.residual[0] > 1e-9
    assert 'did not converge' in sol.message


# -- magnetic tip load --------------------------------------------------------------------------
def test_magnetic_moment_follows_the_solved_tip():
    cfg, contacts = _three_segment()
    B = np.array([0.002, 0.015, -0.006])
    est = FixtureForceEstimator(cfg).estimate(contacts, field=B, gradient=np.zeros((3, 3)))
    t = est.tip_rotation[:, 0]
    # Eq. 26 at the solved tip
    np.testing.assert_allclose(est.tip_moment, 0.176 * np.cross(t, B), atol=1e-15)
    np.testing.assert_allclose(est.tip_force, 1.5e-3 * np.array([0, 0, -9.81]), atol=1e-15)


def test_strong_uniform_field_aligns_the_tip():
    # No fixtures, no weight: a dipole in a field much stronger than the rod's stiffness turns the
    # tip towards B (the equilibrium torque μ × B must vanish as |B| grows).
    cfg = ManipulatorConfig(rod=RodSpec(0.05, 3e8, 6.836e-13), params=TABLE3, dipole_moment=0.176)
    B_dir = np.array([0.0, 1.0, 0.0])
    angles = []
    for b in (0.01, 0.1, 1.0):
        est = FixtureForceEstimator(cfg).estimate([], field=b * B_dir)
        assert est.converged
        angles.append(np.arccos(np.clip(est.tip_rotation[:, 0] @ B_dir, -1, 1)))
    assert angles[0] > angles[1] > angles[2]
    assert angles[2] < 0.1


def test_warm_start_equals_cold_and_batch_equals_single():
    cfg, contacts = _three_segment()
    est = FixtureForceEstimator(cfg)
    fields = [np.array([0.0, 0.010 + 1e-4 * k, -0.004]) for k in range(5)]
    warm = [est.estimate(contacts, field=B).contact_forces for B in fields]
    cold = [
        FixtureForceEstimator(cfg).estimate(contacts, field=B, warm=False).contact_forces
        for B in fields
    ]
    np.testing.assert_allclose(warm, cold, atol=1e-10)
    f = RNG.uniform(-4e-3, 4e-3, (6, 3))
    m = RNG.uniform(-2.5e-4, 2.5e-4, (6, 3))
    batch = tip(f, m)
    single = np.array([tip(f[i:i + 1], m[i:i + 1])[0] for i in range(6)])
    np.testing.assert_allclose(batch, single, atol=1e-12)


def test_warm_solver_takes_cheap_steps_on_smooth_sequences():
    ch = Chain(TABLE1, [L], EI)
    ws = WarmSolver(ch)
    for k in range(30):
        a = 0.1 * k
        sol = ws.solve(
            Loads(forces=[[2e-3 * np.cos(a), 2e-3 * np.sin(a), 1e-3]], moments=[[0, 1e-4, 0]])
        )
        assert sol.converged[0]
        ref = solve(
            ch, Loads(forces=[[2e-3 * np.cos(a), 2e-3 * np.sin(a), 1e-3]], moments=[[0, 1e-4, 0]])
        )
        np.testing.assert_allclose(sol.kin.tip, ref.kin.tip, atol=1e-10)
    assert ws.chord_solves > ws.full_solves


def test_warm_solver_prepared_between_solves_gives_the_same_solves():
    # WarmSolver.prepare (a live node calls it after publishing: the deferred Broyden update, the
    # extrapolated start and its kinematics) changes when that work is done, not its result.
    cfg, contacts = _three_segment()
    est = FixtureForceEstimator(cfg)
    lazy, prepared = WarmSolver(est.chain), WarmSolver(est.chain)
    for k in range(12):
        ld = est.loads(contacts, field=[0.004 * np.sin(0.3 * k), 0.010 + 1e-3 * k, -0.004],
                       gradient=np.diag([0.05, -0.1, 0.05]))
        a, b = lazy.solve(ld), prepared.solve(ld)
        prepared.prepare()
        prepared.prepare()                      # twice is once
        assert a.converged[0] and b.converged[0]
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.kin.joints, b.kin.joints)
    lazy.prepare()
    np.testing.assert_array_equal(lazy._Jinv, prepared._Jinv)
    assert lazy.chord_solves == prepared.chord_solves >= 10


def test_one_case_quasi_newton_matches_the_batched_newton_solve():
    # The one-case path (Broyden steps from the unloaded chain's Jacobian) and the batched damped
    # Newton path (analytic Jacobian at every step) solve the same equations: same solutions, and
    # the one-case path needs at most one Jacobian of the loaded chain for these loads.
    cfg, contacts = _three_segment()
    est = FixtureForceEstimator(cfg)
    # its own draws: order-independent
    fields = np.random.default_rng(288).uniform(-0.012, 0.012, (6, 3))
    loads = [est.loads(contacts, field=B, gradient=np.diag([0.05, -0.1, 0.05])) for B in fields]
    batch = Loads(
        magnet=MagneticTip(
            fields, np.diag([0.05, -0.1, 0.05]), 0.176, 1.5e-3, np.array([0, 0, -9.81])
        ),
        fixtures=loads[0].fixtures,
    )
    ref = solve(est.chain, batch)
    assert np.all(ref.converged)
    for k, ld in enumerate(loads):
        eq = Equilibrium(est.chain, ld)
        one = _quasi_newton(
            eq, [0.0] * eq.n_unknowns, SolverOptions(), jinv=eq.unloaded_inverse_jacobian()
        )
        assert one.res <= 1e-9 and one.jacobians <= 1
        sol = solve(est.chain, ld)
        # both solved to a residual of 1e-9
        np.testing.assert_allclose(sol.x[0], ref.x[k], rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(sol.kin.joints[0], ref.kin.joints[k], atol=1e-11)
        np.testing.assert_allclose(sol.reactions[0], ref.reactions[k], atol=1e-11)


def test_warm_solver_recovers_from_a_jump_in_the_loads():
    cfg, contacts = _three_segment()
    est = FixtureForceEstimator(cfg)
    # the last is a jump
    for B in ([0.0, 0.010, -0.004], [0.0, 0.0101, -0.004], [0.012, -0.011, 0.008]):
        got = est.estimate(contacts, field=B)
        ref = FixtureForceEstimator(cfg).estimate(contacts, field=B, warm=False)
        assert got.converged
        np.testing.assert_allclose(got.contact_forces, ref.contact_forces, atol=1e-10)


# -- shape -------------------------------------------------------------------------------------
def test_shape_resampling_and_eq29():
    s = np.linspace(0, np.pi / 2, 9)
    arc = np.stack([np.sin(s), np.zeros_like(s), 1 - np.cos(s)], 1) * 0.05
    P, T = resample_curve(arc, 25)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert np.allclose(seg, seg.mean(), rtol=1e-3)                   # equal arc-length spacing
    assert np.allclose(np.linalg.norm(P, axis=1)[[0]], 0)
    dphi = (np.pi / 2) / 24
    # chords of the true arc
    assert seg.mean() == pytest.approx(2 * 0.05 * np.sin(dphi / 2), rel=1e-4)
    radius = np.linalg.norm(P - [0, 0, 0.05], axis=1)
    # the spline stays on the arc
    assert np.max(np.abs(radius - 0.05)) < 1e-5
    total, mean = shape_error(arc, arc + [0, 0.001, 0])
    assert mean == pytest.approx(0.001) and total == pytest.approx(0.025)
