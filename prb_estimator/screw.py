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
    """Rotation matrix (..., 3, 3) → unit quaternion (..., 4) ordered (x, y, z, w), w ≥ 0."""
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    q = np.empty((R.shape[0], 4))
    tr = np.trace(R, axis1=1, axis2=2)
    for k in range(R.shape[0]):  # Shepperd's method, branch per matrix
        m = R[k]
        if tr[k] > 0:
            s = 2.0 * np.sqrt(1.0 + tr[k])
            q[k] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        else:
            i = int(np.argmax(np.diag(m)))
            j, l = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[l, l], 1e-300))
            v = np.empty(3)
            v[i] = 0.25 * s
            v[j] = (m[j, i] + m[i, j]) / s
            v[l] = (m[l, i] + m[i, l]) / s
            q[k] = [v[0], v[1], v[2], (m[l, j] - m[j, l]) / s]
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(batch + (4,))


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


def frame_from_tangent(t: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """Rotation(s) whose x axis is the unit tangent t (..., 3); y, z by parallel transport of ref
    (default: the previous frame, else base y). Used for poses along curves."""
    t = np.asarray(t, dtype=float)
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    flat = t.reshape(-1, 3)
    out = np.empty((flat.shape[0], 3, 3))
    y = np.array([0.0, 1.0, 0.0]) if ref is None else np.asarray(ref, dtype=float)
    for k, tk in enumerate(flat):
        y = y - tk * (tk @ y)
        ny = np.linalg.norm(y)
        if ny < 1e-9:  # tangent parallel to the reference: pick any perpendicular
            y = np.cross(tk, [0.0, 0.0, 1.0] if abs(tk[2]) < 0.9 else [1.0, 0.0, 0.0])
            ny = np.linalg.norm(y)
        y = y / ny
        out[k] = np.column_stack([tk, y, np.cross(tk, y)])
    return out.reshape(t.shape[:-1] + (3, 3))
