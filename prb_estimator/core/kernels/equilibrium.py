"""
Compiled equilibrium of a PRB chain: residual, analytic Jacobian and the quasi-Newton solve.

The same equations as :class:`prb_estimator.core.model.equilibrium.Equilibrium` (its `evaluate`
is the reference these are tested against), for one unbatched load case, in loops over fixed-shape
float arrays:

- forward kinematics (Eqs. 1–2, R = R_y(η) R_z(θ) per joint; axes Eqs. 5–6);
- the loads at the joint points: the tube's weight W_p at every point, the load-point forces and
  moments F_k, M_k (fixture reactions H_k λ_k, the magnet's Gᵀμ + m g and μ × B_c + h x × F at the
  tip, Eqs. 25–28);
- τ_j = a_j · (Mo_j − r_j × Fo_j) with the distal sums of Eq. 13–15, and its derivative (the loads
  fixed in space move with the joints proximal to them; the dipole turns with every joint);
- the fixture rows H_kᵀ (P_k − c_k) and their derivatives;
- rows scaled by `row_scale`, unknowns by `col_scale` (z = x / col_scale), as `evaluate`.

The chain is passed as a tuple of arrays (:func:`chain_arrays`), the loads as
(F0, M0, fixture points, positions, held directions, magnet vector, point forces)
(:func:`load_arrays`); the magnet vector is [present, B (3), G (9, row-major), |μ|, m g (3),
d (3), h, h − e].
"""
from __future__ import annotations

import math

import numpy as np

from prb_estimator.core.compiled import njit, register_warmer

MAGNET_SIZE = 22


@njit
def kinematics(theta, link_len, joint_of_link, base_R, base_p):
    """Joint points (NL+1, 3), link frames (NL, 3, 3), axes and axis points (n, 3)."""
    NL = link_len.shape[0]
    n = theta.shape[0]
    pts = np.empty((NL + 1, 3))
    frames = np.empty((NL, 3, 3))
    axes = np.empty((n, 3))
    origins = np.empty((n, 3))
    R = base_R.copy()
    for k in range(3):
        pts[0, k] = base_p[k]
    for li in range(NL):
        j = joint_of_link[li]
        if j >= 0:
            ce, se = math.cos(theta[2 * j]), math.sin(theta[2 * j])
            ct, st = math.cos(theta[2 * j + 1]), math.sin(theta[2 * j + 1])
            for k in range(3):
                axes[2 * j, k] = R[k, 1]                               # ω_η (Eq. 5)
                axes[2 * j + 1, k] = R[k, 0] * se + R[k, 2] * ce       # ω_θ (Eq. 6)
                origins[2 * j, k] = pts[li, k]
                origins[2 * j + 1, k] = pts[li, k]
            for k in range(3):                                         # R ← R R_y(η) R_z(θ)
                x, y, z = R[k, 0], R[k, 1], R[k, 2]
                R[k, 0] = x * ce * ct + y * st - z * se * ct
                R[k, 1] = -x * ce * st + y * ct + z * se * st
                R[k, 2] = x * se + z * ce
        for a in range(3):
            for b in range(3):
                frames[li, a, b] = R[a, b]
            pts[li + 1, a] = pts[li, a] + link_len[li] * R[a, 0]
    return pts, frames, axes, origins


@njit
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def evaluate(z, jacobian, link_len, joint_of_link, base_R, base_p, load_point_index,
             point_of_joint, seg_of_dof, stiffness, F0, M0, fix_point, fix_pos, fix_held, mag,
             W, col_scale, row_scale):
    """
    Scaled residual r (N,), Jacobian J (N, N) (zeros unless `jacobian`), kinematics and loads.

    Returns (r, J, pts, frames, axes, origins, F, M): F, M (m, 3) the load-point forces and
    moments with the reactions and the magnet's wrench.
    """
    n = stiffness.shape[0]
    N = z.shape[0]
    m = load_point_index.shape[0]
    nf = fix_point.shape[0]
    x = z * col_scale
    pts, frames, axes, origins = kinematics(x[:n], link_len, joint_of_link, base_R, base_p)
    npt = pts.shape[0]
    NL = frames.shape[0]
    F = F0.copy()
    M = M0.copy()
    for k in range(nf):
        p = fix_point[k]
        for a in range(3):
            F[p, a] += x[n + 2 * k] * fix_held[k, a, 0] + x[n + 2 * k + 1] * fix_held[k, a, 1]
    mu = np.zeros(3)
    Bc = np.zeros(3)
    Fm = np.zeros(3)
    xt = np.zeros(3)
    tmp = np.zeros(3)
    has_mag = mag[0] != 0.0
    h, dh = 0.0, 0.0
    if has_mag:                                   # Eqs. 25–28 with μ = |μ| R_tip d
        mu_abs, h, dh = mag[13], mag[20], mag[21]
        for a in range(3):
            xt[a] = frames[NL - 1, a, 0]
            mu[a] = mu_abs * (frames[NL - 1, a, 0] * mag[17] + frames[NL - 1, a, 1] * mag[18]
                              + frames[NL - 1, a, 2] * mag[19])
        for a in range(3):                        # B_c = B + (h − e) G x
            Bc[a] = mag[1 + a] + dh * (mag[4 + 3 * a] * xt[0] + mag[5 + 3 * a] * xt[1]
                                       + mag[6 + 3 * a] * xt[2])
        for a in range(3):                        # Gᵀ μ + m g
            Fm[a] = (mu[0] * mag[4 + a] + mu[1] * mag[7 + a] + mu[2] * mag[10 + a]
                     + mag[14 + a])
        _cross(mu, Bc, tmp)
        for a in range(3):
            F[m - 1, a] += Fm[a]
            M[m - 1, a] += tmp[a]
        if h != 0.0:                              # the force acts at the centre: + h x × F
            _cross(xt, Fm, tmp)
            for a in range(3):
                M[m - 1, a] += h * tmp[a]
    # the loads at the joint points, and their sums beyond each point (Eq. 13 summed as Eq. 15)
    f = W.copy()
    mo = np.zeros((npt, 3))
    for k in range(m):
        p = load_point_index[k]
        for a in range(3):
            f[p, a] += F[k, a]
            mo[p, a] += M[k, a]
    cF = np.zeros((npt + 1, 3))
    cM = np.zeros((npt + 1, 3))
    cS = np.zeros((npt + 1, 3, 3))
    for p in range(npt - 1, 0, -1):
        P = pts[p]
        _cross(P, f[p], tmp)
        for a in range(3):
            cF[p, a] = cF[p + 1, a] + f[p, a]
            cM[p, a] = cM[p + 1, a] + mo[p, a] + tmp[a]
            if jacobian:
                for b in range(3):
                    cS[p, a, b] = cS[p + 1, a, b] + P[a] * f[p, b]
    r = np.empty(N)
    J = np.zeros((N, N))
    U = np.empty((n, 3))
    Wj = np.empty((n, 3))
    Mj = np.empty(3)
    for j in range(n):                            # τ_j = a_j · (Mo − r_j × Fo)
        q = origins[j]
        A = axes[j]
        pj = point_of_joint[j // 2] + 1
        Fo = cF[pj]
        _cross(q, Fo, tmp)
        for a in range(3):
            Mj[a] = cM[pj, a] - tmp[a]
        tau = _dot(A, Mj)
        r[j] = (stiffness[j] * x[j] - tau) * row_scale[j]
        if jacobian:
            S = cS[pj]
            trS = S[0, 0] + S[1, 1] + S[2, 2]
            aF, QF, aQ = _dot(A, Fo), _dot(q, Fo), _dot(A, q)
            _cross(A, Mj, tmp)
            for a in range(3):
                SA = S[a, 0] * A[0] + S[a, 1] * A[1] + S[a, 2] * A[2]     # Σ P (F · a)
                StA = S[0, a] * A[0] + S[1, a] * A[1] + S[2, a] * A[2]    # Σ F (P · a)
                U[j, a] = SA - q[a] * aF - A[a] * (trS - QF)
                Wj[j, a] = tmp[a] + StA - A[a] * trS - Fo[a] * aQ + A[a] * QF
    for a in range(nf):
        for c in range(2):
            row = n + 2 * a + c
            P = pts[load_point_index[fix_point[a]]]
            r[row] = ((P[0] - fix_pos[a, 0]) * fix_held[a, 0, c]
                      + (P[1] - fix_pos[a, 1]) * fix_held[a, 1, c]
                      + (P[2] - fix_pos[a, 2]) * fix_held[a, 2, c]) * row_scale[row]
    if not jacobian:
        return r, J, pts, frames, axes, origins, F, M
    # (array rows are indexed element by element in the n² loops: a row view costs a reference
    # count update, which would be most of the time here)
    for j in range(n):
        for i in range(n):
            if j > i:
                d = Wj[j, 0] * axes[i, 0] + Wj[j, 1] * axes[i, 1] + Wj[j, 2] * axes[i, 2]
            else:
                d = axes[j, 0] * U[i, 0] + axes[j, 1] * U[i, 1] + axes[j, 2] * U[i, 2]
            J[j, i] = -d
        J[j, j] += stiffness[j]
    if has_mag:              # the dipole turns with every joint: ∂μ/∂Θ_i = a_i × μ
        dmu = np.empty(3)
        dM = np.empty((n, 3))
        dF = np.empty((n, 3))
        dx = np.empty(3)
        Gdx = np.empty(3)
        t2 = np.empty(3)
        for i in range(n):
            _cross(axes[i], mu, dmu)
            _cross(dmu, Bc, tmp)
            for a in range(3):
                dM[i, a] = tmp[a]
                dF[i, a] = dmu[0] * mag[4 + a] + dmu[1] * mag[7 + a] + dmu[2] * mag[10 + a]
            if h != 0.0 or dh != 0.0:             # a finite magnet: ∂x/∂Θ_i = a_i × x
                _cross(axes[i], xt, dx)
                if dh != 0.0:
                    for a in range(3):
                        Gdx[a] = (mag[4 + 3 * a] * dx[0] + mag[5 + 3 * a] * dx[1]
                                  + mag[6 + 3 * a] * dx[2])
                    _cross(mu, Gdx, tmp)
                    for a in range(3):
                        dM[i, a] += dh * tmp[a]
                if h != 0.0:
                    _cross(dx, Fm, tmp)
                    _cross(xt, dF[i], t2)
                    for a in range(3):
                        dM[i, a] += h * (tmp[a] + t2[a])
        C = np.empty(3)
        lever = np.empty(3)
        tip = pts[npt - 1]
        for j in range(n):
            for a in range(3):
                lever[a] = tip[a] - origins[j, a]
            _cross(axes[j], lever, C)             # a_j·∂M_i + (a_j × (p − r_j))·∂F_i
            a0, a1, a2 = axes[j, 0], axes[j, 1], axes[j, 2]
            c0, c1, c2 = C[0], C[1], C[2]
            for i in range(n):
                J[j, i] -= (a0 * dM[i, 0] + a1 * dM[i, 1] + a2 * dM[i, 2]
                            + c0 * dF[i, 0] + c1 * dF[i, 1] + c2 * dF[i, 2])
    lev = np.empty(3)
    for k in range(nf):
        P = pts[load_point_index[fix_point[k]]]
        for j in range(n):
            if seg_of_dof[j] > fix_point[k]:
                continue
            for a in range(3):
                tmp[a] = P[a] - origins[j, a]
            _cross(axes[j], tmp, lev)             # (a_j × (P_k − r_j))·h
            for c in range(2):
                v = lev[0] * fix_held[k, 0, c] + lev[1] * fix_held[k, 1, c] \
                    + lev[2] * fix_held[k, 2, c]
                J[j, n + 2 * k + c] = -v          # ∂τ_j/∂λ_k
                J[n + 2 * k + c, j] = v           # ∂(Hᵀ P_k)/∂Θ_j
    for a in range(N):
        for b in range(N):
            J[a, b] *= row_scale[a] * col_scale[b]
    return r, J, pts, frames, axes, origins, F, M


@njit
def inverse(J):
    """Return (J⁻¹, True), or (zeros, False) when J is singular or not finite."""
    N = J.shape[0]
    for a in range(N):
        for b in range(N):
            if not math.isfinite(J[a, b]):
                return np.zeros((N, N)), False
    try:
        Ji = np.ascontiguousarray(np.linalg.inv(J))
    except Exception:                             # noqa: BLE001 (singular)
        return np.zeros((N, N)), False
    for a in range(N):
        for b in range(N):
            if not math.isfinite(Ji[a, b]):
                return np.zeros((N, N)), False
    return Ji, True


@njit
def broyden_update(jinv, dz, dr):
    """Return the 'good' Broyden update of an inverse Jacobian (as broyden_inverse_update)."""
    jy = jinv.dot(dr)
    den = dz.dot(jy)
    if den != 0.0 and math.isfinite(den):
        u = (dz + jy) / den
        return jinv - np.outer(u, dz.dot(jinv))
    return jinv


@njit
def _max_abs(v):
    out = 0.0
    for a in range(v.shape[0]):
        x = abs(v[a])
        if not x <= out:               # NaN propagates
            out = x
    return out


@njit
def quasi_newton(z, jinv, have_jinv, tol, max_step, line_search, min_rate, limit, defer_last,
                 link_len, joint_of_link, base_R, base_p, load_point_index, point_of_joint,
                 seg_of_dof, stiffness, F0, M0, fix_point, fix_pos, fix_held, mag, W, col_scale,
                 row_scale):
    """
    solvers._quasi_newton in one call (its docstring): Broyden-updated inverse Jacobian steps.

    Returns (z, r, res, iterations, jinv, jinv valid, Jacobians taken, pending (bool), pending
    step, pending residual change, pts, frames, axes, origins, F, M) at the last point.
    """
    n = stiffness.shape[0]
    args = (link_len, joint_of_link, base_R, base_p, load_point_index, point_of_joint,
            seg_of_dof, stiffness, F0, M0, fix_point, fix_pos, fix_held, mag, W, col_scale,
            row_scale)
    r, _, pts, frames, axes, origins, F, M = evaluate(z, False, *args)
    res = _max_abs(r)
    fval = r.dot(r)
    fresh = not have_jinv
    jacobians = 0
    valid = have_jinv
    if not have_jinv and res > tol and math.isfinite(res):
        jinv, valid = inverse(evaluate(z, True, *args)[1])
        jacobians = 1
    N = z.shape[0]
    pending = False
    p_dz, p_dr = np.zeros(N), np.zeros(N)
    it = 0
    while valid and res > tol and it < limit and math.isfinite(res):
        dz = jinv.dot(r)
        big = _max_abs(dz[:n])
        if not big <= max_step:       # also NaN: a NaN step fails the descent test below
            dz *= max_step / big
        t = 1.0
        it += 1
        descended = False
        tries = line_search + 1 if fresh else 1
        for _ in range(tries):
            z_new = z - t * dz
            r_new, _, pts_n, frames_n, axes_n, origins_n, F_n, M_n = evaluate(z_new, False, *args)
            f_new = r_new.dot(r_new)
            if f_new < fval:          # False for NaN
                descended = True
                break
            t *= 0.5
        if not descended:
            if fresh:                 # no descent along a fresh Newton direction
                break
            jinv, valid = inverse(evaluate(z, True, *args)[1])
            fresh = True
            jacobians += 1
            continue
        res_new = _max_abs(r_new)
        if t == 1.0 and res_new <= min_rate * res:
            if defer_last and res_new <= tol:   # the last step's update: the caller applies it
                pending = True
                p_dz, p_dr = dz.copy(), r_new - r
            else:
                jinv = broyden_update(jinv, dz, r_new - r)
            fresh = False
        elif res_new > tol:
            jinv, valid = inverse(evaluate(z_new, True, *args)[1])
            fresh = True
            jacobians += 1
        z, r, res, fval = z_new, r_new, res_new, f_new
        pts, frames, axes, origins, F, M = pts_n, frames_n, axes_n, origins_n, F_n, M_n
    return (z, r, res, it, jinv, valid, jacobians, pending, p_dz, p_dr, pts, frames, axes,
            origins, F, M)


# -- the arrays the kernels take ------------------------------------------------------------------
def chain_arrays(chain) -> tuple:
    """Return the chain's structure as the kernels take it (kept: it never changes)."""
    kept = getattr(chain, '_kernel_arrays', None)
    if kept is None:
        kept = (
            np.ascontiguousarray(chain.link_len, dtype=np.float64),
            np.ascontiguousarray(chain.joint_of_link, dtype=np.int64),
            np.ascontiguousarray(chain.base_rotation, dtype=np.float64),
            np.ascontiguousarray(chain.base_position, dtype=np.float64),
            np.ascontiguousarray(chain.load_point_index, dtype=np.int64),
            np.ascontiguousarray(chain.point_of_joint, dtype=np.int64),
            np.asarray(chain.seg_of_dof, dtype=np.int64),
            np.ascontiguousarray(chain.stiffness, dtype=np.float64),
        )
        chain._kernel_arrays = kept
    return kept


def magnet_vector(magnet) -> np.ndarray:
    """[present, B, G (row-major), |μ|, m g, d, h, h − e] of a MagneticTip (or None: zeros)."""
    v = np.zeros(MAGNET_SIZE)
    if magnet is None:
        return v
    v[0] = 1.0
    v[1:4] = magnet.field                 # (assignment converts and checks the shapes)
    v[4:13] = np.reshape(magnet.gradient, 9)
    v[13] = magnet.dipole_moment
    v[14:17] = magnet.gravity
    v[14:17] *= magnet.mass
    v[17:20] = magnet.direction
    v[20] = magnet.offset
    v[21] = magnet.offset - magnet.field_offset
    return v


def fixture_arrays(fixtures) -> tuple:
    """(points (nf,), positions (nf, 3), held (nf, 3, 2)) of a list of Fixtures."""
    nf = len(fixtures)
    pt = np.array([f.point for f in fixtures], dtype=np.int64).reshape(nf)
    pos = np.array([np.asarray(f.position, dtype=float).ravel() for f in fixtures],
                   dtype=np.float64).reshape(nf, 3)
    held = np.array([np.asarray(f.held, dtype=float) for f in fixtures],
                    dtype=np.float64).reshape(nf, 3, 2)
    return pt, pos, held


# -- warm-up ---------------------------------------------------------------------------------
@register_warmer
def _warm() -> None:
    """Run every kernel once on a two-segment chain with a fixture, a magnet and a weight."""
    nl, m = 3, 2
    NL = nl * m
    link_len = np.full(NL, 0.01)
    joint_of_link = np.array([-1 if i == 0 else k * (nl - 1) + i - 1
                              for k in range(m) for i in range(nl)], dtype=np.int64)
    n = 2 * m * (nl - 1)
    point_of_joint = np.flatnonzero(joint_of_link >= 0).astype(np.int64)
    chain = (link_len, joint_of_link, np.eye(3), np.zeros(3),
             np.arange(1, m + 1, dtype=np.int64) * nl, point_of_joint,
             np.repeat(np.arange(m), 2 * (nl - 1)).astype(np.int64), np.full(n, 0.01))
    mag = np.zeros(MAGNET_SIZE)
    mag[0], mag[2], mag[13], mag[17], mag[20], mag[21] = 1.0, 0.01, 0.1, 1.0, 0.001, 0.001
    N = n + 2
    loads = (np.zeros((m, 3)), np.zeros((m, 3)), np.zeros(1, dtype=np.int64), np.zeros((1, 3)),
             np.zeros((1, 3, 2)), mag, np.zeros((NL + 1, 3)), np.ones(N), np.ones(N))
    z = np.zeros(N)
    evaluate(z, True, *chain, *loads)
    quasi_newton(z, np.eye(N), False, 1e-9, 0.5, 8, 0.25, 10, True, *chain, *loads)
    broyden_update(np.eye(N), np.ones(N), np.ones(N))
