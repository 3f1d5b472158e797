"""
The simulated lab's realism profile.

The draw, the Hall-probe field-map calibration against the truth it measured, and the rig's truth
in `lab` (finite magnet, compliant fixtures).
"""
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core.coils.field_fit import HarmonicField
from prb_estimator.core.coils.loops import LoopCoilModel
from prb_estimator.core.coils.model import load_coil_config
from prb_estimator.core.sim.realism import (
    IDEAL_LABEL,
    LAB_VALUES,
    LabProfile,
    Nominal,
    draw_truth,
    hall_probe_field_map,
    ideal_truth,
)
from prb_estimator.core.sim.rig import RigConfig, SimRig
from prb_estimator.core.vision.camera import PinholeCamera, optical_rotation

CFG = load_coil_config()
NOMINAL = Nominal(300e6, 0.176, 1.52e-3)
BASE = (-0.08, 0.0, 0.0)


def rig_for(truth, steps=16):
    return SimRig(
        RigConfig(
            youngs_modulus=truth.youngs_modulus,
            dipole_moment=truth.dipole_moment,
            magnet_mass=truth.magnet_mass,
            magnet_length=truth.magnet_length,
            dipole_direction=tuple(truth.dipole_direction),
            linear_density=truth.linear_density,
            fixture_compliance=truth.fixture_compliance,
            base_position=BASE,
            steps=steps,
        ),
        truth.coil_model(CFG),
    )


def test_draws_are_reproducible_and_within_the_stated_uncertainties():
    a, b = (draw_truth(LabProfile(), 7, NOMINAL, 6, 2) for _ in range(2))
    assert a.summary() == b.summary()
    assert draw_truth(LabProfile(), 8, NOMINAL, 6, 2).youngs_modulus != a.youngs_modulus
    draws = [draw_truth(LabProfile(), s, NOMINAL, 6, 2) for s in range(200)]
    E = np.array([d.youngs_modulus for d in draws]) / NOMINAL.youngs_modulus - 1
    mu = np.array([d.dipole_moment for d in draws]) / NOMINAL.dipole_moment - 1
    m = np.array([d.magnet_mass for d in draws]) / NOMINAL.magnet_mass - 1
    tilt = np.degrees(np.arccos([d.dipole_direction[0] for d in draws]))
    gains = np.concatenate([d.coil_gains for d in draws]) - 1
    cam = np.array([np.linalg.norm(dt) for d in draws for _, dt in d.camera_offsets])
    noise = np.concatenate([d.fixture_noise[:, 1:].ravel() for d in draws])
    for x, bound in ((E, 0.10), (mu, 0.05), (m, 0.05), (gains, 0.03)):
        # uses the whole range
        assert np.abs(x).max() <= bound and np.abs(x).max() > 0.9 * bound
    assert tilt.max() <= 3.0 + 1e-9 and tilt.max() > 2.8
    assert cam.max() <= 0.5e-3 and cam.max() > 0.45e-3
    assert np.std(noise) == pytest.approx(0.2e-3, rel=0.1)
    assert all(np.all(d.fixture_noise[:, 0] == 0) for d in draws)     # x slides: not a constraint
    assert all(np.allclose(np.linalg.norm(d.dipole_direction), 1.0) for d in draws)


def test_profile_values_are_checked_and_all_listed():
    assert [v[0] for v in LAB_VALUES] == list(LabProfile.__dataclass_fields__)
    with pytest.raises(ValueError, match='youngs_modulus_rel'):
        LabProfile(youngs_modulus_rel=-0.1)
    with pytest.raises(ValueError, match='unknown'):
        LabProfile.from_values({'lab.nonsense': 1.0})
    assert LabProfile.from_values({'lab.coil_gain_rel': 0.01}).coil_gain_rel == 0.01


def test_hall_probe_field_map_error_against_the_truth():
    """
    1 % probe noise on a 12.5 mm grid, fitted.

    Within the magnet's workspace the map is within a few tenths of a per cent (field) and about 1
    % (gradient) of the truth's loops per ampere, much closer than the nominal dipole model; the
    coil gains are not in it.
    """
    truth = draw_truth(LabProfile(), 3, NOMINAL, 6, 2)
    fmap = hall_probe_field_map(truth, CFG, 3)
    p = truth.profile
    per_ampere = LoopCoilModel.from_config(
        CFG, p.coil_loop_radius, radial_width=p.coil_radial_width, length=p.coil_length
    )
    P = np.random.default_rng(0).uniform(-0.03, 0.03, (300, 3))
    Bt, Gt = per_ampere.matrices(P)

    def errors(model):
        B, G = model.matrices(P)
        eb = np.linalg.norm(B - Bt, axis=1) / np.linalg.norm(Bt, axis=1)
        eg = np.linalg.norm(G - Gt, axis=(1, 2)) / np.linalg.norm(Gt, axis=(1, 2))
        return eb.mean(), eg.mean()

    eb, eg = errors(fmap)
    assert eb < 0.003 and eg < 0.012, (eb, eg)          # measured 0.13 % and 0.55 %
    db, dg = errors(CFG.dipole_model())
    assert db > 3 * eb and dg > 2 * eg, (db, dg)
    # the truth in use carries the gains: its field per commanded ampere is gain × the map's
    Bg = truth.coil_model(CFG).field_matrix(P)
    ratio = np.linalg.norm(Bg, axis=1) / np.linalg.norm(fmap.field_matrix(P), axis=1)
    assert np.allclose(np.median(ratio, axis=0), truth.coil_gains, atol=0.004)
    # noise-free measurements fit the truth better still (the error above is the probe's)
    X = np.random.default_rng(1).uniform(-0.05, 0.05, (800, 3))
    exact = HarmonicField.fit(X, per_ampere.field_matrix(X), 8, centre=np.zeros(3), scale=0.05)
    Be = exact.field_matrix(P)
    assert np.mean(np.linalg.norm(Be - Bt, axis=1) / np.linalg.norm(Bt, axis=1)) < 0.3 * eb


def test_harmonic_fit_is_source_free():
    X = np.random.default_rng(2).uniform(-1, 1, (400, 3))
    loops = LoopCoilModel([[3.0, 0.5, 0.0]], [[-1, 0, 0.2]], 1.0, 0.5, exclusion_radius=0.0)
    fit = HarmonicField.fit(X, loops.field_matrix(X), 6, centre=np.zeros(3), scale=1.0)
    p, h = np.array([0.1, -0.2, 0.3]), 1e-5
    J = np.stack([(fit.field_matrix(p + h * e) - fit.field_matrix(p - h * e))[0, :, 0] / (2 * h)
                  for e in np.eye(3)], 1)
    assert abs(np.trace(J)) < 1e-6 * np.abs(J).max() and np.allclose(
        J, J.T, atol=1e-6 * np.abs(J).max()
    )


def test_ideal_truth_is_todays_rig():
    truth = ideal_truth(NOMINAL, 6, 2)
    assert truth.label == IDEAL_LABEL
    today = SimRig(RigConfig(base_position=BASE, steps=16), CFG.dipole_model())
    ideal = rig_for(truth)
    amps = np.array([5.0, -3.0, 2.0, 4.0, -6.0, 1.0])
    a, b = today.step(amps), ideal.step(amps)
    assert np.array_equal(a.shape, b.shape) and np.array_equal(a.contact_forces, b.contact_forces)
    assert np.array_equal(truth.measured_fixtures(today.fixture_targets), today.fixture_targets)


def test_lab_rig_has_a_rigid_finite_magnet_and_compliant_fixtures():
    truth = draw_truth(LabProfile(), 5, NOMINAL, 6, 2)
    rig = rig_for(truth)
    t = rig.step(np.array([5.0, -3.0, 2.0, 4.0, -6.0, 1.0]))
    assert t.converged
    L, lm = rig.cfg.length, truth.magnet_length
    s = np.linspace(0, L, len(t.shape))
    assert np.allclose(t.shape[-1], t.tip_position, atol=1e-12)
    # straight through the magnet, along the end tangent
    last = t.shape[s >= L - lm]
    d = t.tip_rotation[:, 0]
    off = last - t.tip_position
    assert np.abs(off - (off @ d)[:, None] * d).max() < 1e-9
    # the field the truth reports is the coils' (with gains) at the magnet's centre
    centre_base = t.tip_position - 0.5 * lm * d
    B, _ = rig.field_at(centre_base)
    assert np.allclose(t.field_world, B)
    # the fixtures yield by compliance × reaction (held components)
    sol = rig._guess
    held = sol.fixture_positions[0][:, 1:] - rig.fixture_targets[:, 1:]
    assert np.allclose(held, -truth.fixture_compliance * t.contact_forces[:, 1:], atol=1e-12)
    assert np.abs(held).max() > 5e-6                # and it matters (micrometres at tens of mN)


def test_cameras_render_off_the_calibration_with_distortion():
    truth = draw_truth(LabProfile(), 9, NOMINAL, 6, 2)
    nominal = [
        PinholeCamera.from_intrinsics(
            1350,
            1350,
            319.5,
            239.5,
            640,
            480,
            R=optical_rotation([0, 0, -1], [0, -1, 0]),
            t=[0.05, 0, 0.25],
        )
    ] * 2
    real, cal = truth.render_cameras(nominal), truth.calibrated_cameras(nominal)
    for r, c, n, (dR, dt) in zip(real, cal, nominal, truth.camera_offsets):
        assert (
            np.linalg.norm(r.t - n.t) <= 0.5e-3
            and np.array_equal(c.t, n.t)
            and np.array_equal(c.R, n.R)
        )
        assert (
            r.has_distortion
            and np.allclose(c.D[:2], r.D[:2], rtol=0.051)
            and not np.array_equal(c.D, r.D)
        )
    assert not nominal[0].has_distortion            # the inputs are not modified


def test_readme_states_every_profile_value():
    readme = (Path(__file__).resolve().parent.parent / 'docs' / 'demo.md').read_text()
    for name, default, *_ in LAB_VALUES:
        assert f'| `{name}` | {default:g} |' in readme, name
