"""
The shape of one estimate, compiled: ChainShape's points, frames and quaternions in one call.

Imported only when the compiled kernels are active (prb_estimator.core.compiled): it imports
numba. The same arithmetic as the pure path (prb_estimator.core.model.shape.ChainShape, screw.
frame_from_tangent and screw.rotation_to_quaternion), written as loops over float64 arrays. The
quaternions' sums are taken in the order of rotation_to_quaternion's matrix product, so they are
its quaternions to the last bit where BLAS sums in index order (as OpenBLAS does); the points and
frames agree with the pure path's to round-off (the spline product sums in another order).
"""
from __future__ import annotations

import math

import numpy as np
from numba import types

from prb_estimator.core import compiled

# the kernels' inputs: float64 arrays of any layout, writeable or not (explicit signatures: no
# argument ever makes numba compile a kernel again, on a live field)
_IN = {d: types.Array(types.float64, d, 'A', readonly=True) for d in (1, 2, 3)}


@compiled.njit
def quaternion(R, q):
    """
    Write the unit quaternion of rotation R (3, 3) into q (4,): x, y, z, w with w ≥ 0.

    Shepperd's method as rotation_to_quaternion: the row of K = 4 q qᵀ with the largest diagonal
    entry (the first of equal ones), normalised, its sign making w ≥ 0.
    """
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    # K's entries summed in R's row-major order, then the constant (as the matrix product does)
    d0 = ((r00 - r11) - r22) + 1.0
    d1 = ((-r00 + r11) - r22) + 1.0
    d2 = ((-r00 - r11) + r22) + 1.0
    d3 = ((r00 + r11) + r22) + 1.0
    k01, k02, k12 = r01 + r10, r02 + r20, r12 + r21
    k03, k13, k23 = -r12 + r21, r02 - r20, -r01 + r10
    pivot, top = 0, d0
    if d1 > top:
        pivot, top = 1, d1
    if d2 > top:
        pivot, top = 2, d2
    if d3 > top:
        pivot = 3
    if pivot == 0:
        a, b, c, d = d0, k01, k02, k03
    elif pivot == 1:
        a, b, c, d = k01, d1, k12, k13
    elif pivot == 2:
        a, b, c, d = k02, k12, d2, k23
    else:
        a, b, c, d = k03, k13, k23, d3
    f = (-1.0 if d < 0.0 else 1.0) / math.sqrt(((a * a + b * b) + c * c) + d * d)
    q[0], q[1], q[2], q[3] = a * f, b * f, c * f, d * f


@compiled.njit(signature_or_function=(_IN[2], _IN[2], _IN[1], _IN[2]))
def chain_poses(op, joints, ref, tip_rotation):
    """
    Return (points (n, 3), frames (n, 3, 3), quaternions (n + 1, 4)) of a chain's spline.

    `op` (2n, m): the spline operator (shape.chain_operator: n samples, then n tangents); `joints`
    (m, 3): the spline's points; `ref` (3,): the base frame's y axis; `tip_rotation` (3, 3). The
    frames as frame_from_tangent(tangents, ref, points); the quaternions: the tip rotation's, then
    every frame's (x, y, z, w).
    """
    n, m = op.shape[0] // 2, op.shape[1]
    if (op.shape[0] != 2 * n or joints.shape[0] != m or joints.shape[1] != 3 or ref.size != 3
            or tip_rotation.shape[0] != 3 or tip_rotation.shape[1] != 3):
        raise ValueError('chain_poses: the operator, joints and rotations do not fit')
    P = np.empty((n, 3))
    T = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            s = 0.0
            t = 0.0
            for k in range(m):
                s += op[i, k] * joints[k, j]
                t += op[n + i, k] * joints[k, j]
            P[i, j] = s
            T[i, j] = t
    for i in range(n):
        s = math.sqrt(T[i, 0] * T[i, 0] + T[i, 1] * T[i, 1] + T[i, 2] * T[i, 2])
        T[i, 0], T[i, 1], T[i, 2] = T[i, 0] / s, T[i, 1] / s, T[i, 2] / s
    # the reference y axis made perpendicular to the first tangent
    h = T[0, 0] * ref[0] + T[0, 1] * ref[1] + T[0, 2] * ref[2]
    y0, y1, y2 = ref[0] - T[0, 0] * h, ref[1] - T[0, 1] * h, ref[2] - T[0, 2] * h
    n0 = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if n0 < 1e-9:               # ref along the first tangent: T[0] × z (or × x)
        if abs(T[0, 2]) < 0.9:
            y0, y1, y2 = T[0, 1], -T[0, 0], 0.0
        else:
            y0, y1, y2 = 0.0, T[0, 2], -T[0, 1]
        n0 = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    Y = np.empty((n, 3))
    r0, r1, r2 = y0 / n0, y1 / n0, y2 / n0
    Y[0, 0], Y[0, 1], Y[0, 2] = r0, r1, r2
    # the double reflection i → i+1 (frame_from_tangent), carrying the reference vector along
    for i in range(n - 1):
        a0, a1, a2 = P[i + 1, 0] - P[i, 0], P[i + 1, 1] - P[i, 1], P[i + 1, 2] - P[i, 2]
        c1 = a0 * a0 + a1 * a1 + a2 * a2
        k1 = 2.0 / c1 if c1 >= 1e-300 else 0.0
        h = k1 * (a0 * T[i, 0] + a1 * T[i, 1] + a2 * T[i, 2])
        b0 = T[i + 1, 0] - (T[i, 0] - h * a0)
        b1 = T[i + 1, 1] - (T[i, 1] - h * a1)
        b2 = T[i + 1, 2] - (T[i, 2] - h * a2)
        c2 = b0 * b0 + b1 * b1 + b2 * b2
        k2 = 2.0 / c2 if c2 > 1e-300 and c1 >= 1e-300 else 0.0
        h = k1 * (a0 * r0 + a1 * r1 + a2 * r2)
        r0, r1, r2 = r0 - h * a0, r1 - h * a1, r2 - h * a2
        h = k2 * (b0 * r0 + b1 * r1 + b2 * r2)
        r0, r1, r2 = r0 - h * b0, r1 - h * b1, r2 - h * b2
        Y[i + 1, 0], Y[i + 1, 1], Y[i + 1, 2] = r0, r1, r2
    R = np.empty((n, 3, 3))
    for i in range(n):
        t0, t1, t2 = T[i, 0], T[i, 1], T[i, 2]
        h = t0 * Y[i, 0] + t1 * Y[i, 1] + t2 * Y[i, 2]           # clean up round-off
        u0, u1, u2 = Y[i, 0] - t0 * h, Y[i, 1] - t1 * h, Y[i, 2] - t2 * h
        s = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        u0, u1, u2 = u0 / s, u1 / s, u2 / s
        R[i, 0, 0], R[i, 1, 0], R[i, 2, 0] = t0, t1, t2
        R[i, 0, 1], R[i, 1, 1], R[i, 2, 1] = u0, u1, u2
        R[i, 0, 2] = t1 * u2 - t2 * u1
        R[i, 1, 2] = t2 * u0 - t0 * u2
        R[i, 2, 2] = t0 * u1 - t1 * u0
    Q = np.empty((n + 1, 4))
    quaternion(tip_rotation, Q[0])
    for i in range(n):
        quaternion(R[i], Q[i + 1])
    return P, R, Q


@compiled.njit(signature_or_function=(_IN[2], _IN[3]))
def frame_quaternions(tip_rotation, frames):
    """Return the quaternions (n + 1, 4) of `tip_rotation` (3, 3) and of `frames` (n, 3, 3)."""
    n = frames.shape[0]
    if (tip_rotation.shape[0] != 3 or tip_rotation.shape[1] != 3 or frames.shape[1] != 3
            or frames.shape[2] != 3):
        raise ValueError('frame_quaternions: rotations are (3, 3)')
    Q = np.empty((n + 1, 4))
    quaternion(tip_rotation, Q[0])
    for i in range(n):
        quaternion(frames[i], Q[i + 1])
    return Q


@compiled.register_warmer
def warm() -> None:
    """Run the kernels once on a small straight chain (compiles or loads them)."""
    op = np.zeros((6, 2))
    op[:3, 0] = 1.0 - np.linspace(0.0, 1.0, 3)
    op[:3, 1] = 1.0 - op[:3, 0]
    op[3:, 0], op[3:, 1] = -1.0, 1.0
    _, R, _ = chain_poses(op, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
                          np.array([0.0, 1.0, 0.0]), np.eye(3))
    frame_quaternions(np.eye(3), R)
