"""
Coil actuation models.

The point-dipole model against an independent Biot–Savart integration of a circular current loop,
analytic gradients against finite differences, Maxwell's equations in free space, the calibrated
field-map model against the model it was sampled from, and the magnetic wrench (Eqs. 25–26) against
the energy U = −μ·B.
"""
import numpy as np
import pytest

from prb_estimator.core.coils.model import (
    MU0,
    DipoleCoilModel,
    FieldMapCoilModel,
    OutsideModelError,
    dipole_wrench,
    force_matrix,
    gradient_rows,
    load_coil_config,
    sample_field_map,
)

RNG = np.random.default_rng(20240611)


# ------------------------------------------------------------------------------------------------
# independent reference: Biot–Savart of an N-turn circular loop (radius a, centre c, axis n)
# ------------------------------------------------------------------------------------------------
def _frame(n):
    n = np.asarray(n, float) / np.linalg.norm(n)
    t = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    t /= np.linalg.norm(t)
    return t, np.cross(n, t), n


def loop_field(P, centre, normal, a, N, amps=1.0, M=720):
    """
    Return the field B (P, 3) of a current loop by quadrature of Biot–Savart.

    B (P, 3) of the loop by B = μ0 N I / (4π) ∮ dl × (p − l) / |p − l|³, uniform quadrature in
    the angle (spectrally accurate for points away from the wire).
    """
    e1, e2, _ = _frame(normal)
    phi = (np.arange(M) + 0.5) * 2 * np.pi / M
    L = np.asarray(centre) + a * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    dl = a * (-np.sin(phi)[:, None] * e1 + np.cos(phi)[:, None] * e2) * (2 * np.pi / M)
    R = np.atleast_2d(P)[:, None, :] - L[None]
    d = np.linalg.norm(R, axis=-1)
    return MU0 * N * amps / (4 * np.pi) * np.sum(np.cross(dl[None], R) / d[..., None] ** 3, axis=1)


def fd_gradient(f, p, h=1e-6):
    """Central-difference G[i][j] = ∂f_i/∂x_j of a field f: (3,) → (3,)."""
    G = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        G[:, j] = (f(p + e) - f(p - e)) / (2 * h)
    return G


A_LOOP, N_TURNS = 0.02, 100          # 2 cm radius, 100 turns: m = N π a² = 0.1257 A·m² per ampere
CENTRE = np.array([0.01, -0.02, 0.03])
NORMAL = np.array([0.3, -0.5, 0.8])


@pytest.fixture(scope='module')
def loop_dipole():
    return DipoleCoilModel([CENTRE], [NORMAL], N_TURNS * np.pi * A_LOOP ** 2, names=['loop'],
                           exclusion_radius=A_LOOP)


def _points_at(r_over_a, theta_deg, phi_deg=40.0):
    """Point at distance r = r_over_a·a from the loop centre, polar angle θ from the axis."""
    e1, e2, n = _frame(NORMAL)
    t, f = np.radians(theta_deg), np.radians(phi_deg)
    u = np.sin(t) * (np.cos(f) * e1 + np.sin(f) * e2) + np.cos(t) * n
    return CENTRE + r_over_a * A_LOOP * u


def test_biot_savart_reference_matches_exact_on_axis_field():
    z = np.array([0.0, 0.5, 1.0, 3.0, 10.0]) * A_LOOP
    _, _, n = _frame(NORMAL)
    B = loop_field(CENTRE + z[:, None] * n, CENTRE, NORMAL, A_LOOP, N_TURNS)
    exact = MU0 * N_TURNS * A_LOOP ** 2 / (2 * (A_LOOP ** 2 + z ** 2) ** 1.5)
    np.testing.assert_allclose(B @ n, exact, rtol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(B - (B @ n)[:, None] * n, axis=1), 0, atol=1e-12 * exact.max()
    )


@pytest.mark.parametrize('theta', [0.0, 30.0, 54.7356, 75.0, 90.0, 135.0, 180.0])
def test_dipole_field_matches_loop_in_far_field(loop_dipole, theta):
    """
    Measured: relative error ≈ 1.5 (a/r)², largest on the axis.

    < 1 % for r ≥ 12.5 a, < 5 % for r ≥ 5.5 a, ~ 6 % at 5 a, ~ 40 % at 2 a.
    """
    for ra, tol in [(5.5, 0.05), (12.5, 0.01), (25.0, 0.0025), (50.0, 6.5e-4)]:
        p = _points_at(ra, theta)
        Bb = loop_field(p, CENTRE, NORMAL, A_LOOP, N_TURNS)[0]
        Bd = loop_dipole.field(p, [1.0])
        err = np.linalg.norm(Bd - Bb) / np.linalg.norm(Bb)
        assert err < tol, (ra, theta, err)


def test_dipole_error_decays_like_inverse_square(loop_dipole):
    """
    Check that the dipole model's error decays like the inverse square of the distance.

    The next multipole of a loop is O((a/r)²) relative: doubling r divides the error by ~4.
    """
    for theta in (0.0, 60.0, 90.0):
        e = []
        for ra in (10.0, 20.0, 40.0):
            p = _points_at(ra, theta)
            Bb = loop_field(p, CENTRE, NORMAL, A_LOOP, N_TURNS)[0]
            e.append(np.linalg.norm(loop_dipole.field(p, [1.0]) - Bb) / np.linalg.norm(Bb))
        assert 3.7 < e[0] / e[1] < 4.3 and 3.7 < e[1] / e[2] < 4.3, e


@pytest.mark.parametrize('theta', [0.0, 54.7356, 90.0])
def test_dipole_gradient_matches_loop_in_far_field(loop_dipole, theta):
    """Measured: gradient error ≈ 2.5 (a/r)²: < 1 % for r ≥ 16 a, < 2 % for r ≥ 12 a."""
    for ra, tol in [(12.0, 0.02), (16.0, 0.01)]:
        p = _points_at(ra, theta)
        Gb = fd_gradient(lambda x: loop_field(x, CENTRE, NORMAL, A_LOOP, N_TURNS)[0], p)
        Gd = loop_dipole.gradient(p, [1.0])
        assert np.linalg.norm(Gd - Gb) / np.linalg.norm(Gb) < tol


# ------------------------------------------------------------------------------------------------
# default six-coil layout
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def bigmag():
    return load_coil_config()


def _workspace_points(cfg, k):
    u = RNG.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return cfg.workspace_center + u * cfg.workspace_radius * RNG.uniform(0, 1, (k, 1)) ** (1 / 3)


def test_default_layout(bigmag):
    assert bigmag.names == tuple(f'coil_{k}' for k in range(1, 7))
    r = np.linalg.norm(bigmag.positions - bigmag.workspace_center, axis=1)
    assert np.all((r > 0.15) & (r < 0.2))
    # axes point at the centre
    towards = -(bigmag.positions - bigmag.workspace_center) / r[:, None]
    np.testing.assert_allclose(np.einsum('ij,ij->i', bigmag.axes, towards), 1.0, atol=1e-5)
    m = bigmag.dipole_model()
    assert m.contains(_workspace_points(bigmag, 50)).all()
    assert not m.contains(bigmag.positions[2] + [0.01, 0, 0])


def test_analytic_gradient_matches_finite_differences(bigmag):
    m = bigmag.dipole_model()
    P = _workspace_points(bigmag, 8)
    A_B, A_G = m.matrices(P)
    assert A_B.shape == (8, 3, 6) and A_G.shape == (8, 3, 3, 6)
    for p, G in zip(P, A_G):
        for k in range(6):
            amps = np.eye(6)[k]
            Gfd = fd_gradient(lambda x: m.field(x, amps), p)
            np.testing.assert_allclose(G[..., k], Gfd, atol=1e-7 * np.abs(Gfd).max())
    # row-major flattening
    np.testing.assert_array_equal(gradient_rows(A_G)[:, 3 * 1 + 2], A_G[:, 1, 2])


def test_free_space_maxwell(bigmag):
    """∇·B = tr G = 0 and ∇×B = 0 (G symmetric) for any currents."""
    m = bigmag.dipole_model()
    P = _workspace_points(bigmag, 40)
    G = m.gradient(P, RNG.uniform(-20, 20, 6))
    scale = np.abs(G).max(axis=(1, 2))
    assert np.all(np.abs(np.trace(G, axis1=1, axis2=2)) < 1e-12 * scale)
    assert np.all(np.abs(G - np.swapaxes(G, 1, 2)).max(axis=(1, 2)) < 1e-12 * scale)


def test_batch_equals_single_points(bigmag):
    m = bigmag.dipole_model()
    P = _workspace_points(bigmag, 5)
    A_B, A_G = m.matrices(P)
    for p, ab, ag in zip(P, A_B, A_G):
        b1, g1 = m.matrices(p)
        np.testing.assert_allclose(b1, ab, rtol=1e-14)
        np.testing.assert_allclose(g1, ag, rtol=1e-14)


def test_superposition_and_linearity(bigmag):
    m = bigmag.dipole_model()
    p = _workspace_points(bigmag, 1)[0]
    I1, I2 = RNG.uniform(-20, 20, 6), RNG.uniform(-20, 20, 6)
    np.testing.assert_allclose(
        m.field(p, I1 + 2 * I2), m.field(p, I1) + 2 * m.field(p, I2), rtol=1e-12
    )
    # one coil alone equals a single-coil model
    single = DipoleCoilModel(bigmag.positions[3:4], bigmag.axes[3:4], bigmag.moment_per_ampere[3])
    np.testing.assert_allclose(m.field(p, np.eye(6)[3] * 5.0), single.field(p, [5.0]), rtol=1e-12)


def test_invalid_points_rejected(bigmag):
    m = bigmag.dipole_model()
    with pytest.raises(OutsideModelError):
        m.matrices([np.nan, 0, 0])
    with pytest.raises(OutsideModelError):
        m.matrices(bigmag.positions[0])
    with pytest.raises(ValueError):
        m.matrices([0.0, 0.0])
    with pytest.raises(ValueError):
        m.field([0, 0, 0], np.ones(5))


def test_bad_config_refused(tmp_path):
    f = tmp_path / 'c.yaml'
    f.write_text('coils: [{name: a, position: [0, 0, 0.1]}]\n')
    with pytest.raises(ValueError, match='axis'):
        load_coil_config(f)
    with pytest.raises(ValueError, match='cannot read'):
        load_coil_config(tmp_path / 'missing.yaml')


# ------------------------------------------------------------------------------------------------
# calibrated field map
# ------------------------------------------------------------------------------------------------
GRID_ORIGIN, GRID_H, GRID_N = np.array([-0.06, -0.06, -0.06]), 0.005, 25


@pytest.fixture(scope='module')
def maps(bigmag):
    dip = bigmag.dipole_model()
    cubic = sample_field_map(dip, GRID_ORIGIN, GRID_H, (GRID_N,) * 3, method='cubic')
    linear = FieldMapCoilModel(
        cubic.origin, cubic.spacing, cubic.field_per_ampere, cubic.names, 'linear'
    )
    return dip, cubic, linear


def _between_nodes(k):
    """Random points inside the grid, never on a node."""
    return GRID_ORIGIN + GRID_H * (
        RNG.integers(0, GRID_N - 1, (k, 3)) + RNG.uniform(0.1, 0.9, (k, 3))
    )


def test_field_map_reproduces_nodes_exactly(maps):
    dip, cubic, linear = maps
    nodes = GRID_ORIGIN + GRID_H * RNG.integers(0, GRID_N, (20, 3))
    for fm in (cubic, linear):
        np.testing.assert_allclose(
            fm.field_matrix(nodes), dip.field_matrix(nodes), rtol=1e-10, atol=1e-16
        )


def test_field_map_interpolates_dipole_model(maps):
    """
    Check the field map interpolation against the dipole model between nodes.

    Between nodes of the 5 mm grid over ±6 cm (corners 10 cm from a coil), measured max errors
    relative to the largest entry: tricubic field 3.6e-4, gradient 3.5e-3; trilinear field 1.1e-3,
    gradient 4 %. Tolerances are about 2–3× those.
    """
    dip, cubic, linear = maps
    P = _between_nodes(300)
    B0, G0 = dip.matrices(P)
    sB, sG = np.abs(B0).max(), np.abs(G0).max()
    for fm, tol_b, tol_g in ((cubic, 1e-3, 1e-2), (linear, 3e-3, 0.08)):
        B, G = fm.matrices(P)
        assert np.abs(B - B0).max() < tol_b * sB
        assert np.abs(G - G0).max() < tol_g * sG


def test_field_map_convergence_order(bigmag):
    """
    Halving the grid step.

    Tricubic field error falls ~h³ (×8), its gradient ~h² (×4); trilinear field ~h² (×4), gradient
    ~h (×2). Checked inside ±2 cm on grids over ±3 cm.
    """
    dip = bigmag.dipole_model()
    P = RNG.uniform(-0.02, 0.02, (150, 3))
    B0, G0 = dip.matrices(P)
    err = {}
    for h, n in ((0.005, 13), (0.0025, 25)):
        c = sample_field_map(dip, [-0.03] * 3, h, (n,) * 3)
        lin = FieldMapCoilModel(c.origin, c.spacing, c.field_per_ampere, c.names, 'linear')
        for fm in (c, lin):
            B, G = fm.matrices(P)
            err[fm.method, h] = (np.abs(B - B0).max(), np.abs(G - G0).max())
    ratio = {k: np.divide(err[k, 0.005], err[k, 0.0025]) for k in ('cubic', 'linear')}
    assert ratio['cubic'][0] > 6 and ratio['cubic'][1] > 3, ratio
    assert ratio['linear'][0] > 3 and ratio['linear'][1] > 1.7, ratio
    assert err['cubic', 0.0025][0] < 0.1 * err['linear', 0.0025][0]


def test_field_map_gradient_is_derivative_of_its_own_field(maps):
    _, cubic, linear = maps
    amps = RNG.uniform(-20, 20, 6)
    for fm in (cubic, linear):
        for p in _between_nodes(6):
            G = fm.gradient(p, amps)
            Gfd = fd_gradient(lambda x: fm.field(x, amps), p, h=1e-7)
            np.testing.assert_allclose(G, Gfd, atol=1e-6 * np.abs(G).max())


def test_field_map_is_continuous_across_cell_faces(maps):
    """Check that the tricubic interpolant is C¹: field and gradient agree across a face."""
    _, cubic, _ = maps
    amps = RNG.uniform(-20, 20, 6)
    face = GRID_ORIGIN + GRID_H * np.array([12.0, 7.3, 15.6])
    e = np.array([1e-9, 0, 0])
    np.testing.assert_allclose(cubic.field(face - e, amps), cubic.field(face + e, amps), rtol=1e-6)
    np.testing.assert_allclose(
        cubic.gradient(face - e, amps), cubic.gradient(face + e, amps), rtol=1e-5, atol=1e-9
    )


def test_field_map_bounds_and_npz_round_trip(maps, tmp_path):
    _, cubic, _ = maps
    upper = GRID_ORIGIN + GRID_H * (GRID_N - 1)
    assert cubic.contains(upper) and cubic.contains(GRID_ORIGIN)
    with pytest.raises(OutsideModelError):
        cubic.matrices(upper + [1e-4, 0, 0])
    f = tmp_path / 'map.npz'
    cubic.save_npz(f)
    back = FieldMapCoilModel.load_npz(f)
    assert back.names == cubic.names
    P = _between_nodes(10)
    np.testing.assert_array_equal(back.field_matrix(P), cubic.field_matrix(P))
    np.savez(tmp_path / 'bad.npz', origin=np.zeros(3))
    with pytest.raises(ValueError, match='missing keys'):
        FieldMapCoilModel.load_npz(tmp_path / 'bad.npz')
    with pytest.raises(ValueError):
        FieldMapCoilModel.load_npz(tmp_path / 'nothing.npz')


# ------------------------------------------------------------------------------------------------
# wrench on the tip dipole (Eqs. 25–26)
# ------------------------------------------------------------------------------------------------
def test_dipole_wrench_from_energy(bigmag):
    """F = ∇(μ·B) at constant μ; the torque about ω is ω·(μ × B) = d(μ·B)/dθ as μ turns about ω."""
    m = bigmag.dipole_model()
    amps = RNG.uniform(-20, 20, 6)
    mu = 0.176 * np.array([0.6, -0.48, 0.64])
    for p in _workspace_points(bigmag, 4):
        F, M = dipole_wrench(mu, m.field(p, amps), m.gradient(p, amps))
        F_fd = np.array(
            [
                (mu @ m.field(p + e, amps) - mu @ m.field(p - e, amps)) / 2e-6
                for e in np.eye(3) * 1e-6
            ]
        )
        np.testing.assert_allclose(F, F_fd, rtol=1e-6, atol=1e-9)
        B = m.field(p, amps)
        for w in np.eye(3):
            th = 1e-6
            rot = (
                lambda t: mu * np.cos(t)
                + np.cross(w, mu) * np.sin(t)
                + w * (w @ mu) * (1 - np.cos(t))
            )
            dU = (rot(th) @ B - rot(-th) @ B) / (2 * th)
            assert abs(w @ M - dU) < 1e-8 * np.linalg.norm(mu) * np.linalg.norm(B)
        # force rows: F = A_F I
        A_B, A_G = m.matrices(p)
        np.testing.assert_allclose(force_matrix(A_G, mu) @ amps, F, rtol=1e-12)


def test_dipole_wrench_broadcasts():
    mu = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    B = np.array([0, 0, 0.02])
    G = np.array([[0, 0, 0.1], [0, 0, 0], [0.1, 0, 0]])
    F, M = dipole_wrench(mu, B, G)
    np.testing.assert_allclose(F, [[0, 0, 0.1], [0, 0, 0]])
    np.testing.assert_allclose(M, [[0, -0.02, 0], [0.02, 0, 0]])
