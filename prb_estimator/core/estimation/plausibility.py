"""
Plausibility limits of the estimator's inputs (what the rig can deliver) and of its work per input.

A finite input can still be impossible (a field no coil system of this size makes, a tracked
shape farther from the clamp than the tube is long, a stamp from another day); estimated from, it
becomes a confident but meaningless estimate, and its solve can take seconds. The session checks
every input against these limits before it is used; each check returns the one-line reason of
a refusal, or None. A limit of 0 is not checked.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The defaults, from the rig (config/coils.yaml): six coils at 20 A make at most about 35 mT and
# 1.5 T/m at the magnet; the limits leave a factor of about three above that.
MAX_FIELD = 0.1                 # T, |B|
MAX_GRADIENT = 5.0              # T/m, largest singular value of ∂B_i/∂x_j
# no tracked point farther from the clamp (and no polyline through them longer) than this
# multiple of the tube length L, no fixture farther than this multiple of its arc length: the
# tube's point at arc length s is at most s from the clamp (the factor leaves room for noise, the
# tracker's registration and a fixture's own length along its free axis)
MAX_EXTENT = 1.2
# RMS distance of a tracked shape from the current estimate, in its stated sigmas
# sqrt(shape_sigma² + shape_offset_sigma²): 50 is 25 mm at the default sigmas, far beyond any
# motion between two tracker frames
MAX_SHAPE_DEVIATION = 50.0
MAX_SHAPE_POINTS = 2000         # a tracker gives tens to hundreds
MAX_STAMP_AGE = 10.0            # s behind the node's clock
MAX_STAMP_LEAD = 1.0            # s ahead of the node's clock (clock offsets between hosts)
# s of wall time an estimate may take before it is given up (solvers.TimeBudget): well above a
# cold solve and a jump to the edge of the limits (load continuation), even on a loaded machine;
# the solves that fail take far longer
SOLVER_TIME_BUDGET = 0.5
# the polyline whose length tells a shuffled shape: at most this many of its points (measurement
# noise on closer points would lengthen it)
ORDER_POINTS = 64


@dataclass(frozen=True)
class PlausibilityLimits:
    """The limits of estimator_node's parameters of the same names (0: not checked)."""

    max_field: float = MAX_FIELD
    max_gradient: float = MAX_GRADIENT
    max_extent: float = MAX_EXTENT
    max_shape_deviation: float = MAX_SHAPE_DEVIATION
    max_shape_points: int = MAX_SHAPE_POINTS
    max_stamp_age: float = MAX_STAMP_AGE
    max_stamp_lead: float = MAX_STAMP_LEAD
    # the tracked shape's stated sigmas: sqrt(shape_sigma² + shape_offset_sigma²), m
    shape_sigma: float = math.hypot(0.1e-3, 0.5e-3)

    NAMES = ('max_field', 'max_gradient', 'max_extent', 'max_shape_deviation',
             'max_shape_points', 'max_stamp_age', 'max_stamp_lead')

    def __post_init__(self):
        for name in self.NAMES + ('shape_sigma',):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be finite and ≥ 0 (0: not checked), got {v}')

    @classmethod
    def from_values(cls, values: dict) -> 'PlausibilityLimits':
        """Return the limits of estimator_node parameter values (the defaults where not given)."""
        kw = {k: float(values[k]) for k in cls.NAMES if k in values}
        if 'max_shape_points' in kw:
            kw['max_shape_points'] = int(kw['max_shape_points'])
        sigma = math.hypot(float(values.get('shape_sigma', 0.1e-3)),
                           float(values.get('shape_offset_sigma', 0.5e-3)))
        return cls(shape_sigma=sigma, **kw)

    # -- the checks: the reason of a refusal, or None ---------------------------------------------
    def field_problem(self, B: np.ndarray) -> str | None:
        """Check |B| (T) against max_field."""
        b = math.hypot(B[0], B[1], B[2])
        if self.max_field and b > self.max_field:
            return (f'|field| {b:.3g} T is beyond max_field {self.max_field:g} T: no coil system '
                    'of this size makes it')
        return None

    def gradient_problem(self, G: np.ndarray) -> str | None:
        """Check the gradient's largest singular value (T/m) against max_gradient."""
        if not self.max_gradient:
            return None
        g = float(np.linalg.norm(G, 2))
        if g > self.max_gradient:
            return (f'|field_gradient| {g:.3g} T/m is beyond max_gradient {self.max_gradient:g} '
                    'T/m: no coil system of this size makes it')
        return None

    def count_problem(self, n: int) -> str | None:
        """Check a tracked shape's point count against max_shape_points (before reading them)."""
        if self.max_shape_points and n > self.max_shape_points:
            return f'{n} points, more than max_shape_points {self.max_shape_points}'
        return None

    def shape_problem(self, P: np.ndarray, length: float) -> str | None:
        """
        Check a tracked shape (n, 3) in prb_base (the clamp at the origin) of a tube of `length`.

        No point farther from the clamp than max_extent L; base to tip: the first point
        nearer the clamp than the last, and the polyline through (at most ORDER_POINTS of) the
        points no longer than max_extent L (a shuffled order zigzags).
        """
        if not self.max_extent:
            return None
        reach = self.max_extent * length
        r2 = np.einsum('ij,ij->i', P, P)
        far = float(r2.max())
        if far > reach * reach:
            return (f'a point {math.sqrt(far):.3g} m from the clamp, beyond max_extent × '
                    f'length = {reach:.3g} m: the tube cannot reach it')
        if r2[0] > r2[-1]:
            return 'points run from tip to base (base to tip expected)'
        step = max(1, -(-len(P) // ORDER_POINTS))
        Q = P[::step] if (len(P) - 1) % step == 0 else np.concatenate([P[::step], P[-1:]])
        path = float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum())
        if path > reach:
            return (f'the polyline through the points is {path:.3g} m long, beyond '
                    f'max_extent × length = {reach:.3g} m: points out of order')
        return None

    def fixture_problem(self, position: np.ndarray, arc_length: float, k: int) -> str | None:
        """
        Check fixture k's (0-based) distance from the clamp against max_extent × its arc length.

        Across its free axis the arc length itself is the limit
        (prb_estimator.core.estimation.fixtures.unreachable); along it, the fixture may sit a
        little beyond the tube's point it holds, not far.
        """
        if not self.max_extent:
            return None
        r, reach = float(np.linalg.norm(position)), self.max_extent * arc_length
        if r > reach:
            return (f'fixture {k + 1} at {np.round(position, 5).tolist()} m is {r:.5g} m from the '
                    f'base, more than max_extent × its arc length = {reach:.5g} m: unreachable')
        return None

    def deviation_problem(self, P: np.ndarray, reference: np.ndarray) -> str | None:
        """
        Check a tracked shape's RMS distance from the current estimate's shape (polyline).

        In units of the shape's stated sigma, against max_shape_deviation.
        """
        if not (self.max_shape_deviation and self.shape_sigma):
            return None
        rms = math.sqrt(float(np.mean(distance_to_polyline(P, reference) ** 2)))
        k = rms / self.shape_sigma
        if k > self.max_shape_deviation:
            return (f'{rms * 1e3:.3g} mm RMS from the current estimate, {k:.0f} sigmas (more than '
                    f'max_shape_deviation {self.max_shape_deviation:g})')
        return None

    def stamp_problem(self, stamp_ns: int | None, now_ns: int | None) -> str | None:
        """
        Check a stamp against the node's clock: at most max_stamp_age behind, max_stamp_lead ahead.

        No clock (None) or a clock at zero (sim time before its first /clock) is no reference.
        """
        if stamp_ns is None or not now_ns:
            return None
        d = (now_ns - stamp_ns) * 1e-9
        if self.max_stamp_age and d > self.max_stamp_age:
            return (f'stamp {d:.4g} s behind the clock, more than max_stamp_age '
                    f'{self.max_stamp_age:g} s')
        if self.max_stamp_lead and -d > self.max_stamp_lead:
            return (f'stamp {-d:.4g} s ahead of the clock, more than max_stamp_lead '
                    f'{self.max_stamp_lead:g} s')
        return None


def distance_to_polyline(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Return the distance (n,) of each point of P (n, 3) from the polyline through Q (m, 3)."""
    A, D = Q[:-1], np.diff(Q, axis=0)                               # segments A + t D, t ∈ [0, 1]
    dd = np.einsum('ij,ij->i', D, D)
    W = P[:, None, :] - A[None]                                     # (n, m − 1, 3)
    t = np.clip(np.einsum('nij,ij->ni', W, D) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    E = W - t[..., None] * D[None]
    return np.sqrt(np.einsum('nij,nij->ni', E, E).min(axis=1))
