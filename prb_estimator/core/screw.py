"""
Screw-theory and rotation helpers in the notation of Lynch & Park, *Modern Robotics*.

Twists are ordered (v, ω) as in the paper's Eqs. (7)–(8) (linear part first), wrenches (F, M).
All functions accept a leading batch dimension where noted.
"""
from __future__ import annotations

import math

import numpy as np

E1 = np.array([1.0, 0.0, 0.0])

# a · b over the last axis: numpy ≥ 2's vecdot gufunc costs a fraction of einsum's call on the
# small arrays of one estimate; einsum where numpy is older (Ubuntu 24.04's 1.26 on a full
# ROS install)
dot = getattr(np, 'vecdot', None) or (lambda a, b: np.einsum('...i,...i->...', a, b))


def skew(w: np.ndarray) -> np.ndarray:
    """[w]× for a 3-vector or a batch (..., 3) → (..., 3, 3)."""
    w = np.asarray(w, dtype=float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """
    Exponential map of so(3), Rodrigues' formula (MR Prop. 3.11).

    The rotation by |φ| about φ/|φ| for rotation vectors φ (..., 3) → (..., 3, 3); the Taylor
    series near φ = 0.
    """
    phi = np.asarray(phi, dtype=float)
    a2 = dot(phi, phi)
    a = np.sqrt(a2)
    small = a < 1e-6
    safe = np.where(small, 1.0, a)
    A = np.where(small, 1.0 - a2 / 6.0, np.sin(safe) / safe)                     # sin a / a
    B = np.where(small, 0.5 - a2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))   # (1 − cos a) / a²
    K = skew(phi)
    return np.eye(3) + A[..., None, None] * K + B[..., None, None] * (K @ K)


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
    """
    Revolute twist ζ = (q × ω ... ) written as in the paper's Eq. (7).

    (−ω × q, ω) = (q × ω, ω).
    """
    return np.concatenate([np.cross(q, w), w], axis=-1)


def wrench_at_origin(F: np.ndarray, M: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Spatial wrench of force F and moment M applied at point p (Eq. 13): (F, M + p × F)."""
    return np.concatenate([F, M + np.cross(p, F)], axis=-1)


def _shepperd_map():
    """
    Return (A (9, 16), b (16,)) with K = 4 q qᵀ = R.ravel() @ A + b (row-major).

    K is the symmetric matrix of Shepperd's method written as a linear map of R's nine entries.
    """
    A, b = np.zeros((9, 16)), np.zeros(16)

    def put(r, c, terms, const=0.0):
        for i, j, sign in terms:
            A[3 * i + j, 4 * r + c] += sign
        b[4 * r + c] += const
    # the diagonal
    for k, signs in enumerate(((1, -1, -1), (-1, 1, -1), (-1, -1, 1), (1, 1, 1))):
        put(k, k, [(i, i, s) for i, s in enumerate(signs)], 1.0)
    for r, c, terms in (
        (0, 1, [(0, 1, 1), (1, 0, 1)]),
        (0, 2, [(0, 2, 1), (2, 0, 1)]),
        (1, 2, [(1, 2, 1), (2, 1, 1)]),
        (0, 3, [(2, 1, 1), (1, 2, -1)]),
        (1, 3, [(0, 2, 1), (2, 0, -1)]),
        (2, 3, [(1, 0, 1), (0, 1, -1)]),
    ):
        put(r, c, terms)
        put(c, r, terms)
    return A, b


_SHEPPERD_A, _SHEPPERD_B = _shepperd_map()
_K_DIAGONAL = np.array([0, 5, 10, 15])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """
    Rotation matrix (..., 3, 3) → unit quaternion (..., 4) ordered (x, y, z, w), w ≥ 0.

    Vectorised Shepperd: the symmetric matrix K = 4 q qᵀ (one matrix product with R's entries)
    and the row with the largest diagonal entry (pivot) is q up to scale (numerically safe for
    every rotation, including half turns).
    """
    R = np.asarray(R, dtype=float)
    K = R.reshape(-1, 9).dot(_SHEPPERD_A) + _SHEPPERD_B
    # the pivot rows
    q = K.reshape(-1, 4, 4)[np.arange(len(K)), K[:, _K_DIAGONAL].argmax(axis=1)]
    q *= (np.where(q[:, 3] < 0, -1.0, 1.0) / np.sqrt(dot(q, q)))[:, None]
    return q.reshape(R.shape[:-2] + (4,))


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """
    Quaternion (..., 4) ordered (x, y, z, w) → rotation (..., 3, 3).

    Normalises; raises on zero
    """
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


def frame_from_tangent(
    t: np.ndarray, ref: np.ndarray | None = None, points: np.ndarray | None = None
) -> np.ndarray:
    """
    Return frames (n, 3, 3) along a curve whose x axes are the unit tangents t (n, 3).

    y and z are carried along by a rotation-minimising frame (Wang et al.'s double reflection)
    from the reference y axis `ref` (default: base y, made perpendicular to the first tangent).
    `points` (n, 3) are the curve points (default: the cumulative tangents).
    """
    T = np.asarray(t, dtype=float).reshape(-1, 3)
    T = T / np.sqrt(dot(T, T))[:, None]
    X = np.cumsum(T, axis=0) if points is None else np.asarray(points, dtype=float).reshape(-1, 3)
    y0 = np.array([0.0, 1.0, 0.0]) if ref is None else np.asarray(ref, dtype=float)
    y0 = y0 - T[0] * T[0].dot(y0)
    n0 = math.sqrt(y0.dot(y0))
    if n0 < 1e-9:
        y0 = np.cross(T[0], [0.0, 0.0, 1.0] if abs(T[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
        n0 = math.sqrt(y0 @ y0)
    # double reflection i → i+1: first in the plane normal to v1 = X_{i+1} − X_i, then in the
    # plane normal to v2 = T_{i+1} − (T_i reflected); both depend on the curve only (vectorised),
    # the reference vector is carried through them in order
    v1 = X[1:] - X[:-1]
    c1 = dot(v1, v1)
    k1 = np.divide(2.0, c1, out=np.zeros(len(c1)), where=c1 >= 1e-300)
    tL = T[:-1] - (k1 * dot(v1, T[:-1]))[:, None] * v1
    v2 = T[1:] - tL
    c2 = dot(v2, v2)
    k2 = np.divide(2.0, c2, out=np.zeros(len(c2)), where=(c2 > 1e-300) & (c1 >= 1e-300))
    r = (y0 / n0).tolist()
    ys = [r]
    for (a0, a1, a2), ka, (b0, b1, b2), kb in zip(
        v1.tolist(), k1.tolist(), v2.tolist(), k2.tolist()
    ):
        h = ka * (a0 * r[0] + a1 * r[1] + a2 * r[2])
        r = [r[0] - h * a0, r[1] - h * a1, r[2] - h * a2]
        h = kb * (b0 * r[0] + b1 * r[1] + b2 * r[2])
        r = [r[0] - h * b0, r[1] - h * b1, r[2] - h * b2]
        ys.append(r)
    Y = np.array(ys)
    Y -= T * dot(T, Y)[:, None]          # clean up round-off
    Y /= np.sqrt(dot(Y, Y))[:, None]
    out = np.empty((len(T), 3, 3))
    out[:, :, 0], out[:, :, 1] = T, Y
    # z = x × y by components: no einsum
    (tx, ty, tz), (yx, yy, yz) = T.T, Y.T
    # (nor np.cross) on the live path,
    out[:, 0, 2] = ty * yz - tz * yy
    # one distinct numpy routine fewer to
    out[:, 1, 2] = tz * yx - tx * yz
    # come back cold after an idle spell
    out[:, 2, 2] = tx * yy - ty * yx
    return out


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return a × b over the last axis, broadcasting (faster than np.cross for small batches)."""
    return np.einsum('ijk,...j,...k->...i', _LEVI_CIVITA, a, b)
