"""
3D centreline from two calibrated views.

- Correspondence: every point of one view's ordered centreline is matched to the other view's
  centreline where it crosses the point's epipolar line (l = F u, fundamental matrix of the real
  perspective pair, not the orthographic xy/xz shortcut). The crossing is chosen by a monotone
  dynamic programme along both curves (base to tip in both), refined to sub-pixel by linear
  interpolation of the signed epipolar distance. Matching runs both ways; each match is weighted
  by sin² of the angle between the epipolar line and the curve it crosses (where they are nearly
  parallel the crossing, hence depth, is ill-conditioned).
- Triangulation: linear DLT (Hartley & Zisserman 12.2, inhomogeneous least squares) or the
  mid-point of the two rays.
- Curve: penalised least-squares cubic B-spline (P-spline) through the weighted points, base
  pinned at the prb_base origin; resampled to N points equally spaced in arc length (the paper
  compares shapes at 25 points, Eq. 29); frames with x along the tangent (parallel transport).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

from prb_estimator.core.screw import frame_from_tangent

from .camera import PinholeCamera, epipolar_lines, fundamental_matrix


# -- correspondence ------------------------------------------------------------------------------
def _arclen(P):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


def _tangents(P):
    T = np.gradient(P, axis=0)
    return T / np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)


def match_along_epipolar(uvA, validA, uvB, validB, F):
    """
    Match each valid point of polyline A (ideal pixels, ordered) to polyline B.

    The match is where B crosses the point's epipolar line l = F u_A (u_Bᵀ F u_A = 0).

    All crossings of every line with every B segment are found at once (sign changes of the signed
    distance matrix). A line crossing B once takes that crossing; with several crossings (B folds
    back in the epipolar direction) the one nearest the position predicted from the neighbouring
    unique matches is taken (order along both curves is preserved); with none (beyond an end) the
    nearest B point is used with zero conditioning. Sub-pixel by linear interpolation.
    Returns (ia, uvB matched (n, 2), sB (n,) arc length along B, cond (n,) = |sin| of the crossing
    angle, epi (n,) residual epipolar distance in px).
    """
    ia = np.flatnonzero(validA)
    if ia.size == 0 or np.count_nonzero(validB) < 2:
        return ia[:0], np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0)
    lines = epipolar_lines(F, uvA[ia])                              # (n, 3), unit normals
    S = lines[:, :2] @ uvB.T + lines[:, 2:3]                        # signed distances (n, m)
    seg_ok = validB[:-1] & validB[1:]
    cross = (np.signbit(S[:, :-1]) != np.signbit(S[:, 1:])) & seg_ok[None, :]
    count = cross.sum(axis=1)
    n, m = S.shape
    jidx = np.arange(m - 1)
    first = np.argmax(cross, axis=1)
    single = count == 1
    if np.any(single):
        pred = np.interp(np.arange(n), np.flatnonzero(single), first[single].astype(float))
    else:
        pred = np.linspace(0, m - 2, n)
    multi = count > 1
    if np.any(multi):
        dist = np.where(cross[multi], np.abs(jidx[None, :] - pred[multi, None]), np.inf)
        first[multi] = np.argmin(dist, axis=1)
    j = first
    none = count == 0
    rows = np.arange(n)
    s0, s1 = S[rows, j], S[rows, j + 1]
    frac = np.where(none, 0.0, s0 / np.where(s0 - s1 != 0, s0 - s1, 1.0))
    if np.any(none):  # no crossing: nearest valid B point
        C = np.where(validB[None, :], np.abs(S[none]), np.inf)
        jn = np.argmin(C, axis=1)
        j = j.copy()
        j[none] = np.minimum(jn, m - 2)
        frac[none] = (jn - j[none]).astype(float)
    sB_all = _arclen(uvB)
    out_uv = uvB[j] + frac[:, None] * (uvB[j + 1] - uvB[j])
    out_s = sB_all[j] + frac * (sB_all[j + 1] - sB_all[j])
    seg_dir = uvB[j + 1] - uvB[j]
    seg_dir /= np.maximum(np.linalg.norm(seg_dir, axis=1, keepdims=True), 1e-12)
    cond = np.where(none, 0.0, np.abs(np.einsum('ij,ij->i', lines[:, :2], seg_dir)))
    epi = np.abs(np.einsum('ij,ij->i', lines[:, :2], out_uv) + lines[:, 2])
    # order along both curves: drop matches that run backwards along B
    back = np.zeros(n, bool)
    back[1:] = out_s[1:] < np.maximum.accumulate(out_s)[:-1] - 2.0
    cond = np.where(back, 0.0, cond)
    return ia, out_uv, out_s, cond, epi


def match_along_epipolar_dp(uvA, validA, uvB, validB, F):
    """
    Match as :func:`match_along_epipolar` does, by a monotone dynamic programme.

    The reference matcher (slower, kept for comparison): a monotone dynamic programme over the
    |signed epipolar distance| cost, row by row. Same outputs as :func:`match_along_epipolar`.
    """
    ia = np.flatnonzero(validA)
    if ia.size == 0 or np.count_nonzero(validB) < 2:
        return ia[:0], np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0)
    lines = epipolar_lines(F, uvA[ia])
    S = lines[:, :2] @ uvB.T + lines[:, 2:3]
    C = np.where(validB[None, :], np.abs(S), 1e6)
    n, m = C.shape
    D = np.empty_like(C)
    arg = np.zeros((n, m), np.int64)
    D[0] = C[0]
    jj = np.arange(m)
    for i in range(1, n):
        prev = D[i - 1]
        cm = np.minimum.accumulate(prev)
        arg[i] = np.maximum.accumulate(np.where(prev <= cm, jj, 0))
        D[i] = C[i] + cm
    j = np.empty(n, np.int64)
    j[-1] = int(np.argmin(D[-1]))
    for i in range(n - 1, 0, -1):
        j[i - 1] = arg[i, j[i]]
    j = np.minimum(j, m - 2)
    rows = np.arange(n)
    # the crossing lies on the segment after the nearest vertex, or the one before it
    before = (j > 0) & (np.signbit(S[rows, j]) == np.signbit(S[rows, j + 1]))
    j = np.where(before & (np.signbit(S[rows, np.maximum(j - 1, 0)]) != np.signbit(S[rows, j])),
                 j - 1, j)
    s0, s1 = S[rows, j], S[rows, j + 1]
    ok = np.signbit(s0) != np.signbit(s1)
    frac = np.where(ok, s0 / np.where(s0 - s1 != 0, s0 - s1, 1.0), 0.0)
    sB_all = _arclen(uvB)
    out_uv = uvB[j] + frac[:, None] * (uvB[j + 1] - uvB[j])
    out_s = sB_all[j] + frac * (sB_all[j + 1] - sB_all[j])
    seg_dir = uvB[j + 1] - uvB[j]
    seg_dir /= np.maximum(np.linalg.norm(seg_dir, axis=1, keepdims=True), 1e-12)
    cond = np.abs(np.einsum('ij,ij->i', lines[:, :2], seg_dir))
    epi = np.abs(np.einsum('ij,ij->i', lines[:, :2], out_uv) + lines[:, 2])
    return ia, out_uv, out_s, cond, epi


def triangulate_dlt(camA: PinholeCamera, camB: PinholeCamera, uvA, uvB) -> np.ndarray:
    """Triangulate ideal-pixel pairs (n, 2) linearly → prb_base points (n, 3)."""
    PA, PB = camA.projection_matrix(), camB.projection_matrix()
    uvA, uvB = np.asarray(uvA, float), np.asarray(uvB, float)
    rows = np.stack([uvA[:, :1] * PA[2] - PA[0], uvA[:, 1:2] * PA[2] - PA[1],
                     uvB[:, :1] * PB[2] - PB[0], uvB[:, 1:2] * PB[2] - PB[1]], axis=1)  # (n, 4, 4)
    rows /= np.linalg.norm(rows[..., :3], axis=2, keepdims=True)
    A, b = rows[..., :3], -rows[..., 3]
    AtA = np.einsum('nki,nkj->nij', A, A)
    Atb = np.einsum('nki,nk->ni', A, b)
    return np.linalg.solve(AtA, Atb[..., None])[..., 0]


def triangulate_midpoint(camA: PinholeCamera, camB: PinholeCamera, uvA, uvB) -> np.ndarray:
    """Triangulate at the mid-point of the closest approach of the two rays (ideal pixels)."""
    oA, dA = camA.rays(uvA, ideal=True)
    oB, dB = camB.rays(uvB, ideal=True)
    w0 = oA - oB
    b = np.einsum('ij,ij->i', dA, dB)
    d = dA @ w0
    e = dB @ w0
    den = np.maximum(1.0 - b * b, 1e-12)
    sA = (b * e - d) / den
    sB = (e - b * d) / den
    return 0.5 * (oA + sA[:, None] * dA + oB + sB[:, None] * dB)


def reprojection_error(cam: PinholeCamera, X, uv_ideal) -> np.ndarray:
    pc = cam.to_camera(X)
    uv = cam.normalized_to_pixels(pc[:, :2] / pc[:, 2:3])
    return np.linalg.norm(uv - uv_ideal, axis=1)


# -- curve ---------------------------------------------------------------------------------------
@dataclass
class CurveFit:
    points: np.ndarray          # (N, 3) equally spaced in arc length, base to tip
    tangents: np.ndarray        # (N, 3) unit
    frames: np.ndarray          # (N, 3, 3) x along the tangent
    length: float
    residual_rms: float         # weighted RMS distance of the data from the fitted curve (m)


def fit_curve(X, w, n_out: int = 50, knot_spacing: float = 0.006, smoothing: float = 1e-3,
              pin_base: bool = True, base_weight: float = 20.0, end_tangent=None) -> CurveFit:
    """
    Fit a P-spline to ordered 3D points X (n, 3) with weights w (n,), resampled by arc length.

    The spline parameter is the cumulative chord length of the data; interior knots every
    knot_spacing; a second-difference penalty (relative weight `smoothing`) bridges data gaps.
    `end_tangent` (unit 3-vector), if given, is a soft condition on the direction at the tip.
    """
    X = np.asarray(X, float)
    w = np.asarray(w, float)
    if pin_base:
        X = np.vstack([np.zeros(3), X])
        w = np.concatenate([[base_weight * max(float(np.max(w)), 1e-9)], w])
    u = _arclen(X)
    L = u[-1]
    if L <= 0:
        raise ValueError('degenerate curve data')
    k = 3
    n_int = max(int(np.ceil(L / knot_spacing)) - 1, 1)
    t = np.concatenate([[0.0] * (k + 1), np.linspace(0, L, n_int + 2)[1:-1], [L] * (k + 1)])
    B = BSpline.design_matrix(np.clip(u, 0, L), t, k).toarray()  # (n, nb)
    nb = B.shape[1]
    Dm = np.diff(np.eye(nb), 2, axis=0)
    BtW = B.T * w
    lam = smoothing * np.trace(BtW @ B) / nb
    lhs, rhs = BtW @ B + lam * Dm.T @ Dm + 1e-12 * np.eye(nb), BtW @ X
    if end_tangent is not None:
        # S'(L) ≈ end_tangent (chord-length parameter: |S'| ≈ 1), weighted like the data of the
        # last knot interval acting over one interval's length
        h = L / (n_int + 1)
        d1 = BSpline(t, np.eye(nb), k).derivative()(L)
        wt = 2.0 * h * h * float(np.sum(w[u > L - h]))
        lhs = lhs + wt * np.outer(d1, d1)
        rhs = rhs + wt * np.outer(d1, np.asarray(end_tangent, float))
    c = np.linalg.solve(lhs, rhs)
    spl = BSpline(t, c, k)
    fit = spl(u)
    res = float(np.sqrt(np.sum(w * np.sum((fit - X) ** 2, axis=1)) / np.sum(w)))
    dense_u = np.linspace(0, L, 1000)
    dense = spl(dense_u)
    s = _arclen(dense)
    q = np.linspace(0, s[-1], int(n_out))
    uq = np.interp(q, s, dense_u)
    P = spl(uq)
    T = spl.derivative()(uq)
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    return CurveFit(points=P, tangents=T, frames=frame_from_tangent(T, None, P),
                    length=float(s[-1]), residual_rms=res)


@dataclass
class StereoResult:
    X: np.ndarray               # triangulated points (n, 3), ordered
    weights: np.ndarray         # (n,)
    reproj_px: np.ndarray       # (n,) max of the two reprojection errors
    tip: np.ndarray             # triangulated tip (3,)
    tip_reproj_px: float
    well_conditioned: float     # fraction of matches with |sin| > 0.3


def triangulate_tip(camA, camB, tipA, tipB, method: str = 'dlt'):
    """Triangulate one point pair given in real pixels → (X (3,), max reprojection error px)."""
    tri = triangulate_dlt if method == 'dlt' else triangulate_midpoint
    ta, tb = (camA.undistort_pixels(np.asarray(tipA, float)[None]),
              camB.undistort_pixels(np.asarray(tipB, float)[None]))
    X = tri(camA, camB, ta, tb)[0]
    err = float(max(reprojection_error(camA, X[None], ta)[0],
                    reprojection_error(camB, X[None], tb)[0]))
    return X, err


def triangulate_weighted(cams, uv, along, w_along):
    """
    Triangulate one point from real-pixel observations uv[k] with a weight along the tube.

    The component of uv[k] along the unit image direction along[k] has relative weight
    w_along[k] (the normal component weight 1): an end-on view of the tube says little about
    where along the tube its tip is. Returns (X (3,), largest weighted reprojection error px).
    """
    rows, obs = [], []
    for cam, p, e, wa in zip(cams, uv, along, w_along):
        p = cam.undistort_pixels(np.asarray(p, float)[None])[0]
        e = np.asarray(e, float) / max(np.linalg.norm(e), 1e-12)
        n = np.array([-e[1], e[0]])
        P = cam.projection_matrix()
        ru, rv = P[0] - p[0] * P[2], P[1] - p[1] * P[2]
        for d, wt in ((e, wa), (n, 1.0)):
            r = d[0] * ru + d[1] * rv
            rows.append(wt * r / np.linalg.norm(r[:3]))
        obs.append((cam, p, e, n, wa))
    A = np.array(rows)
    X = np.linalg.lstsq(A[:, :3], -A[:, 3], rcond=None)[0]
    err = 0.0
    for cam, p, e, n, wa in obs:
        pc = cam.to_camera(X[None])[0]
        d = cam.normalized_to_pixels(pc[:2] / pc[2]) - p
        err = max(err, abs(float(d @ n)), wa * abs(float(d @ e)))
    return X, err


def reconstruct(camA: PinholeCamera, camB: PinholeCamera, uvA, validA, uvB, validB, tipA, tipB,
                method: str = 'dlt', min_cond: float = 0.05, matcher=None) -> StereoResult:
    """
    Reconstruct ordered, weighted 3D centreline points from two 2D centrelines.

    The centrelines are in real pixel coordinates, base to tip.
    """
    tri = triangulate_dlt if method == 'dlt' else triangulate_midpoint
    matcher = matcher or match_along_epipolar
    a = camA.undistort_pixels(uvA)
    b = camB.undistort_pixels(uvB)
    F = fundamental_matrix(camA, camB)
    LA, LB = _arclen(a), _arclen(b)
    Xs, ws, ps, rs, conds = [], [], [], [], []
    for (P1, v1, L1, P2, v2, L2, c1, c2, Fm, flip) in (
            (a, validA, LA, b, validB, LB, camA, camB, F, False),
            (b, validB, LB, a, validA, LA, camB, camA, F.T, True)):
        i1, uv2, s2, cond, epi = matcher(P1, v1, P2, v2, Fm)
        if i1.size == 0:
            continue
        uvA_, uvB_ = (uv2, P1[i1]) if flip else (P1[i1], uv2)
        X = tri(camA, camB, uvA_, uvB_)
        err = np.maximum(reprojection_error(camA, X, uvA_), reprojection_error(camB, X, uvB_))
        wgt = np.where(cond > min_cond, cond ** 2, 0.0)
        param = 0.5 * (L1[i1] / max(L1[-1], 1e-9) + s2 / max(L2[-1], 1e-9))
        Xs.append(X), ws.append(wgt), ps.append(param), rs.append(err), conds.append(cond)
    if not Xs:
        raise ValueError('no stereo correspondences')
    X, w, p, r, cond = (np.concatenate(v) for v in (Xs, ws, ps, rs, conds))
    order = np.argsort(p, kind='stable')
    tip, tip_err = triangulate_tip(camA, camB, tipA, tipB, method)
    return StereoResult(X=X[order], weights=w[order], reproj_px=r[order], tip=tip,
                        tip_reproj_px=tip_err, well_conditioned=float(np.mean(cond > 0.3)))
