"""
Registration of a tracker against the clamp.

What a lab can measure of its tracker's own error without knowing where the tube really is.

A stereo tracker whose camera extrinsics are off their calibration (the `lab` profile's camera
positions) sees the whole tube shifted by nearly the same vector t (triangulation maps a small
camera translation to a nearly uniform shift over a few centimetres of workspace). Closing the
loop on such a tracker drives the *measured* tip onto the target and leaves the true tip off by
t. The clamp is a fixture whose pose is known: the tube leaves it at the origin of prb_base
along x, so near the clamp a true centreline is

    y(s) = a₂ s² + a₃ s³,   z(s) likewise,   x(s) = s − c₃ s³ + …      (w(0) = 0, w'(0) = 0)

(s the arc length; the lateral deflection starts with the curvature at the clamp, the
shortening along x with its square). Fitting the tracked points in a window s ∈ [s₁, s₂] with
an intercept added, y(s) ≈ t_y + a₂ s² + a₃ s³, z likewise, x(s) − s ≈ t_x + c₃ s³, gives the
intercept t at the clamp: the tracked shape's offset from where the clamp says the tube is. No
model of the tube is involved (the polynomial absorbs whatever bending the loads cause), so the
offset holds for any field, with or without fixtures beyond the window.

The window starts past the first knot span of a tracker that pins its spline to the clamp
(stereo_tracker_node's pin_base pulls the first few millimetres towards the origin) and ends
where a cubic no longer describes the bending.

Along the tube (x) the tip's error is not the shift at the clamp (the tracker places the tube's
end along its axis from the end face), so registering corrects y and z there; a field moves the
tip on a surface that is nearly normal to x, and x is where that surface puts it, not what the
feedback acts on.

The lab's registration is a constant of the set-up: :class:`ClampRegistration` averages the
per-frame offsets (exponential mean with time constant `time_constant`, s) and subtracts it from
measured tips.
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_WINDOW = (0.010, 0.030)    # m of arc length from the clamp


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length along ordered points (n, 3), from 0, m."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def clamp_offset(points, window=DEFAULT_WINDOW) -> np.ndarray:
    """
    Return the tracked centreline's offset t (3,) from the clamp (prb_base origin, tangent x), m.

    Least-squares intercepts of y, z ≈ t + a₂ s² + a₃ s³ and x − s ≈ t_x + c₃ s³ over the points
    whose arc length lies in `window` (s₁, s₂). ValueError for a shape that cannot say it (not (n,
    3) finite, fewer than 6 points in the window, a window that is not 0 ≤ s₁ < s₂).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise ValueError('tracked shape must be finite (n ≥ 2, 3) points, base to tip')
    s1, s2 = (float(w) for w in window)
    if not (math.isfinite(s1) and math.isfinite(s2) and 0.0 <= s1 < s2):
        raise ValueError(f'registration window must be 0 ≤ s1 < s2 (m), got {window}')
    s = arc_lengths(P)
    m = (s >= s1) & (s <= s2)
    if int(m.sum()) < 6:
        raise ValueError(f'only {int(m.sum())} tracked points between {s1 * 1e3:.0f} and '
                         f'{s2 * 1e3:.0f} mm of arc length (need 6)')
    ss = s[m] / s2                                 # scaled: a well-conditioned design matrix
    lateral = np.stack([np.ones_like(ss), ss ** 2, ss ** 3], axis=1)
    axial = np.stack([np.ones_like(ss), ss ** 3], axis=1)
    t = np.empty(3)
    t[1:] = np.linalg.lstsq(lateral, P[m, 1:], rcond=None)[0][0]
    t[0] = np.linalg.lstsq(axial, P[m, 0] - s[m], rcond=None)[0][0]
    return t


class ClampRegistration:
    """
    The tracker's registration offset as a running (exponential) mean of per-frame clamp offsets.

    `correct(p)` is the measured point with the offset removed (p − t).
    """

    def __init__(self, window=DEFAULT_WINDOW, time_constant: float = 10.0, initial=None):
        if not (math.isfinite(time_constant) and time_constant >= 0):
            raise ValueError(f'registration time constant must be ≥ 0 s, got {time_constant}')
        # window check
        clamp_offset(np.stack([np.linspace(0, 0.1, 50), np.zeros(50), np.zeros(50)], 1), window)
        self.window, self.time_constant = tuple(float(w) for w in window), float(time_constant)
        self.offset = np.zeros(3) if initial is None else np.asarray(initial,
                                                                     dtype=float).reshape(3).copy()
        self.frames, self.rejected, self.last_error = 0, 0, ''
        self._t = None

    def update(self, points, t: float) -> bool:
        """One tracked shape at time t (s); False (and last_error) if it could not be used."""
        try:
            off = clamp_offset(points, self.window)
        except ValueError as exc:
            self.rejected += 1
            self.last_error = str(exc)
            return False
        if self.frames == 0 or self.time_constant == 0:
            self.offset = off
        else:
            dt = max(0.0, float(t) - self._t)
            # a plain mean at first
            a = max(1.0 / (self.frames + 1), 1.0 - math.exp(-dt / self.time_constant))
            self.offset = self.offset + a * (off - self.offset)
        self._t = float(t)
        self.frames += 1
        return True

    def correct(self, p) -> np.ndarray:
        """Return a measured point (prb_base) with the registration removed: p − t."""
        return np.asarray(p, dtype=float) - self.offset
