"""
The compiled estimate kernels (prb_estimator.core.kernels) against the pure path.

- the equilibrium residual, Jacobian, kinematics and loads against Equilibrium.evaluate, on the
  property tests' random chains (fixtures, a tilted dipole, tip loads, tilted bases), with a
  finite magnet (its centre and field points beyond the tip) and the tube's weight;
- the compiled Jacobian against central differences of the compiled residual;
- the warm solver's sequences of solves (positions-only) and the fused MAP estimates, their
  forces and covariances, compiled and pure from the same starts: within the solver's tolerance
  (forces within 1e-6 N; in practice 1e-12);
- the reference rod's compiled march (kernels.rod) against its numpy loop: the shooting residual,
  Jacobian and stored nodes of a batch with point loads and fixtures, and of the lab's truth
  (a finite tilted magnet, tube weight, compliant fixtures); a solve of each path;
- the switch: PRB_ESTIMATOR_KERNELS=pure selects the pure path, forced() overrides it.

Skipped (with the reason) where numba is not installed; the rest of the suite runs on either path.
"""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from prb_estimator.core import compiled
from prb_estimator.core.model.equilibrium import Equilibrium
from prb_estimator.core.model.loads import Loads, link_weights
from test_model_equilibrium_properties import cases
from test_rod_cosserat import _lab_loads, _paper_loads

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())

if not compiled.available():
    pytest.skip('numba is not installed: only the pure path runs here', allow_module_level=True)

from prb_estimator.core.kernels import equilibrium as ke  # noqa: E402


def _kernel_evaluate(eq: Equilibrium, z, jacobian=True):
    return ke.evaluate(np.ascontiguousarray(z), jacobian, *ke.chain_arrays(eq.chain),
                       *eq.kernel_loads(), eq.col_scale, eq.row_scale)


@st.composite
def finite_magnet_cases(draw):
    """Draw the property tests' cases, the magnet given a length (h, e), the tube a weight."""
    chain, loads, x = draw(cases())
    h = draw(st.sampled_from([0.0, 0.002]))
    e = draw(st.sampled_from([0.0, 0.001, 0.004]))
    mag = loads.magnet
    if mag is not None:
        mag = dataclasses.replace(mag, offset=h, field_offset=e)
    weight = link_weights(chain, draw(st.sampled_from([0.0, 0.01])), (0.0, 0.0, -9.81))
    return chain, dataclasses.replace(loads, magnet=mag, point_forces=weight), x


@settings(max_examples=60, deadline=None)
@given(finite_magnet_cases())
def test_kernel_evaluate_matches_the_numpy_evaluate(case):
    chain, loads, x = case
    eq = Equilibrium(chain, loads)
    z = x / eq.col_scale
    r, J, kin, F, M = eq.evaluate(z[None])
    rk, Jk, pts, frames, axes, origins, Fk, Mk = _kernel_evaluate(eq, z)
    np.testing.assert_allclose(rk, r[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Jk, J[0], rtol=1e-10, atol=1e-11 * max(1.0, np.abs(J).max()))
    np.testing.assert_allclose(pts, kin.joints[0], atol=1e-15)
    np.testing.assert_allclose(frames, kin.link_frames[0], atol=1e-14)
    np.testing.assert_allclose(axes, kin.axes[0], atol=1e-14)
    np.testing.assert_allclose(origins, kin.origins[0], atol=1e-15)
    np.testing.assert_allclose(Fk, F[0], atol=1e-15)
    np.testing.assert_allclose(Mk, M[0], atol=1e-16)


@settings(max_examples=30, deadline=None)
@given(finite_magnet_cases())
def test_kernel_jacobian_matches_central_differences(case):
    chain, loads, x = case
    eq = Equilibrium(chain, loads)
    z = x / eq.col_scale
    J = _kernel_evaluate(eq, z)[1]
    h = 1e-6
    fd = np.empty_like(J)
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = h
        fd[:, i] = (_kernel_evaluate(eq, z + dz, False)[0]
                    - _kernel_evaluate(eq, z - dz, False)[0]) / (2 * h)
    np.testing.assert_allclose(J, fd, atol=2e-6 * max(1.0, np.abs(J).max()))


def _scenario_session(mode: str, kernels: bool):
    from prb_estimator.cli import api
    from prb_estimator.core.estimation.session import EstimatorSession
    from prb_estimator.core.estimation.settings import settings_from_values
    from prb_estimator.core.parameters.estimator_node import SCHEMA
    values = dict(SCHEMA.defaults())
    values.update(api.scenario_node_values(SCENARIO))
    values.update(mode=mode, shape_offset_sigma=0.5e-3, field_sigma=0.03, stiffness_sigma=0.05)
    with compiled.forced(kernels):
        ses = EstimatorSession(settings_from_values(values))
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    ses.on_constraints(P, np.stack([np.eye(3)] * len(P)), 'prb_base', 0, 0.0)
    ses.on_gradient(np.array(SCENARIO['field_gradient']))
    return ses


def _field(k: int) -> np.ndarray:
    a = 2 * np.pi * k / 50.0
    return np.array([0.004 * np.sin(a), 0.012 + 0.003 * np.cos(a), -0.004 + 0.002 * np.sin(2 * a)])


@pytest.mark.parametrize('mode', ['constraints', 'fused'])
def test_sessions_agree_compiled_and_pure(mode):
    """The same fields (and, fused, tracked shapes) through both paths: the same estimates."""
    comp, pure = _scenario_session(mode, True), _scenario_session(mode, False)
    assert comp.mode.options is not None
    ref = pure.on_field(np.array(SCENARIO['field']), 'prb_base', 1, 0.0).estimate.shape_points
    comp.on_field(np.array(SCENARIO['field']), 'prb_base', 1, 0.0)
    rng = np.random.default_rng(3)
    worst_force, worst_cov = 0.0, 0.0
    for k in range(60):
        t = 0.01 * (k + 1)
        if mode == 'fused' and k % 3 == 0:
            shape = ref + rng.normal(0.0, 1e-4, ref.shape)
            for ses in (comp, pure):
                assert ses.on_tracked_shape(shape, 'prb_base', None, t) is None
        a, b = (ses.on_field(_field(k), 'prb_base', k + 2, t) for ses in (comp, pure))
        assert a.estimate is not None and b.estimate is not None, (a, b)
        ea, eb = a.estimate, b.estimate
        assert ea.converged and eb.converged
        worst_force = max(worst_force, np.abs(ea.contact_forces - eb.contact_forces).max())
        # two solutions within the solver's tolerance (1e-9 scaled residual) of each other
        np.testing.assert_allclose(ea.theta, eb.theta, atol=1e-6)
        np.testing.assert_allclose(ea.shape_points, eb.shape_points, atol=1e-7)
        np.testing.assert_allclose(ea.tip_force, eb.tip_force, atol=1e-7)
        np.testing.assert_allclose(ea.tip_moment, eb.tip_moment, atol=1e-9)
        if mode == 'fused':
            scale = np.abs(eb.force_covariance).max()
            worst_cov = max(worst_cov, np.abs(ea.force_covariance - eb.force_covariance).max()
                            / scale)
            np.testing.assert_allclose(ea.position_covariance, eb.position_covariance,
                                       rtol=1e-6, atol=1e-9 * np.abs(eb.position_covariance).max())
        for ses in (comp, pure):
            ses.prepare_next()
    assert worst_force <= 1e-6                     # N: within the solver's tolerance
    assert worst_cov <= 1e-6                       # relative to the covariance's size
    solver = comp.mode.estimator.solver
    assert solver.kernels and not pure.mode.estimator.solver.kernels
    if mode == 'fused':
        assert comp.mode.fused.kernels and not pure.mode.fused.kernels


def test_fused_calibration_covariance_agrees():
    """With a calibration's parameter covariance (its magnet columns), both paths agree."""
    from prb_estimator.core.estimation.fused import FusedEstimator
    from prb_estimator.core.estimation.modes import FusedMode
    comp, pure = _scenario_session('fused', True), _scenario_session('fused', False)
    shape = pure.on_field(np.array(SCENARIO['field']), 'prb_base', 1, 0.0).estimate.shape_points
    C = np.diag([0.03, 0.005, 1e-3, 1e-3, 1e-4]) ** 2
    C[0, 1] = C[1, 0] = 0.3 * np.sqrt(C[0, 0] * C[1, 1])
    out = []
    for ses, flag in ((comp, True), (pure, False)):
        mode: FusedMode = ses.mode
        meas = mode.measurements(np.array(SCENARIO['field']),
                                 np.reshape(SCENARIO['field_gradient'], (3, 3)),
                                 ses.constraints, shape)
        meas.parameter_covariance = C
        with compiled.forced(flag):
            fe = FusedEstimator(mode.config, mode.options)
        out.append(fe.estimate(meas, warm=False))
    a, b = out
    assert a.converged and b.converged
    np.testing.assert_allclose(a.contact_forces, b.contact_forces, atol=1e-9)
    np.testing.assert_allclose(a.force_covariance, b.force_covariance,
                               rtol=1e-6, atol=1e-9 * np.abs(b.force_covariance).max())


def test_warm_solver_jump_and_refresh_agree():
    """A field that jumps (the kept Jacobian's steps fail) takes the same path in both."""
    from prb_estimator.core.estimation.fixtures import FixtureForceEstimator
    from prb_estimator.cli import api
    est_pure, _ = api.scenario_estimator(SCENARIO)
    with compiled.forced(True):
        est_comp, _ = api.scenario_estimator(SCENARIO)
    assert isinstance(est_comp, FixtureForceEstimator) and est_comp.solver.kernels
    P = [np.array(c['position']) for c in SCENARIO['contacts']]
    G = np.reshape(SCENARIO['field_gradient'], (3, 3))
    for B in ([0.0, 0.012, -0.004], [0.0, 0.0125, -0.004], [0.01, -0.01, 0.004],
              [0.0, 0.012, -0.004]):
        a = est_comp.estimate(P, field=np.array(B), gradient=G)
        b = est_pure.estimate(P, field=np.array(B), gradient=G)
        assert a.converged and b.converged
        np.testing.assert_allclose(a.contact_forces, b.contact_forces, atol=1e-9)
    assert est_comp.solver.chord_solves == est_pure.solver.chord_solves
    assert est_comp.solver.full_solves == est_pure.solver.full_solves


def test_cold_solve_agrees():
    from prb_estimator.core.model.solvers import solve
    from prb_estimator.cli import api
    est, _ = api.scenario_estimator(SCENARIO)
    loads = est.loads([np.array(c['position']) for c in SCENARIO['contacts']],
                      field=np.array(SCENARIO['field']),
                      gradient=np.reshape(SCENARIO['field_gradient'], (3, 3)))
    a = solve(est.chain, loads, kernels=True)
    b = solve(est.chain, loads, kernels=False)
    assert a.converged[0] and b.converged[0]
    np.testing.assert_allclose(a.reactions, b.reactions, atol=1e-9)
    np.testing.assert_allclose(a.kin.joints, b.kin.joints, atol=1e-12)
    assert a.iterations == b.iterations


def test_unbatched_kernel_loads_refuse_a_batch():
    from prb_estimator.cli import api
    est, _ = api.scenario_estimator(SCENARIO)
    m = est.chain.n_seg
    loads = Loads(forces=np.zeros((2, m, 3)), moments=np.zeros((2, m, 3)))
    with pytest.raises(ValueError, match='one unbatched load case'):
        Equilibrium(est.chain, loads).kernel_loads()


def test_forced_overrides_the_environment():
    with compiled.forced(False):
        assert not compiled.active()
        assert compiled.describe() == 'pure (forced)'
    with compiled.forced(True):
        assert compiled.active()


def _kernel_signatures() -> dict:
    from prb_estimator.core import kernels
    out = {}
    for mod in vars(kernels).values():
        if getattr(mod, '__name__', '').startswith('prb_estimator.core.kernels.'):
            for name, fn in vars(mod).items():
                if hasattr(fn, 'signatures') and hasattr(fn, 'py_func'):
                    out[f'{mod.__name__}.{name}'] = len(fn.signatures)
    return out


def test_warm_up_compiles_every_signature_the_estimates_use():
    """After warm_up, estimating (both modes, a calibration covariance) compiles nothing more."""
    with compiled.forced(True):
        compiled.warm_up()
    before = _kernel_signatures()
    for name in ('equilibrium.evaluate', 'equilibrium.quasi_newton', 'fused.estimate',
                 'fused.residuals', 'fused.covariance', 'fused.load_columns', 'rod.shoot'):
        assert before[f'prb_estimator.core.kernels.{name}'] >= 1, name
    test_sessions_agree_compiled_and_pure('constraints')
    test_sessions_agree_compiled_and_pure('fused')
    test_fused_calibration_covariance_agrees()
    test_cold_solve_agrees()
    test_rod_solves_agree_compiled_and_pure()
    after = _kernel_signatures()
    assert {k: after[k] for k in before} == before


@pytest.mark.parametrize('exact_first', [False, True])
def test_null_space_step_and_covariance_equal_the_kkt_solve(exact_first):
    """
    The SQP's step and the covariance by elimination equal the whole KKT matrix's solution.

    On the scenario's fused problem at its cold start, with both fixtures measured with a sigma,
    and with the first held exactly (its reactions then basic unknowns), with a shape, the
    registration and the load columns.
    """
    from prb_estimator.core.estimation.fused import FusedEstimator
    from prb_estimator.core.kernels import fused as kf
    ses = _scenario_session('fused', False)
    mode = ses.mode
    shape = ses.on_field(np.array(SCENARIO['field']), 'prb_base', 1, 0.0).estimate.shape_points
    meas = mode.measurements(np.array(SCENARIO['field']),
                             np.reshape(SCENARIO['field_gradient'], (3, 3)), ses.constraints,
                             shape + 2e-4)
    meas.field_sigma, meas.stiffness_sigma = 0.03, 0.05
    if exact_first:
        meas.contacts = [dataclasses.replace(meas.contacts[0], sigma=0.0)] + meas.contacts[1:]
    with compiled.forced(True):
        fe = FusedEstimator(mode.config, mode.options)
    eq = fe._equilibrium(meas)
    targets = fe._targets(meas)
    z = fe._cold_start(eq, meas) + 1e-3
    problem = fe._kernel_problem(meas, targets)
    g, G, e, E, pts, frames, axes, origins, F, M = kf.residuals(z, True, *problem)
    n = fe.chain.n_dof
    kind = problem[18]
    basic, other = kf.basic_unknowns(n, len(z), kind)
    assert len(basic) == G.shape[0] == n + (2 if exact_first else 0)
    dz, nu, done = kf._kkt_step(g, G, e, E, basic, other)
    dz_full, nu_full = kf._kkt_full(g, G, e, E)
    assert done
    np.testing.assert_allclose(dz, dz_full, rtol=1e-9, atol=1e-12 * np.abs(dz_full).max())
    np.testing.assert_allclose(nu, nu_full, rtol=1e-8, atol=1e-10 * np.abs(nu_full).max())
    Ne = eq.n_unknowns
    x = z[:Ne] * eq.col_scale
    P = kf.load_columns(G.shape[0], x, axes, origins, pts, frames, eq.kernel_loads()[5],
                        np.array([0.0, 0.0, -9.81]), eq.row_scale, 0.03, np.zeros((5, 0)), 0.05)
    assert P.shape[1] == 3
    Sz, regular = kf._reduced_covariance(G, E, P, basic, other)
    assert regular
    Sz_full = kf._kkt_covariance(G, E, P)
    np.testing.assert_allclose(Sz, Sz_full, rtol=1e-7, atol=1e-10 * np.abs(Sz_full).max())


def test_null_space_step_refuses_a_singular_basic_block():
    """Hard rows whose basic block is singular: no step by elimination (the KKT solve instead)."""
    from prb_estimator.core.kernels import fused as kf
    G = np.zeros((2, 4))
    G[0, 2], G[1, 3] = 1.0, 1.0                    # the hard rows do not involve the basic ones
    E = np.eye(4)
    dz, nu, done = kf._kkt_step(np.ones(2), G, np.ones(4), E, np.array([0, 1]), np.array([2, 3]))
    assert not done
    Sz, regular = kf._reduced_covariance(G, E, np.zeros((2, 0)), np.array([0, 1]),
                                         np.array([2, 3]))
    assert not regular
    dz_full, _ = kf._kkt_full(np.ones(2), G, np.ones(4), E)
    np.testing.assert_allclose(dz_full, [-1.0, -1.0, -1.0, -1.0])   # min |1 + dz|², dz₂,₃ = −1


def _rod_batch():
    """Return a batch of 4 rod problems: a point load each, two fixtures (one tilted), a magnet."""
    from prb_estimator.core.rod import Fixture, PointLoad, Rod, TipMagnet
    from prb_estimator.core.rod.cosserat import _build
    rng = np.random.default_rng(3)
    B = 4
    rod = Rod(0.082, 3e8, 6.836e-13, linear_density=2e-3)
    return _build(rod, rng.normal(0, 1e-3, (B, 3)), None,
                  [PointLoad(0.03, rng.normal(0, 1e-2, (B, 3)), rng.normal(0, 1e-4, (B, 3)))],
                  [Fixture(0.05, rng.normal(0, 1e-3, (B, 3)) + [0.05, 0, 0], compliance=1e-3),
                   Fixture(0.02, [0.02, 0.0, 0.0], free_axis=[1, 0.2, 0])],
                  [0, 0.01, 0], TipMagnet(0.1, field=rng.normal(0, 1e-2, (B, 3)),
                                          gradient=np.zeros((3, 3)), offset=0.004,
                                          direction=[1, 0.05, 0]),
                  1e-3, (0, 0, -9.81), 32)[0]


@pytest.mark.parametrize('problem', [_rod_batch, _paper_loads, _lab_loads])
def test_rod_march_agrees_compiled_and_pure(problem):
    """The compiled march's residual, Jacobian and nodes equal the numpy loop's (round-off)."""
    with compiled.forced(True):
        prob = problem()
    assert prob.kernel is not None
    x = prob.straight_guess() + 0.3 * np.random.default_rng(1).standard_normal((prob.B, prob.nu))
    compiled_out = [prob.shoot(x), prob.shoot(x, tangent=False, store=True)]
    prob.kernel = None
    pure_out = [prob.shoot(x), prob.shoot(x, tangent=False, store=True)]
    for (rc, Jc, oc), (rp, Jp, op) in zip(compiled_out, pure_out):
        np.testing.assert_allclose(rc, rp, rtol=1e-12, atol=1e-13)
        if Jp is None:
            assert Jc is None
        else:
            np.testing.assert_allclose(Jc, Jp, rtol=1e-12, atol=1e-12 * np.abs(Jp).max())
        for key in ('Y_end', 'fix_r', 'F', 'M'):
            np.testing.assert_allclose(oc[key], op[key], rtol=1e-12, atol=1e-13)
    assert compiled_out[1][2]['nodes'].shape == pure_out[1][2]['nodes'].shape
    np.testing.assert_allclose(compiled_out[1][2]['nodes'], pure_out[1][2]['nodes'],
                               rtol=1e-12, atol=1e-13)


def test_rod_solves_agree_compiled_and_pure():
    """The simulated rig's rest solve and a loaded one, on each path: the same rod."""
    from prb_estimator.core.rod import Fixture, Rod, TipMagnet, solve
    rod = Rod(0.082, 3e8, 6.836e-13, linear_density=2e-3)
    kw = dict(fixtures=[Fixture(0.04, [0.04, 0.002, -0.001], compliance=1e-3)],
              magnet=TipMagnet(0.1, field=[0.0, 4e-3, 2e-3], gradient=np.zeros((3, 3)),
                               offset=0.004), tip_mass=1e-3, steps=24)
    sols = {}
    for mode in (True, False):
        with compiled.forced(mode):
            sols[mode] = (solve(rod, tip_mass=1e-3, steps=24), solve(rod, **kw))
    for a, b in zip(sols[True], sols[False]):
        assert a.converged.all() and b.converged.all()
        np.testing.assert_array_equal(a.iterations, b.iterations)
        np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.unknowns, b.unknowns, rtol=1e-10, atol=1e-14)
