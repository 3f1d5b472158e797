"""
The reference rod's shooting integration, compiled: the RK4 march of the Kirchhoff rod's state.

Imported only when the compiled kernels are active (prb_estimator.core.compiled): it imports
numba. The same arithmetic as the pure path (prb_estimator.core.rod.cosserat._Problem.rhs and the
loop of _Problem.shoot), written per case over scalars: with one case (the simulated rig, an
obstacle solve's rod) the pure path's cost is its numpy calls, some 70 µs per right-hand side.
The packed state y (18,) is r, the directors d1, d2, d3 as rows, n, m (dimensionless); the
tangent t (18, nu) its derivative with respect to the shooting unknowns. Results agree with the
pure path's to round-off (sums in another order).
"""
from __future__ import annotations

import numpy as np

from prb_estimator.core.compiled import njit, register_warmer

NY = 18


@njit
def _rhs(y, t, kinv, q, lam, tangent, out, tout):
    """
    Write the state's derivative y' into out (18,), its tangent's t' into tout (18, nu).

    r' = d1, d_i' = w × d_i with w = R K⁻¹ Rᵀ m, n' = −λ q, m' = n × d1 (cosserat's module
    docstring); q (3,): the distributed force per length.
    """
    m0, m1, m2 = y[15], y[16], y[17]
    u0 = kinv[0] * (y[3] * m0 + y[4] * m1 + y[5] * m2)
    u1 = kinv[1] * (y[6] * m0 + y[7] * m1 + y[8] * m2)
    u2 = kinv[2] * (y[9] * m0 + y[10] * m1 + y[11] * m2)
    w0 = u0 * y[3] + u1 * y[6] + u2 * y[9]
    w1 = u0 * y[4] + u1 * y[7] + u2 * y[10]
    w2 = u0 * y[5] + u1 * y[8] + u2 * y[11]
    out[0], out[1], out[2] = y[3], y[4], y[5]
    for i in range(3):
        a = 3 + 3 * i
        di0, di1, di2 = y[a], y[a + 1], y[a + 2]
        out[a] = w1 * di2 - w2 * di1
        out[a + 1] = w2 * di0 - w0 * di2
        out[a + 2] = w0 * di1 - w1 * di0
    out[12], out[13], out[14] = -lam * q[0], -lam * q[1], -lam * q[2]
    n0, n1, n2 = y[12], y[13], y[14]
    out[15] = n1 * y[5] - n2 * y[4]
    out[16] = n2 * y[3] - n0 * y[5]
    out[17] = n0 * y[4] - n1 * y[3]
    if not tangent:
        return
    for j in range(t.shape[1]):
        dm0, dm1, dm2 = t[15, j], t[16, j], t[17, j]
        du0 = kinv[0] * (t[3, j] * m0 + t[4, j] * m1 + t[5, j] * m2
                         + y[3] * dm0 + y[4] * dm1 + y[5] * dm2)
        du1 = kinv[1] * (t[6, j] * m0 + t[7, j] * m1 + t[8, j] * m2
                         + y[6] * dm0 + y[7] * dm1 + y[8] * dm2)
        du2 = kinv[2] * (t[9, j] * m0 + t[10, j] * m1 + t[11, j] * m2
                         + y[9] * dm0 + y[10] * dm1 + y[11] * dm2)
        dw0 = du0 * y[3] + du1 * y[6] + du2 * y[9] + u0 * t[3, j] + u1 * t[6, j] + u2 * t[9, j]
        dw1 = du0 * y[4] + du1 * y[7] + du2 * y[10] + u0 * t[4, j] + u1 * t[7, j] + u2 * t[10, j]
        dw2 = du0 * y[5] + du1 * y[8] + du2 * y[11] + u0 * t[5, j] + u1 * t[8, j] + u2 * t[11, j]
        tout[0, j], tout[1, j], tout[2, j] = t[3, j], t[4, j], t[5, j]
        for i in range(3):       # (w × d_i)' = w × dd_i + dw × d_i
            a = 3 + 3 * i
            di0, di1, di2 = y[a], y[a + 1], y[a + 2]
            e0, e1, e2 = t[a, j], t[a + 1, j], t[a + 2, j]
            tout[a, j] = (w1 * e2 + dw1 * di2) - (w2 * e1 + dw2 * di1)
            tout[a + 1, j] = (w2 * e0 + dw2 * di0) - (w0 * e2 + dw0 * di2)
            tout[a + 2, j] = (w0 * e1 + dw0 * di1) - (w1 * e0 + dw1 * di0)
        tout[12, j] = tout[13, j] = tout[14, j] = 0.0
        dn0, dn1, dn2 = t[12, j], t[13, j], t[14, j]       # (n × d1)' = n × dd1 + dn × d1
        tout[15, j] = (n1 * t[5, j] + dn1 * y[5]) - (n2 * t[4, j] + dn2 * y[4])
        tout[16, j] = (n2 * t[3, j] + dn2 * y[3]) - (n0 * t[5, j] + dn0 * y[5])
        tout[17, j] = (n0 * t[4, j] + dn0 * y[4]) - (n1 * t[3, j] + dn1 * y[3])


@njit
def shoot(x, knots, steps_per_interval, jump_f, jump_m, fix_index, fix_H, lam, kinv, fdist,
          tangent, store):
    """
    Integrate every case from the clamp with unknowns x (B, nu) (cosserat._Problem.shoot).

    knots (P,): the breakpoints, 0 and 1 included; steps_per_interval (P − 1,) int64; jump_f,
    jump_m (B, P, 3): the point loads at the knots (λ scales them); fix_index (K,) int64: each
    fixture's knot, in the unknowns' order; fix_H (K, 3, 2): its held directions; kinv (3,);
    fdist (B, 3): the distributed force. Returns (y_end (B, 18), t_end (B, nu, 18), fix_r
    (B, K, 3), fix_dr (B, K, nu, 3), nodes (B, N + 1, 18): the state at every node, the
    proximal side at a knot, when `store`, else (B, 0, 18)); the tangents are zeros without
    `tangent`.
    """
    B, nu = x.shape[0], x.shape[1]
    P, K = knots.shape[0], fix_index.shape[0]
    n_nodes = 1
    for i in range(P - 1):
        n_nodes += steps_per_interval[i]
    y_end = np.zeros((B, NY))
    t_end = np.zeros((B, nu, NY))
    fix_r = np.zeros((B, K, 3))
    fix_dr = np.zeros((B, K, nu, 3))
    nodes = np.zeros((B, n_nodes if store else 0, NY))
    nt = nu if tangent else 0
    y = np.empty(NY)
    yt = np.empty(NY)
    t = np.empty((NY, nt))
    tt = np.empty((NY, nt))
    k1, k2, k3, k4 = np.empty(NY), np.empty(NY), np.empty(NY), np.empty(NY)
    s1, s2, s3, s4 = (np.empty((NY, nt)), np.empty((NY, nt)), np.empty((NY, nt)),
                      np.empty((NY, nt)))
    for b in range(B):
        q = fdist[b]
        y[:] = 0.0
        y[3] = y[7] = y[11] = 1.0
        for c in range(6):
            y[12 + c] = x[b, c]
        t[:, :] = 0.0
        for c in range(min(6, nt)):
            t[12 + c, c] = 1.0
        node = 0
        for pi in range(P):
            if pi > 0:
                nst = steps_per_interval[pi - 1]
                h = (knots[pi] - knots[pi - 1]) / nst
                for step in range(nst):
                    _rhs(y, t, kinv, q, lam, tangent, k1, s1)
                    for r in range(NY):
                        yt[r] = y[r] + 0.5 * h * k1[r]
                        for j in range(nt):
                            tt[r, j] = t[r, j] + 0.5 * h * s1[r, j]
                    _rhs(yt, tt, kinv, q, lam, tangent, k2, s2)
                    for r in range(NY):
                        yt[r] = y[r] + 0.5 * h * k2[r]
                        for j in range(nt):
                            tt[r, j] = t[r, j] + 0.5 * h * s2[r, j]
                    _rhs(yt, tt, kinv, q, lam, tangent, k3, s3)
                    for r in range(NY):
                        yt[r] = y[r] + h * k3[r]
                        for j in range(nt):
                            tt[r, j] = t[r, j] + h * s3[r, j]
                    _rhs(yt, tt, kinv, q, lam, tangent, k4, s4)
                    for r in range(NY):
                        y[r] = y[r] + (h / 6.0) * (k1[r] + 2.0 * (k2[r] + k3[r]) + k4[r])
                        for j in range(nt):
                            t[r, j] = t[r, j] + (h / 6.0) * (
                                s1[r, j] + 2.0 * (s2[r, j] + s3[r, j]) + s4[r, j])
                    if store and step < nst - 1:
                        nodes[b, node] = y
                        node += 1
            if store:
                nodes[b, node] = y            # the proximal side at the knot
                node += 1
            # jumps at the knot: point loads and fixture reactions (n(s+) = n(s-) − F)
            for c in range(3):
                y[12 + c] -= lam * jump_f[b, pi, c]
                y[15 + c] -= lam * jump_m[b, pi, c]
            for k in range(K):
                if fix_index[k] != pi:
                    continue
                for c in range(3):
                    fix_r[b, k, c] = y[c]
                    for j in range(nt):
                        fix_dr[b, k, j, c] = t[c, j]
                p0, p1 = x[b, 6 + 2 * k], x[b, 7 + 2 * k]
                for c in range(3):
                    y[12 + c] -= p0 * fix_H[k, c, 0] + p1 * fix_H[k, c, 1]
                    if tangent:
                        t[12 + c, 6 + 2 * k] -= fix_H[k, c, 0]
                        t[12 + c, 7 + 2 * k] -= fix_H[k, c, 1]
        y_end[b] = y
        for j in range(nt):
            for r in range(NY):
                t_end[b, j, r] = t[r, j]
    return y_end, t_end, fix_r, fix_dr, nodes


def arrays(prob) -> tuple:
    """Return the kernel's fixed inputs of a cosserat._Problem (float64 / int64, C order)."""
    c = np.ascontiguousarray
    return (c(prob.knots, dtype=np.float64),
            c(prob.steps_per_interval, dtype=np.int64).reshape(-1),
            c(prob.jump_f, dtype=np.float64), c(prob.jump_m, dtype=np.float64),
            c(prob.fix_index, dtype=np.int64).reshape(-1),
            c(prob.fix_H, dtype=np.float64).reshape(-1, 3, 2))


@register_warmer
def _warm() -> None:
    """Run the kernel once on two cases with a fixture, with and without the tangent."""
    B, P, K = 2, 3, 1
    nu = 6 + 2 * K
    knots = np.array([0.0, 0.5, 1.0])
    spi = np.array([2, 2], dtype=np.int64)
    jf, jm = np.zeros((B, P, 3)), np.zeros((B, P, 3))
    H = np.zeros((K, 3, 2))
    H[0, 1, 0] = H[0, 2, 1] = 1.0
    x = np.full((B, nu), 0.01)
    for tangent, store in ((True, False), (False, True)):
        shoot(x, knots, spi, jf, jm, np.array([1], dtype=np.int64), H, 1.0, np.ones(3),
              np.zeros((B, 3)), tangent, store)
