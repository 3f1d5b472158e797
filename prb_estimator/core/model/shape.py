"""
The manipulator's shape.

A 3D cubic spline through the PRB joints, sampled at equal steps of the chain's own arc length
(:func:`shape_poses`), any curve resampled by its arc length (:func:`resample_curve`), and the
paper's shape error (Eq. 29).
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from prb_estimator.core import compiled
from prb_estimator.core.screw import dot, frame_from_tangent, rotation_to_quaternion


def resample_curve(
    points: np.ndarray, n: int = 25, dense: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """
    Resample the cubic spline through `points` (m, 3) to `n` points equally spaced in arc length.

    The spline has the chord-length parameter; base to tip. Returns (points (n, 3), unit tangents
    (n, 3)).

    The spline is linear in the points for fixed knots: when a curve comes with the same knots
    as the call before (a PRB chain: its joints are always a link length apart), the resampling
    runs on operators kept from then (same spline, no scipy call) instead.
    """
    P, u = chord_knots(points)
    n_dense = max(dense * n, 4 * len(u))
    ops = None if n_dense * len(u) > MAX_KEPT_ENTRIES else _kept_for_knots(
        _KEPT, (len(u), n, dense), u, lambda k: _ResamplingOperators(k, n, dense), False
    )
    if ops is not None:
        return ops.resample(P)
    spl = _spline(u, P)
    ud = np.linspace(0.0, u[-1], n_dense)
    Pd = spl(ud)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Pd, axis=0), axis=1))])
    target = np.linspace(0.0, s[-1], n)
    uu = np.interp(target, s, ud)
    T = spl(uu, 1)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    return spl(uu), T


def chord_knots(points) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (P, u): a curve's distinct points and their chord-length parameter.

    P: the points (m, 3) as floats, repeated points dropped; u: the spline's knots, 0 … total
    chord. ValueError unless there are at least two distinct finite 3D points.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 2 or not np.all(np.isfinite(P)):
        raise ValueError('a curve needs at least two finite 3D points')
    d = P[1:] - P[:-1]
    chord = np.sqrt(dot(d, d))
    if not chord.min() > 1e-12:             # drop repeated points
        keep = np.concatenate([[True], chord > 1e-12])
        P, chord = P[keep], chord[keep[1:]]
        if len(P) < 2:
            raise ValueError('a curve needs at least two distinct points')
    u = np.zeros(len(P))
    np.cumsum(chord, out=u[1:])
    return P, u


def _spline(u, P):
    return CubicSpline(u, P, bc_type='natural') if len(u) == 2 else CubicSpline(u, P)


class _ResamplingOperators:
    """
    :func:`resample_curve` for fixed knots u as matrices.

    The spline's piecewise coefficients and its values at the dense samples, each linear in the
    points (built once by fitting the spline to the identity).
    """

    def __init__(self, u: np.ndarray, n: int, dense: int):
        m = len(u)
        spl = _spline(u, np.eye(m))
        self.breaks, self.inner = spl.x, spl.x[1:-1]
        # rows (power, interval): highest power first
        self.coef = spl.c.reshape(4 * (m - 1), m)
        self.ud = np.linspace(0.0, u[-1], max(dense * n, 4 * m))
        self.dense = spl(self.ud)                                 # (n_dense, m)
        self.unit = np.linspace(0.0, 1.0, n)

    def resample(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Pd = self.dense @ P
        d = Pd[1:] - Pd[:-1]
        s = np.empty(len(self.ud))
        s[0] = 0.0
        np.cumsum(np.sqrt(dot(d, d)), out=s[1:])
        uu = np.interp(self.unit * s[-1], s, self.ud)
        i = np.searchsorted(self.inner, uu, 'right')               # interval of each sample
        t = (uu - self.breaks[i])[:, None]
        c = (self.coef @ P).reshape(4, -1, 3)[:, i]                 # (4, n, 3) for these points
        X = ((c[0] * t + c[1]) * t + c[2]) * t + c[3]
        T = (3.0 * c[0] * t + 2.0 * c[1]) * t + c[2]
        T /= np.sqrt(dot(T, T))[:, None]
        return X, T


# float64 entries of one kept resampling operator (8 MiB): the operators of a curve of more
# points, or sampled more densely, would cost more to build and hold than the direct fit
MAX_KEPT_ENTRIES = 1 << 20
_KEPT: dict = {}          # resample_curve: (m, n, dense) -> [knots, _ResamplingOperators or None]
_KEPT_CHAIN: dict = {}    # shape_poses: (m, n) -> [knots, chain_operator]


def _kept_for_knots(cache: dict, key, u: np.ndarray, build, at_first_sighting: bool):
    """
    Return build(u), kept in `cache` under `key` while the knots come again the same.

    The same means to 1e-12 of the length; at most 32 are kept. Built at the first sighting of
    these knots, or only at the second (`at_first_sighting` False: None the first time, the caller
    fits directly).
    """
    kept = cache.get(key)
    if kept is not None and np.abs(kept[0] - u).max() <= 1e-12 * u[-1]:
        if kept[1] is None:
            kept[1] = build(kept[0])
        return kept[1]
    kept = cache[key] = [u.copy(), build(u) if at_first_sighting else None]
    if len(cache) > 32:
        cache.pop(next(iter(cache)))
    return kept[1]


def chain_operator(u: np.ndarray, n: int) -> np.ndarray:
    """
    Return the (2n, m) matrix of the spline through m points with knots u, sampled at n steps.

    The spline has chord-length parameter u and is sampled at n equal steps of u from 0 to u[-1],
    as a matrix acting on the points: the first n rows give the samples, the last n the tangents
    (d/du). The spline is linear in the points for fixed knots.
    """
    spl = _spline(u, np.eye(len(u)))
    uu = np.linspace(0.0, u[-1], n)
    return np.vstack([spl(uu), spl(uu, 1)])


def shape_poses(joints: np.ndarray, n: int = 25, base_rotation: np.ndarray | None = None):
    """
    Return points (n, 3) and frames (n, 3, 3) along the cubic spline through the PRB joints.

    Base to tip, chord-length parameter, at n equal steps of that parameter: the chain's own arc
    length (its joints are their link lengths apart and it is L long), so point k is at k L/(n−1)
    along the chain and every joint at its own arc length lies on a sample when the steps meet it.
    x along the tangent, y and z carried by parallel transport from the base frame. The spline's
    own length is longer than the chain's by its bending between joints (1 + κ²l²/24 a link):
    :func:`resample_curve` spaces points by that instead. Operators are kept for the knots of the
    last call of each size (a PRB chain's knots never change).
    """
    P, u = chord_knots(joints)
    XT = _kept_for_knots(_KEPT_CHAIN, (len(u), n), u, lambda k: chain_operator(k, n), True).dot(P)
    ref = None if base_rotation is None else np.asarray(base_rotation)[:, 1]
    return XT[:n], frame_from_tangent(XT[n:], ref, XT[:n])


class ChainShape:
    """
    :func:`shape_poses` for the joints of one PRB chain, at the estimate's rate.

    A chain's joints are always its link lengths apart, so the spline's knots are fixed and its
    operator (:func:`chain_operator`) is built once, here, from the knots; a call is one matrix
    product and the frames, with no checks and no knot comparison. `knots`: the joints'
    chord-length parameter (0, l_1, l_1 + l_2, …), m+1 values.

    With the compiled kernels active when it is built (prb_estimator.core.compiled), a call is one
    compiled kernel (prb_estimator.core.kernels.shape.chain_poses) that also gives the
    quaternions the messages need (:meth:`poses`); else the numpy path, the kernel's reference.
    """

    def __init__(self, knots, n: int = 25, base_rotation: np.ndarray | None = None):
        u = np.asarray(knots, dtype=float)
        if u.ndim != 1 or len(u) < 2 or not np.all(np.diff(u) > 1e-12):
            raise ValueError('chain knots must increase strictly')
        self.n, self.op = n, chain_operator(u, n)
        self.ref = (
            None if base_rotation is None else np.asarray(base_rotation, dtype=float)[:, 1].copy()
        )
        self.kernel = None
        if compiled.active():
            from prb_estimator.core.kernels import shape as kernel
            self.kernel = kernel.chain_poses
            self._ref = np.array([0.0, 1.0, 0.0]) if self.ref is None else self.ref
            self._eye = np.eye(3)

    @property
    def compiled(self) -> bool:
        """Whether calls run the compiled kernel."""
        return self.kernel is not None

    def __call__(self, joints: np.ndarray):
        """Points (n, 3) and frames (n, 3, 3), as shape_poses(joints, n, base_rotation)."""
        if self.kernel is not None:
            P, R, _ = self.poses(joints, self._eye)
            return P, R
        XT = self.op.dot(joints)
        P = XT[:self.n]
        return P, frame_from_tangent(XT[self.n:], self.ref, P)

    def poses(self, joints: np.ndarray, tip_rotation: np.ndarray):
        """
        Return points (n, 3), frames (n, 3, 3) and quaternions (n + 1, 4) of the joints' spline.

        The points and frames as a call; the quaternions (x, y, z, w, w ≥ 0) those of
        `tip_rotation` (3, 3) and then of every frame, as rotation_to_quaternion gives them (the
        tip pose's and the path's, msg_adapters.estimate.EstimateMessages).
        """
        if self.kernel is not None:
            try:
                return self.kernel(self.op, joints, self._ref, tip_rotation)
            except TypeError:           # not float64 arrays: the kernel takes no other type
                return self.kernel(self.op, np.asarray(joints, dtype=float), self._ref,
                                   np.asarray(tip_rotation, dtype=float))
        P, R = self(joints)
        return P, R, rotation_to_quaternion(np.concatenate([np.asarray(tip_rotation)[None], R]))


def shape_error(measured: np.ndarray, model: np.ndarray, n: int = 25) -> tuple[float, float]:
    """
    Eq. (29): both curves resampled to n points by arc length.

    Returns (sum of the n point distances, their mean), in the curves' units.
    """
    a, _ = resample_curve(measured, n)
    b, _ = resample_curve(model, n)
    d = np.linalg.norm(a - b, axis=1)
    return float(d.sum()), float(d.mean())
