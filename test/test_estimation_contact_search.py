"""Contacts anywhere: the equilibrium's new columns, the fit, the count and the detection limit."""
import sys
from pathlib import Path

import numpy as np
import pytest

from prb_estimator.core.estimation.contact_search import ContactSearchEstimator, TrackedCurve
from prb_estimator.core.estimation.fused import Measurements
from prb_estimator.core.evaluation.rod_frames import nominal_config
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.solvers import SolverOptions

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

FIELD = np.array([0.5e-3, 5e-3, 3e-3])
GRADIENT = np.array([[0.0, 0.02, 0.0], [0.02, -0.01, 0.01], [0.0, 0.01, 0.01]])
SIGMA = 1e-4


@pytest.fixture(scope='module')
def est():
    return ContactSearchEstimator(nominal_config(()), max_contacts=2,
                                  options=SolverOptions(tol=1e-13))


def bent_shape(n=41, L=0.082):
    """Return a smooth bent curve (n, 3) from the origin (a plausible tracked shape)."""
    x = np.linspace(0.0, 1.0, n)
    return np.stack([L * x * (1 - 0.02 * x), 0.012 * x ** 2, -0.006 * x ** 3], axis=1)


def truth_frame(est, arcs, forces_lateral, n=41, rng=None, iterations=20):
    """
    Return (tracked points, their arc lengths, Θ) of the estimator's own PRB under contacts.

    Each contact force is N(s) λ with N of the tracked curve the estimator fits (a fixed point:
    the shape, then its normal planes, then the shape again), so the truth is in the model.
    """
    s_p = np.linspace(0.0, est.arc[-1], n)
    pts = bent_shape(n)
    meas = None
    for _ in range(iterations):
        meas = Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA)
        fr = est.frame(meas, s_p)
        fit = est.evaluate(fr, forces_lateral, arcs, np.zeros(fr.n_reg), jacobian=False)
        pts = fit.pts
    if rng is not None:
        pts = pts + rng.normal(0.0, SIGMA, pts.shape)
    return pts, s_p, fit.theta


def residual(est, fr, theta, lam, s):
    """Return the unscaled equilibrium rows g(Θ, λ, s) (contacts as split point forces)."""
    _, N, _ = fr.curve.frame(s)
    eq = Equilibrium(est.chain, est.loads(fr, s, np.einsum('kij,kj->ki', N, lam)))
    r, J, kin, _, _ = eq.evaluate((theta / eq.col_scale)[None])
    return r[0] / eq.row_scale, J[0] / eq.row_scale[:, None] / eq.col_scale[None, :], kin


def test_contact_columns_match_finite_differences_across_a_joint(est):
    fr = est.frame(Measurements(FIELD, GRADIENT, tracked_shape=bent_shape(), shape_sigma=SIGMA))
    rng = np.random.default_rng(1)
    theta = rng.normal(0.0, 0.05, est.chain.n_dof)
    joint = est.arc[6]
    lam = np.array([[0.012, -0.02], [0.004, 0.009], [-0.01, 0.006]])
    for s in (np.array([joint - 2e-4, 0.045, 0.066]), np.array([joint + 2e-4, 0.045, 0.066])):
        g, G, kin = residual(est, fr, theta, lam, s)
        _, N, dN = fr.curve.frame(s)
        d_lam, d_s = est.contact_columns(kin, s, lam, N, dN)
        h = 1e-7
        for k in range(3):
            ds = np.zeros(3)
            ds[k] = h
            fd = (residual(est, fr, theta, lam, s + ds)[0]
                  - residual(est, fr, theta, lam, s - ds)[0]) / (2 * h)
            np.testing.assert_allclose(d_s[:, k], fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
            for j in range(2):
                dl = np.zeros((3, 2))
                dl[k, j] = 1e-5
                fd = (residual(est, fr, theta, lam + dl, s)[0]
                      - residual(est, fr, theta, lam - dl, s)[0]) / 2e-5
                np.testing.assert_allclose(d_lam[:, 2 * k + j], fd, rtol=1e-6,
                                           atol=1e-9 * np.abs(fd).max())
        # ∂g/∂Θ with the contacts on their links (the Equilibrium's, loads moving with the links)
        for i in range(0, est.chain.n_dof, 5):
            dt = np.zeros(est.chain.n_dof)
            dt[i] = 1e-6
            fd = (residual(est, fr, theta + dt, lam, s)[0]
                  - residual(est, fr, theta - dt, lam, s)[0]) / 2e-6
            np.testing.assert_allclose(G[:, i], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    # τ is continuous as the contact crosses the joint; ∂τ/∂s jumps with the tangent
    s0, s1 = np.array([joint - 1e-9, 0.045, 0.066]), np.array([joint + 1e-9, 0.045, 0.066])
    g0, _, kin = residual(est, fr, theta, lam, s0)
    g1 = residual(est, fr, theta, lam, s1)[0]
    _, N, dN = fr.curve.frame(s0)
    slope = np.abs(est.contact_columns(kin, s0, lam, N, dN)[1]).max()
    assert np.abs(g1 - g0).max() < 2 * 2e-9 * slope


def test_reduced_jacobian_matches_finite_differences(est):
    meas = Measurements(FIELD, GRADIENT, tracked_shape=bent_shape(), shape_sigma=SIGMA,
                        shape_offset_sigma=5e-4, shape_rotation_sigma=0.01)
    fr = est.frame(meas)
    lam = np.array([[0.01, -0.02], [0.015, 0.005]])
    s = np.array([est.arc[4] + 1e-4, 0.0599])
    reg = np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.05, 0.4])
    fit = est.evaluate(fr, lam, s, reg)
    p = fit.p

    def e(q):
        return est.evaluate(fr, q[:4].reshape(2, 2), q[4:6], q[6:], fit.theta,
                            jacobian=False).e
    steps = np.array([1e-5] * 4 + [1e-6] * 2 + [1e-4] * 7)
    fd = np.stack([(e(p + np.eye(len(p))[i] * h) - e(p - np.eye(len(p))[i] * h)) / (2 * h)
                   for i, h in enumerate(steps)], axis=1)
    scale = np.abs(fd).max(axis=0)
    assert np.all(np.abs(fit.J - fd).max(axis=0) <= 1e-6 * scale)


def test_normal_planes_and_their_derivative():
    curve = TrackedCurve.fit(bent_shape(), 8)
    s = np.array([0.01, 0.033, 0.07])
    t, N, dN = curve.frame(s)
    eye = np.broadcast_to(np.eye(2), (3, 2, 2))
    np.testing.assert_allclose(np.einsum('kij,kil->kjl', N, N), eye, atol=1e-12)
    assert np.abs(np.einsum('ki,kij->kj', t, N)).max() < 1e-12
    h = 1e-6
    fd = (curve.frame(s + h)[1] - curve.frame(s - h)[1]) / (2 * h)
    np.testing.assert_allclose(dN, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    # the curve's arc length of a straight line is its length
    line = np.stack([np.linspace(0, 0.08, 30), np.zeros(30), np.zeros(30)], axis=1)
    np.testing.assert_allclose(TrackedCurve.fit(line).point_arcs, line[:, 0], atol=1e-9)


def test_prb_truth_recovered_noise_free():
    # (no force prior to speak of: the MAP is then the truth)
    est = ContactSearchEstimator(nominal_config(()), max_contacts=2, force_prior_sigma=1e3,
                                 options=SolverOptions(tol=1e-13))
    s_true = np.array([0.5 * (est.arc[7] + est.arc[8])])          # between two joints
    lam_true = np.array([[0.018, -0.011]])
    pts, s_p, _ = truth_frame(est, s_true, lam_true)
    res = est.estimate(Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA), s_p)
    assert res.converged and res.count == 1
    c = res.contacts[0]
    assert abs(c.arc_length - s_true[0]) < 1e-8
    np.testing.assert_allclose(c.lateral, lam_true[0], atol=1e-8)
    assert abs(c.force @ c.normal[:, 0] - lam_true[0, 0]) < 1e-8
    assert c.evidence > 1e4 and res.chi2 < 1e-9
    assert c.arc_length_sigma > 0 and np.all(np.linalg.eigvalsh(c.force_covariance) > -1e-18)


def test_zero_contacts_found_on_a_shape_without_contact(est):
    rng = np.random.default_rng(5)
    pts, _, _ = truth_frame(est, np.zeros(0), np.zeros((0, 2)), rng=rng, iterations=1)
    res = est.estimate(Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA))
    assert res.count == 0 and res.contacts == []
    assert res.criterion[1]['delta_chi2'] < res.threshold
    limit = res.detection_limit
    assert np.all(np.isfinite(limit.forces)) and np.all(limit.forces > 0)
    # forces near the clamp are the hardest to see
    assert limit(0.01) > 3 * limit(0.06)


def test_the_fit_is_tested_against_the_shape_noise():
    # χ² of 3n residuals less the unknowns (3 a contact, the arc shift of the tracked points)
    from scipy.stats import chi2
    rng = np.random.default_rng(8)
    est2 = ContactSearchEstimator(nominal_config(()), max_contacts=2)
    s_true, lam_true = np.array([0.045]), np.array([[0.02, 0.01]])
    pts, _, _ = truth_frame(est2, s_true, lam_true, rng=rng)
    meas = Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA)
    res = est2.estimate(meas)
    dof = 3 * len(pts) - 3 * res.count - 1
    assert res.count == 1 and res.chi2_limit == pytest.approx(chi2.ppf(1 - 1e-4, dof))
    # the noise is the stated sigma: χ² about its degrees of freedom (0.58–0.82 of them
    # measured over three noise seeds)
    assert res.fits and 0.4 * dof < res.chi2 < 1.4 * dof, (res.chi2, dof)
    # searched for no contact, the shape bent by a 22 mN contact is far from fitting (χ² 265–270
    # times the limit measured)
    none = ContactSearchEstimator(nominal_config(()), max_contacts=0).estimate(meas)
    assert none.count == 0 and not none.fits and none.chi2 > 100 * none.chi2_limit
    assert none.chi2_limit == pytest.approx(chi2.ppf(1 - 1e-4, 3 * len(pts) - 1))
    # a shape sigma ten times too small: its χ² a hundred times larger, no longer a fit
    tight = est2.estimate(Measurements(FIELD, GRADIENT, tracked_shape=pts,
                                       shape_sigma=SIGMA / 10))
    assert not tight.fits


def test_a_contact_below_the_detection_limit_is_not_found(est):
    rng = np.random.default_rng(6)
    s_true = np.array([0.009])
    lam_true = np.array([[2e-4, 1e-4]])
    pts, _, _ = truth_frame(est, s_true, lam_true, rng=rng)
    res = est.estimate(Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA))
    assert res.count == 0
    assert res.detection_limit(s_true[0]) > np.linalg.norm(lam_true)
    # the same force at the same place, 100 times stronger, is found
    pts, _, _ = truth_frame(est, s_true, 100 * lam_true, rng=rng)
    res = est.estimate(Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA))
    assert res.count == 1 and abs(res.contacts[0].arc_length - s_true[0]) < 0.004


def test_rod_frames():
    """Six frames of the bench (two each of 0, 1, 2 contacts), bounds about twice the measured."""
    import bench_contact_search as bench
    est = ContactSearchEstimator(nominal_config(()), max_contacts=2)
    records = []
    for k in range(6):
        frame = bench.draw_frame(0, k, 41)
        res = est.estimate(Measurements(frame['field'], frame['gradient'],
                                        tracked_shape=frame['tracked'], shape_sigma=SIGMA))
        records.append(bench.evaluate(frame, res))
    one = [x for r in records if r['n_true'] == 1 for x in r['matches']]
    assert all(r['right_count'] for r in records if r['n_true'] < 2)
    assert len(one) == 2
    # measured: 0.65 mm and 0.50 mN over the two single contacts, all inside 2σ; five of the six
    # frames with the right count (a second contact of the two-contact frames is often beyond
    # what the shape resolves beside the first: reported below its limit, or misplaced)
    assert np.mean([abs(x['arc_error']) for x in one]) < 1.3e-3
    assert np.mean([x['force_error'] for x in one]) < 1.0e-3
    assert all(x['arc_inside_2sigma'] and all(x['force_inside_2sigma']) for x in one)
    assert sum(r['right_count'] for r in records) >= 4


def test_a_load_held_at_the_distal_bound_is_said_not_reported():
    """
    Two contacts that a load at the tip end explains best: none reported, the held load said.

    The bench's held-out frame (seed 1, frame 5: 36 mN at 31.2 mm, 20 mN at 68.6 mm): every fit
    of one contact holds it at the distal bound, and two from there do not pass the count's test.
    No contact is reported and the shape misfits; the load held at the bound is said, with the
    fit it belongs to (measured: 13.6 mN beside one more, χ² 63 against the chosen 41 839).
    """
    import bench_contact_search as bench
    est = ContactSearchEstimator(nominal_config(()), max_contacts=2)
    frame = bench.draw_frame(1, 5, 41)
    res = est.estimate(Measurements(frame['field'], frame['gradient'],
                                    tracked_shape=frame['tracked'], shape_sigma=SIGMA))
    assert res.count == 0 and not res.fits
    held = res.distal_load
    assert held['arc_length'] == pytest.approx(est.bounds[1], abs=1e-6)
    assert 5e-3 < held['force'] < 40e-3 and 1 <= held['count'] <= 2
    assert held['chi2'] < res.chi2_limit < res.chi2              # it fits; what is reported not
    assert 'not reported' in res.distal_load_note
    # a frame whose contact is found says none
    frame = bench.draw_frame(0, 1, 41)
    found = est.estimate(Measurements(frame['field'], frame['gradient'],
                                      tracked_shape=frame['tracked'], shape_sigma=SIGMA))
    assert found.count == 1 and found.distal_load is None and found.distal_load_note == ''


def test_a_known_contact_and_one_found_beside_it():
    """A given contact (fixed, or with an arc-length prior) is fitted, not counted."""
    est = ContactSearchEstimator(nominal_config(()), max_contacts=1, force_prior_sigma=1e3,
                                 options=SolverOptions(tol=1e-13))
    s_true = np.array([0.025, 0.06])
    lam_true = np.array([[0.015, -0.01], [-0.012, 0.02]])
    pts, s_p, _ = truth_frame(est, s_true, lam_true)
    meas = Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA)
    res = est.estimate(meas, s_p, known=[s_true[0]])
    assert res.converged and res.count == 1 and len(res.known) == 1
    k, c = res.known[0], res.contacts[0]
    assert k.known and not c.known and np.isnan(k.evidence) and c.evidence > 1e3
    assert k.arc_length == pytest.approx(s_true[0], abs=1e-9) and k.arc_length_sigma < 1e-6
    np.testing.assert_allclose(k.lateral, lam_true[0], atol=1e-6)
    assert abs(c.arc_length - s_true[1]) < 1e-6
    np.testing.assert_allclose(c.lateral, lam_true[1], atol=1e-6)
    # a prior 3 mm off with sigma 5 mm: the posterior lies between it and the truth, with the
    # truth inside its 2σ (the found contact's force trades with the known one's place: the
    # noise-free shape moves it only 0.24 mm)
    res = est.estimate(meas, s_p, known=[(s_true[0] + 3e-3, 5e-3)])
    k = res.known[0]
    assert s_true[0] < k.arc_length < s_true[0] + 3e-3 - 1e-4
    assert 0 < k.arc_length_sigma < 5e-3 and abs(k.arc_length - s_true[0]) < 2 * k.arc_length_sigma
    # a tight prior in the wrong place holds it there: the fit is worse
    held = est.estimate(meas, s_p, known=[(s_true[0] + 3e-3, 1e-5)])
    assert abs(held.known[0].arc_length - s_true[0] - 3e-3) < 1e-4 and held.chi2 > 1e-3
    with pytest.raises(ValueError, match='outside'):
        est.estimate(meas, s_p, known=[0.001])
    with pytest.raises(ValueError, match='apart'):
        est.estimate(meas, s_p, known=[0.03, 0.032])


def test_a_warm_start_gives_the_cold_search_result(est):
    # noise free: with 0.1 mm noise these two contacts 32 mm apart trade places along a flat
    # valley of χ² (the single frame does not resolve them; a refinement started at the truth
    # ends 10 mm off)
    s_true = np.array([0.03, 0.062])
    lam_true = np.array([[0.02, -0.015], [-0.01, 0.03]])
    pts, s_p, _ = truth_frame(est, s_true, lam_true)
    meas = Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA)
    cold = est.estimate(meas, s_p)
    assert cold.count == 2
    np.testing.assert_allclose(cold.arc_lengths, s_true, atol=1e-4)
    # starts near the truth, or one of them missing: the same fit
    for starts in ([(0.031, [0.018, -0.013]), (0.06, [-0.01, 0.028])],
                   [(0.061, [-0.01, 0.028])]):
        warm = est.estimate(meas, s_p, starts=starts)
        assert warm.count == 2 and warm.criterion[1].get('warm_start')
        np.testing.assert_allclose(warm.arc_lengths, cold.arc_lengths, atol=2e-5)
        np.testing.assert_allclose(warm.forces, cold.forces, atol=2e-5)
        assert warm.chi2 == pytest.approx(cold.chi2, rel=1e-4, abs=1e-3)
    # a spurious start instead of one of them: two contacts whose shape is as good, within the
    # noise (measured χ² 2.1 where the truth's is 0; 123 residuals of sigma 0.1 mm)
    warm = est.estimate(meas, s_p, starts=[(0.031, [0.018, -0.013]), (0.045, [0.001, 0.0])])
    assert warm.count == 2 and warm.chi2 < 4.0
    # one start far from both: refined to one contact, the search adds the other
    warm = est.estimate(meas, s_p, starts=[(0.012, [0.0, 0.001])])
    assert warm.count == 2
    np.testing.assert_allclose(warm.arc_lengths, cold.arc_lengths, atol=2e-5)


def test_one_more_contact_is_the_joint_linear_fit_with_it(est):
    """
    one_more's mean shift, covariance and Bayes factor against the augmented least squares.

    One more contact's force columns A at s and its prior rows I/σ appended to the fit's J:
    the p block of the augmented (JᵀJ)⁻¹, the change of the Gauss–Newton step, and the
    Gaussian marginal likelihood ratio of the residuals e⊥ (J's complement) with and without it.
    """
    rng = np.random.default_rng(3)
    s_true, lam_true = np.array([0.05]), np.array([[0.015, -0.01]])
    pts, _, _ = truth_frame(est, s_true, lam_true, rng=rng)
    fr = est.frame(Measurements(FIELD, GRADIENT, tracked_shape=pts, shape_sigma=SIGMA))
    fit = est.evaluate(fr, lam_true, s_true, np.zeros(fr.n_reg))
    grid, sigma = np.array([0.02, 0.036]), 0.01
    for k in (1.0, 4.0):                        # the shape's noise as stated, and twice it
        dp, cov, log_bf = est.one_more(fr, fit, grid, sigma, noise_scale=k)
        A = est.new_contact_columns(fr, fit, grid) / np.sqrt(k)
        J, e = fit.J / np.sqrt(k), fit.e / np.sqrt(k)
        n = J.shape[1]
        S = np.linalg.inv(J.T @ J)
        step = -np.linalg.lstsq(J, e, rcond=None)[0]
        e_perp = e - J @ (S @ (J.T @ e))
        for g in range(len(grid)):
            Ag = A[:, 2 * g:2 * g + 2]
            Ja = np.block([[J, Ag], [np.zeros((2, n)), np.eye(2) / sigma]])
            Ca = np.linalg.inv(Ja.T @ Ja)[:n, :n]
            np.testing.assert_allclose(S + cov[g], Ca, rtol=1e-6, atol=1e-9 * np.abs(Ca).max())
            step_a = -np.linalg.lstsq(Ja, np.append(e, np.zeros(2)), rcond=None)[0][:n]
            np.testing.assert_allclose(dp[g], step_a - step, rtol=1e-5,
                                       atol=1e-8 * np.abs(step_a - step).max())
            Ap = Ag - J @ (S @ (J.T @ Ag))
            C = np.eye(len(e)) + sigma ** 2 * Ap @ Ap.T
            ref = (-0.5 * np.linalg.slogdet(C)[1] - 0.5 * e_perp @ np.linalg.solve(C, e_perp)
                   + 0.5 * e_perp @ e_perp)
            assert log_bf[g] == pytest.approx(ref, rel=1e-6, abs=1e-6)


def test_a_contact_the_count_misses_widens_the_one_found_beside_it():
    """
    A rod frame of the bench whose second contact is not found: the one found takes up its load.

    Frame 8 of seed 0: 12.8 mN at 46.9 mm and 10.5 mN at 62.6 mm; one contact is found, 4.8 mm
    proximal of the distal one (measured), towards the other. Without the unresolved contact's
    share its stated arc sigma is 1.7 mm and the truth is outside its 2σ; with it (σ_u 10 mN)
    3.3 mm, and inside. A search that may find one contact only has no room for another.
    """
    import bench_contact_search as bench
    frame = bench.draw_frame(0, 8, 41)
    meas = Measurements(frame['field'], frame['gradient'], tracked_shape=frame['tracked'],
                        shape_sigma=SIGMA)

    def search(sigma, max_contacts=2):
        res = ContactSearchEstimator(nominal_config(()), max_contacts=max_contacts,
                                     unresolved_force_sigma=sigma).estimate(meas)
        assert res.count == 1
        return res.contacts[0]

    bare, wide, one = search(0.0), search(0.01), search(0.01, max_contacts=1)
    truth = frame['arcs'][1]
    assert bare.arc_length == pytest.approx(wide.arc_length, abs=1e-12)
    assert 3e-3 < truth - bare.arc_length < 2 * 3e-3          # the truth 4.8 mm distal of it
    assert abs(bare.arc_length - truth) > 2 * bare.arc_length_sigma
    assert abs(wide.arc_length - truth) < 2 * wide.arc_length_sigma
    assert wide.arc_length_sigma > 1.5 * bare.arc_length_sigma
    # the unresolved share is a covariance: the widened one exceeds the bare one
    assert np.linalg.eigvalsh(wide.force_covariance - bare.force_covariance)[0] > -1e-15
    assert np.linalg.eigvalsh(wide.point_covariance - bare.point_covariance)[0] > -1e-15
    assert one.arc_length_sigma == pytest.approx(bare.arc_length_sigma, rel=1e-9)
    np.testing.assert_allclose(one.force_covariance, bare.force_covariance, rtol=1e-9)
    with pytest.raises(ValueError, match='unresolved_force_sigma'):
        ContactSearchEstimator(nominal_config(()), unresolved_force_sigma=-1.0)
