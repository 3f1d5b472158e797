"""Inverse of the coil model: currents for a wanted field (and force on the tip dipole)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prb_estimator.core.coils import (
    CurrentSolver,
    DipoleCoilModel,
    InvalidCommand,
    OutsideModelError,
    StackedInverse,
    dipole_wrench,
    load_coil_config,
    sample_field_map,
)

RNG = np.random.default_rng(7)
MU = 0.176                      # |μ| of the paper's tip magnet, A·m²


@pytest.fixture(scope='module')
def cfg():
    return load_coil_config()


@pytest.fixture(scope='module')
def model(cfg):
    return cfg.dipole_model()


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _points(k, r=0.045):
    u = RNG.normal(size=(k, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True) * r * RNG.uniform(0, 1, (k, 1))


def test_feasible_field_reproduced_exactly_with_minimum_norm(model, cfg):
    solver = CurrentSolver(model, cfg.max_current)
    for p in _points(10):
        B = _unit(RNG.normal(size=3)) * 0.01                      # 10 mT: well within reach
        sol = solver.solve(B, p)
        assert not sol.limited and sol.scale == 1.0
        np.testing.assert_allclose(model.field(p, sol.currents), B, atol=1e-12 * 0.01)
        np.testing.assert_allclose(sol.field, model.field(p, sol.currents), atol=1e-15)
        assert sol.field_error < 1e-12 * 0.01
        # minimum norm: same as numpy's lstsq, i.e. orthogonal to the null space of A_B
        A_B = model.field_matrix(p)
        np.testing.assert_allclose(
            sol.currents, np.linalg.lstsq(A_B, B, rcond=None)[0], rtol=1e-9, atol=1e-12
        )
        null = np.linalg.svd(A_B)[2][3:]
        assert np.abs(null @ sol.currents).max() < 1e-9 * np.abs(sol.currents).max()
        assert np.isfinite(sol.condition) and sol.condition < 10


def test_feasible_field_and_force_reproduced_exactly(model, cfg):
    solver = CurrentSolver(model, cfg.max_current)
    for p in _points(10):
        moment = MU * _unit(RNG.normal(size=3))
        B = _unit(RNG.normal(size=3)) * 0.008
        F = _unit(RNG.normal(size=3)) * 0.01                      # 10 mN
        sol = solver.solve(B, p, force=F, moment=moment)
        if sol.limited or sol.regularized:                        # rare badly conditioned draw
            continue
        Bm, Gm = model.field(p, sol.currents), model.gradient(p, sol.currents)
        # Eqs. 25–26 from the model itself
        F_model, M_model = dipole_wrench(moment, Bm, Gm)
        np.testing.assert_allclose(Bm, B, atol=1e-10 * 0.008)
        np.testing.assert_allclose(F_model, F, atol=1e-10 * 0.01)
        np.testing.assert_allclose(sol.force, F_model, atol=1e-14)
        np.testing.assert_allclose(sol.torque, M_model, atol=1e-16)
        np.testing.assert_allclose(sol.gradient, Gm, atol=1e-14)
        assert sol.residual < 1e-8


def test_infeasible_command_saturates_with_direction_kept(model, cfg):
    limits = np.array([20.0, 20.0, 10.0, 20.0, 20.0, 5.0])
    solver = CurrentSolver(model, limits)
    p = np.array([0.01, -0.02, 0.015])
    B = _unit([0.3, -1.0, 0.4]) * 1.0                                # 1 T: far beyond reach
    sol = solver.solve(B, p)
    assert sol.limited and 0 < sol.scale < 1
    ratio = np.abs(sol.currents) / limits
    assert ratio.max() == pytest.approx(1.0, rel=1e-12)           # the binding coil at its limit
    assert np.all(ratio <= 1.0 + 1e-12)
    np.testing.assert_allclose(sol.currents, sol.scale * sol.requested_currents, rtol=1e-12)
    # the produced field keeps the wanted direction (field system is exactly solvable)
    Bm = model.field(p, sol.currents)
    assert _unit(Bm) @ _unit(B) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(Bm) == pytest.approx(sol.scale * 1.0, rel=1e-9)
    assert sol.field_error == pytest.approx(np.linalg.norm(Bm - B), rel=1e-9)


def test_infeasible_force_saturates_safely(model, cfg):
    solver = CurrentSolver(model, cfg.max_current)
    p, moment = np.zeros(3), MU * _unit([1, 0.2, -0.3])
    sol = solver.solve([0.0, 0.0, 0.02], p, force=[0.0, 0.0, 5.0], moment=moment)   # 5 N
    assert sol.limited
    assert np.abs(sol.currents).max() == pytest.approx(cfg.max_current.max(), rel=1e-12)
    F_model, _ = dipole_wrench(
        moment, model.field(p, sol.currents), model.gradient(p, sol.currents)
    )
    F_req, _ = dipole_wrench(moment, model.field(p, sol.requested_currents),
                             model.gradient(p, sol.requested_currents))
    np.testing.assert_allclose(F_model, sol.scale * F_req, rtol=1e-9, atol=1e-12)
    assert F_model[2] > 0.01          # still pushing the right way, ~14 mN at the limit


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
)
def test_never_above_limit(field, force, direction):
    cfg = load_coil_config()
    solver = CurrentSolver(cfg.dipole_model(), cfg.max_current)
    sol = solver.solve(np.array(field), np.array([0.02, 0.01, -0.03]), force=np.array(force),
                       moment=MU * _unit(direction))
    assert np.all(np.abs(sol.currents) <= cfg.max_current * (1 + 1e-12))
    assert np.all(np.isfinite(sol.currents))
    assert sol.limited == bool(np.any(np.abs(sol.requested_currents) > cfg.max_current))


def test_bad_input_rejected(model, cfg):
    solver = CurrentSolver(model, cfg.max_current)
    p = np.zeros(3)
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0], 'x'):
        with pytest.raises((InvalidCommand, ValueError)):
            solver.solve(bad, p)
    with pytest.raises(InvalidCommand):
        solver.solve([0, 0, 0.01], p, force=[0, np.nan, 0], moment=[MU, 0, 0])
    with pytest.raises(InvalidCommand):
        solver.solve([0, 0, 0.01], p, force=[0, 0, 0.01])          # no dipole
    with pytest.raises(InvalidCommand):
        solver.solve([0, 0, 0.01], p, force=[0, 0, 0.01], moment=[0, 0, 0])
    with pytest.raises(InvalidCommand):
        solver.solve([0, 0, 0.01], [np.nan, 0, 0])
    with pytest.raises(OutsideModelError):
        solver.solve([0, 0, 0.01], cfg.positions[0])               # inside a coil
    with pytest.raises(ValueError):
        CurrentSolver(model, [20.0, 20.0])
    with pytest.raises(ValueError):
        CurrentSolver(model, -1.0)


def test_singular_configuration_is_damped(cfg):
    """
    Octahedral layout at its centre.

    The six gradient patterns span only two dimensions, so field + force is singular (rank 5). The
    solver reports it, stays bounded and matches the Tikhonov normal-equation solution with λ² =
    (σ_max/κ_max)² − σ_min².
    """
    d = np.vstack([np.eye(3), -np.eye(3)])
    octa = DipoleCoilModel(0.175 * d, -d, 25.0)
    kmax = 1e3
    solver = CurrentSolver(octa, 20.0, max_condition=kmax)
    moment = MU * _unit([1.0, 2.0, 3.0])
    B, F = np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.01, 0.0])
    sol = solver.solve(B, np.zeros(3), force=F, moment=moment)
    assert sol.regularized and sol.condition > 1e6
    assert np.all(np.isfinite(sol.currents))
    inv = solver.at(np.zeros(3), moment)
    A = np.vstack([inv.A_B / 0.01, inv.A_F / 0.01])
    s = np.linalg.svd(A, compute_uv=False)
    lam2 = (s[0] / kmax) ** 2 - s[-1] ** 2
    I_ref = A.T @ np.linalg.solve(A @ A.T + lam2 * np.eye(6), np.concatenate([B, F]) / 0.01)
    np.testing.assert_allclose(sol.requested_currents, I_ref, rtol=1e-6, atol=1e-9)
    # the field alone is still exactly reachable there, without damping
    sol_b = solver.solve(B, np.zeros(3))
    assert not sol_b.regularized
    np.testing.assert_allclose(octa.field(np.zeros(3), sol_b.currents), B, atol=1e-14)


def test_damping_is_continuous_at_the_threshold(model, cfg):
    p, moment = np.array([0.01, 0.0, 0.02]), MU * _unit([0.2, 1.0, 0.1])
    A_B, A_G = model.matrices(p)
    cond = StackedInverse(A_B, A_G, moment, max_current=20.0).condition_force
    y = (np.array([0.01, 0, 0]), np.array([0, 0, 0.01]))
    below = StackedInverse(
        A_B, A_G, moment, max_current=1e6, max_condition=cond * (1 + 1e-9)
    ).solve(*y)
    above = StackedInverse(
        A_B, A_G, moment, max_current=1e6, max_condition=cond * (1 - 1e-9)
    ).solve(*y)
    assert not below.regularized and above.regularized
    np.testing.assert_allclose(above.requested_currents, below.requested_currents, rtol=1e-6)


def test_works_with_the_field_map_model(model, cfg):
    fmap = sample_field_map(model, [-0.03] * 3, 0.005, (13, 13, 13))
    solver = CurrentSolver(fmap, cfg.max_current)
    p, B = np.array([0.004, -0.011, 0.007]), np.array([0.0, 0.01, -0.005])
    moment, F = MU * _unit([0, 1.0, 1.0]), np.array([0.005, 0.0, 0.0])
    sol = solver.solve(B, p, force=F, moment=moment)
    np.testing.assert_allclose(fmap.field(p, sol.currents), B, atol=1e-12)
    F_map, _ = dipole_wrench(moment, fmap.field(p, sol.currents), fmap.gradient(p, sol.currents))
    np.testing.assert_allclose(F_map, F, atol=1e-12)
    # and the calibrated map's currents are close to the dipole model's
    ref = CurrentSolver(model, cfg.max_current).solve(B, p, force=F, moment=moment)
    np.testing.assert_allclose(sol.currents, ref.currents, rtol=0.02, atol=0.02)
    with pytest.raises(OutsideModelError):
        solver.solve(B, [0.04, 0, 0])


def test_cache_follows_point_and_moment(model, cfg):
    solver = CurrentSolver(model, cfg.max_current)
    a = solver.at([0.0, 0.0, 0.0], [MU, 0, 0])
    assert solver.at(np.zeros(3), np.array([MU, 0, 0])) is a
    assert solver.at([0.0, 0.0, 1e-3], [MU, 0, 0]) is not a
    s1 = solver.solve([0, 0.01, 0], [0.0, 0.0, 0.0])
    s2 = solver.solve([0, 0.01, 0], [0.0, 0.0, 0.02])
    assert not np.allclose(s1.currents, s2.currents)
