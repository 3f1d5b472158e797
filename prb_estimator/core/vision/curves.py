"""
Known centreline curves clamped at the prb_base origin along +x (for rendering and tests).

And small polyline utilities (arc length, resampling).
"""
from __future__ import annotations

import numpy as np

from prb_estimator.core.screw import exp_so3


def arc_length(P) -> np.ndarray:
    """Return the cumulative arc length (n,) of a polyline (n, 3)."""
    P = np.asarray(P, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


def measured_arc_length(P, sigma: float) -> np.ndarray:
    """
    Return the cumulative arc length (n,) of measured points (n, 3) with noise sigma (m) each.

    Chords between noisy points are longer than the curve between them, by about 2σ²/h for
    points h apart: summed over a densely sampled curve of length L that is 2Lσ²/h² (10 mm for
    2000 points on 82 mm at σ = 0.1 mm). So the length is measured along every k-th point, k the
    smallest power of two that keeps them at least h* = √(2Lσ) apart (the bias is then about σ),
    the points between placed by their own chords within each kept chord. Points already that
    far apart: the plain chord length.
    """
    P = np.asarray(P, dtype=float)
    raw = arc_length(P)
    n = len(P)
    if n < 3 or not sigma > 0:
        return raw
    stride = 1                        # every stride-th point kept: the fewest that are h* apart
    while True:
        keep = np.unique(np.append(np.arange(0, n, stride), n - 1))
        length = arc_length(P[keep])[-1]
        if length / (len(keep) - 1) >= np.sqrt(2.0 * length * float(sigma)) or len(keep) <= 3:
            break
        stride *= 2
    if stride == 1:
        return raw
    return np.interp(raw, raw[keep], arc_length(P[keep]))


def resample_polyline(P, n: int) -> np.ndarray:
    """Resample a dense polyline at n points equally spaced in arc length (linearly)."""
    P = np.asarray(P, dtype=float)
    s = arc_length(P)
    q = np.linspace(0.0, s[-1], int(n))
    return np.column_stack([np.interp(q, s, P[:, k]) for k in range(P.shape[1])])


def curve_from_curvature(length: float, kappa, n: int = 801):
    """
    Integrate a framed curve from the base (origin, frame = identity).

    The body angular rate per unit length is ω(s) = kappa(s) = (twist, κ_y, κ_z) (array-valued
    callable or a constant 3-vector). Exact arc-length parametrisation (midpoint rotation steps).
    Returns (points (n, 3), rotations (n, 3, 3)); x of each rotation is the unit tangent.
    """
    s = np.linspace(0.0, float(length), int(n))
    ds = s[1] - s[0]
    if callable(kappa):
        w = np.asarray(kappa(0.5 * (s[1:] + s[:-1])), dtype=float).reshape(-1, 3)
    else:
        w = np.tile(np.asarray(kappa, dtype=float), (len(s) - 1, 1))
    R = np.empty((len(s), 3, 3))
    P = np.zeros((len(s), 3))
    R[0] = np.eye(3)
    dR, half = exp_so3(w * ds), exp_so3(0.5 * w * ds)  # each step and its half (constant rate)
    a = np.linalg.norm(w, axis=1) * ds
    # the chord of a constant-rate step is along the mid-step tangent, length ds·sinc(a/2)
    chord = ds * np.sinc(a / (2 * np.pi))
    for k in range(len(s) - 1):
        P[k + 1] = P[k] + chord[k] * (R[k] @ half[k])[:, 0]
        R[k + 1] = R[k] @ dR[k]
    return P, R


def straight(length: float, n: int = 401) -> np.ndarray:
    return np.column_stack([np.linspace(0.0, length, n), np.zeros(n), np.zeros(n)])


def planar_arc(length: float, bend_angle: float, plane_angle: float = 0.0,
               n: int = 801) -> np.ndarray:
    """
    Return a constant-curvature arc turning by bend_angle (rad).

    In the plane through x at plane_angle about x from the xy-plane (0: bends towards +y, π/2:
    towards +z).
    """
    k = bend_angle / length
    P, _ = curve_from_curvature(length, [0.0, -k * np.sin(plane_angle), k * np.cos(plane_angle)],
                                n)
    return P


def helix_like(length: float, bend_angle: float = 1.0, turns: float = 0.5,
               n: int = 801) -> np.ndarray:
    """
    Return a 3D curve whose curvature direction rotates about the tangent.

    A stretched helix piece: κ constant, bending plane turning by `turns` revolutions over the
    length.
    """
    k = bend_angle / length
    tw = 2 * np.pi * turns / length
    P, _ = curve_from_curvature(length, [tw, 0.0, k], n)
    return P


def cantilever_like(length: float, tip_y: float, tip_z: float, n: int = 801) -> np.ndarray:
    """
    Return a small-deflection cantilever under a tip force: y, z ∝ (3 s² L − s³) / (2 L³).

    A cubic deflection shape; the exact arc length is not enforced beyond re-parametrising.
    """
    x = np.linspace(0.0, length, 4 * n)
    shape = (3 * x ** 2 * length - x ** 3) / (2 * length ** 3)
    P = np.column_stack([x, tip_y * shape, tip_z * shape])
    s = arc_length(P)
    P = P[s <= length + 1e-12]
    return resample_polyline(P, n)
