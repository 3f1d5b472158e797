"""
The validation set: its frames' physics and draws, and a small evaluation of today's estimators.

The full set (24 frames) runs in bench/bench_validation_set.py; here the first three frames of
seed 0 (one, two and three fixtures) and a calibration sweep of three frames.
"""
import dataclasses
import math

import numpy as np
import pytest

from prb_estimator.cli import api
from prb_estimator.core.evaluation import validation_set as vs
from prb_estimator.core.evaluation.rod_frames import (FRICTION_TOL, RodTruth, fused_scenario,
                                                      nominal_config, solve_rod)
from prb_estimator.core.model import catheter

SPEC = dataclasses.replace(vs.SetSpec(), calibration_frames=3)
# Measured on these three frames (`evaluate(draw_set(SPEC, 0, frames=3))`): positions-only
# 15.6 mN mean lateral force error (26.4 worst frame), fused 3.5 mN (9.3 mN on the three
# fixtures), shape 0.092 mm, 12 of 12 errors inside 2σ; fused with the calibration of the
# three-frame sweep 3.0 mN, 11 of 12 inside 2σ; with the node's fused settings (session scales,
# friction, the contact-force prior) 1.6 mN (3.0 mN on the three fixtures), shape 0.076 mm, 12 of
# 12 inside 2σ. The bounds are about twice these.
POSITIONS_ONLY_MN = 15.6
FUSED_MN, FUSED_THREE_FIXTURES_MN, FUSED_SHAPE_MM = 3.5, 9.3, 0.092
CALIBRATED_MN = 3.0
SESSION_MN, SESSION_THREE_FIXTURES_MN, SESSION_SHAPE_MM = 1.6, 3.0, 0.076


@pytest.fixture(scope='module')
def small_set():
    return vs.draw_set(SPEC, seed=0, frames=3)


@pytest.fixture(scope='module')
def evaluation(small_set):
    return vs.evaluate(small_set)


def test_truth_draws_cover_the_stated_ranges():
    rng = np.random.default_rng(7)
    offset = vs.set_camera_offset(SPEC, 0)
    truths = [vs.draw_truth(SPEC, rng, 3, offset) for _ in range(400)]

    def spread(values, half_width):
        d = np.asarray(values) - 1.0
        assert np.abs(d).max() <= half_width
        assert d.max() > 0.85 * half_width and d.min() < -0.85 * half_width
    spread([t.stiffness_scale for t in truths], 0.08)
    spread([t.dipole_moment / catheter.DIPOLE_MOMENT for t in truths], 0.05)
    spread([t.magnet_mass / catheter.MAGNET_MASS for t in truths], 0.05)
    tilt = np.array([math.hypot(*t.dipole_tilt) for t in truths])
    assert tilt.max() <= math.radians(3.0) and tilt.max() > math.radians(2.8)
    phi = np.array([t.friction for t in truths])
    assert phi.shape == (400, 3)
    assert np.abs(phi).max() <= 0.15 and phi.max() > 0.14 and phi.min() < -0.14
    assert all(t.field_gain == 1.02 for t in truths)
    # one camera offset of 0.3 mm for the whole set and its calibration sweep
    assert all(t.camera_offset == truths[0].camera_offset for t in truths)
    assert np.linalg.norm(offset) == pytest.approx(0.3e-3, rel=1e-12)
    assert not np.allclose(offset, vs.set_camera_offset(SPEC, 1))
    # the estimator's model is the nominal catheter, none of the drawn values
    cfg = nominal_config((0.03,))
    assert cfg.rod.youngs_modulus == catheter.YOUNGS_MODULUS
    assert (cfg.dipole_moment, cfg.magnet_mass) == (catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS)
    assert cfg.dipole_direction == (1.0, 0.0, 0.0)


@pytest.mark.parametrize('n', [1, 2, 3])
def test_fixture_layouts_keep_their_spacing_down_to_the_minimum(n):
    rng = np.random.default_rng(n)
    arcs = np.array([vs.draw_arc_lengths(SPEC, n, rng) for _ in range(300)])
    assert arcs.min() >= 0.015 and arcs.max() <= 0.070
    assert arcs.min() < 0.016 and arcs.max() > 0.069
    if n > 1:
        gaps = np.diff(arcs, axis=1).min(axis=1)
        assert gaps.min() >= 0.020 - 1e-12
        assert gaps.min() < 0.0205            # close fixtures are drawn
        assert gaps.max() > 0.020 + 0.5 * (0.055 - 0.020 * (n - 1)) / (n - 1)


def test_fields_are_curl_and_divergence_free_and_forces_lab_sized(small_set):
    rng = np.random.default_rng(3)
    for _ in range(50):
        u, G, target = vs.draw_field(SPEC, rng)
        assert np.linalg.norm(u) == pytest.approx(1.0)
        assert abs(u[0]) <= 0.3 * np.linalg.norm(u[1:]) + 1e-12
        np.testing.assert_allclose(G, G.T, atol=1e-15)
        assert abs(np.trace(G)) < 1e-12 and np.linalg.norm(G) <= 10.0
        assert 8e-3 <= target <= 40e-3
    for f in small_set.frames:
        assert np.linalg.norm(f.field) <= SPEC.field_max
        largest = np.linalg.norm(f.fixture_forces[:, 1:], axis=1).max()
        assert 0.5 * f.info['target_force'] < largest < 1.5 * f.info['target_force']


def test_the_rod_holds_every_fixture_with_its_friction(small_set):
    assert [f.n_fixtures for f in small_set.frames] == [1, 2, 3]
    for f in small_set.frames:
        solved = solve_rod(f.truth, f.arc_lengths, f.targets, f.field, f.gradient)
        sol, F = solved.solution, solved.fixture_forces
        np.testing.assert_array_equal(F, f.fixture_forces)
        # held in y and z where the fixture is, free along x
        np.testing.assert_allclose(sol.fixture_positions[0][:, 1:], f.targets[:, 1:], atol=1e-9)
        lateral = np.linalg.norm(F[:, 1:], axis=1)
        phi = np.array(f.truth.friction)
        np.testing.assert_allclose(F[:, 0], phi * lateral, rtol=0, atol=2 * FRICTION_TOL)
        assert np.all(np.abs(F[:, 0]) <= 0.15 * lateral + 1e-12)
        assert np.all(np.abs(F[:, 0]) > 1e-6) or np.any(np.abs(phi) < 1e-3)
        # the tube in equilibrium: the clamp, the fixtures (friction included) and the tip load
        total = sol.base_force[0] + F.sum(axis=0) + sol.tip_force[0]
        assert np.abs(total).max() < 1e-9
        # without friction the fixture pushes only across x (the model's fixture)
        free = solve_rod(dataclasses.replace(f.truth, friction=()), f.arc_lengths, f.targets,
                         f.field, f.gradient)
        assert np.all(free.fixture_forces[:, 0] == 0.0)
        assert free.friction_iterations == 1


def test_what_the_lab_measures(small_set):
    for f in small_set.frames:
        d = f.measured - f.targets
        np.testing.assert_array_equal(d[:, 0], 0.0)
        assert 0 < np.abs(d[:, 1:]).max() < 5 * SPEC.position_noise
        seen = f.tracked - f.shape
        # the common camera offset, and 0.1 mm of noise per coordinate around it
        np.testing.assert_allclose(seen.mean(axis=0), f.truth.camera_offset, atol=0.07e-3)
        assert 0.06e-3 < (seen - seen.mean(axis=0)).std() < 0.14e-3
        assert f.sensed is None
        assert len(f.shape) == 25
        assert f.shape[-1][0] > 0.05                 # the whole 82 mm tube
    sweep = small_set.sweep()
    assert len(sweep) == 3
    assert all(s.arc_lengths == catheter.CONTACT_ARC_LENGTHS and s.sensed is not None
               for s in sweep)


def test_frames_are_reproducible_from_the_seed(small_set):
    again = vs.draw_set_frame(SPEC, 0, 1)
    first = small_set.frames[1]
    for name in ('field', 'gradient', 'measured', 'fixture_forces', 'tracked', 'shape'):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))
    assert again.truth == first.truth and again.arc_lengths == first.arc_lengths
    other = vs.draw_truth(SPEC, np.random.default_rng([1, 0, 1]), 2, vs.set_camera_offset(SPEC, 1))
    assert other != first.truth


def test_the_fused_variant_is_prb_estimate_of_the_frame(small_set):
    f = small_set.frames[2]
    estimator, meas = api.scenario_fused(fused_scenario(f, SPEC.priors))
    cli = estimator.estimate(meas)
    ours = vs.Fused(SPEC.priors).estimate(f)
    np.testing.assert_allclose(cli.contact_forces, ours.contact_forces, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cli.force_covariance, ours.force_covariance, rtol=1e-9,
                               atol=1e-18)


def test_todays_estimators_on_the_small_set(evaluation):
    s = vs.summarise(evaluation)
    assert list(s) == list(vs.DEFAULT_VARIANTS)
    assert list(s['fused']) == ['1 fixture', '2 fixtures', '3 fixtures', 'all']
    for name in s:
        assert s[name]['all']['refused'] == 0 and s[name]['all']['frames'] == 3
    po, fu, ca = s['positions-only']['all'], s['fused']['all'], s['fused-calibrated']['all']
    assert 0.5 * POSITIONS_ONLY_MN < po['force_mN'] < 2 * POSITIONS_ONLY_MN
    assert po['inside_2sigma'] is None                  # no covariance published
    assert fu['force_mN'] < 2 * FUSED_MN
    assert s['fused']['3 fixtures']['force_mN'] < 2 * FUSED_THREE_FIXTURES_MN
    assert fu['shape_mm'] < 2 * FUSED_SHAPE_MM
    assert fu['errors_counted'] == 12 and fu['inside_2sigma'] >= 10 / 12
    assert ca['force_mN'] < 2 * CALIBRATED_MN and ca['inside_2sigma'] >= 9 / 12
    se = s['fused-session']['all']
    assert se['force_mN'] < 2 * SESSION_MN and se['shape_mm'] < 2 * SESSION_SHAPE_MM
    assert s['fused-session']['3 fixtures']['force_mN'] < 2 * SESSION_THREE_FIXTURES_MN
    assert se['inside_2sigma'] >= 10 / 12
    # the fused estimate is well below positions-only where fixtures are several
    assert s['fused']['2 fixtures']['force_mN'] < 0.5 * s['positions-only']['2 fixtures'][
        'force_mN']
    # close fixtures: the positions' noise drives the forces many times harder
    gain = {f.n_fixtures: evaluation.conditioning[f.index].position_gain
            for f in evaluation.vset.frames}
    assert gain[3] > 20 * gain[1]
    table = vs.markdown_table(s)
    assert table.count('\n') == 2 + 5 * 4 - 1 and '| fused | 3 fixtures | 1 | 0 |' in table
    records = [vs.result_record(r) for r in evaluation.results]
    assert len(records) == 15 and all(r['refused'] is None for r in records)


def test_a_variant_is_added_by_name(small_set):
    class WiderFixtures(vs.Fused):
        def measurements(self, frame):
            meas = super().measurements(frame)
            for c in meas.contacts:
                c.sigma *= 2
            return meas
    vs.register_variant('fused-wider-fixtures', lambda vset: WiderFixtures(vset.spec.priors))
    try:
        sub = dataclasses.replace(small_set, frames=small_set.frames[1:2])
        ev = vs.evaluate(sub, ['fused', 'fused-wider-fixtures'])
        a, b = (ev.of(n)[0] for n in ('fused', 'fused-wider-fixtures'))
        assert b.variant == 'fused-wider-fixtures' and b.refused is None
        assert np.all(b.sigmas >= a.sigmas) and not np.allclose(b.sigmas, a.sigmas)
        with pytest.raises(ValueError, match='unknown variant'):
            vs.variants(sub, ['no such variant'])
    finally:
        del vs.VARIANTS['fused-wider-fixtures']


def test_a_refusal_is_counted_not_raised(small_set):
    class Refusing(vs.Variant):
        name = 'refusing'

        def estimate(self, frame):
            raise ValueError('fixture 1 is unreachable')
    sub = dataclasses.replace(small_set, frames=small_set.frames[:1])
    ev = vs.evaluate(sub, [Refusing()])
    r = ev.results[0]
    assert r.refused == 'fixture 1 is unreachable' and math.isnan(r.force_error)
    s = vs.summarise(ev)['refusing']['all']
    assert s['refused'] == 1 and s['force_mN'] is None
    assert RodTruth().friction_of(2).tolist() == [0.0, 0.0]
