"""
`prb estimate` with `max_contacts`: contacts of unknown location from a tracked shape and a field.

The shape comes from the Cosserat rod (not the PRB model) pressed by a point load that the
scenario does not name; `contacts_found` must place it and size it within the errors it states.
The same load given as a known contact (its arc length, or an arc-length prior) is estimated as
one, beside the search. Malformed requests are refused with one line.
"""
import json

import numpy as np
import pytest

from prb_estimator.cli.main import main as prb
from prb_estimator.core.rod import cosserat as rm
from test_verbs_estimate_fused import BASE

S_CONTACT = 0.045                                   # m
F_CONTACT = np.array([0.0, 0.018, -0.012])          # N, across the tube
SIGMA = 0.1e-3


@pytest.fixture(scope='module')
def scenario():
    """Return the example catheter's scenario with a rod shape under an unnamed contact."""
    s = json.loads(json.dumps(BASE))
    rod = rm.Rod(s['length'], s['youngs_modulus'], s['second_moment'], poisson=0.4)
    F = F_CONTACT.copy()
    for _ in range(4):            # a contact pushes across the tube: F normal to its tangent
        sol = rm.solve(rod, point_loads=[rm.PointLoad(S_CONTACT, F)],
                       magnet=rm.TipMagnet(s['dipole_moment'], field=np.array(s['field']),
                                           gradient=np.array(s['field_gradient']).reshape(3, 3)),
                       tip_mass=s['magnet_mass'], gravity=np.array(s['gravity']), steps=48)
        assert sol.converged[0]
        p = sol.sample(np.array([S_CONTACT - 1e-4, S_CONTACT + 1e-4]))[0]
        t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
        F = F_CONTACT - (F_CONTACT @ t) * t
    s['_force'] = F.tolist()
    rng = np.random.default_rng(7)
    shape = sol.sample(np.linspace(0.0, s['length'], 41))[0]
    del s['contacts']
    s['tracked_shape'] = {'points': (shape + rng.normal(0.0, SIGMA, shape.shape)).tolist(),
                          'sigma': SIGMA, 'point_spacing': 0.0}
    s['max_contacts'] = 2
    return s


def run(tmp_path, s, name='s'):
    (tmp_path / f'{name}.json').write_text(json.dumps(s))
    code = prb(['estimate', '--scenario', str(tmp_path / f'{name}.json'), '--out',
                str(tmp_path / f'{name}_out.json')])
    out = tmp_path / f'{name}_out.json'
    return code, (json.loads(out.read_text()) if out.exists() else None)


def test_an_unnamed_contact_is_found_where_it_presses(tmp_path, scenario):
    s = json.loads(json.dumps(scenario))
    F_true = np.array(s.pop('_force'))
    code, d = run(tmp_path, s)
    assert code == 0 and d['converged']
    found = d['contacts_found']
    assert len(found) == 1, found
    c = found[0]
    # measured: 3.1 mm off (σ 1.9 mm: the 4-segment PRB's bias against the rod), 2.4 mN
    ds = abs(c['arc_length'] - S_CONTACT)
    assert ds < 6e-3 and ds < 2.5 * c['arc_length_sigma']
    err = np.array(c['force']) - F_true
    sd = np.sqrt(np.diag(c['force_covariance']))
    assert np.linalg.norm(err) < 5e-3 and np.all(np.abs(err) < 3 * sd + 0.5e-3)
    assert c['evidence'] > d['threshold'] and c['detection_limit'] < np.linalg.norm(F_CONTACT)
    lim = d['detection_limit']
    assert len(lim['arc_lengths']) == len(lim['forces']) > 10
    assert [t['count'] for t in d['counts_tried']] == [0, 1, 2]
    # the keys of every estimate: no contact known
    assert d['contact_forces'] == [] and len(d['shape']) >= 25
    np.testing.assert_allclose(d['shape'][-1], d['tip_position'], atol=1e-12)


def test_a_shape_the_model_does_not_fit_is_said(tmp_path, scenario, capsys):
    s = json.loads(json.dumps(scenario))
    s.pop('_force')
    code, d = run(tmp_path, s, 'fits')
    assert code == 0 and d['shape_fits'] and d['chi2'] < d['chi2_limit']
    assert d['distal_load'] is None                 # nothing held at the distal bound
    assert 'does not fit' not in capsys.readouterr().err
    # the same shape claimed twenty times more precise than it is: its χ² four hundred times
    # larger, above the limit; the estimate is written, and stderr says it is uncertain
    s['tracked_shape']['sigma'] = SIGMA / 20
    code, d = run(tmp_path, s, 'misfit')
    err = capsys.readouterr().err
    assert code == 0 and not d['shape_fits'] and d['chi2'] > d['chi2_limit']
    assert 'does not fit the model' in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize('known', [{'arc_length': S_CONTACT},
                                   {'arc_length_prior': [S_CONTACT + 2e-3, 4e-3]}])
def test_a_known_contact_is_estimated_beside_the_search(tmp_path, scenario, known):
    s = json.loads(json.dumps(scenario))
    F_true = np.array(s.pop('_force'))
    s['contacts'] = [known]
    code, d = run(tmp_path, s, 'known')
    assert code == 0 and d['converged']
    # the known contact explains the shape: nothing more is found
    assert d['contacts_found'] == [] and len(d['contact_forces']) == 1
    err = np.array(d['contact_forces'][0]) - F_true
    sd = np.sqrt(np.diag(d['contact_force_covariance'][0]))
    assert np.linalg.norm(err) < 5e-3 and np.all(np.abs(err) < 3 * sd + 0.5e-3), (err, sd)
    s_est, s_sd = d['contact_arc_lengths'][0], d['contact_arc_length_sigmas'][0]
    if 'arc_length' in known:
        assert s_est == pytest.approx(S_CONTACT, abs=1e-6) and s_sd < 1e-6
    else:                  # the prior's mean 2 mm off: the posterior within its 2σ of the load
        assert 0 < s_sd < 4e-3 and abs(s_est - S_CONTACT) < 2 * s_sd + 1e-3
    assert len(d['contact_positions'][0]) == 3


@pytest.mark.parametrize('change, message', [
    (lambda s: s.update(max_contacts=9), 'at most 4'),
    (lambda s: s.update(max_contacts=0), 'max_contacts'),
    (lambda s: s.pop('tracked_shape'), 'no tracked_shape'),
    (lambda s: s.update(contacts=[{'arc_length': 0.03, 'position': [0.03, 0, 0]}]),
     'not supported yet'),
    (lambda s: s.update(contacts=[{'arc_length_prior': [0.03, 0.0]}]), 'both be positive'),
    (lambda s: s.update(contacts=[{'arc_length': 0.03, 'arc_length_prior': [0.03, 0.01]}]),
     'either'),
    (lambda s: s.update(contacts=[{'arc_length': 0.002}]), 'outside'),
])
def test_a_malformed_search_is_refused_in_one_line(tmp_path, scenario, capsys, change, message):
    s = json.loads(json.dumps(scenario))
    s.pop('_force')
    change(s)
    code, _ = run(tmp_path, s, 'bad')
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err
