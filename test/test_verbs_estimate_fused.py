"""
`prb estimate` with the fused-estimation fields of interfaces.md.

A contact's position_sigma (or no position), a tracked shape, and the outputs
contact_force_covariance and contact_positions; unknown keys are refused. The tracked shape comes
from the Cosserat rod.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.cli.main import main as prb
from prb_estimator.core.rod import cosserat as rm

ROOT = Path(__file__).resolve().parents[1]
BASE = json.loads((ROOT / 'config/example_scenario.json').read_text())
BASE['prb'] = {
    'gamma1': 0.1699,
    'k_eta2': 2.5064,
    'k_eta3': 4.8339,
    'k_theta2': 2.4914,
    'k_theta3': 5.0303,
}  # Table 1


@pytest.fixture(scope='module')
def rod_truth():
    """
    Return the example scenario's catheter as the reference rod.

    Fixtures at its positions, same loads.
    """
    s = BASE
    rod = rm.Rod(s['length'], s['youngs_modulus'], s['second_moment'], poisson=0.4)
    arcs = [c['arc_length'] for c in s['contacts']]
    targets = np.array([c['position'] for c in s['contacts']])
    sol = rm.solve(rod, fixtures=[rm.Fixture(a, t) for a, t in zip(arcs, targets)],
                   magnet=rm.TipMagnet(s['dipole_moment'], field=np.array(s['field']),
                                       gradient=np.array(s['field_gradient']).reshape(3, 3)),
                   tip_mass=s['magnet_mass'], gravity=np.array(s['gravity']), steps=48)
    assert sol.converged[0]
    return dict(
        forces=sol.fixture_forces[0],
        shape=sol.sample(np.linspace(0, s['length'], 25))[0],
        targets=targets,
    )


def run(tmp_path, scenario, name='s'):
    (tmp_path / f'{name}.json').write_text(json.dumps(scenario))
    code = prb(
        [
            'estimate',
            '--scenario',
            str(tmp_path / f'{name}.json'),
            '--out',
            str(tmp_path / f'{name}_out.json'),
        ]
    )
    return code, (
        json.loads((tmp_path / f'{name}_out.json').read_text()) if code in (0, 1) else None
    )


def test_fused_fields_in_and_out(tmp_path, rod_truth):
    rng = np.random.default_rng(4)
    s = json.loads(json.dumps(BASE))
    for c, t in zip(s['contacts'], rod_truth['targets']):
        # measured with 0.2 mm error
        c['position'] = (t + [0, *rng.normal(0, 0.2e-3, 2)]).tolist()
        c['position_sigma'] = 0.2e-3
    s['tracked_shape'] = {
        'points': (rod_truth['shape'] + rng.normal(0, 0.1e-3, (25, 3))).tolist(),
        'sigma': 0.1e-3,
        'point_spacing': 0.0,               # each point's noise drawn on its own
        'offset_sigma': 0.5e-3,
        'rotation_sigma': 5e-3,
    }
    s['field_sigma'] = 0.02
    code, d = run(tmp_path, s)
    assert code == 0 and d['converged']
    cov = np.array(d['contact_force_covariance'])
    assert cov.shape == (2, 3, 3)
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    assert np.all(sd[:, 1:] > 0.2e-3) and np.all(sd[:, 1:] < 20e-3)
    # the axial friction reaction (fixture_friction's default 0.2) within its prior: 1σ is
    # μ_f / 2 · (|F_lateral|² + f0²)^½, f0 = 1 mN; the shape narrows it by 0.3 %
    F = np.array(d['contact_forces'])
    prior = 0.1 * np.sqrt(np.sum(F[:, 1:] ** 2, axis=1) + 1e-6)
    assert np.all(sd[:, 0] > 0.99 * prior) and np.all(sd[:, 0] <= prior * (1 + 1e-9))
    err = np.abs(np.array(d['contact_forces']) - rod_truth['forces'])
    assert err[:, 1:].mean() < 8e-3 and np.all(err[:, 1:] <= 3 * sd[:, 1:] + 2e-3)
    pos = np.array(d['contact_positions'])
    assert pos.shape == (2, 3)
    np.testing.assert_allclose(pos[:, 1:], rod_truth['targets'][:, 1:], atol=0.15e-3)
    # the same scenario without the shape: positions only, with their sigma
    del s['tracked_shape']
    code, d2 = run(tmp_path, s, 'p')
    sd2 = np.sqrt(np.diagonal(np.array(d2['contact_force_covariance']), axis1=1, axis2=2))
    # the shape halves the uncertainty
    assert code == 0 and np.all(sd2[:, 1:] > 2 * sd[:, 1:])
    # fixtures that slide freely (μ_f = 0, the contract's fixture): no axial force, no variance
    s['fixture_friction'] = 0.0
    code, d3 = run(tmp_path, s, 'free')
    cov3 = np.array(d3['contact_force_covariance'])
    assert code == 0 and np.all(cov3[:, 0, :] == 0)
    assert np.all(np.array(d3['contact_forces'])[:, 0] == 0)


def test_fixture_without_position_is_estimated(tmp_path, rod_truth):
    s = json.loads(json.dumps(BASE))
    del s['contacts'][1]['position']
    s['tracked_shape'] = {'points': rod_truth['shape'].tolist(), 'sigma': 0.05e-3}
    code, d = run(tmp_path, s)
    assert code == 0
    np.testing.assert_allclose(
        d['contact_positions'][1][1:], rod_truth['targets'][1][1:], atol=0.1e-3
    )
    assert np.abs(np.array(d['contact_forces']) - rod_truth['forces'])[:, 1:].mean() < 6e-3


def test_positions_only_outputs_zero_covariance_and_its_positions(tmp_path):
    code, d = run(tmp_path, BASE)
    assert code == 0
    assert np.all(np.array(d['contact_force_covariance']) == 0)
    np.testing.assert_allclose(
        np.array(d['contact_positions'])[:, 1:],
        np.array([c['position'] for c in BASE['contacts']])[:, 1:],
        atol=1e-9,
    )


@pytest.mark.parametrize(
    'edit, word',
    [
        (lambda s: s.update(tracked_shap={'points': [], 'sigma': 1e-4}), 'tracked_shap'),
        (lambda s: s['contacts'][0].update(sigma=1e-4), 'sigma'),
        (
            lambda s: s.update(tracked_shape={'points': [[0, 0, 0]] * 3, 'sigma': 1e-4}),
            'at least 5',
        ),
        (lambda s: s['contacts'][0].update(position_sigma=-1.0), 'position_sigma'),
        (
            lambda s: s.update(
                tracked_shape={'points': [[0, 0, 0]] * 6, 'sigma': 1e-4, 'offset': 1}
            ),
            'offset_sigma',
        ),
        (lambda s: s.update(field_sigma=-0.1), 'field_sigma'),
        (lambda s: s['contacts'][0].pop('position'), 'no "position"'),
    ],
)
def test_bad_fused_fields_are_refused(tmp_path, capsys, edit, word):
    s = json.loads(json.dumps(BASE))
    edit(s)
    code, _ = run(tmp_path, s)
    err = capsys.readouterr().err
    assert code == 2 and word in err and 'Traceback' not in err and err.count('\n') == 1
