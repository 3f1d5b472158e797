"""The coverage summary of bag/uncertainty.py: the mean 1σ counts exactly the errors counted."""
import math

import numpy as np

from prb_estimator.ros.bag.uncertainty import Coverage


def test_mean_sigma_counts_the_counted_errors_only():
    E = np.array([[[1e-3, np.nan]], [[-2e-3, 3e-3]]])
    # a sigma without its error, an error without its sigma
    S = np.array([[[2e-3, 9.0]], [[np.nan, 4e-3]]])
    c = Coverage(2 / 2, 2, E, S)
    assert math.isclose(c.mean_sigma_mN, 3.0)                 # (2 + 4) / 2 mN
    assert math.isnan(Coverage(float('nan'), 0).mean_sigma_mN)
