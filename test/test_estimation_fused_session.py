"""
The fused estimate's session unknowns and fixture friction (prb_estimator.core.estimation.fused).

- the stiffness's relative error ε (K → (1 + ε) K), the field's gain γ ((B, G) → (1 + γ) (B, G))
  and an axial friction reaction per fixture as unknowns: their Jacobians by central differences,
  on the pure and the compiled path, and both paths' estimates, covariances and scales equal;
- against a PRB truth with its stiffness 6 % up and its field 3 % strong (no model-form error):
  ε and γ recovered within their stated 2σ, their posterior sigmas below the priors, and the
  contact forces closer to the truth than the estimate that only widens its covariance;
- against a PRB truth whose first fixture also pushes along the tube (friction inside the cone):
  the axial force within its stated 2σ (which a frictionless fixture states as exactly zero);
- μ_f → 0 tends to the contract's fixture (free along x, μ_f = 0);
- the reported conditioning grows as two fixtures close in.
"""
import dataclasses

import numpy as np
import pytest

from prb_estimator.core import compiled
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fused import (
    ContactMeasurement, FusedEstimator, Measurements, free_direction)
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import HELD_YZ, Fixture, Loads
from prb_estimator.core.model.params import NAMED, RodSpec
from prb_estimator.core.model.solvers import solve
from test_estimation_fused import central_differences

L, E, SECOND_MOMENT = 0.082, 300e6, 6.836e-13
ARCS = (0.030, 0.060)
GRAV = (0.0, 0.0, -9.81)
MASS, MU = 1.52e-3, 0.176
B = np.array([0.002, 0.006, -0.004])
G = np.array([[0.01, 0.02, 0.0], [0.02, -0.03, 0.01], [0.0, 0.01, 0.02]])
PATHS = [False] + ([True] if compiled.available() else [])


def config(youngs=E, arcs=ARCS) -> ManipulatorConfig:
    return ManipulatorConfig(RodSpec(L, youngs, SECOND_MOMENT), NAMED['table1'], arcs, MU, MASS,
                             GRAV)


def prb_truth(cfg: ManipulatorConfig, field_gain=1.0, axial=(0.0, 0.0), offsets=None):
    """
    Solve the PRB chain of `cfg` held at two points off its rest, the field `field_gain` strong.

    `axial` (N): a force along each fixture's free direction (x) at its point, as friction would
    push. Returns (fixture positions, forces on the manipulator (2, 3), joint points).
    """
    chain = Chain(cfg.params, cfg.segment_lengths, cfg.rod.EI)
    weight = cfg.tube_weight(chain)
    rest = solve(chain, Loads(magnet=cfg.magnet(np.zeros(3), np.zeros((3, 3))),
                              point_forces=weight))
    P0 = rest.kin.load_points[0, :2]
    offsets = np.array([[0, 0.5e-3, -0.3e-3], [0, -0.8e-3, 0.6e-3]]) if offsets is None \
        else offsets
    targets = P0 + offsets
    F = np.zeros((chain.n_seg, 3))
    for k in range(2):
        F[k] = free_direction(HELD_YZ) * axial[k]
    sol = solve(chain, Loads(forces=F, magnet=cfg.magnet(B * field_gain, G * field_gain),
                             fixtures=[Fixture(k, targets[k], HELD_YZ) for k in range(2)],
                             point_forces=weight))
    assert sol.converged[0]
    forces = sol.reactions[0] + F[:2]
    return targets, forces, sol.kin.joints[0]


def lab_measurements(targets, joints, rng, sigma_c=0.05e-3, sigma_s=0.05e-3, **kw):
    pos = targets.copy()
    pos[:, 1:] += rng.normal(0.0, sigma_c, (2, 2))
    track = joints + rng.normal(0.0, sigma_s, joints.shape)     # the joints, tracked
    return Measurements(B, G, [ContactMeasurement(p, sigma_c) for p in pos], track, sigma_s,
                        **kw)


def session_measurements(rng):
    targets, forces, joints = prb_truth(config())
    meas = lab_measurements(targets, joints, rng, field_sigma=0.05, stiffness_sigma=0.08,
                            scale_unknowns=True, friction_coefficient=0.2,
                            shape_offset_sigma=0.5e-3)
    meas.contacts[1].force, meas.contacts[1].force_sigma = forces[1] + 1e-3, 2e-3
    return meas


@pytest.mark.parametrize('kernels', PATHS)
def test_session_jacobians_match_finite_differences(kernels):
    """Frictions, ε and γ in z: ∂g/∂z and ∂e/∂z by central differences, with a force sensor."""
    rng = np.random.default_rng(4)
    meas = session_measurements(rng)
    meas.contacts[0].sigma = 0.0                   # one exact fixture: hard rows
    with compiled.forced(kernels):
        fe = FusedEstimator(config())
    eq = fe._equilibrium(meas)
    targets = fe._targets(meas)
    z = fe._cold_start(eq, meas)
    assert len(z) == eq.n_unknowns + 3 + 2 + 2     # registration, two frictions, ε, γ
    z = z + rng.normal(0.0, 0.02, len(z))
    z[eq.n_unknowns + 3:] += 0.5                   # frictions, ε and γ away from zero
    g, Gj, e, Ej, _ = fe.residuals(eq, meas, z, targets)
    Gfd, Efd = central_differences(fe, eq, meas, z, targets)
    assert np.abs(Gj[:, eq.n_unknowns + 3:]).max() > 0.01    # the new columns act
    np.testing.assert_allclose(Gj, Gfd, atol=1e-6 * np.abs(Gfd).max())
    np.testing.assert_allclose(Ej, Efd, atol=1e-6 * np.abs(Efd).max())


@pytest.mark.skipif(not compiled.available(), reason='numba is not installed')
def test_paths_agree_with_session_unknowns():
    """The compiled and the pure estimate: forces, covariances, ε, γ and conditioning."""
    meas = session_measurements(np.random.default_rng(5))
    out = []
    for flag in (True, False):
        with compiled.forced(flag):
            out.append(FusedEstimator(config()).estimate(meas, warm=False))
    a, b = out
    assert a.converged and b.converged
    np.testing.assert_allclose(a.contact_forces, b.contact_forces, atol=1e-8)
    scale = np.abs(b.force_covariance).max()
    np.testing.assert_allclose(a.force_covariance, b.force_covariance, atol=1e-6 * scale)
    for x, y in ((a.stiffness_error, b.stiffness_error), (a.field_gain_error, b.field_gain_error)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-9)
    assert a.conditioning == pytest.approx(b.conditioning, rel=1e-5)


def test_stiffness_and_gain_recovered_from_a_prb_truth():
    """A truth 6 % stiffer under a 3 % stronger field: ε, γ within 2σ, forces improved."""
    cfg_truth = config(youngs=E * 1.06)
    targets, forces, joints = prb_truth(cfg_truth, field_gain=1.03)
    rng = np.random.default_rng(6)
    meas = lab_measurements(targets, joints, rng, sigma_s=0.02e-3, field_sigma=0.05,
                            stiffness_sigma=0.08, scale_unknowns=True)
    est = FusedEstimator(config()).estimate(meas)
    assert est.converged
    eps, eps_sd = est.stiffness_error
    gam, gam_sd = est.field_gain_error
    assert abs(eps - 0.06) <= 2 * eps_sd and eps_sd < 0.08
    assert abs(gam - 0.03) <= 2 * gam_sd and gam_sd < 0.05
    widened = FusedEstimator(config()).estimate(dataclasses.replace(meas, scale_unknowns=False))
    assert widened.stiffness_error is None and widened.field_gain_error is None
    err = np.abs(est.contact_forces - forces)[:, 1:].mean()
    err_widened = np.abs(widened.contact_forces - forces)[:, 1:].mean()
    assert err < 0.7 * err_widened, (err, err_widened)


def test_axial_friction_recovered_inside_the_cone():
    """The first fixture pushes 10 % of its lateral force along x: recovered within 2σ."""
    cfg = config()
    _, f0, _ = prb_truth(cfg)
    axial = (0.1 * np.linalg.norm(f0[0, 1:]), 0.0)
    targets, forces, joints = prb_truth(cfg, axial=axial)
    rng = np.random.default_rng(7)
    meas = lab_measurements(targets, joints, rng, sigma_s=0.02e-3, friction_coefficient=0.2)
    est = FusedEstimator(cfg).estimate(meas)
    assert est.converged
    sd_x = np.sqrt(est.force_covariance[0, 0, 0])
    assert abs(est.contact_forces[0, 0] - forces[0, 0]) <= 2 * sd_x
    # an axial force bends a nearly straight tube little: the shape says little about it, and
    # its sigma stays near the prior's (2σ at the cone's edge)
    assert 0.5 * 0.1 * np.linalg.norm(forces[0, 1:]) < sd_x <= 0.5 * 0.2 * np.linalg.norm(
        forces[0, 1:]) * 1.01
    free = FusedEstimator(cfg).estimate(dataclasses.replace(meas, friction_coefficient=0.0))
    # the frictionless fixture states its axial force exactly zero: the friction far outside
    assert free.contact_forces[0, 0] == 0.0 and free.force_covariance[0, 0, 0] == 0.0
    assert abs(forces[0, 0]) > 0.01


@pytest.mark.parametrize('kernels', PATHS)
def test_vanishing_friction_is_the_free_fixture(kernels):
    """μ_f → 0: the estimate tends to the contract's fixture (μ_f = 0, free along x)."""
    meas = session_measurements(np.random.default_rng(8))
    plain = dataclasses.replace(meas, friction_coefficient=0.0)
    with compiled.forced(kernels):
        free = FusedEstimator(config()).estimate(plain, warm=False)
        tiny = FusedEstimator(config()).estimate(
            dataclasses.replace(plain, friction_coefficient=1e-6), warm=False)
    assert np.all(free.contact_forces[:, 0] == 0.0)                # nothing along x
    np.testing.assert_allclose(tiny.contact_forces, free.contact_forces, atol=1e-11)
    np.testing.assert_allclose(tiny.force_covariance, free.force_covariance,
                               atol=1e-6 * np.abs(free.force_covariance).max())


def test_conditioning_grows_as_fixtures_close_in():
    """Fixtures 30 mm apart against 12 mm apart: the joint force covariance's condition number."""
    out = []
    for arcs in ((0.030, 0.060), (0.040, 0.052)):
        cfg = config(arcs=arcs)
        targets, _, joints = prb_truth(cfg)
        meas = lab_measurements(targets, joints, np.random.default_rng(9))
        est = FusedEstimator(cfg).estimate(meas)
        assert est.converged and np.isfinite(est.conditioning) and est.conditioning >= 1.0
        out.append(est.conditioning)
    assert out[1] > 2.0 * out[0], out
