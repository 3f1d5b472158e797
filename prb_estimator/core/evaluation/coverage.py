"""
Does the published uncertainty mean what it says: the errors inside the published ±2σ.

At each frame, the latest contact-force estimate, its covariance (published right after it)
and the latest truth; the fraction of the per-axis errors (y, z: the held directions) inside
±2σ, with the errors and sigmas for plots.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.evaluation.sampling import Series, latest_usable, value


@dataclass
class Coverage:
    inside_2sigma: float                 # fraction of the per-axis errors within ±2σ
    n: int                               # errors counted
    # (samples, contacts, 2) N, estimate − truth, y and z
    errors: np.ndarray = field(repr=False, default=None)
    sigmas: np.ndarray = field(repr=False, default=None)   # (samples, contacts, 2) N

    @property
    def mean_sigma_mN(self) -> float:
        """Return the mean published 1σ of the counted errors, mN (how wide the 2σ band is)."""
        if self.sigmas is None or self.errors is None:
            return float('nan')
        ok = np.isfinite(self.errors) & np.isfinite(self.sigmas)
        return 1e3 * float(self.sigmas[ok].mean()) if ok.any() else float('nan')


def force_coverage_at(t: np.ndarray, estimates: list[Series], truths: list[Series],
                      covariances: list[tuple[np.ndarray, np.ndarray]],
                      max_age_ns: int) -> Coverage:
    """
    Return the coverage at the frame times `t` (ns), one entry per contact in each list.

    `estimates` and `truths` are force series in prb_base (N); `covariances` are (log times,
    (n, 3, 3) force covariances) pairs (the covariances may be LazyValues, None where unusable).
    """
    E = np.full((len(t), len(estimates), 2), np.nan)
    S = np.full((len(t), len(estimates), 2), np.nan)
    for j, (e, tr, (c_log, C)) in enumerate(zip(estimates, truths, covariances)):
        ie, it = latest_usable(e, t, max_age_ns), latest_usable(tr, t, max_age_ns)
        for k in range(len(t)):
            if ie[k] < 0 or it[k] < 0:
                continue
            # the covariance of that estimate: the first usable one logged at or after the wrench
            ic = int(np.searchsorted(c_log, e.log[ie[k]], side='left'))
            while ic < len(c_log) and C[ic] is None:
                ic += 1
            if ic >= len(c_log) or c_log[ic] - e.log[ie[k]] > max_age_ns:
                continue
            E[k, j] = (value(e, ie[k]) - value(tr, it[k]))[1:]
            S[k, j] = np.sqrt(np.clip(np.diagonal(C[ic])[1:], 0.0, None))
    ok = np.isfinite(E) & np.isfinite(S)
    inside = np.abs(E[ok]) <= 2 * S[ok]
    return Coverage(float(inside.mean()) if inside.size else float('nan'), int(inside.size), E, S)
