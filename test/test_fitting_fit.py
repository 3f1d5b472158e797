"""
`PRB` parameter fitting (the paper's Sec. 3).

Analytic parameter derivatives against finite differences, exact recovery of known parameters,
improvement on Table 1 against the rod, more links reduce the error, Σγ = 1 in the non-symmetric
model, and the multi-load validation.
"""
import numpy as np
import pytest

from prb_estimator.core.fitting import fit, tip_errors
from prb_estimator.core.fitting.models import General, Symmetric4, SymmetricN, uniform_params
from prb_estimator.core.model.chain import Chain
from prb_estimator.core.model.loads import Fixture, Loads, MagneticTip
from prb_estimator.core.model.solvers import SolverOptions, solve
from prb_estimator.core.model.params import PAPER_FEA_ROD, TABLE1, PRBParams
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity
from prb_estimator.core.rod import PAPER_ROD, Rod
from prb_estimator.core.rod import solve as rod_solve
from prb_estimator.core.rod.datasets import fig4_scenarios, random_loads

TIGHT = SolverOptions(tol=1e-13, max_iter=50)


def prb_tips(params, loads):
    chain = Chain(params, [PAPER_FEA_ROD.length], PAPER_FEA_ROD.EI)
    sol = solve(chain, Loads(forces=loads[:, None, :3], moments=loads[:, None, 3:]), options=TIGHT)
    assert sol.converged.all()
    return sol.kin.tip


@pytest.fixture(scope='module')
def rod_data():
    """Rod tip positions for two independent random load sets in the paper's ranges."""
    loads = random_loads(500, seed=3)
    r = rod_solve(PAPER_ROD, loads[:, :3], loads[:, 3:], steps=32, store_shape=False)
    assert r.converged.all()
    return loads[:250], r.tip_position[:250], loads[250:], r.tip_position[250:]


# -- parametrisations ------------------------------------------------------------------------


@pytest.mark.parametrize(
    'model', [Symmetric4(), General(4), General(5), SymmetricN(3), SymmetricN(6), SymmetricN(7)]
)
def test_model_jacobian_and_gamma_sum(model):
    rng = np.random.default_rng(0)
    lo, hi = model.bounds()
    p = lo + (hi - lo) * rng.uniform(0.1, 0.3, lo.size)
    q, D = model.q_and_jacobian(p)
    n = model.n_links
    assert abs(q[:n].sum() - 1) < 1e-12 and np.all(q[:n] > 0)
    h = 1e-6
    fd = np.stack(
        [
            (model.q_and_jacobian(p + h * e)[0] - model.q_and_jacobian(p - h * e)[0]) / (2 * h)
            for e in np.eye(p.size)
        ],
        axis=1,
    )
    np.testing.assert_allclose(D, fd, atol=1e-8)
    prm = model.params(p)
    np.testing.assert_allclose(model.from_params(prm), p, rtol=1e-10)


def test_symmetric_n4_is_the_paper_model():
    prm = SymmetricN(4).params(SymmetricN(4).from_params(TABLE1))
    for a, b in (
        (prm.gamma, TABLE1.gamma),
        (prm.k_eta, TABLE1.k_eta),
        (prm.k_theta, TABLE1.k_theta),
    ):
        np.testing.assert_allclose(a, b, rtol=1e-12)


# -- implicit-function derivatives -------------------------------------------------------------

@pytest.mark.parametrize('setup', ['tip', 'fixtures_magnet'])
def test_parameter_sensitivity_matches_finite_differences(setup):
    """
    Check the parameter sensitivities against central differences.

    d(tip)/dp and d(joints)/dp from the implicit function theorem against central differences
    of converged solves, for tip loads and for three segments with fixtures and a magnetic tip.
    """
    rng = np.random.default_rng(1)
    model = General(4)
    p0 = model.from_params(PRBParams((0.15, 0.3, 0.35, 0.2), (2.5, 4.8, 2.2), (2.4, 5.0, 2.6)))
    if setup == 'tip':
        segs = [0.05]
        loads = Loads(
            forces=rng.uniform(-4e-3, 4e-3, (3, 1, 3)),
            moments=rng.uniform(-2.5e-4, 2.5e-4, (3, 1, 3)),
        )
    else:
        segs = [0.04, 0.04, 0.03]
        loads = Loads(
            forces=np.array([[0, 0, 0], [0, 0, 0], [0, 1e-3, -1e-3]]),
            moments=np.zeros((3, 3)),
            magnet=MagneticTip(
                np.array([0, 0.01, 0.005]), np.diag([0.05, -0.1, 0.05]), 0.0176, 3e-4
            ),
            fixtures=[
                Fixture(0, np.array([0.0399, 0.002, 0.001])),
                Fixture(1, np.array([0.0795, 0.004, -0.001])),
            ],
        )

    def run(p, x0=None):
        ch = Chain(model.params(p), segs, PAPER_FEA_ROD.EI)
        s = solve(ch, loads, x0=x0, batch=loads.batch_size(), options=TIGHT)
        assert s.converged.all()
        return ch, s

    ch, s = run(p0)
    sens = EquilibriumSensitivity(ch, loads, s.x).wrt_parameters(points=True)
    _, D = model.q_and_jacobian(p0)
    dtip, dpts = sens.dtip_dq @ D, sens.dpts_dq @ D
    h = 1e-6
    for i in range(p0.size):
        e = np.zeros_like(p0)
        e[i] = h
        _, sp = run(p0 + e, s.x)
        _, sm = run(p0 - e, s.x)
        np.testing.assert_allclose(dtip[..., i], (sp.kin.tip - sm.kin.tip) / (2 * h), atol=2e-9)
        np.testing.assert_allclose(
            dpts[..., i], (sp.kin.joints - sm.kin.joints) / (2 * h), atol=2e-9
        )
        if setup != 'tip':   # reactions too (dx/dq includes λ)
            dlam = (sens.dx_dq @ D)[:, ch.n_dof:, i]
            np.testing.assert_allclose(
                dlam, (sp.lambdas - sm.lambdas) / (2 * h), rtol=1e-5, atol=1e-9
            )


# -- exact recovery ------------------------------------------------------------------------------

def test_recovers_known_symmetric_parameters():
    loads = random_loads(60, seed=5)
    truth = PRBParams.symmetric(0.21, 2.2, 4.1, 2.6, 5.4)
    res = fit(
        loads, prb_tips(truth, loads), PAPER_FEA_ROD, 'symmetric', start=TABLE1, progress=False
    )
    np.testing.assert_allclose(res.p, truth.symmetric_vector(), rtol=1e-6)
    assert res.stats['max'] < 1e-9            # metres: the data are reproduced exactly
    assert res.start_stats['mean'] > 1e-4     # and Table 1 did not


def test_recovers_known_non_symmetric_parameters_and_keeps_gamma_sum():
    loads = random_loads(80, seed=6)
    truth = PRBParams((0.12, 0.3, 0.38, 0.2), (2.1, 4.5, 3.0), (2.8, 5.2, 2.4))
    res = fit(
        loads, prb_tips(truth, loads), PAPER_FEA_ROD, 'general', start=TABLE1, progress=False
    )
    assert sum(res.params.gamma) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(res.params.gamma, truth.gamma, rtol=1e-5)
    np.testing.assert_allclose(
        res.params.k_eta + res.params.k_theta, truth.k_eta + truth.k_theta, rtol=1e-5
    )
    assert res.stats['max'] < 1e-8


# -- fits to the rod -----------------------------------------------------------------------------

def test_fit_to_rod_data_beats_table1_on_held_out_cases(rod_data):
    L_train, Y_train, L_test, Y_test = rod_data
    res = fit(L_train, Y_train, PAPER_FEA_ROD, 'symmetric', progress=False)
    assert 0.01 < res.params.gamma[0] < 0.49
    e_fit, c1 = tip_errors(res.params, PAPER_FEA_ROD, L_test, Y_test)
    e_t1, c2 = tip_errors(TABLE1, PAPER_FEA_ROD, L_test, Y_test)
    assert c1.all() and c2.all()
    assert e_fit.mean() < 0.95 * e_t1.mean()
    # the general model started at the symmetric optimum can only improve on the training set
    gen = fit(L_train, Y_train, PAPER_FEA_ROD, 'general', start=res.params, progress=False)
    assert sum(gen.params.gamma) == pytest.approx(1.0, abs=1e-14) and min(gen.params.gamma) > 0
    assert gen.stats['mean'] <= res.stats['mean'] * (1 + 1e-9)


def test_more_links_reduce_the_error(rod_data):
    L_train, Y_train, _, _ = rod_data
    means = []
    for n in (2, 3, 4, 5):
        res = fit(L_train[:150], Y_train[:150], PAPER_FEA_ROD, 'links', n_links=n, progress=False,
                  max_evaluations=120)
        assert res.params.n_links == n and res.converged_cases == 150
        g = np.asarray(res.params.gamma)
        np.testing.assert_allclose(g, g[::-1], rtol=1e-12)          # symmetric about the middle
        means.append(res.stats['mean'])
    assert all(b < a for a, b in zip(means, means[1:])), means


def test_uniform_start_is_a_beam_discretisation():
    """
    Check the start of n-link fits.

    Small-deflection tip deflection of a cantilever under a tip force approaches F L³/(3EI) as n
    grows.
    """
    F = 1e-4
    exact = F * PAPER_FEA_ROD.length ** 3 / (3 * PAPER_FEA_ROD.EI)
    errs = []
    for n in (3, 6, 12):
        tip = prb_tips(uniform_params(n), np.array([[0, 0, F, 0, 0, 0]]))[0]
        assert tip[2] > 0                         # a +z force bends the tip towards +z
        errs.append(abs(tip[2] - exact) / exact)
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.01


# -- multi-load validation -----------------------------------------------------------------------

def test_multi_load_validation_recovers_the_point_loads():
    from prb_estimator.core.fitting.validation import multi_load_validation
    rod = Rod(0.110, PAPER_ROD.youngs_modulus, PAPER_ROD.second_moment)
    cases = multi_load_validation(TABLE1, rod, fig4_scenarios())
    for c in cases:
        assert c.converged
        assert c.shape_error_mean < 1e-3                 # < 1 mm mean along 110 mm
        # the fixture's force on the manipulator is the rod's applied point load (sign and size)
        cos = np.sum(c.reactions * c.applied_forces, axis=1) / (
            np.linalg.norm(c.reactions, axis=1) * np.linalg.norm(c.applied_forces, axis=1))
        assert np.all(cos > 0.97)
        assert np.all(c.reaction_error_percent < 25)
        assert np.allclose(c.reactions[:, 0], 0)          # fixtures hold y and z only
