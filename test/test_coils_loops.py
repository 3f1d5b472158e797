"""
Check coils as finite current loops (Biot–Savart) against analytic fields.

Coils as finite current loops (Biot–Savart) against the analytic loop field on its axis, the
point-dipole far field, Maxwell (div B = 0, curl B = 0 away from the wire) and finite differences.
"""
import numpy as np
import pytest

from prb_estimator.core.coils.loops import LoopCoilModel, on_axis_loop_field
from prb_estimator.core.coils.model import DipoleCoilModel, load_coil_config

A = 0.03                       # loop radius, m
M = 25.0                       # A m^2 per ampere


def one_loop(**kw):
    return LoopCoilModel(
        [[0.0, 0.0, 0.0]], [[0.3, -0.2, 0.9]], M, A, rings=1, layers=1, exclusion_radius=0.0, **kw
    )


def test_on_axis_field_equals_the_analytic_loop():
    coil = one_loop()
    n = coil.axes[0]
    z = np.array([0.0, 0.01, 0.03, 0.1, 0.2])
    B = coil.field_matrix(z[:, None] * n, check=False)[:, :, 0]
    turns = M / (np.pi * A ** 2)
    exact = on_axis_loop_field(turns, A, z)
    assert np.allclose(B @ n, exact, rtol=1e-12)
    assert np.allclose(B - (B @ n)[:, None] * n, 0.0, atol=1e-12 * exact.max())   # along the axis


def test_far_field_is_the_point_dipole():
    """Off axis too: the loop's field approaches the dipole's as (a/d)^2 (its octupole)."""
    coil = one_loop()
    dip = DipoleCoilModel([[0.0, 0.0, 0.0]], coil.axes, M, exclusion_radius=0.0)
    rng = np.random.default_rng(3)
    u = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    errs = []
    for d in (0.15, 0.3, 0.6, 1.2):
        Bl, Gl = coil.matrices(d * u)
        Bd, Gd = dip.matrices(d * u)
        eb = np.max(np.linalg.norm((Bl - Bd)[..., 0], axis=1) / np.linalg.norm(Bd[..., 0], axis=1))
        eg = np.max(
            np.linalg.norm((Gl - Gd)[..., 0], axis=(1, 2))
            / np.linalg.norm(Gd[..., 0], axis=(1, 2))
        )
        errs.append((eb, eg))
        assert eb < 3.0 * (A / d) ** 2 and eg < 5.0 * (A / d) ** 2, (d, eb, eg)
    # and it really converges like (a/d)^2: each doubling of d cuts the error ~4x
    ratios = [errs[i][0] / errs[i + 1][0] for i in range(3)]
    assert all(3.3 < r < 4.7 for r in ratios), ratios


def test_gradient_is_the_derivative_and_the_field_is_maxwell():
    coil = LoopCoilModel(
        [[0.1, 0.0, 0.05]],
        [[-1.0, 0.0, -0.4]],
        M,
        A,
        radial_width=0.02,
        length=0.03,
        exclusion_radius=0.0,
    )
    p = np.array([0.01, -0.02, 0.015])
    B, G = coil.matrices(p)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        col = (coil.field_matrix(p + e) - coil.field_matrix(p - e))[:, 0] / (2 * h)
        assert np.allclose(G[:, j, 0], col, rtol=0, atol=1e-7 * np.abs(G).max())
    g = G[..., 0]
    assert abs(np.trace(g)) < 1e-10 * np.abs(g).max()         # div B = 0
    assert np.allclose(g, g.T, atol=1e-10 * np.abs(g).max())  # curl B = 0 outside the wire


def test_pack_of_the_default_coils_has_their_moment_and_gains():
    cfg = load_coil_config()
    gains = np.array([1.03, 0.97, 1.0, 1.01, 0.99, 1.02])
    loops = LoopCoilModel.from_config(cfg, 0.03, radial_width=0.02, length=0.04, gains=gains)
    dip = cfg.dipole_model()
    p = np.array([0.0, 0.0, 0.0])
    Bl, Bd = loops.field_matrix(p), dip.field_matrix(p)
    ratio = np.linalg.norm(Bl, axis=0) / np.linalg.norm(Bd, axis=0)
    # at 0.175 m from a 3 cm pack the loop field is a few % below the dipole's, times the gain
    assert np.all(np.abs(ratio / gains - 0.975) < 0.02), ratio / gains
    assert not loops.contains(cfg.positions[0]) and loops.contains(p)


def test_bad_geometry_is_refused():
    with pytest.raises(ValueError, match='radius'):
        LoopCoilModel([[0, 0, 0]], [[1, 0, 0]], M, -0.01)
    with pytest.raises(ValueError, match='axis'):
        LoopCoilModel([[0, 0, 0]], [[0, 0, 0]], M, 0.01)
