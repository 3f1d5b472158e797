"""
End-to-end check of the paper's Sec. 3.2.

The Table 1 PRB against the reference rod on the paper grid has a mean tip error of 0.488 mm
(within +-10 %): the rod, the PRB model, their sign conventions and the load grid must all agree
for that.
"""
import numpy as np

from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.model.params import PRBParams, RodSpec
from prb_estimator.core.rod import PAPER_ROD, solve
from prb_estimator.core.rod.datasets import paper_grid

TABLE1 = (0.1699, 2.5064, 4.8339, 2.4914, 5.0303)


def test_table1_prb_mean_tip_error_on_paper_grid():
    loads = paper_grid()
    rod = solve(PAPER_ROD, loads[:, :3], loads[:, 3:], steps=32, store_shape=False)
    assert rod.converged.all()
    spec = RodSpec(PAPER_ROD.length, PAPER_ROD.youngs_modulus, PAPER_ROD.second_moment)
    prb = solve_tip_loads(PRBParams.symmetric(*TABLE1), spec, loads[:, :3], loads[:, 3:])
    assert prb.converged.all()
    err = np.linalg.norm(prb.kin.tip - rod.tip_position, axis=1)
    assert 0.9 * 0.488e-3 <= err.mean() <= 1.1 * 0.488e-3
