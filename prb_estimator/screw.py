"""Screw-theory and rotation helpers in the notation of Lynch & Park, *Modern Robotics*.

Twists are ordered (v, ω) as in the paper's Eqs. (7)–(8) (linear part first), wrenches (F, M).
All functions accept a leading batch dimension where noted.
"""
from __future__ import annotations

import numpy as np

E1 = np.array([1.0, 0.0, 0.0])


def skew(w: np.ndarray) -> np.ndarray:
    """[w]× for a 3-vector or a batch (..., 3) → (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def rot_y(a) -> np.ndarray:
    """Rotation about y by a (scalar or array) → (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2] = c, s
    R[..., 1, 1] = 1.0
    R[..., 2, 0], R[..., 2, 2] = -s, c
    return R


def rot_z(a) -> np.ndarray:
    """Rotation about z by a (scalar or array) → (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1] = c, -s
    R[..., 1, 0], R[..., 1, 1] = s, c
    R[..., 2, 2] = 1.0
    return R


def rot_x(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2] = c, -s
    R[..., 2, 1], R[..., 2, 2] = s, c
    return R


def transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Homogeneous T = [[R, p], [0, 1]]."""
    T = np.zeros(np.shape(R)[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def adjoint(T: np.ndarray) -> np.ndarray:
    """[Ad_T] for twists ordered (v, ω): [[R, [p]×R], [0, R]] (MR Def. 3.20, reordered)."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    Ad = np.zeros(np.shape(T)[:-2] + (6, 6))
    Ad[..., :3, :3] = R
    Ad[..., :3, 3:] = skew(p) @ R
    Ad[..., 3:, 3:] = R
    return Ad


def twist_from_axis(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Revolute twist ζ = (q × ω ... ) written as in the paper's Eq. (7): (−ω × q, ω) = (q × ω, ω)."""
    return np.concatenate([np.cross(q, w), w], axis=-1)


def wrench_at_origin(F: np.ndarray, M: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Spatial wrench of force F and moment M applied at point p (Eq. 13): (F, M + p × F)."""
    return np.concatenate([F, M + np.cross(p, F)], axis=-1)


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) → unit quaternion (..., 4) ordered (x, y, z, w), w ≥ 0.

    Vectorised Shepperd: of the four candidate forms, each matrix uses the one with the largest
    pivot (numerically safe for every rotation, including half turns)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    piv = np.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], -1)
    k = np.argmax(piv, axis=-1)[..., None]
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(piv, k, -1)[..., 0], 1e-300))
    a, b, c = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    d, e, f = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    cand = np.stack([
        np.stack([0.25 * s, d / s, e / s, a / s], -1),      # x largest
        np.stack([d / s, 0.25 * s, f / s, b / s], -1),      # y largest
        np.stack([e / s, f / s, 0.25 * s, c / s], -1),      # z largest
        np.stack([a / s, b / s, c / s, 0.25 * s], -1),      # w largest
    ], -2)
    q = np.take_along_axis(cand, k[..., None], -2)[..., 0, :]
    q = q * np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion (..., 4) ordered (x, y, z, w) → rotation (..., 3, 3). Normalises; raises on zero."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(n)) or np.any(n < 1e-12):
        raise ValueError('quaternion must be finite and non-zero')
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def frame_from_tangent(t: np.ndarray, ref: np.ndarray | None = None, points: np.ndarray | None = None) -> np.ndarray:
    """Frames (n, 3, 3) along a curve whose x axes are the unit tangents t (n, 3), with y and z
    carried along by a rotation-minimising frame (Wang et al.'s double reflection) from the
    reference y axis `ref` (default: base y, made perpendicular to the first tangent). `points`
    (n, 3) are the curve points (default: the cumulative tangents)."""
    T = np.asarray(t, dtype=float).reshape(-1, 3)
    T = T / np.linalg.norm(T, axis=1, keepdims=True)
    X = np.cumsum(T, axis=0) if points is None else np.asarray(points, dtype=float).reshape(-1, 3)
    y0 = np.array([0.0, 1.0, 0.0]) if ref is None else np.asarray(ref, dtype=float)
    y0 = y0 - T[0] * (T[0] @ y0)
    if np.linalg.norm(y0) < 1e-9:
        y0 = np.cross(T[0], [0.0, 0.0, 1.0] if abs(T[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
    ys = [(y0 / np.linalg.norm(y0)).tolist()]
    Tl, Xl = T.tolist(), X.tolist()
    for i in range(len(Tl) - 1):
        r, ti, tj, xi, xj = ys[-1], Tl[i], Tl[i + 1], Xl[i], Xl[i + 1]
        v1 = [xj[0] - xi[0], xj[1] - xi[1], xj[2] - xi[2]]
        c1 = v1[0] * v1[0] + v1[1] * v1[1] + v1[2] * v1[2]
        if c1 < 1e-300:
            ys.append(r)
            continue
        k = 2.0 / c1 * (v1[0] * r[0] + v1[1] * r[1] + v1[2] * r[2])
        rL = [r[0] - k * v1[0], r[1] - k * v1[1], r[2] - k * v1[2]]
        k = 2.0 / c1 * (v1[0] * ti[0] + v1[1] * ti[1] + v1[2] * ti[2])
        v2 = [tj[0] - (ti[0] - k * v1[0]), tj[1] - (ti[1] - k * v1[1]), tj[2] - (ti[2] - k * v1[2])]
        c2 = v2[0] * v2[0] + v2[1] * v2[1] + v2[2] * v2[2]
        if c2 > 1e-300:
            k = 2.0 / c2 * (v2[0] * rL[0] + v2[1] * rL[1] + v2[2] * rL[2])
            rL = [rL[0] - k * v2[0], rL[1] - k * v2[1], rL[2] - k * v2[2]]
        ys.append(rL)
    Y = np.array(ys)
    Y -= T * np.sum(T * Y, axis=1, keepdims=True)          # clean up round-off
    Y /= np.linalg.norm(Y, axis=1, keepdims=True)
    return np.stack([T, Y, np.cross(T, Y)], axis=-1)
