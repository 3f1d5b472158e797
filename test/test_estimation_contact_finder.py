"""
ContactFinder: the search of each tracked shape, its tracks in output slots, the held equilibrium.

Frames of the estimator's own PRB model under known contacts (test_estimation_contact_search's
truth_frame), so what the finder reports is checked against an exact answer: slots keep a
contact's identity, empty when it is released; the held equilibrium under the tracked forces is
an equilibrium of those loads and follows the field between shapes; the session refuses
max_contacts in a mode that does not search.
"""
import numpy as np
import pytest

from prb_estimator.core.estimation.contact_finder import ContactFinder
from prb_estimator.core.estimation.fused import Measurements
from prb_estimator.core.estimation.settings import settings_from_values
from prb_estimator.core.evaluation.rod_frames import nominal_config
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.parameters.estimator_node import SCHEMA
from test_estimation_contact_search import FIELD, GRADIENT, SIGMA, truth_frame

DT = 1.0 / 15.0


@pytest.fixture(scope='module')
def frames():
    """Return tracked shapes (noisy) of one contact, of two, and of none."""
    probe = ContactFinder(nominal_config(()), 2).search
    rng = np.random.default_rng(11)
    one = truth_frame(probe, np.array([0.055]), np.array([[0.02, -0.012]]))[0]
    two = truth_frame(probe, np.array([0.03, 0.062]), np.array([[0.015, 0.01], [0.02, -0.012]]))
    none = truth_frame(probe, np.zeros(0), np.zeros((0, 2)), iterations=1)[0]
    return {'one': one, 'two': two[0], 'none': none, 'rng': rng}


def meas(points, rng, field=FIELD):
    return Measurements(field, GRADIENT, tracked_shape=points + rng.normal(0, SIGMA, points.shape),
                        shape_sigma=SIGMA)


def test_slots_keep_identity_and_empty_on_release(frames):
    f = ContactFinder(nominal_config(()), 2)
    rng = frames['rng']
    seq = ['none'] * 2 + ['one'] * 6 + ['none'] * 4
    slots, news = [], []
    for k, name in enumerate(seq):
        u = f.update(meas(frames[name], rng), k * DT)
        slots.append([(s.track_id, round(s.arc_length, 3)) for s in u.slots])
        news.append([s.new for s in u.slots])
    ids = [s[0][0] for s in slots]
    # onset on the second frame of the contact (confirm_frames 2), flagged new once
    assert ids[:3] == [0, 0, 0] and ids[3] > 0 and len(set(ids[3:8])) == 1
    assert news[3][0] and not any(n[0] for n in news[4:])
    assert all(s[1][0] == 0 for s in slots)                  # one contact: slot 2 stays empty
    assert all(abs(s[0][1] - 0.055) < 3e-3 for s in slots[3:8])
    # released after two shapes without it (release_frames 2): the slot is empty again
    assert ids[8] == ids[3] and ids[9] == 0 and ids[10:] == [0, 0]


def test_the_held_equilibrium_is_one_of_the_tracked_loads_and_follows_the_field(frames):
    f = ContactFinder(nominal_config(()), 2)
    rng = frames['rng']
    for k in range(3):
        u = f.update(meas(frames['one'], rng), k * DT)
    est = f.hold(FIELD, GRADIENT, u)
    assert est.converged and est.update is u and len(est.slots) == 2
    s, F = f.held_loads()
    assert len(s) == 1 and np.allclose(F[0], u.slots[0].force)
    # the held Θ solves the equilibrium of those loads (Eqs. 14–15)
    search = f.search
    loads = Loads(magnet=search.config.magnet(FIELD, GRADIENT),
                  point_forces=search.split_forces(s, F))
    eq = Equilibrium(search.chain, loads)
    r = eq.evaluate((est.theta / eq.col_scale)[None])[0]
    assert np.max(np.abs(r)) < 1e-6
    # a field between two shapes: the same loads, the tip moves with the field
    later = f.hold(FIELD * 1.3, GRADIENT)
    assert later.converged and later.update is None
    assert np.linalg.norm(later.tip_position - est.tip_position) > 1e-4
    np.testing.assert_allclose(later.slots[0].force, est.slots[0].force)
    # the slot's point and band lie on the held chain around its arc length
    sl = est.slots[0]
    assert len(sl.band) == ContactFinder.BAND_POINTS
    assert np.min(np.linalg.norm(sl.band - sl.point, axis=1)) < 2.5 * sl.arc_length_sigma


def test_a_time_going_back_starts_the_tracks_again(frames):
    f = ContactFinder(nominal_config(()), 2)
    rng = frames['rng']
    for k in range(3):
        f.update(meas(frames['one'], rng), 10.0 + k * DT)
    assert f.slots[0].track_id == 1
    u = f.update(meas(frames['one'], rng), 0.0)               # a replay started again
    assert u.frame.frame == 0 and all(s.empty for s in u.slots)


def test_known_contacts_are_held_beside_the_found_ones(frames):
    f = ContactFinder(nominal_config(()), 1, known=[0.03])
    rng = frames['rng']
    for k in range(3):
        u = f.update(meas(frames['two'], rng), k * DT)
    assert len(u.search.known) == 1 and abs(u.search.known[0].arc_length - 0.03) < 1e-6
    assert u.slots[0].track_id > 0 and abs(u.slots[0].arc_length - 0.062) < 3e-3
    est = f.hold(FIELD, GRADIENT, u)
    assert est.contact_forces.shape == (1, 3) and est.contact_positions.shape == (1, 3)
    np.testing.assert_allclose(est.contact_forces[0], u.search.known[0].force)


@pytest.mark.parametrize('change, message', [
    ({'mode': 'fused'}, "needs mode 'tracked_shape'"),
    ({'mode': 'constraints'}, "needs mode 'tracked_shape'"),
    ({'contact_search.false_alarm': 0.0}, 'false_alarm'),
])
def test_the_session_refuses_max_contacts_it_cannot_run(change, message):
    values = {**SCHEMA.defaults(), 'mode': 'tracked_shape', 'max_contacts': 2,
              'contact_arc_lengths': [], **change}
    with pytest.raises(ValueError, match=message):
        settings_from_values(values)
    ok = settings_from_values({**SCHEMA.defaults(), 'mode': 'tracked_shape', 'max_contacts': 2,
                               'contact_arc_lengths': []})
    assert ok.mode == 'contact_search'


def test_a_tracked_shape_is_searched_with_the_field_of_its_stamp():
    """
    A shape that reaches the mode after newer fields is searched with the field of its moment.

    The mode keeps the fields by stamp: the shape of field A (stamped 1.0 s), estimated with a
    field B five times as strong stamped 1.05 s (the camera's latency), fits with its contact
    found; the same shape without a stamp, or stamped before every field kept (a camera clock
    behind), is searched with B and fails its goodness of fit.
    """
    from prb_estimator.core.estimation.modes import ContactSearchMode, Inputs
    mode = ContactSearchMode(settings_from_values(
        {**SCHEMA.defaults(), 'mode': 'tracked_shape', 'max_contacts': 2,
         'contact_arc_lengths': [], 'shape_point_spacing': 0.0, 'shape_offset_sigma': 0.0}))
    probe = mode.finder.search
    rng = np.random.default_rng(5)
    shape = truth_frame(probe, np.array([0.055]), np.array([[0.02, -0.012]]), rng=rng)[0]
    field_b = 5.0 * FIELD
    ns = 1_000_000_000

    def search(tracked_stamp):
        m = ContactSearchMode(mode.settings)
        m.estimate(Inputs(GRADIENT, None, None, 0.0, None, ns), FIELD, GRADIENT)
        est = m.estimate(Inputs(GRADIENT, None, shape, 0.0, tracked_stamp, ns + ns // 20),
                         field_b, GRADIENT)
        return est.update.search

    paired = search(ns)
    assert paired.fits and paired.count == 1
    assert abs(paired.contacts[0].arc_length - 0.055) < 5e-3        # (2.4 mm in this draw)
    assert not search(None).fits
    assert not search(ns // 2).fits


def test_a_misfit_shapes_contacts_enter_the_tracks_with_the_reduced_chi2():
    """
    A shape that fails its χ² test gives detections with covariances scaled by χ²/(n_e − n_p).

    The shape's noise four times its stated sigma: the search misfits, and its contact's sigmas
    scaled by the reduced χ² come near those the search states when told the true noise
    (measured: arc 4.7 against 5.4 mm, force components 1 % to 14 % below).
    """
    from prb_estimator.core.estimation.fused import Measurements as M
    probe = ContactFinder(nominal_config(()), 2).search
    shape = truth_frame(probe, np.array([0.055]), np.array([[0.02, -0.012]]))[0]
    points = shape + np.random.default_rng(1).normal(0, 4 * SIGMA, shape.shape)
    f = ContactFinder(nominal_config(()), 2)
    res = f.update(M(FIELD, GRADIENT, tracked_shape=points, shape_sigma=SIGMA), 0.0).search
    assert not res.fits and res.count == 1
    k = res.misfit_scale
    assert k == pytest.approx(res.chi2 / res.dof) and k > 5
    (track,) = f.tracker.tracks                     # tentative: its state is the detection
    c = res.contacts[0]
    assert track.arc_length_sigma == pytest.approx(c.arc_length_sigma * np.sqrt(k))
    np.testing.assert_allclose(track.force_covariance, c.force_covariance * k)
    (honest,) = probe.estimate(M(FIELD, GRADIENT, tracked_shape=points,
                                 shape_sigma=4 * SIGMA)).contacts
    assert track.arc_length_sigma == pytest.approx(honest.arc_length_sigma, rel=0.3)
    np.testing.assert_allclose(np.sqrt(np.diag(track.force_covariance)),
                               np.sqrt(np.diag(honest.force_covariance)), rtol=0.3)
    fitting = f.update(meas(shape, np.random.default_rng(2)), DT).search
    assert fitting.fits and fitting.misfit_scale == 1.0


def test_the_load_change_is_the_relative_change_of_field_and_gradient():
    f = ContactFinder(nominal_config(()), 2)
    L = f.search.config.rod.length
    B, G = np.array([0.0, 0.006, 0.008]), 0.2 * np.eye(3) - np.diag([0.0, 0.0, 0.6])
    m = Measurements(B, G, tracked_shape=np.zeros((5, 3)), shape_sigma=SIGMA)
    assert f.load_change(m) == 0.0                      # the first shape: nothing to compare
    assert f.load_change(m) == 0.0                      # the same field again
    twice = Measurements(2 * B, 2 * G, tracked_shape=np.zeros((5, 3)), shape_sigma=SIGMA)
    size = np.linalg.norm(B) + L * np.linalg.norm(G)
    # doubled: |ΔB| + L |ΔG| is the old load's size, the new one twice it
    assert f.load_change(twice) == pytest.approx(size / (2 * size))
    f.reset()
    assert f.load_change(m) == 0.0                      # a new session starts afresh
