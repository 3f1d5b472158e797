"""
Compiled fused MAP estimate: the whitened residuals, their Jacobians and the Gauss–Newton SQP.

The same problem as :class:`prb_estimator.core.estimation.fused.FusedEstimator` (its `residuals`
and `_sqp` are the reference these are tested against), rows in the same order:
- hard rows g: the equilibrium's joint rows, then the rows of every exact fixture;
- measurements e: every soft fixture's rows H_kᵀ (P_k − c_k)/σ_c; per contact its force sensor's
  (H_kᵀ f_k measured) and its force prior's rows; the tracked points (r_p − m_p')/σ_s with the
  registration m' = m + t + ω × m, r_p the chain's point at tracked point p's own arc length (on
  link `target_link[p]` at `target_offset[p]`); the registration's unit priors; then each
  fixture's axial friction prior (and its force sensor's axial reading), the session scales'
  priors.
The contact kinds: 0 position unknown (no row), 1 exact (hard rows), 2 measured with sigma.
"""
from __future__ import annotations

import math

import numpy as np

from prb_estimator.core.compiled import njit, register_warmer
from prb_estimator.core.kernels.equilibrium import MAGNET_SIZE, _cross, evaluate, kinematics

UNKNOWN, EXACT, SOFT = 0, 1, 2
#: the `extra` vector: μ_f, the friction prior's force floor f0 (N), then per session unknown its
#: column scale (0: not estimated), prior mean and prior sigma: the stiffness's relative error ε
#: (K → (1 + ε) K) and the field's gain γ ((B, G) → (1 + γ) (B, G))
(FRICTION, FRICTION_FLOOR, STIFFNESS_SCALE, STIFFNESS_MEAN, STIFFNESS_SIGMA, GAIN_SCALE, GAIN_MEAN,
 GAIN_SIGMA) = range(8)
EXTRA_SIZE = 8
#: where the magnet vector is among the arguments after z: (Ne, the chain's 8 arrays, F0, M0,
#: fixture points, positions, held directions, magnet, ...)
MAGNET_ARGUMENT = 14


@njit
def layout(N, Ne, fric_dir, extra):
    """
    Where the unknowns after (Θ, λ) are in z: (n_reg, first friction column, stiffness, gain).

    z = (Θ, λ, registration, axial frictions, stiffness scale, field gain); a column index −1:
    that unknown is not estimated.
    """
    n_fric = fric_dir.shape[0]
    has_k, has_g = extra[STIFFNESS_SCALE] > 0.0, extra[GAIN_SCALE] > 0.0
    n_reg = N - Ne - n_fric - (1 if has_k else 0) - (1 if has_g else 0)
    c_fric = Ne + n_reg
    c_k = c_fric + n_fric if has_k else -1
    c_g = c_fric + n_fric + (1 if has_k else 0) if has_g else -1
    return n_reg, c_fric, c_k, c_g


@njit
def _field_columns(axes, origins, pts, frames, mag, row_scale):
    """
    Return the scaled joint rows' derivatives by relative scales of the field B and gradient G.

    (n, 2): ∂g_j/∂s_B, ∂g_j/∂s_G with B → (1 + s_B) B, G → (1 + s_G) G at the kinematics given
    (the magnetic wrench is linear in B and G: the same at any field).
    """
    n = axes.shape[0]
    out = np.zeros((n, 2))
    if mag[0] == 0.0:
        return out
    NL = frames.shape[0]
    R = frames[NL - 1]
    h, dh = mag[20], mag[21]
    mu = np.zeros(3)
    xt = np.zeros(3)
    for a in range(3):
        xt[a] = R[a, 0]
        mu[a] = mag[13] * (R[a, 0] * mag[17] + R[a, 1] * mag[18] + R[a, 2] * mag[19])
    Gx = np.zeros(3)
    for a in range(3):
        Gx[a] = mag[4 + 3 * a] * xt[0] + mag[5 + 3 * a] * xt[1] + mag[6 + 3 * a] * xt[2]
    tip = pts[pts.shape[0] - 1]
    C = np.empty(3)
    am = np.empty(3)
    ax = np.empty(3)
    d = np.empty(3)
    for j in range(n):
        for a in range(3):
            d[a] = tip[a] - origins[j, a]
        _cross(axes[j], d, C)                     # a_j × (p_tip − r_j)
        _cross(axes[j], mu, am)
        _cross(axes[j], xt, ax)
        cB = 0.0
        for a in range(3):
            cB -= am[a] * mag[1 + a]
        cG = 0.0                                  # μᵀ G C_g + (h − e) (a_j × μ)ᵀ G x
        for i in range(3):
            for k in range(3):
                cG -= mag[4 + 3 * i + k] * mu[i] * (C[k] + h * ax[k])
            cG -= dh * am[i] * Gx[i]
        out[j, 0] = cB * row_scale[j]
        out[j, 1] = cG * row_scale[j]
    return out


@njit
def residuals(z, jacobian, Ne, link_len, joint_of_link, base_R, base_p, load_point_index,
              point_of_joint, seg_of_dof, stiffness, F0, M0, fix_point, fix_pos, fix_held, mag,
              W, col_scale, row_scale, kind, sigma, L, has_force, force_held, force_sigma,
              prior_sigma, fs, targets, shape_w, target_link, target_offset, moves, off_sigma,
              rot_sigma, fric_dir, force_axial, extra):
    """(g, G, e, E, pts, frames, axes, origins, F, M) at scaled unknowns z (module docstring)."""
    n = stiffness.shape[0]
    N = z.shape[0]
    nc = kind.shape[0]
    n_reg, c_fric, c_k, c_g = layout(N, Ne, fric_dir, extra)
    n_fric = fric_dir.shape[0]
    F0e, stiff, mag_e = F0, stiffness, mag
    if n_fric > 0:                                 # the axial frictions: forces at the fixtures
        F0e = F0.copy()
        for k in range(n_fric):
            for a in range(3):
                F0e[fix_point[k], a] += fric_dir[k, a] * z[c_fric + k] * fs
    if c_k >= 0:                                   # K → (1 + ε) K
        stiff = stiffness * (1.0 + z[c_k] * extra[STIFFNESS_SCALE])
    if c_g >= 0:                                   # B, G → (1 + γ) (B, G)
        mag_e = mag.copy()
        for a in range(1, 13):
            mag_e[a] *= 1.0 + z[c_g] * extra[GAIN_SCALE]
    r, J, pts, frames, axes, origins, F, M = evaluate(
        z[:Ne], jacobian, link_len, joint_of_link, base_R, base_p, load_point_index,
        point_of_joint, seg_of_dof, stiff, F0e, M0, fix_point, fix_pos, fix_held, mag_e, W,
        col_scale, row_scale)
    n_exact, n_soft, n_force = 0, 0, 0
    for k in range(nc):
        if kind[k] == 1:
            n_exact += 1
        elif kind[k] == 2:
            n_soft += 1
        if has_force[k]:
            n_force += 1
    nt = targets.shape[0]
    has_off, has_rot = off_sigma > 0.0, rot_sigma > 0.0
    m_hard = n + 2 * n_exact
    n_scale = (1 if c_k >= 0 else 0) + (1 if c_g >= 0 else 0)
    ne = (2 * n_soft + 2 * n_force + 2 * nc + (3 * nt + n_reg if nt > 0 else 0)
          + n_fric + (n_force if n_fric > 0 else 0) + n_scale)
    g = np.empty(m_hard)
    G = np.zeros((m_hard, N))
    e = np.empty(ne)
    E = np.zeros((ne, N))
    for j in range(n):
        g[j] = r[j]
        if jacobian:
            for c in range(Ne):
                G[j, c] = J[j, c]
    row, erow = n, 0
    for k in range(nc):
        for h in range(2):
            src = n + 2 * k + h
            if kind[k] == 1:
                g[row] = r[src]
                if jacobian:
                    for c in range(Ne):
                        G[row, c] = J[src, c]
                row += 1
            elif kind[k] == 2:
                w = L / sigma[k]
                e[erow] = r[src] * w
                if jacobian:
                    for c in range(Ne):
                        E[erow, c] = J[src, c] * w
                erow += 1
    for k in range(nc):
        for h in range(2):
            lam = z[n + 2 * k + h] * fs
            if has_force[k]:                       # sensor reading, its held components
                e[erow] = (lam - force_held[k, h]) / force_sigma[k]
                E[erow, n + 2 * k + h] = fs / force_sigma[k]
                erow += 1
        for h in range(2):                         # weak prior
            e[erow] = z[n + 2 * k + h] * fs / prior_sigma
            E[erow, n + 2 * k + h] = fs / prior_sigma
            erow += 1
    if nt > 0:
        NL = frames.shape[0]
        knot = np.empty(3)
        t = np.zeros(3)
        om = np.zeros(3)
        i = Ne
        c_off, c_rot = -1, -1
        if has_off:
            c_off = i
            for a in range(3):
                t[a] = z[i + a] * off_sigma
            i += 3
        if has_rot:
            c_rot = i
            for a in range(3):
                om[a] = z[i + a] * rot_sigma
        for p in range(nt):                        # tracked point p: on link li at d
            li = target_link[p]
            fr = li if li < NL else NL - 1         # link NL: the magnet beyond the tip
            for a in range(3):
                knot[a] = pts[li, a] + target_offset[p] * frames[fr, a, 0]
            mt = targets[p]
            for a in range(3):
                m_reg = mt[a] + t[a]
                if has_rot:
                    b, c = (a + 1) % 3, (a + 2) % 3
                    m_reg += om[b] * mt[c] - om[c] * mt[b]
                e[erow + a] = (knot[a] - m_reg) * shape_w
            if jacobian:
                for i2 in range(n):                # ∂r_p/∂Θ_i = a_i × (r_p − r_i), proximal dofs
                    if moves[li + 1, i2] == 0.0:
                        continue
                    d0 = knot[0] - origins[i2, 0]
                    d1 = knot[1] - origins[i2, 1]
                    d2 = knot[2] - origins[i2, 2]
                    a0, a1, a2 = axes[i2, 0], axes[i2, 1], axes[i2, 2]
                    s = shape_w * col_scale[i2]
                    E[erow, i2] = (a1 * d2 - a2 * d1) * s
                    E[erow + 1, i2] = (a2 * d0 - a0 * d2) * s
                    E[erow + 2, i2] = (a0 * d1 - a1 * d0) * s
                if has_off:                        # m' = m + t
                    for a in range(3):
                        E[erow + a, c_off + a] = -off_sigma * shape_w
                if has_rot:                        # m' = m + ω × m: ∂(−ω × m)/∂ω = [m]×
                    s = rot_sigma * shape_w
                    E[erow, c_rot + 1] = -mt[2] * s
                    E[erow, c_rot + 2] = mt[1] * s
                    E[erow + 1, c_rot] = mt[2] * s
                    E[erow + 1, c_rot + 2] = -mt[0] * s
                    E[erow + 2, c_rot] = -mt[1] * s
                    E[erow + 2, c_rot + 1] = mt[0] * s
            erow += 3
        for q in range(n_reg):                     # registration priors (whitened)
            e[erow] = z[Ne + q]
            E[erow, Ne + q] = 1.0
            erow += 1
    f0 = extra[FRICTION_FLOOR]
    for k in range(n_fric):                        # the axial friction: |F_x| ≤ μ_f |F_lat| as
        c = c_fric + k                             # a prior, 2σ = μ_f (|F_lat|² + f0²)^½
        ly, lz = z[n + 2 * k] * fs, z[n + 2 * k + 1] * fs
        s2 = ly * ly + lz * lz + f0 * f0
        sd = 0.5 * extra[FRICTION] * math.sqrt(s2)
        e[erow] = z[c] * fs / sd
        E[erow, c] = fs / sd
        E[erow, n + 2 * k] = -e[erow] * fs * ly / s2
        E[erow, n + 2 * k + 1] = -e[erow] * fs * lz / s2
        erow += 1
        if has_force[k]:                           # a force sensor's axial reading
            e[erow] = (z[c] * fs - force_axial[k]) / force_sigma[k]
            E[erow, c] = fs / force_sigma[k]
            erow += 1
    if c_k >= 0:                                   # the stiffness scale's prior
        e[erow] = (z[c_k] * extra[STIFFNESS_SCALE] - extra[STIFFNESS_MEAN]) \
            / extra[STIFFNESS_SIGMA]
        E[erow, c_k] = extra[STIFFNESS_SCALE] / extra[STIFFNESS_SIGMA]
        erow += 1
    if c_g >= 0:                                   # the field gain's prior
        e[erow] = (z[c_g] * extra[GAIN_SCALE] - extra[GAIN_MEAN]) / extra[GAIN_SIGMA]
        E[erow, c_g] = extra[GAIN_SCALE] / extra[GAIN_SIGMA]
        erow += 1
    if jacobian and (n_fric > 0 or c_k >= 0 or c_g >= 0):
        lev = np.empty(3)
        t = np.empty(3)
        for k in range(n_fric):                    # ∂g_j/∂λ_x,k = −(a_j × (P_k − r_j))·x_k
            P = pts[load_point_index[fix_point[k]]]
            for j in range(n):
                if seg_of_dof[j] > fix_point[k]:
                    continue
                for a in range(3):
                    t[a] = P[a] - origins[j, a]
                _cross(axes[j], t, lev)
                v = lev[0] * fric_dir[k, 0] + lev[1] * fric_dir[k, 1] + lev[2] * fric_dir[k, 2]
                G[j, c_fric + k] = -v * row_scale[j] * fs
        if c_k >= 0:                               # ∂g_j/∂ε = K_j Θ_j / K_j
            for j in range(n):
                G[j, c_k] = stiffness[j] * z[j] * row_scale[j] * extra[STIFFNESS_SCALE]
        if c_g >= 0:                               # ∂g_j/∂γ: the commanded field's columns
            cols = _field_columns(axes, origins, pts, frames, mag, row_scale)
            for j in range(n):
                G[j, c_g] = (cols[j, 0] + cols[j, 1]) * extra[GAIN_SCALE]
    return g, G, e, E, pts, frames, axes, origins, F, M


# -- small dense linear algebra: the KKT systems' structure eliminated, not a full solve ---------
@njit
def _lu(A):
    """LU with partial pivoting of square A (a copy): (LU, pivots, regular), P A = L U."""
    n = A.shape[0]
    LU = A.copy()
    piv = np.arange(n)
    big = 0.0
    for i in range(n):
        for j in range(n):
            v = abs(A[i, j])
            if not v <= big:                       # NaN propagates
                big = v
    if not math.isfinite(big) or big == 0.0:
        return LU, piv, False
    tiny = 1e-13 * big
    for k in range(n):
        p, vmax = k, abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > vmax:
                p, vmax = i, abs(LU[i, k])
        if vmax <= tiny:
            return LU, piv, False
        if p != k:
            for j in range(n):
                LU[k, j], LU[p, j] = LU[p, j], LU[k, j]
            piv[k], piv[p] = piv[p], piv[k]
        d = LU[k, k]
        for i in range(k + 1, n):
            f = LU[i, k] / d
            LU[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    LU[i, j] -= f * LU[k, j]
    return LU, piv, True


@njit
def _lu_solve(LU, piv, B):
    """X with A X = B (B (n, q)) from :func:`_lu`."""
    n, q = B.shape
    X = np.empty((n, q))
    for i in range(n):
        for c in range(q):
            X[i, c] = B[piv[i], c]
    for i in range(n):                             # L y = P b (unit diagonal)
        for k in range(i):
            f = LU[i, k]
            if f != 0.0:
                for c in range(q):
                    X[i, c] -= f * X[k, c]
    for i in range(n - 1, -1, -1):                 # U x = y
        for k in range(i + 1, n):
            f = LU[i, k]
            if f != 0.0:
                for c in range(q):
                    X[i, c] -= f * X[k, c]
        d = LU[i, i]
        for c in range(q):
            X[i, c] /= d
    return X


@njit
def _lu_solve_transposed(LU, piv, b):
    """Return x with Aᵀ x = b from :func:`_lu` (Aᵀ = Uᵀ Lᵀ P)."""
    n = b.shape[0]
    w = b.copy()
    for i in range(n):                             # Uᵀ w = b
        for k in range(i):
            w[i] -= LU[k, i] * w[k]
        w[i] /= LU[i, i]
    for i in range(n - 1, -1, -1):                 # Lᵀ v = w
        for k in range(i + 1, n):
            w[i] -= LU[k, i] * w[k]
    x = np.empty(n)
    for i in range(n):
        x[piv[i]] = w[i]
    return x


@njit
def _cholesky(M):
    """Lower Cholesky factor of symmetric M: (L, positive definite to working precision)."""
    n = M.shape[0]
    Lc = np.zeros((n, n))
    big = 0.0
    for i in range(n):
        big = max(big, abs(M[i, i]))
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        if not s > 1e-13 * big:                    # NaN, or a direction the data do not fix
            return Lc, False
        d = math.sqrt(s)
        Lc[j, j] = d
        for i in range(j + 1, n):
            t = M[i, j]
            for k in range(j):
                t -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = t / d
    return Lc, True


@njit
def _cholesky_solve(Lc, B):
    """X with (L Lᵀ) X = B, B (n, q)."""
    n, q = B.shape
    X = B.copy()
    for c in range(q):
        for i in range(n):
            t = X[i, c]
            for k in range(i):
                t -= Lc[i, k] * X[k, c]
            X[i, c] = t / Lc[i, i]
        for i in range(n - 1, -1, -1):
            t = X[i, c]
            for k in range(i + 1, n):
                t -= Lc[k, i] * X[k, c]
            X[i, c] = t / Lc[i, i]
    return X


@njit
def basic_unknowns(n, N, kind):
    """
    Return the unknowns the hard rows fix (basic), and the others.

    The joint angles and the exact fixtures' reactions (the positions-only equilibrium's unknowns:
    its Jacobian is the hard rows' square block); the soft and unknown fixtures' reactions and the
    registration are the others.
    """
    nc = kind.shape[0]
    n_exact = 0
    for k in range(nc):
        if kind[k] == 1:
            n_exact += 1
    basic = np.empty(n + 2 * n_exact, dtype=np.int64)
    other = np.empty(N - n - 2 * n_exact, dtype=np.int64)
    for j in range(n):
        basic[j] = j
    b, o = n, 0
    for k in range(nc):
        for h in range(2):
            if kind[k] == 1:
                basic[b] = n + 2 * k + h
                b += 1
            else:
                other[o] = n + 2 * k + h
                o += 1
    for c in range(n + 2 * nc, N):
        other[o] = c
        o += 1
    return basic, other


@njit
def _basic_block_lu(G, basic):
    """Return :func:`_lu` of the hard rows' basic block G_B (the columns `basic` of G)."""
    mh = basic.shape[0]
    GB = np.empty((mh, mh))
    for i in range(mh):
        for j in range(mh):
            GB[i, j] = G[i, basic[j]]
    return _lu(GB)


@njit
def _eliminate(G, P, E, e, basic, other, LU, piv, rhs0):
    """
    Solve the hard rows for the basic unknowns: z_B = a + T u, u = (z_other, p).

    With G_B the hard rows' basic block and the columns [G_other P]: T = −G_B⁻¹ [G_other P],
    a = −G_B⁻¹ rhs0. Returns (a, T, Ẽ, ẽ): the measurements in u, Ẽ = E_B T + [E_other 0] and
    ẽ = e + E_B a.
    """
    mh = basic.shape[0]
    r = other.shape[0]
    npar = P.shape[1]
    q = r + npar
    ne = e.shape[0]
    R = np.empty((mh, q + 1))
    for i in range(mh):
        R[i, 0] = rhs0[i]
        for c in range(r):
            R[i, 1 + c] = G[i, other[c]]
        for c in range(npar):
            R[i, 1 + r + c] = P[i, c]
    X = _lu_solve(LU, piv, R)
    a = np.empty(mh)
    T = np.empty((mh, q))
    for i in range(mh):
        a[i] = -X[i, 0]
        for c in range(q):
            T[i, c] = -X[i, 1 + c]
    Et = np.zeros((ne, q))
    et = e.copy()
    for row in range(ne):
        for c in range(r):
            Et[row, c] = E[row, other[c]]
        for j in range(mh):
            eb = E[row, basic[j]]
            if eb != 0.0:
                et[row] += eb * a[j]
                for c in range(q):
                    Et[row, c] += eb * T[j, c]
    return a, T, Et, et


@njit
def _kkt_step(g, G, e, E, basic, other):
    """
    Return the Gauss–Newton KKT step min ½|e + E dz|² s.t. g + G dz = 0 (null-space method).

    Returns (dz, ν, done): ν the hard rows' multipliers; done False when the hard rows' basic block
    is singular or the reduced normal matrix not positive definite (then: the full KKT solve).
    """
    mh, N = G.shape
    r = other.shape[0]
    dz = np.zeros(N)
    nu = np.zeros(mh)
    LU, piv, ok = _basic_block_lu(G, basic)
    if not ok:
        return dz, nu, False
    a, T, Et, et = _eliminate(G, np.zeros((mh, 0)), E, e, basic, other, LU, piv, g)
    M = Et.T.dot(Et)
    Lc, ok = _cholesky(M)
    if not ok:
        return dz, nu, False
    rhs = np.zeros((r, 1))
    for row in range(Et.shape[0]):
        for c in range(r):
            rhs[c, 0] -= Et[row, c] * et[row]
    dN = _cholesky_solve(Lc, rhs)
    for c in range(r):
        dz[other[c]] = dN[c, 0]
    for j in range(mh):
        v = a[j]
        for c in range(r):
            v += T[j, c] * dN[c, 0]
        dz[basic[j]] = v
    res = e + E.dot(dz)                            # G_Bᵀ ν = −E_Bᵀ (e + E dz)
    w = np.zeros(mh)
    for row in range(E.shape[0]):
        for j in range(mh):
            w[j] -= E[row, basic[j]] * res[row]
    nu = _lu_solve_transposed(LU, piv, w)
    return dz, nu, True


@njit
def _kkt_full(g, G, e, E):
    """Return the Gauss–Newton KKT step from the whole KKT matrix (least squares if singular)."""
    mh, N = G.shape
    K = np.zeros((N + mh, N + mh))
    rhs = np.empty(N + mh)
    K[:N, :N] = E.T.dot(E)
    K[:N, N:] = G.T
    K[N:, :N] = G
    rhs[:N] = -E.T.dot(e)
    rhs[N:] = -g
    solved = True
    sol = rhs
    try:
        sol = np.linalg.solve(K, rhs)
    except Exception:                              # noqa: BLE001 (singular KKT matrix)
        solved = False
    if not solved:
        sol = np.linalg.lstsq(K, rhs)[0]
    return sol[:N].copy(), sol[N:].copy()


@njit
def _merit(e, g, rho):
    s = 0.0
    for a in range(g.shape[0]):
        s += abs(g[a])
    return 0.5 * e.dot(e) + rho * s


@njit
def sqp(z, max_iter, tol, max_step, line_search, step_tol, Ne, link_len, joint_of_link, base_R,
        base_p, load_point_index, point_of_joint, seg_of_dof, stiffness, F0, M0, fix_point,
        fix_pos, fix_held, mag, W, col_scale, row_scale, kind, sigma, L, has_force, force_held,
        force_sigma, prior_sigma, fs, targets, shape_w, target_link, target_offset, moves,
        off_sigma, rot_sigma, fric_dir, force_axial, extra):
    """
    FusedEstimator._sqp in one call: Gauss–Newton KKT steps with an L1-merit backtracking.

    Returns (z, g, G, e, E, pts, frames, axes, origins, F, M, iterations, converged).
    """
    n = stiffness.shape[0]
    args = (Ne, link_len, joint_of_link, base_R, base_p, load_point_index, point_of_joint,
            seg_of_dof, stiffness, F0, M0, fix_point, fix_pos, fix_held, mag, W, col_scale,
            row_scale, kind, sigma, L, has_force, force_held, force_sigma, prior_sigma, fs,
            targets, shape_w, target_link, target_offset, moves, off_sigma, rot_sigma, fric_dir,
            force_axial, extra)
    g, G, e, E, pts, frames, axes, origins, F, M = residuals(z, True, *args)
    ok = False
    it = 0
    N = z.shape[0]
    mh = g.shape[0]
    basic, other = basic_unknowns(n, N, kind)
    for it in range(1, max_iter + 1):
        dz, nu, done = _kkt_step(g, G, e, E, basic, other)
        if not done:                               # the whole KKT matrix, as the pure path
            dz, nu = _kkt_full(g, G, e, E)
        finite = True
        for a in range(N):
            if not math.isfinite(dz[a]):
                finite = False
        if not finite:
            break
        big = 0.0
        for a in range(n):
            big = max(big, abs(dz[a]))
        if big > max_step:
            dz *= max_step / big
        numax = 0.0
        for a in range(mh):
            numax = max(numax, abs(nu[a]))
        rho = 2.0 * numax + 1.0                    # ρ above the multipliers
        phi0 = _merit(e, g, rho)
        step = 1.0
        accepted = False
        for _ in range(line_search):
            z1 = z + step * dz
            g1, G1, e1, E1, pts1, frames1, axes1, origins1, F1, M1 = residuals(z1, True, *args)
            phi1 = _merit(e1, g1, rho)
            if math.isfinite(phi1) and phi1 <= phi0 + 1e-12 * abs(phi0):
                accepted = True
                break
            step *= 0.5
        if not accepted:
            break
        z, g, G, e, E = z1, g1, G1, e1, E1
        pts, frames, axes, origins, F, M = pts1, frames1, axes1, origins1, F1, M1
        dmax, zmax = 0.0, 0.0
        for a in range(N):
            dmax = max(dmax, abs(dz[a]))
            zmax = max(zmax, abs(z[a]))
        gmax = 0.0
        for a in range(mh):
            gmax = max(gmax, abs(g[a]))
        small = step * dmax <= step_tol * (1.0 + zmax)
        if gmax <= tol and (small or step * dmax < 1e-7):
            ok = True
            break
    return z, g, G, e, E, pts, frames, axes, origins, F, M, it, ok


@njit
def load_columns(n_hard, x, axes, origins, pts, frames, mag, gravity, row_scale, field_sigma,
                 param_root, stiffness_sigma):
    """
    FusedEstimator._load_columns: the covariance's extra unknowns as columns of the hard rows.

    The field's and gradient's relative errors (one scale each, 1σ field_sigma, with a magnet),
    then either the calibration's (ε_EI, |μ|, t_y, t_z, m) through `param_root` (5, q) = V √w of
    its covariance, or the stiffness's relative error (1σ stiffness_sigma); (n_hard, columns).
    """
    n = axes.shape[0]
    has_mag = mag[0] != 0.0
    use_field = field_sigma > 0.0 and has_mag
    use_param = param_root.shape[1] > 0
    ncol = (2 if use_field else 0) + (param_root.shape[1] if use_param
                                      else (1 if stiffness_sigma > 0.0 else 0))
    out = np.zeros((n_hard, ncol))
    NL = frames.shape[0]
    mu = np.zeros(3)
    xt = np.zeros(3)
    Bc = np.zeros(3)
    R = frames[NL - 1]
    h, dh = mag[20], mag[21]
    if has_mag:
        for a in range(3):
            xt[a] = R[a, 0]
            mu[a] = mag[13] * (R[a, 0] * mag[17] + R[a, 1] * mag[18] + R[a, 2] * mag[19])
        for a in range(3):
            Bc[a] = mag[1 + a] + dh * (mag[4 + 3 * a] * xt[0] + mag[5 + 3 * a] * xt[1]
                                       + mag[6 + 3 * a] * xt[2])
    tip = pts[pts.shape[0] - 1]
    C = np.empty((n, 3))
    d = np.empty(3)
    for j in range(n):
        for a in range(3):
            d[a] = tip[a] - origins[j, a]
        _cross(axes[j], d, C[j])                 # a_j × (p_tip − r_j)
    col = 0
    if use_field:                                 # d g / d(scale of B), (scale of G)
        cols = _field_columns(axes, origins, pts, frames, mag, row_scale)
        for j in range(n):
            out[j, col] = cols[j, 0] * field_sigma
            out[j, col + 1] = cols[j, 1] * field_sigma
        col += 2
    if use_param:
        dG = np.zeros((n_hard, 5))
        for j in range(n):
            dG[j, 0] = x[j]                       # K → (1 + ε) K: the scaled row gains ε Θ
        if has_mag:
            dn = mag[17:20]
            tz = math.asin(min(1.0, max(-1.0, dn[1])))
            ty = math.atan2(-dn[2], dn[0])
            cy, sy, cz, sz = math.cos(ty), math.sin(ty), math.cos(tz), math.sin(tz)
            dd = np.array([[dn[0], dn[1], dn[2]], [-sy * cz, 0.0, -cy * cz],
                           [-cy * sz, cz, sy * sz]])
            scale = np.array([1.0, mag[13], mag[13]])
            dmu = np.zeros((4, 3))
            dF = np.zeros((4, 3))
            dM = np.zeros((4, 3))
            for p in range(3):
                for a in range(3):
                    dmu[p, a] = scale[p] * (R[a, 0] * dd[p, 0] + R[a, 1] * dd[p, 1]
                                            + R[a, 2] * dd[p, 2])
                for a in range(3):
                    dF[p, a] = dmu[p, 0] * mag[4 + a] + dmu[p, 1] * mag[7 + a] \
                        + dmu[p, 2] * mag[10 + a]
                _cross(dmu[p], Bc, dM[p])
            for a in range(3):
                dF[3, a] = gravity[a]
            if h != 0.0:
                t = np.empty(3)
                for p in range(4):
                    _cross(xt, dF[p], t)
                    for a in range(3):
                        dM[p, a] += h * t[a]
            for j in range(n):
                for p in range(4):
                    v = 0.0
                    for a in range(3):
                        v += axes[j, a] * dM[p, a] + C[j, a] * dF[p, a]
                    dG[j, 1 + p] = -v * row_scale[j]
        prod = dG.dot(param_root)                 # p = V √w u, u ~ N(0, I)
        for a in range(n_hard):
            for q in range(prod.shape[1]):
                out[a, col + q] = prod[a, q]
    elif stiffness_sigma > 0.0:                   # scaled row Θ − τ/K gains ε τ/K = ε Θ
        for j in range(n):
            out[j, col] = x[j] * stiffness_sigma
    return out


@njit
def _kkt_covariance(G, E, P):
    """
    Return the (N, N) block of Z (Zᵀ H Z)⁺ Zᵀ from the whole KKT matrix, or an SVD null space.

    Z (Zᵀ H Z)⁻¹ Zᵀ is the top-left block of the KKT matrix's inverse [H Gᵀ; G 0]⁻¹ when that is
    regular (ZᵀHZ positive definite, G of full rank): one solve for the N columns asked; else
    Z from the SVD of [G P] and a pseudo-inverse (an unobservable direction gets no variance).
    """
    mh, N = G.shape
    Ne = N
    npar = P.shape[1]
    Na = N + npar
    Ga = np.zeros((mh, Na))
    Ga[:, :N] = G
    Ga[:, N:] = P
    EtE = np.zeros((Na, Na))
    EtE[:N, :N] = E.T.dot(E)
    for a in range(npar):
        EtE[N + a, N + a] = 1.0
    Sz = np.zeros((Ne, Ne))
    K = np.zeros((Na + mh, Na + mh))
    K[:Na, :Na] = EtE
    K[:Na, Na:] = Ga.T
    K[Na:, :Na] = Ga
    rhs = np.zeros((Na + mh, Ne))
    for a in range(Ne):
        rhs[a, a] = 1.0
    regular = True
    X = rhs
    try:
        X = np.ascontiguousarray(np.linalg.solve(K, rhs))
    except Exception:                             # noqa: BLE001 (singular: the null space)
        regular = False
    if regular:                                   # an unobservable direction: as singular
        bound = 1e-10 * np.abs(K).max() * np.abs(X).max()
        regular = math.isfinite(bound) and np.abs(K.dot(X) - rhs).max() <= bound
    if regular:
        return 0.5 * (X[:Ne] + X[:Ne].T)
    if mh > 0:                                    # scipy.linalg.null_space's rank rule
        _, sv, Vt = np.linalg.svd(Ga)
        smax = sv.max() if sv.shape[0] else 0.0
        rank = 0
        for a in range(sv.shape[0]):
            if sv[a] > np.finfo(np.float64).eps * max(mh, Na) * smax:
                rank += 1
        Z = np.ascontiguousarray(Vt[rank:].T)
    else:
        Z = np.eye(Na)
    nz = Z.shape[1]
    if nz > 0:
        H = Z.T.dot(EtE).dot(Z)
        H = 0.5 * (H + H.T)
        w, V = np.linalg.eigh(H)                  # numpy.linalg.pinv(hermitian=True)'s cutoff
        cutoff = 1e-15 * np.abs(w).max()
        for a in range(nz):
            w[a] = 1.0 / w[a] if abs(w[a]) > cutoff else 0.0
        ZV = Z[:Ne].dot(V)
        Sz = (ZV * w).dot(ZV.T)
    return Sz


@njit
def _reduced_covariance(G, E, P, basic, other):
    """
    Σ_z = Z (Zᵀ H Z)⁻¹ Zᵀ with Z = [T; I] from :func:`_eliminate` (the (N, N) block of z).

    (Σ, regular): not regular when the hard rows' basic block is singular or Zᵀ H Z (the reduced
    normal matrix with the load columns' unit priors) is not positive definite.
    """
    mh, N = G.shape
    Ne = N
    r = other.shape[0]
    npar = P.shape[1]
    q = r + npar
    Sz = np.zeros((Ne, Ne))
    LU, piv, ok = _basic_block_lu(G, basic)
    if not ok:
        return Sz, False
    _, T, Et, _ = _eliminate(G, P, E, np.zeros(E.shape[0]), basic, other, LU, piv,
                             np.zeros(mh))
    M = Et.T.dot(Et)
    for c in range(r, q):                          # the load columns' unit priors
        M[c, c] += 1.0
    Lc, ok = _cholesky(M)
    if not ok:
        return Sz, False
    Z = np.zeros((Ne, q))
    for j in range(mh):
        if basic[j] < Ne:
            for c in range(q):
                Z[basic[j], c] = T[j, c]
    for c in range(r):
        if other[c] < Ne:
            Z[other[c], c] = 1.0
    Y = _cholesky_solve(Lc, np.ascontiguousarray(Z.T))     # (Zᵀ H Z)⁻¹ Zᵀ
    Sz = Z.dot(Y)
    return 0.5 * (Sz + Sz.T), True


@njit
def lateral_conditioning(Sz, n, nc):
    """Condition number of the (2 nc, 2 nc) block of Σ_z of the contacts' held reactions."""
    if nc == 0:
        return 1.0
    S = np.ascontiguousarray(Sz[n:n + 2 * nc, n:n + 2 * nc])
    w = np.linalg.eigvalsh(0.5 * (S + S.T))
    if not w[0] > 0.0:
        return math.inf
    return w[2 * nc - 1] / w[0]


@njit
def covariance(G, E, P, col_scale, axes, origins, load_points, fix_held, seg_of_dof, kind,
               fric_dir, c_fric):
    """
    FusedEstimator._result's covariances: Σ_z = Z (Zᵀ EᵀE Z)⁺ Zᵀ on the equilibrium manifold.

    Z spans the null space of the hard rows [G P] (P the load columns, unit priors): from the
    hard rows solved for their basic unknowns (:func:`_reduced_covariance`), else the KKT matrix,
    else an SVD null space with a pseudo-inverse. Returns the contact forces' (nc, 3, 3) (with
    their axial frictions, columns from c_fric, when estimated) and the contact points' (nc, 3, 3)
    covariances, the variances of every scaled unknown (N,), and the conditioning: the condition
    number of the lateral contact forces' joint covariance (every held component of every
    contact: how much worse the worst-determined combination of forces is than the best).
    """
    mh, N = G.shape
    basic, other = basic_unknowns(axes.shape[0], N, kind)
    Sz, regular = _reduced_covariance(G, E, P, basic, other)
    if not regular:
        Sz = _kkt_covariance(G, E, P)
    n = axes.shape[0]
    n_fric = fric_dir.shape[0]
    conditioning = lateral_conditioning(Sz, n, fix_held.shape[0])
    nc = fix_held.shape[0]
    fcov = np.zeros((nc, 3, 3))
    pcov = np.zeros((nc, 3, 3))
    dP = np.zeros((n, 3))
    t = np.empty(3)
    Sx = Sz[:n, :n] * np.outer(col_scale[:n], col_scale[:n])
    S3 = np.zeros((3, 3))
    D = np.zeros((3, 3))
    idx = np.empty(3, dtype=np.int64)
    fs = col_scale[n] if col_scale.shape[0] > n else 1.0
    for k in range(nc):
        nd = 3 if n_fric > 0 else 2               # the reaction's directions: H_k (and x_k)
        idx[0], idx[1], idx[2] = n + 2 * k, n + 2 * k + 1, c_fric + k
        for a in range(3):
            D[a, 0], D[a, 1] = fix_held[k, a, 0], fix_held[k, a, 1]
            D[a, 2] = fric_dir[k, a] if n_fric > 0 else 0.0
        for a in range(nd):
            for b in range(nd):
                S3[a, b] = Sz[idx[a], idx[b]] * fs * fs
        for a in range(3):                        # D S D ᵀ
            for b in range(3):
                v = 0.0
                for c in range(nd):
                    for d in range(nd):
                        v += D[a, c] * S3[c, d] * D[b, d]
                fcov[k, a, b] = v
        for i in range(n):                        # ∂P_k/∂Θ_i for the dofs that move P_k
            if seg_of_dof[i] <= k:
                for a in range(3):
                    t[a] = load_points[k, a] - origins[i, a]
                _cross(axes[i], t, dP[i])
            else:
                dP[i, 0] = dP[i, 1] = dP[i, 2] = 0.0
        pcov[k] = dP.T.dot(Sx).dot(dP)
    variances = np.empty(N)
    for a in range(N):
        variances[a] = Sz[a, a]
    return fcov, pcov, variances, conditioning


@njit
def estimate(z, max_iter, tol, max_step, line_search, step_tol, Ne, link_len, joint_of_link,
             base_R, base_p, load_point_index, point_of_joint, seg_of_dof, stiffness, F0, M0,
             fix_point, fix_pos, fix_held, mag, W, col_scale, row_scale, kind, sigma, L,
             has_force, force_held, force_sigma, prior_sigma, fs, targets, shape_w,
             target_link, target_offset, moves, off_sigma, rot_sigma, fric_dir, force_axial, extra,
             with_covariance, gravity, field_sigma, param_root, stiffness_sigma):
    """
    FusedEstimator.estimate's solve and its result in one call.

    The SQP (:func:`sqp`) from z, then at its end the contact forces H_k λ_k (+ x_k λ_x,k, the
    axial frictions), the contact points and (with_covariance) their covariances
    (:func:`load_columns`, :func:`covariance`; zeros without). Returns (z, e, ½|e|², max |g|,
    joint points, link frames, tip force, tip moment, forces, force covariances, contact points,
    point covariances, variances of z (N,), condition number, iterations, converged).
    """
    z, g, G, e, E, pts, frames, axes, origins, F, M, it, ok = sqp(
        z, max_iter, tol, max_step, line_search, step_tol, Ne, link_len, joint_of_link, base_R,
        base_p, load_point_index, point_of_joint, seg_of_dof, stiffness, F0, M0, fix_point,
        fix_pos, fix_held, mag, W, col_scale, row_scale, kind, sigma, L, has_force, force_held,
        force_sigma, prior_sigma, fs, targets, shape_w, target_link, target_offset, moves,
        off_sigma, rot_sigma, fric_dir, force_axial, extra)
    n = stiffness.shape[0]
    nc = fix_held.shape[0]
    m = load_point_index.shape[0]
    N = z.shape[0]
    _, c_fric, _, _ = layout(N, Ne, fric_dir, extra)
    forces = np.zeros((nc, 3))
    for k in range(nc):
        for a in range(3):
            forces[k, a] = (fix_held[k, a, 0] * z[n + 2 * k] * col_scale[n + 2 * k]
                            + fix_held[k, a, 1] * z[n + 2 * k + 1] * col_scale[n + 2 * k + 1])
            if fric_dir.shape[0] > 0:
                forces[k, a] += fric_dir[k, a] * z[c_fric + k] * fs
    load_points = np.empty((m, 3))
    for k in range(m):
        for a in range(3):
            load_points[k, a] = pts[load_point_index[k], a]
    if with_covariance:
        x = z[:Ne] * col_scale
        P = load_columns(G.shape[0], x, axes, origins, pts, frames, mag, gravity, row_scale,
                         field_sigma, param_root, stiffness_sigma)
        fcov, pcov, variances, conditioning = covariance(
            G, E, P, col_scale, axes, origins, load_points, fix_held, seg_of_dof, kind, fric_dir,
            c_fric)
    else:
        fcov, pcov = np.zeros((nc, 3, 3)), np.zeros((nc, 3, 3))
        variances, conditioning = np.zeros(N), math.nan
    gmax = 0.0
    for a in range(g.shape[0]):
        gmax = max(gmax, abs(g[a]))
    return (z, e, 0.5 * e.dot(e), gmax, pts, frames, F[m - 1].copy(), M[m - 1].copy(), forces,
            fcov, load_points[:nc].copy(), pcov, variances, conditioning, it, ok)


@register_warmer
def _warm() -> None:
    """Run both kernels once: two segments, an exact and a soft fixture, a shape, registration."""
    nl, m = 3, 2
    NL = nl * m
    joint_of_link = np.array([-1 if i == 0 else k * (nl - 1) + i - 1
                              for k in range(m) for i in range(nl)], dtype=np.int64)
    n = 2 * m * (nl - 1)
    chain = (np.full(NL, 0.01), joint_of_link, np.eye(3), np.zeros(3),
             np.arange(1, m + 1, dtype=np.int64) * nl,
             np.flatnonzero(joint_of_link >= 0).astype(np.int64),
             np.repeat(np.arange(m), 2 * (nl - 1)).astype(np.int64), np.full(n, 0.01))
    mag = np.zeros(MAGNET_SIZE)
    mag[0], mag[2], mag[13], mag[17] = 1.0, 0.01, 0.1, 1.0
    nf = 2
    Ne, N = n + 2 * nf, n + 2 * nf + 6
    pts = kinematics(np.zeros(n), chain[0], chain[1], chain[2], chain[3])[0]
    loads = (np.zeros((m, 3)), np.zeros((m, 3)), np.arange(nf, dtype=np.int64),
             np.zeros((nf, 3)), np.zeros((nf, 3, 2)), mag, np.zeros((NL + 1, 3)), np.ones(Ne),
             np.ones(Ne))
    nk = NL + 2                                    # the links' far points and the magnet
    meas = (np.array([1, 2], dtype=np.int64), np.array([0.0, 1e-4]), 0.06,
            np.array([True, False]), np.zeros((nf, 2)), np.array([1e-3, 0.0]), 1.0, 1.0,
            np.vstack([pts[1:], pts[-1:]]), 1e4, np.arange(NL + 1, dtype=np.int64),
            np.full(NL + 1, 0.005), np.ones((nk, n)), 1e-4, 1e-3)
    extra = np.zeros(EXTRA_SIZE)                  # friction and both session unknowns
    extra[FRICTION], extra[FRICTION_FLOOR] = 0.2, 1e-3
    extra[STIFFNESS_SCALE], extra[STIFFNESS_SIGMA] = 0.05, 0.05
    extra[GAIN_SCALE], extra[GAIN_SIGMA] = 0.05, 0.05
    session = (np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.zeros(nf), extra)
    N += nf + 2
    z = np.zeros(N)
    residuals(z, True, Ne, *chain, *loads, *meas, *session)
    z, g, G, e, E, pts, frames, axes, origins, F, M, it, ok = sqp(
        z, 3, 1e-9, 0.5, 4, 1e-10, Ne, *chain, *loads, *meas, *session)
    for root in (np.eye(5), np.zeros((5, 0))):
        estimate(np.zeros(N), 3, 1e-9, 0.5, 4, 1e-10, Ne, *chain, *loads, *meas, *session, True,
                 np.array([0.0, 0.0, -9.81]), 0.03, root, 0.03)
        P = load_columns(G.shape[0], z[:Ne], axes, origins, pts, frames, mag,
                         np.array([0.0, 0.0, -9.81]), np.ones(Ne), 0.03, root, 0.03)
        covariance(G, E, P, np.ones(Ne), axes, origins, pts[chain[4]], loads[4], chain[6],
                   meas[0], session[0], Ne + 6)
