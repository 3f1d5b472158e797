"""The manipulator's shape: a 3D cubic spline through the PRB joints, resampled by arc length,
and the paper's shape error (Eq. 29)."""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from prb_estimator.screw import frame_from_tangent


def resample_curve(points: np.ndarray, n: int = 25, dense: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Cubic spline through `points` (m, 3) (chord-length parameter), resampled to `n` points
    equally spaced in arc length, base to tip. Returns (points (n, 3), unit tangents (n, 3))."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 2 or not np.all(np.isfinite(P)):
        raise ValueError('a curve needs at least two finite 3D points')
    chord = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.concatenate([[True], chord > 1e-12])
    P = P[keep]
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if P.shape[0] < 2 or u[-1] <= 0:
        raise ValueError('a curve needs at least two distinct points')
    if P.shape[0] == 2:
        spl = CubicSpline(u, P, bc_type='natural')
    else:
        spl = CubicSpline(u, P)
    ud = np.linspace(0.0, u[-1], max(dense * n, 4 * len(u)))
    Pd = spl(ud)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Pd, axis=0), axis=1))])
    target = np.linspace(0.0, s[-1], n)
    uu = np.interp(target, s, ud)
    T = spl(uu, 1)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    return spl(uu), T


def shape_poses(joints: np.ndarray, n: int = 25, base_rotation: np.ndarray | None = None):
    """Points (n, 3) and frames (n, 3, 3) along the spline through the PRB joints: x along the
    tangent, y and z carried by parallel transport from the base frame."""
    P, T = resample_curve(joints, n)
    ref = None if base_rotation is None else np.asarray(base_rotation)[:, 1]
    return P, frame_from_tangent(T, ref, P)


def shape_error(measured: np.ndarray, model: np.ndarray, n: int = 25) -> tuple[float, float]:
    """Eq. (29): both curves resampled to n points by arc length; returns (sum of the n point
    distances, their mean), in the curves' units."""
    a, _ = resample_curve(measured, n)
    b, _ = resample_curve(model, n)
    d = np.linalg.norm(a - b, axis=1)
    return float(d.sum()), float(d.mean())
