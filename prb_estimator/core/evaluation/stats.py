"""Error statistics of an error vector (MAE, RMS, bias, max) over its finite entries."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class ErrorStats:
    mae: float
    rms: float
    bias: float
    max: float
    n: int


NO_STATS = ErrorStats(math.nan, math.nan, math.nan, math.nan, 0)


def error_stats(diff) -> ErrorStats:
    """Return the statistics of the finite entries of an error vector."""
    d = np.asarray(diff, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return ErrorStats(math.nan, math.nan, math.nan, math.nan, 0)
    return ErrorStats(float(np.mean(np.abs(d))), float(np.sqrt(np.mean(d ** 2))),
                      float(np.mean(d)), float(np.max(np.abs(d))), int(d.size))
