"""
Fused MAP estimation (prb_estimator.core.estimation.fused) against the Cosserat reference rod.

Noisy fixture positions, noisy tracked shapes, unknown fixture positions, analytic Jacobians by
finite differences, and covariances that match the scatter of the estimates.
"""
import numpy as np
import pytest

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
from prb_estimator.core.estimation.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.core.model.params import NAMED, RodSpec
from prb_estimator.core.model.shape import shape_error
from prb_estimator.core.rod import cosserat as rm

L, E, second_moment = 0.082, 300e6, 6.836e-13
ARCS = (0.030, 0.060)
GRAV = np.array([0.0, 0.0, -9.81])
MASS, MU = 1.52e-3, 0.176
B = np.array([0.002, 0.006, -0.004])
G = np.array([[0.01, 0.02, 0.0], [0.02, -0.03, 0.01], [0.0, 0.01, 0.02]])
S25 = np.linspace(0.0, L, 25)


@pytest.fixture(scope='module')
def truth():
    """Return the rod held by two fixtures off its rest shape, under a field and gradient."""
    rod = rm.Rod(L, E, second_moment, poisson=0.4)
    rest = rm.solve(rod, tip_mass=MASS, gravity=GRAV, steps=48)
    targets = rest.sample(ARCS)[0] + np.array([[0, 0.5e-3, -0.3e-3], [0, -0.8e-3, 0.6e-3]])
    sol = rm.solve(
        rod,
        fixtures=[rm.Fixture(s, t) for s, t in zip(ARCS, targets)],
        magnet=rm.TipMagnet(MU, field=B, gradient=G),
        tip_mass=MASS,
        gravity=GRAV,
        steps=48,
    )
    assert sol.converged[0]
    return dict(targets=targets, forces=sol.fixture_forces[0], shape=sol.sample(S25)[0],
                dense=sol.sample(np.linspace(0.0, L, 100))[0])


def config():
    return ManipulatorConfig(
        RodSpec(L, E, second_moment), NAMED['table1'], ARCS, MU, MASS, tuple(GRAV)
    )


def measurements(truth, rng, sigma_c, sigma_s, known=True):
    pos = truth['targets'].copy()
    pos[:, 1:] += rng.normal(0.0, sigma_c, (2, 2))
    track = (
        None
        if sigma_s is None
        else truth['shape'] + rng.normal(0.0, sigma_s, truth['shape'].shape)
    )
    return Measurements(
        B,
        G,
        [ContactMeasurement(p if known else None, sigma_c) for p in pos],
        track,
        sigma_s or 0.0,
    )


def central_differences(fe, eq, meas, z, targets, h=1e-7):
    """Return the hard and the measurement residuals' Jacobians in z by central differences."""
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = h
        gp, _, ep, _, _ = fe.residuals(eq, meas, z + dz, targets, jacobian=False)
        gm, _, em, _, _ = fe.residuals(eq, meas, z - dz, targets, jacobian=False)
        cols.append(((gp - gm) / (2 * h), (ep - em) / (2 * h)))
    return np.stack([c[0] for c in cols], axis=1), np.stack([c[1] for c in cols], axis=1)


def test_jacobians_match_finite_differences(truth):
    fe = FusedEstimator(config())
    rng = np.random.default_rng(3)
    meas = measurements(truth, rng, 0.2e-3, 0.1e-3)
    meas.contacts[1].force, meas.contacts[1].force_sigma = truth['forces'][1] + 1e-3, 2e-3
    meas.contacts[0].sigma = 0.0                                   # one exact fixture: a hard row
    meas.shape_offset_sigma, meas.shape_rotation_sigma = 0.5e-3, 5e-3   # registration unknowns
    eq = fe._equilibrium(meas)
    targets = fe._targets(meas)
    z = fe._cold_start(eq, meas)
    assert len(z) == eq.n_unknowns + 6
    z = z + rng.normal(0.0, 0.02, len(z))
    g, Gj, e, Ej, _ = fe.residuals(eq, meas, z, targets)
    Gfd, Efd = central_differences(fe, eq, meas, z, targets)
    assert Gj.shape == (fe.chain.n_dof + 2, len(z)) and Ej.shape[0] == e.size
    np.testing.assert_allclose(Gj, Gfd, atol=1e-6 * np.abs(Gfd).max())
    np.testing.assert_allclose(Ej, Efd, atol=1e-6 * np.abs(Efd).max())


def test_exact_fixtures_reproduce_the_positions_only_estimate(truth):
    """`σ_c` = 0 and no shape: the MAP problem is the paper's equilibrium with fixed fixtures."""
    meas = Measurements(B, G, [ContactMeasurement(p, 0.0) for p in truth['targets']])
    fused = FusedEstimator(config()).estimate(meas)
    slid = truth['targets'] * [0.98, 1, 1]             # x is free; the old check wants |c| < s
    plain = FixtureForceEstimator(config()).estimate(list(slid), field=B, gradient=G)
    assert fused.converged and plain.converged
    np.testing.assert_allclose(fused.contact_forces, plain.contact_forces, atol=1e-9)
    np.testing.assert_allclose(fused.contact_positions[:, 1:], truth['targets'][:, 1:], atol=1e-9)
    # model-form error (~2 mN)
    assert np.abs(fused.contact_forces - truth['forces']).max() < 5e-3


def test_tracked_shape_corrects_fixture_position_errors(truth):
    """
    0.2 mm of fixture position noise.

    Positions alone give ~11 mN mean per-axis force error (measured), fused with a 0.1 mm tracked
    shape ~2.4 mN; the shape error falls with it.
    """
    fe_pos, fe_fused = FusedEstimator(config()), FusedEstimator(config())
    rng = np.random.default_rng(7)
    err_pos, err_fused, sh_pos, sh_fused = [], [], [], []
    for _ in range(8):
        meas = measurements(truth, rng, 0.2e-3, 0.1e-3)
        pos_only = Measurements(meas.field, meas.gradient, meas.contacts)
        a, b = fe_pos.estimate(pos_only), fe_fused.estimate(meas)
        assert a.converged and b.converged
        err_pos.append(np.abs(a.contact_forces - truth['forces'])[:, 1:].mean())
        err_fused.append(np.abs(b.contact_forces - truth['forces'])[:, 1:].mean())
        sh_pos.append(shape_error(truth['shape'], a.shape_points)[1])
        sh_fused.append(shape_error(truth['shape'], b.shape_points)[1])
        # fixtures slide along x
        assert np.allclose(b.contact_forces[:, 0], 0.0)
    assert np.mean(err_fused) < 5e-3
    assert np.mean(err_pos) > 2.5 * np.mean(err_fused)
    assert np.mean(sh_fused) < 0.12e-3 and np.mean(sh_fused) < np.mean(sh_pos)


def test_unknown_fixture_positions_are_estimated_from_the_shape(truth):
    rng = np.random.default_rng(11)
    meas = measurements(truth, rng, 0.0, 0.05e-3, known=False)
    est = FusedEstimator(config()).estimate(meas)
    assert est.converged
    assert np.abs(est.contact_forces - truth['forces'])[:, 1:].mean() < 6e-3
    np.testing.assert_allclose(est.contact_positions[:, 1:], truth['targets'][:, 1:], atol=0.1e-3)


def test_covariance_matches_the_scatter_of_the_estimates(truth):
    """
    Check the covariance against the scatter of the estimates over noise draws.

    Σ from the problem's Jacobian against the spread over noise draws (model error aside:
    the spread is measured about the mean estimate, not about the truth).
    """
    fe = FusedEstimator(config())
    rng = np.random.default_rng(5)
    ests = [fe.estimate(measurements(truth, rng, 0.2e-3, 0.1e-3)) for _ in range(30)]
    # (draws, contacts, yz)
    F = np.array([e.contact_forces for e in ests])[:, :, 1:]
    spread = F.std(axis=0, ddof=1)
    predicted = np.sqrt(
        np.mean([np.diagonal(e.force_covariance, axis1=1, axis2=2)[:, 1:] for e in ests], axis=0)
    )
    assert np.all(predicted > 0)
    np.testing.assert_allclose(spread / predicted, 1.0, atol=0.4)
    inside = np.abs(F - truth['forces'][None, :, 1:]) <= 2 * predicted[None]
    assert 0.8 <= inside.mean() <= 1.0
    cov = ests[0].force_covariance
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-15)
    assert np.all(cov[:, 0, :] == 0) and np.all(np.linalg.eigvalsh(cov) > -1e-15)


def test_a_correlated_tracked_curve_weighs_the_same_however_densely_sampled(truth):
    """
    Check that shape_point_spacing makes the estimate independent of the tracker's sampling.

    The same curve as 25 and as 100 points: with the points' errors independent over 6 mm (each
    point's share of information min(1, spacing / 6 mm)) both carry the information of about 14
    independent points, and the forces' covariances agree (the sampling's arc lengths differ, so
    not exactly: 4 % in the information); counted as independent the 100 points would claim 4×
    the information of the 25.
    """
    fe = FusedEstimator(config())
    pos = truth['targets']

    def est(shape, spacing):
        meas = Measurements(B, G, [ContactMeasurement(p, 0.2e-3) for p in pos], shape, 0.1e-3,
                            shape_point_spacing=spacing)
        e = fe.estimate(meas)
        assert e.converged
        return e, np.diagonal(e.force_covariance, axis1=1, axis2=2)[:, 1:]
    sparse, v25 = est(truth['shape'], 6e-3)
    dense, v100 = est(truth['dense'], 6e-3)
    np.testing.assert_allclose(v100 / v25, 1.0, atol=0.1)    # measured 1.04
    dF = np.abs(dense.contact_forces - sparse.contact_forces)[:, 1:]
    assert np.all(dF <= 0.06 * np.sqrt(v25))                # measured 0.03
    _, i100 = est(truth['dense'], 0.0)
    _, i25 = est(truth['shape'], 0.0)
    assert np.all(i25 / i100 > 3.0)                         # measured 3.9
    # points farther apart than the spacing are independent: the weight is 1/sigma
    _, wide = est(truth['shape'], 1e-3)
    np.testing.assert_allclose(wide, i25, rtol=1e-9)


def test_a_densely_tracked_noisy_curve_is_placed_at_its_own_arc_lengths(truth):
    """
    Check that the noise of dense tracked points does not stretch their arc lengths.

    100 points 0.8 mm apart with 0.1 mm noise: their chords sum to about 2.4 mm more than the
    curve, which would shift the far points along the chain by that much; measured along the
    curve (curves.measured_arc_length) the fit's cost is that of the noise alone.
    """
    fe = FusedEstimator(config())
    rng = np.random.default_rng(8)
    costs, errors = [], []
    for _ in range(5):
        shape = truth['dense'] + rng.normal(0.0, 0.1e-3, truth['dense'].shape)
        meas = Measurements(B, G, [ContactMeasurement(p, 0.2e-3) for p in truth['targets']],
                            shape, 0.1e-3)
        e = fe.estimate(meas)
        assert e.converged
        costs.append(e.cost / shape.size)
        errors.append(np.abs(e.contact_forces - truth['forces'])[:, 1:].max())
    # measured: 0.50 per residual and 7 mN (the rod against the PRB model); with the plain
    # chord sums 37 per residual and 30 mN
    assert np.mean(costs) < 1.0
    assert np.max(errors) < 15e-3


def test_a_long_tracked_shape_is_fused_as_means_of_its_runs(truth, monkeypatch):
    """
    Check that averaging a dense shape into MAX_FUSED_POINTS runs keeps estimate and covariance.

    1000 noisy points fused as 100 means (each weighted as its 10 points) against all 1000
    fused one by one: the same forces within a small fraction of their sigma, the same
    covariance.
    """
    import prb_estimator.core.estimation.fused as fused_module
    from prb_estimator.core.vision.curves import resample_polyline
    rng = np.random.default_rng(9)
    shape = resample_polyline(truth['dense'], 1000)
    shape = shape + rng.normal(0.0, 0.1e-3, shape.shape)

    def est():
        meas = Measurements(B, G, [ContactMeasurement(p, 0.2e-3) for p in truth['targets']],
                            shape, 0.1e-3)
        e = FusedEstimator(config()).estimate(meas)
        assert e.converged
        return e.contact_forces, np.diagonal(e.force_covariance, axis1=1, axis2=2)[:, 1:]
    F100, v100 = est()
    monkeypatch.setattr(fused_module, 'MAX_FUSED_POINTS', 10_000)
    F1000, v1000 = est()
    # measured: within 0.06 σ, variances within 6e-5
    assert np.all(np.abs(F100 - F1000)[:, 1:] < 0.12 * np.sqrt(v1000))
    np.testing.assert_allclose(v100 / v1000, 1.0, atol=2e-4)


def test_warm_start_and_bad_input(truth):
    fe = FusedEstimator(config())
    meas = measurements(truth, np.random.default_rng(2), 0.2e-3, 0.1e-3)
    first = fe.estimate(meas)
    again = fe.estimate(meas)
    assert first.converged and again.converged and again.iterations <= 2
    np.testing.assert_allclose(again.contact_forces, first.contact_forces, atol=1e-7)
    bad = Measurements(np.array([np.nan, 0, 0]), G, meas.contacts, meas.tracked_shape, 1e-4)
    with pytest.raises(ValueError, match='finite'):
        fe.estimate(bad)
    with pytest.raises(ValueError, match='sigma'):
        fe.estimate(Measurements(B, G, meas.contacts, meas.tracked_shape, 0.0))


def rotated(P, w):
    """P rotated by the small rotation vector w (exactly, Rodrigues)."""
    th = np.linalg.norm(w)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    return P @ R.T


def test_registration_absorbs_a_camera_calibration_error(truth):
    """
    Register the tracked shape shifted by 0.4 mm and turned by 4 mrad (a camera extrinsics error).

    Without registration the shape pulls the forces off (measured ~9 mN), with the rigid offset and
    rotation as unknowns (priors 0.5 mm, 5 mrad) the error is back near the noise (~3 mN).
    """
    rng = np.random.default_rng(17)
    err = {False: [], True: []}
    for _ in range(5):
        meas = measurements(truth, rng, 0.2e-3, 0.1e-3)
        meas.tracked_shape = rotated(meas.tracked_shape, np.array([0.0, 3e-3, -2.6e-3])) + [
            0.1e-3,
            0.3e-3,
            -0.25e-3,
        ]
        for reg in (False, True):
            meas.shape_offset_sigma, meas.shape_rotation_sigma = (
                (0.5e-3, 5e-3) if reg else (0.0, 0.0)
            )
            est = FusedEstimator(config()).estimate(meas)
            assert est.converged
            err[reg].append(np.abs(est.contact_forces - truth['forces'])[:, 1:].mean())
    assert np.mean(err[True]) < 5e-3 and np.mean(err[False]) > 1.8 * np.mean(err[True]), err


def test_load_uncertainty_adds_the_sensitivity_of_the_estimate(truth):
    """
    Check the covariance added by field and stiffness uncertainty.

    field_sigma and stiffness_sigma (relative) enter the covariance as unknown scales of the
    field, the gradient and EI. For a tight prior the variance they add is (∂F/∂ε · σ)², with
    ∂F/∂ε from finite differences of the whole estimate; for a wider one the data (the shape)
    tell part of the scale, so less is added (measured: 71–84 % at 3 %); the estimate is unchanged.
    The covariance takes the Gauss–Newton Hessian, the differences the whole one: for a force
    component that the scale hardly moves the two differ most (measured 0.98–1.15 at 0.3 %).
    """
    import copy
    import dataclasses
    meas = measurements(truth, np.random.default_rng(1), 0.2e-3, 0.1e-3)
    base = FusedEstimator(config()).estimate(meas)
    var0 = np.diagonal(base.force_covariance, axis1=1, axis2=2)[:, 1:]
    d = 1e-4

    def dF(m, cfg=None):
        return (FusedEstimator(cfg or config()).estimate(m).contact_forces - base.contact_forces)[
            :, 1:
        ] / d
    mB, mG = copy.deepcopy(meas), copy.deepcopy(meas)
    mB.field, mG.gradient = meas.field * (1 + d), meas.gradient * (1 + d)
    field_var = dF(mB) ** 2 + dF(mG) ** 2
    stiff_var = (
        dF(meas, dataclasses.replace(config(), rod=RodSpec(L, E * (1 + d), second_moment))) ** 2
    )
    for attr, fvar in (('field_sigma', field_var), ('stiffness_sigma', stiff_var)):
        for sig, lo, hi in ((0.003, 0.95, 1.3), (0.03, 0.5, 0.97)):
            m = copy.deepcopy(meas)
            setattr(m, attr, sig)
            est = FusedEstimator(config()).estimate(m)
            np.testing.assert_allclose(est.contact_forces, base.contact_forces, atol=1e-12)
            ratio = (np.diagonal(est.force_covariance, axis1=1, axis2=2)[:, 1:] - var0) / (
                fvar * sig**2
            )
            assert np.all((lo < ratio) & (ratio < hi)), (attr, sig, ratio)


def test_calibration_covariance_adds_the_sensitivity_of_the_estimate(truth):
    """
    Check the covariance added by the calibration's covariance.

    The calibration's covariance of (relative EI, |μ|, t_y, t_z, m) enters the force covariance
    through ∂g/∂p of the one sensitivity (d_magnet). For a tight variance of one parameter the
    variance added is (∂F/∂p · σ)², ∂F/∂p from finite differences of whole estimates with the
    parameter changed, here with the finite magnet and the tube's weight modelled.
    """
    import copy
    import dataclasses
    from prb_estimator.core.estimation.config import dipole_direction
    cfg = dataclasses.replace(config(), magnet_length=0.008, tube_linear_density=2.03e-3)
    meas = measurements(truth, np.random.default_rng(1), 0.2e-3, 0.1e-3)
    base = FusedEstimator(cfg).estimate(meas)
    assert base.converged
    var0 = np.diagonal(base.force_covariance, axis1=1, axis2=2)[:, 1:]
    changed = {1: lambda d: dataclasses.replace(cfg, dipole_moment=MU + d),
               2: lambda d: dataclasses.replace(cfg, dipole_direction=dipole_direction(d, 0.0)),
               3: lambda d: dataclasses.replace(cfg, dipole_direction=dipole_direction(0.0, d)),
               4: lambda d: dataclasses.replace(cfg, magnet_mass=MASS + d)}
    for k, (step, sig) in {
        1: (1e-5, 1e-3),
        2: (1e-5, 1e-2),
        3: (1e-5, 1e-2),
        4: (1e-8, 7.5e-5),
    }.items():
        dF = (
            FusedEstimator(changed[k](step)).estimate(meas).contact_forces - base.contact_forces
        )[:, 1:] / step
        C = np.zeros((5, 5))
        C[k, k] = sig ** 2
        m = copy.deepcopy(meas)
        m.parameter_covariance = C
        est = FusedEstimator(cfg).estimate(m)
        np.testing.assert_allclose(est.contact_forces, base.contact_forces, atol=1e-12)
        added = np.diagonal(est.force_covariance, axis1=1, axis2=2)[:, 1:] - var0
        big = (dF * sig) ** 2 > 0.01 * var0          # components where the parameter matters
        assert big.any(), (k, dF, var0)
        ratio = added[big] / (dF * sig)[big] ** 2
        assert np.all((0.95 < ratio) & (ratio < 1.05)), (k, ratio)     # measured 0.98–1.001
    with pytest.raises(ValueError, match='positive semi-definite'):
        bad = copy.deepcopy(meas)
        bad.parameter_covariance = -np.eye(5)
        FusedEstimator(cfg).estimate(bad)
