"""
Calibration (prb_estimator.core.estimation.calibration) against the Cosserat rod.

A calibration run of the rod with stiffness, |μ|, dipole tilt and magnet mass perturbed from
nominal (unknown to the estimator) is calibrated from tracked shapes, measured fixture positions
and force sensors; the perturbations are recovered, and the calibrated model estimates held-out
frames better.
"""
import math

import numpy as np
import pytest

from prb_estimator.core.estimation.calibration import Prior, calibrate
from prb_estimator.core.estimation.config import ManipulatorConfig, dipole_direction
from prb_estimator.core.estimation.fused import ContactMeasurement, FusedEstimator, Measurements
from prb_estimator.core.model.params import NAMED, RodSpec
from prb_estimator.core.rod import cosserat as rm

L, E, second_moment = 0.082, 300e6, 6.836e-13
ARCS = (0.030, 0.060)
GRAV = np.array([0.0, 0.0, -9.81])
MASS, MU = 1.52e-3, 0.176
NOMINAL = ManipulatorConfig(
    RodSpec(L, E, second_moment), NAMED['table1'], ARCS, MU, MASS, tuple(GRAV)
)
PERTURBED = dict(stiffness_scale=1.08, dipole_moment=MU * 0.96, dipole_tilt_y=math.radians(2.0),
                 dipole_tilt_z=math.radians(-1.5), magnet_mass=MASS * 1.05)
UNPERTURBED = dict(
    stiffness_scale=1.0, dipole_moment=MU, dipole_tilt_y=0.0, dipole_tilt_z=0.0, magnet_mass=MASS
)
SIG_C, SIG_S, SIG_F = 0.05e-3, 0.05e-3, 2e-3


def run(truth: dict, n: int, seed: int, phase: float = 0.0):
    """
    N frames of a field sweep on the rod with the `truth` parameters.

    Measurements and the true contact forces. Fixtures where the true rod rests at zero field (as
    in the lab).
    """
    rod = rm.Rod(L, E * truth['stiffness_scale'], second_moment, poisson=0.4)
    d = dipole_direction(truth['dipole_tilt_y'], truth['dipole_tilt_z'])
    targets = rm.solve(rod, tip_mass=truth['magnet_mass'], gravity=GRAV, steps=32).sample(ARCS)[0]
    rng = np.random.default_rng(seed)
    frames, forces = [], []
    for k in range(n):
        a = 2 * np.pi * k / n + phase
        B = 0.008 * np.array([0.3 * np.cos(1.3 * a), np.cos(a), np.sin(a)])
        G = 0.05 * np.array([[0, np.sin(a), 0], [np.sin(a), 0, np.cos(a)], [0, np.cos(a), 0]])
        sol = rm.solve(
            rod,
            fixtures=[rm.Fixture(s, t) for s, t in zip(ARCS, targets)],
            magnet=rm.TipMagnet(truth['dipole_moment'], field=B, gradient=G, direction=d),
            tip_mass=truth['magnet_mass'],
            gravity=GRAV,
            steps=32,
        )
        assert sol.converged[0]
        shape = sol.sample(np.linspace(0, L, 25))[0] + rng.normal(0, SIG_S, (25, 3))
        pos = targets + np.c_[np.zeros(2), rng.normal(0, SIG_C, (2, 2))]
        F = sol.fixture_forces[0]
        frames.append(
            Measurements(
                B,
                G,
                [
                    ContactMeasurement(
                        p, SIG_C, force=f + rng.normal(0, SIG_F, 3), force_sigma=SIG_F
                    )
                    for p, f in zip(pos, F)
                ],
                shape,
                SIG_S,
            )
        )
        forces.append(F)
    return frames, np.array(forces)


@pytest.fixture(scope='module')
def calibrations():
    ref = calibrate(NOMINAL, run(UNPERTURBED, 8, 1)[0])
    per = calibrate(NOMINAL, run(PERTURBED, 8, 2)[0])
    return ref, per


def test_calibration_recovers_the_perturbations(calibrations):
    """
    Check that the calibration recovers the perturbations of the rod.

    The PRB's own model-form error against the rod maps into effective parameters (measured:
    stiffness ×1.07, |μ| ×1.04, mass ×1.06 on the unperturbed rod), so the perturbation is read as
    the change between the unperturbed and the perturbed run of the same rig.
    """
    ref, per = calibrations
    assert ref.converged and per.converged and ref.frames_used == per.frames_used == 8
    for name in ('stiffness_scale', 'dipole_moment', 'magnet_mass'):
        ratio = per.values[name] / ref.values[name]
        want = PERTURBED[name] / UNPERTURBED[name]
        sd = math.hypot(per.sigmas[name] / per.values[name], ref.sigmas[name] / ref.values[name])
        assert abs(ratio - want) <= max(2.5 * sd, 0.01), (name, ratio, want, sd)
        # informative: well inside the prior's ±5–10 %
        assert sd < 0.5 * abs(want - 1.0) + 0.02
    for name in ('dipole_tilt_y', 'dipole_tilt_z'):
        delta = per.values[name] - ref.values[name]
        sd = math.hypot(per.sigmas[name], ref.sigmas[name])
        assert abs(delta - PERTURBED[name]) <= 2.5 * sd and sd < math.radians(2.0), (
            name,
            delta,
            sd,
        )
    assert 0.5 < per.chi2_per_dof < 2.0


def test_calibrated_model_estimates_held_out_frames_better(calibrations):
    """
    Positions-only estimation (σ_c, no sensors) of held-out frames of the perturbed run.

    The calibrated model against the nominal one.
    """
    _, per = calibrations
    frames, truth = run(PERTURBED, 5, 3, phase=0.3)
    errs = {}
    for label, cfg in (('nominal', NOMINAL), ('calibrated', per.config)):
        fe = FusedEstimator(cfg)
        e = []
        for meas, F in zip(frames, truth):
            m = Measurements(
                meas.field,
                meas.gradient,
                [ContactMeasurement(c.position, c.sigma) for c in meas.contacts],
                meas.tracked_shape,
                meas.shape_sigma,
            )
            est = fe.estimate(m)
            assert est.converged
            e.append(np.abs(est.contact_forces - F)[:, 1:].mean())
        errs[label] = np.mean(e)
    assert errs['calibrated'] < 0.6 * errs['nominal'], errs


def test_bad_calibration_input():
    with pytest.raises(ValueError, match='at least one frame'):
        calibrate(NOMINAL, [])
    with pytest.raises(ValueError, match='positive sigmas'):
        calibrate(NOMINAL, run(UNPERTURBED, 1, 0)[0], Prior(stiffness_scale=(1.0, 0.0)))


def test_calibration_finds_where_the_fixtures_are():
    """
    Check that the calibration finds where the fixtures are.

    The fixtures measured once with an error (the same in every frame: 0.25 mm at fixture 1 in
    y, −0.2 mm at fixture 2 in z, against a stated 0.2 mm): calibrated with the fixture
    corrections, the error is recovered within 0.05 mm, and the forces of held-out frames
    estimated from the fixtures alone (no tracked shape) improve with the corrected positions.
    """
    import dataclasses
    from prb_estimator.core.estimation.calibration import FIXTURE_FRAME_SIGMA

    err = np.array([[0.0, 0.25e-3, 0.0], [0.0, 0.0, -0.2e-3]])

    def shifted(frames):
        return [
            dataclasses.replace(
                f,
                contacts=[
                    dataclasses.replace(c, position=c.position + e, sigma=0.2e-3)
                    for c, e in zip(f.contacts, err)
                ],
            )
            for f in frames
        ]
    cal_frames = shifted(run(UNPERTURBED, 8, 5)[0])
    res = calibrate(NOMINAL, cal_frames, fixtures=True)
    d = res.fixture_corrections                              # (2, 2): held y, z of each fixture
    np.testing.assert_allclose(d, -err[:, 1:], atol=0.05e-3)
    nv = res.node_values(E)
    assert (
        len(nv['constraint_offsets']) == 6
        and FIXTURE_FRAME_SIGMA <= nv['constraint_sigma'] < 0.1e-3
    )
    held_out, forces = run(UNPERTURBED, 6, 6, phase=0.4)
    held_out = shifted(held_out)

    def error(cfg, offsets, sigma):
        fe = FusedEstimator(cfg)
        out = []
        for f, F in zip(held_out, forces):
            m = dataclasses.replace(
                f,
                contacts=[
                    ContactMeasurement(c.position + o, sigma) for c, o in zip(f.contacts, offsets)
                ],
                tracked_shape=None,
                shape_sigma=0.0,
            )
            out.append(np.abs(fe.estimate(m).contact_forces - F)[:, 1:].mean())
        return np.mean(out)
    before = error(NOMINAL, np.zeros((2, 3)), 0.0)
    after = error(res.config, np.reshape(nv['constraint_offsets'], (2, 3)), 0.0)
    assert after < 0.6 * before, (after, before)        # measured 4.3 against 9.2 mN


def test_profiled_jacobian_against_finite_differences():
    """
    Check the analytic Jacobian of the profiled residuals against central differences.

    Each difference re-solves every frame. With the finite magnet and the tube's weight, the
    shape registration and the fixture corrections, away from the nominal values: the columns
    agree to 5e-3 (the frames' own second-order terms are left out, as in their Gauss–Newton
    solve; measured 1.7e-3), the profiled cost's gradient Jᵀe, exact by construction, to 1e-7
    (measured 5e-9).
    """
    import dataclasses
    from prb_estimator.core.estimation.calibration import Calibration

    frames = run(PERTURBED, 3, 7)[0]
    err = np.array([[0.0, 0.1e-3, 0.0], [0.0, 0.0, -0.1e-3]])
    frames = [
        dataclasses.replace(
            f,
            tracked_shape=f.tracked_shape + [0.1e-3, -0.2e-3, 0.05e-3],
            contacts=[dataclasses.replace(c, position=c.position + e, sigma=0.2e-3)
                      for c, e in zip(f.contacts, err)],
        )
        for f in frames
    ]
    nominal = dataclasses.replace(NOMINAL, magnet_length=0.008, tube_linear_density=0.00203)
    cal = Calibration(nominal, frames, registration=True, fixtures=True)
    q = np.linspace(-0.4, 0.4, len(cal.names))
    e, ok = cal.frame_residuals(q, keep_warm=True)
    assert ok == len(frames)
    J = cal.jacobian(q)
    h = 1e-4
    Jf = np.empty_like(J)
    for j in range(len(q)):
        dq = np.zeros_like(q)
        dq[j] = h
        Jf[:, j] = (cal.frame_residuals(q + dq)[0] - cal.frame_residuals(q - dq)[0]) / (2 * h)
    col = np.linalg.norm(J - Jf, axis=0) / np.linalg.norm(Jf, axis=0)
    assert np.all(col < 5e-3), dict(zip(cal.names, col))
    grad, grad_fd = J.T @ e, Jf.T @ e
    assert np.max(np.abs(grad - grad_fd)) < 1e-7 * np.max(np.abs(grad_fd))
