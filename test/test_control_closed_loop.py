"""Closed-loop tip control through the whole simulated pipeline (issues 10, 17), shortened: a step
from rest to the circle's first point (9 mm away free, 4 mm with the fixtures) and the start of
the circle. The errors are computed here from the recorded true tip (sim/tip_pose, the Cosserat
rod of the simulated lab) and the target."""
import csv

import numpy as np
import pytest

from prb_estimator.sim.closed_loop import ClosedLoopOptions, run


@pytest.mark.parametrize('fixtures', [False, True], ids=['free', 'fixtures'])
def test_step_and_arc_through_the_pipeline(ros_domain_id, tmp_path, fixtures):
    out = tmp_path / 'cl'
    settle, period, turns = 8.0, 40.0, (0.15 if not fixtures else 0.1)
    fig = run(ClosedLoopOptions(out=out, domain_id=ros_domain_id, settle=settle, period=period, turns=turns,
                                fixtures=fixtures, plot=False, quiet=True))
    assert all(code == 0 for code in fig['exit_codes'].values()), fig['exit_codes']
    rows = list(csv.DictReader(open(out / 'samples.csv')))
    true = np.array([[float(r[k]) for k in ('stamp_s', 'x', 'y', 'z', 'target_x', 'target_y', 'target_z')]
                     for r in rows if r['source'] == 'true'])
    meas = np.array([[float(r[k]) for k in ('stamp_s', 'x', 'y', 'z')] for r in rows if r['source'] == 'meas'])
    t, tip, target = true[:, 0], true[:, 1:4], true[:, 4:7]
    err = np.linalg.norm(tip - target, axis=1)
    t_step, t_circle, t_end = fig['t_step'], fig['t_circle'], fig['t_end']
    before = t < t_step
    assert before.any()
    step = np.linalg.norm(target[~before][0] - tip[before][-1])
    assert step > (3e-3 if fixtures else 5e-3)          # from rest to the circle's first point
    # settled: within 5 % of the step from 5 s after it until the circle starts, and close at the end
    # (the truth is re-solved only when the currents change: the one in effect at t_step + 5 s counts)
    hold = (t > t_step + 5.0) & (t <= t_circle)
    hold[np.flatnonzero(t <= t_step + 5.0)[-1]] = True
    assert err[hold].max() < 0.05 * step, err[hold]
    assert err[hold][-1] < 3e-4
    # on the arc: tracking error
    arc = (t > t_circle + 0.5) & (t <= t_end)
    assert arc.sum() >= 3
    assert np.sqrt(np.mean(err[arc] ** 2)) < 1e-3
    # the tracker saw the same: its last measurements agree with the truth to about a millimetre
    assert len(meas) > 10
    tail = meas[-5:]
    truth_at = np.stack([np.interp(tail[:, 0], t, tip[:, k]) for k in range(3)], 1)
    assert np.median(np.linalg.norm(tail[:, 1:] - truth_at, axis=1)) < 1.5e-3
