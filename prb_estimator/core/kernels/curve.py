"""
A measured curve's points at given arc lengths, compiled.

The same arithmetic as the pure path (prb_estimator.core.estimation.tracked_shape.
sample_at_arc_lengths over prb_estimator.core.model.shape.resample_curve), in loops over float64
arrays, with no scipy call:

- the curve's distinct points and chord-length knots (shape.chord_knots: a point within 1e-12 of
  the one before it is dropped, the chords of the points kept are summed);
- scipy's CubicSpline through them: not-a-knot ends for three knots or more (for three, the one
  parabola through them, from the 3×3 system scipy solves), natural ends for two. The knots'
  slopes come from the tridiagonal system scipy builds, solved as LAPACK's dgtsv (scipy's
  solve_banded) solves it: Gaussian elimination with partial pivoting, O(m) for m knots;
- the spline evaluated as scipy's PPoly evaluates it (the interval x[i] ≤ t < x[i+1], the powers
  of t − x[i] summed lowest first), at the dense equal steps of its parameter; the polyline's
  arc length; the parameter at equal steps of that length (np.interp), the spline there; that
  polyline's arc length, and each coordinate at the arc lengths asked for by np.interp's formula
  (clamped to the end points beyond the curve's ends).

The sums are taken in numpy's order, so the points agree with the pure path's to round-off.
"""
from __future__ import annotations

import math

import numpy as np

from prb_estimator.core.compiled import njit, register_warmer

# the pure path's resampling (tracked_shape.sample_at_arc_lengths and shape.resample_curve): at
# least this many points, four per measured point up to the caller's most, `DENSE` dense
# samples per resampled point (or four per knot when that is more)
MIN_SAMPLES = 200
SAMPLES_PER_POINT = 4
DENSE = 8

OK, TOO_FEW, NOT_FINITE, SINGULAR = 0, 1, 2, 3


@njit
def chord_knots(points, P, u):
    """
    Write a curve's distinct points into P (m0, 3) and their knots into u (m0,); return m.

    As shape.chord_knots: point i is kept when its chord from point i − 1 exceeds 1e-12, its
    knot is the running sum of the kept chords. Returns −1 if a coordinate is not finite.
    """
    m0 = points.shape[0]
    for i in range(m0):
        for k in range(3):
            if not math.isfinite(points[i, k]):
                return -1
    for k in range(3):
        P[0, k] = points[0, k]
    u[0] = 0.0
    m = 1
    acc = 0.0
    for i in range(1, m0):
        a = points[i, 0] - points[i - 1, 0]
        b = points[i, 1] - points[i - 1, 1]
        c = points[i, 2] - points[i - 1, 2]
        chord = math.sqrt(a * a + b * b + c * c)
        if chord > 1e-12:
            acc += chord
            u[m] = acc
            for k in range(3):
                P[m, k] = points[i, k]
            m += 1
    return m


@njit
def gtsv(dl, d, du, b):
    """
    Solve the tridiagonal system (sub dl, diagonal d, super du) for the columns of b, in place.

    LAPACK's dgtsv: Gaussian elimination with partial pivoting (rows swapped only when the
    sub-diagonal entry is strictly larger), dl then holding the second super-diagonal. Returns
    False if the matrix is singular. dl, d and du are overwritten.
    """
    n = d.shape[0]
    nr = b.shape[1]
    for i in range(n - 1):
        if abs(d[i]) >= abs(dl[i]):
            if d[i] == 0.0:
                return False
            fact = dl[i] / d[i]
            d[i + 1] = d[i + 1] - fact * du[i]
            for j in range(nr):
                b[i + 1, j] = b[i + 1, j] - fact * b[i, j]
            dl[i] = 0.0
        else:
            fact = d[i] / dl[i]
            d[i] = dl[i]
            temp = d[i + 1]
            d[i + 1] = du[i] - fact * temp
            if i < n - 2:
                dl[i] = du[i + 1]
                du[i + 1] = -fact * dl[i]
            du[i] = temp
            for j in range(nr):
                temp = b[i, j]
                b[i, j] = b[i + 1, j]
                b[i + 1, j] = temp - fact * b[i + 1, j]
    if d[n - 1] == 0.0:
        return False
    # back substitution, the columns side by side (each column's arithmetic as dgtsv's)
    for j in range(nr):
        b[n - 1, j] = b[n - 1, j] / d[n - 1]
    if n > 1:
        for j in range(nr):
            b[n - 2, j] = (b[n - 2, j] - du[n - 2] * b[n - 1, j]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        for j in range(nr):
            b[i, j] = (b[i, j] - du[i] * b[i + 1, j] - dl[i] * b[i + 2, j]) / d[i]
    return True


@njit
def spline(u, P, m, c):
    """
    Fill c (4, m − 1, 3) with the coefficients of scipy's CubicSpline(u[:m], P[:m]).

    Rows highest power first, as PPoly.c: the bc 'not-a-knot' for m ≥ 3, 'natural' for m = 2.
    Returns False if the slopes' system is singular.
    """
    dx = np.empty(m - 1)
    slope = np.empty((m - 1, 3))
    for i in range(m - 1):
        dx[i] = u[i + 1] - u[i]
        for k in range(3):
            slope[i, k] = (P[i + 1, k] - P[i, k]) / dx[i]
    dl = np.zeros(m - 1)
    d = np.zeros(m)
    du = np.zeros(m - 1)
    b = np.empty((m, 3))
    if m == 2:
        # natural ends: zero second derivative (scipy's rows 2 dx s0 + dx s1 = 3 Δy, ...)
        d[0] = 2.0 * dx[0]
        du[0] = dx[0]
        d[1] = 2.0 * dx[0]
        dl[0] = dx[0]
        for k in range(3):
            b[0, k] = 3.0 * (P[1, k] - P[0, k])
            b[1, k] = 3.0 * (P[1, k] - P[0, k])
    elif m == 3:
        # both ends not-a-knot: the parabola through the three points (scipy's 3×3 system)
        d[0], du[0] = 1.0, 1.0
        dl[0], d[1], du[1] = dx[1], 2.0 * (dx[0] + dx[1]), dx[0]
        dl[1], d[2] = 1.0, 1.0
        for k in range(3):
            b[0, k] = 2.0 * slope[0, k]
            b[1, k] = 3.0 * (dx[0] * slope[1, k] + dx[1] * slope[0, k])
            b[2, k] = 2.0 * slope[1, k]
    else:
        for i in range(1, m - 1):
            d[i] = 2.0 * (dx[i - 1] + dx[i])
            du[i] = dx[i - 1]
            dl[i - 1] = dx[i]
            for k in range(3):
                b[i, k] = 3.0 * (dx[i] * slope[i - 1, k] + dx[i - 1] * slope[i, k])
        # not-a-knot: the third derivative continuous at the second and last-but-one knots
        w = u[2] - u[0]
        d[0] = dx[1]
        du[0] = w
        for k in range(3):
            b[0, k] = ((dx[0] + 2.0 * w) * dx[1] * slope[0, k]
                       + dx[0] * dx[0] * slope[1, k]) / w
        w = u[m - 1] - u[m - 3]
        d[m - 1] = dx[m - 3]
        dl[m - 2] = w
        for k in range(3):
            b[m - 1, k] = (dx[m - 2] * dx[m - 2] * slope[m - 3, k]
                           + (2.0 * w + dx[m - 2]) * dx[m - 3] * slope[m - 2, k]) / w
    if not gtsv(dl, d, du, b):
        return False
    # the Hermite form's coefficients from the slopes b (scipy's CubicHermiteSpline)
    for i in range(m - 1):
        for k in range(3):
            t = (b[i, k] + b[i + 1, k] - 2.0 * slope[i, k]) / dx[i]
            c[0, i, k] = t / dx[i]
            c[1, i, k] = (slope[i, k] - b[i, k]) / dx[i] - t
            c[2, i, k] = b[i, k]
            c[3, i, k] = P[i, k]
    return True


@njit
def interval(u, m, x, i):
    """Return the spline interval of parameter x, starting the search at interval i (PPoly's)."""
    if i < 0 or i > m - 2:
        i = 0
    while i > 0 and x < u[i]:
        i -= 1
    while i < m - 2 and x >= u[i + 1]:
        i += 1
    return i


@njit
def evaluate(c, u, i, x, out, row):
    """Write the spline's point at parameter x (interval i) into out[row], as PPoly sums it."""
    t = x - u[i]
    t2 = t * t
    t3 = t2 * t
    for k in range(3):
        out[row, k] = ((c[3, i, k] + c[2, i, k] * t) + c[1, i, k] * t2) + c[0, i, k] * t3


@njit
def dense_arc(c, u, m, ud, sd):
    """
    Write the arc length of the polyline through the spline's points at parameters ud into sd.

    ud non-decreasing from u[0]: the samples are taken interval by interval (those with
    u[i] ≤ t < u[i + 1], the last interval taking the rest), as PPoly would place each, and the
    chords summed from the first sample as np.cumsum sums them.
    """
    nd = ud.shape[0]
    j = 0
    px, py, pz = 0.0, 0.0, 0.0
    acc = 0.0
    for i in range(m - 1):
        last = i == m - 2
        hi = u[i + 1]
        ui = u[i]
        x0, x1, x2, x3 = c[3, i, 0], c[2, i, 0], c[1, i, 0], c[0, i, 0]
        y0, y1, y2, y3 = c[3, i, 1], c[2, i, 1], c[1, i, 1], c[0, i, 1]
        z0, z1, z2, z3 = c[3, i, 2], c[2, i, 2], c[1, i, 2], c[0, i, 2]
        while j < nd and (last or ud[j] < hi):
            t = ud[j] - ui
            t2 = t * t
            t3 = t2 * t
            x = ((x0 + x1 * t) + x2 * t2) + x3 * t3
            y = ((y0 + y1 * t) + y2 * t2) + y3 * t3
            z = ((z0 + z1 * t) + z2 * t2) + z3 * t3
            if j > 0:
                a, b, e = x - px, y - py, z - pz
                acc += math.sqrt(a * a + b * b + e * e)
            sd[j] = acc
            px, py, pz = x, y, z
            j += 1


@njit
def linspace(stop, out):
    """Write len(out) equal steps from 0 to stop into out, as np.linspace computes them."""
    n = out.shape[0]
    step = stop / (n - 1)
    for j in range(n - 1):
        out[j] = j * step
    out[n - 1] = stop


@njit
def bracket(xp, x, j, walk):
    """
    Return the j with xp[j] ≤ x < xp[j + 1] (xp non-decreasing, xp[0] ≤ x < xp[-1]).

    Walks on from the guess j when x is not below xp[j]: all the way if `walk` (non-decreasing
    queries: O(len(xp)) for all of them), else a few steps; bisects otherwise.
    """
    n = xp.shape[0]
    if j < 0 or j > n - 2:
        j = 0
    if xp[j] <= x:
        steps = n if walk else 8
        for _ in range(steps):
            if x < xp[j + 1]:
                return j
            j += 1
            if j > n - 2:
                break
    lo, hi = 0, n - 1                       # xp[lo] ≤ x < xp[hi]
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit
def interp(x, xp, fp, col, j, walk):
    """
    Interpolate fp[:, col] at x over xp as np.interp; return (value, bracket j for the next call).

    Clamped to fp's first and last values beyond xp's ends; fp[j] where x equals xp[j]; NaN at
    NaN. `walk`: the queries come in non-decreasing order (see :func:`bracket`).
    """
    n = xp.shape[0]
    if x > xp[n - 1]:
        return fp[n - 1, col], j
    if x < xp[0]:
        return fp[0, col], j
    if x != x:
        return x, j
    if x == xp[n - 1]:
        return fp[n - 1, col], n - 1
    j = bracket(xp, x, j, walk)
    if xp[j] == x:
        return fp[j, col], j
    slope = (fp[j + 1, col] - fp[j, col]) / (xp[j + 1] - xp[j])
    v = slope * (x - xp[j]) + fp[j, col]
    if v != v:
        v = slope * (x - xp[j + 1]) + fp[j + 1, col]
        if v != v and fp[j, col] == fp[j + 1, col]:
            v = fp[j, col]
    return v, j


@njit
def polyline_arc(X, arc):
    """Write the cumulative chord length of the points X (n, 3) into arc (n,), from 0."""
    arc[0] = 0.0
    for j in range(1, X.shape[0]):
        a = X[j, 0] - X[j - 1, 0]
        b = X[j, 1] - X[j - 1, 1]
        c = X[j, 2] - X[j - 1, 2]
        arc[j] = arc[j - 1] + math.sqrt(a * a + b * b + c * c)


@njit
def sample(points, s, n, dense, out):
    """
    Write the curve's points at arc lengths s (q,) into out (q, 3); return a status.

    points (m0, 3): the measured curve, base to tip; n: the resampled points whose polyline
    gives the arc length; dense: dense samples per resampled point. Status OK, TOO_FEW (fewer
    than two distinct points), NOT_FINITE or SINGULAR.
    """
    m0 = points.shape[0]
    P = np.empty((m0, 3))
    u = np.empty(m0)
    m = chord_knots(points, P, u)
    if m < 0:
        return NOT_FINITE
    if m < 2:
        return TOO_FEW
    c = np.empty((4, m - 1, 3))
    if not spline(u, P, m, c):
        return SINGULAR
    # the spline at dense equal steps of its parameter, and their polyline's arc length
    nd = max(dense * n, 4 * m)
    ud = np.empty(nd)
    linspace(u[m - 1], ud)
    sd = np.empty(nd)
    dense_arc(c, u, m, ud, sd)
    # the spline at equal steps of that arc length
    target = np.empty(n)
    linspace(sd[nd - 1], target)
    ud2 = ud.reshape((nd, 1))               # the parameter as interp's one-column values
    X = np.empty((n, 3))
    i, jd = 0, 0
    for j in range(n):
        uu, jd = interp(target[j], sd, ud2, 0, jd, True)
        i = interval(u, m, uu, i)
        evaluate(c, u, i, uu, X, j)
    # its polyline's arc length, each coordinate at the arc lengths asked for
    arc = np.empty(n)
    polyline_arc(X, arc)
    ja = 0
    for q in range(s.shape[0]):
        for k in range(3):
            out[q, k], ja = interp(s[q], arc, X, k, ja, False)
    return OK


def sample_at_arc_lengths(points, s, max_samples: int) -> np.ndarray:
    """
    Return the points (len(s), 3) of a measured curve at arc lengths s from its first point.

    tracked_shape.sample_at_arc_lengths compiled: `max_samples` its most resampled points. The
    same errors: ValueError unless the curve has two distinct finite 3D points.
    """
    P = np.ascontiguousarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 2:
        raise ValueError('a curve needs at least two finite 3D points')
    q = np.asarray(s, dtype=np.float64)
    flat = np.ascontiguousarray(q.reshape(-1))
    n = max(MIN_SAMPLES, min(SAMPLES_PER_POINT * P.shape[0], max_samples))
    out = np.empty((flat.shape[0], 3))
    status = sample(P, flat, n, DENSE, out)
    if status == NOT_FINITE:
        raise ValueError('a curve needs at least two finite 3D points')
    if status == TOO_FEW:
        raise ValueError('a curve needs at least two distinct points')
    if status == SINGULAR:
        raise np.linalg.LinAlgError('singular matrix')
    # the pure path stacks the coordinates after s's first axis
    return out if q.ndim == 1 else np.moveaxis(out.reshape(q.shape + (3,)), -1, 1)


@register_warmer
def _warm() -> None:
    """Run the kernel once on a short helix with a repeated point (compiles or loads it)."""
    t = np.linspace(0.0, 1.0, 6)
    P = np.stack([0.01 * np.cos(t), 0.01 * np.sin(t), 0.02 * t], axis=1)
    P = np.concatenate([P[:3], P[2:]])
    sample_at_arc_lengths(P, np.array([-0.001, 0.0, 0.01, 0.1]), 1000)
