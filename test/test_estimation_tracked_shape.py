"""Contact forces from a measured shape, fixture positions unknown (Sec. 4.4)."""
import json
from pathlib import Path

import numpy as np
import pytest

from expected import EXPECTED
from prb_estimator.cli import api
from prb_estimator.core.estimation.tracked_shape import (
    TrackedShapeForceEstimator,
    sample_at_arc_lengths,
)

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope='module')
def scenario():
    s = json.loads((ROOT / 'config/example_scenario.json').read_text())
    est, kw = api.scenario_estimator(s)
    return est, kw, est.estimate(**kw)


def test_forces_recovered_from_a_noise_free_shape(scenario):
    est, kw, truth = scenario
    e = TrackedShapeForceEstimator(est.config).estimate(
        truth.shape_points, kw['field'], kw['gradient']
    )
    assert e.converged
    # the only model error left is the spline resampling of the 25-point measured curve
    F = np.abs(truth.contact_forces).max()
    np.testing.assert_allclose(e.contact_forces, truth.contact_forces,
                               atol=EXPECTED['shape_fit_noise_free_force'].bound * F)
    np.testing.assert_allclose(
        e.tip_position, truth.tip_position, atol=EXPECTED['shape_fit_noise_free_tip'].bound
    )


def test_noisy_shape_gives_bounded_force_error(scenario):
    est, kw, truth = scenario
    rng = np.random.default_rng(4)
    errs = []
    for _ in range(5):
        # 0.1 mm tracker noise
        noisy = truth.shape_points + rng.normal(scale=0.1e-3, size=truth.shape_points.shape)
        e = TrackedShapeForceEstimator(est.config).estimate(noisy, kw['field'], kw['gradient'])
        assert e.converged
        errs.append(np.abs(e.contact_forces - truth.contact_forces).max())
    assert (
        np.mean(errs)
        < EXPECTED['shape_fit_noisy_force'].bound * np.abs(truth.contact_forces).max()
    )


def test_sampling_a_curve_by_arc_length():
    s = np.linspace(0, 1, 30)
    line = np.stack([s, 2 * s, 0 * s], 1)
    P = sample_at_arc_lengths(line, np.array([0.0, np.sqrt(5) / 2]))
    np.testing.assert_allclose(P, [[0, 0, 0], [0.5, 1.0, 0]], atol=1e-9)


def test_node_values_select_list_form_models():
    from prb_estimator.core.model.params import prb_from_values as params_from_values
    from prb_estimator.core.model.params import TABLE1, PRBParams
    six = PRBParams.symmetric_n(6, [0.1, 0.2, 0.2], [2.0, 3.0, 4.0], [2.1, 3.1, 4.1])
    values = {
        'prb_set': '',
        'prb.gamma': list(six.gamma),
        'prb.k_eta': list(six.k_eta),
        'prb.k_theta': list(six.k_theta),
    }
    assert params_from_values(values) == six
    five = dict(
        zip(
            ['prb.gamma1', 'prb.k_eta2', 'prb.k_eta3', 'prb.k_theta2', 'prb.k_theta3'],
            TABLE1.symmetric_vector(),
        )
    )
    assert params_from_values({'prb_set': '', 'prb.gamma': [], **five}) == TABLE1
    assert params_from_values({'prb_set': 'table1'}) == TABLE1
    with pytest.raises(ValueError):
        params_from_values({'prb_set': 'nope'})
