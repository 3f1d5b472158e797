"""
Closed-loop tip control through the whole simulated pipeline, shortened.

A step from rest to the circle's first point (9 mm away free, 4 mm with the fixtures) and the start
of the circle; free in the `ideal` lab, with fixtures in the `lab` one (the truth drawn off the
model: stiffness, |μ|, dipole tilt, finite magnet, tube weight, Biot–Savart coils with gain errors
calibrated by a Hall-probe field map, compliant fixtures, camera errors). The errors are computed
here from the recorded true tip (sim/tip_pose, the Cosserat rod of the simulated lab) and the
target.
"""
import csv
import json

import numpy as np
import pytest

from prb_estimator.lab.closed_loop import run
from prb_estimator.lab.closed_loop_options import ClosedLoopOptions

pytestmark = pytest.mark.graph


@pytest.mark.parametrize(
    'fixtures, realism', [(False, 'ideal'), (True, 'lab')], ids=['free-ideal', 'fixtures-lab']
)
def test_step_and_arc_through_the_pipeline(ros_domain_id, tmp_path, fixtures, realism):
    out = tmp_path / 'cl'
    settle, period, turns = 12.0, 40.0, (0.15 if not fixtures else 0.1)
    fig = run(
        ClosedLoopOptions(
            out=out,
            domain_id=ros_domain_id,
            settle=settle,
            period=period,
            turns=turns,
            fixtures=fixtures,
            realism=realism,
            plot=False,
            quiet=True,
        )
    )
    assert all(code == 0 for code in fig['exit_codes'].values()), fig['exit_codes']
    rows = list(csv.DictReader(open(out / 'samples.csv')))
    true = np.array(
        [
            [float(r[k]) for k in ('stamp_s', 'x', 'y', 'z', 'target_x', 'target_y', 'target_z')]
            for r in rows
            if r['source'] == 'true'
        ]
    )
    meas = np.array(
        [[float(r[k]) for k in ('stamp_s', 'x', 'y', 'z')] for r in rows if r['source'] == 'meas']
    )
    # the controller closes the loop on the tracker registered against the clamp (its offset, in
    # its diagnostics): the measurement it acts on is the tracker's tip less that offset
    assert fig['registration'] == 'clamp'
    offset = np.array(json.loads(fig['registration_offset_mm'])) * 1e-3
    # the lab's cameras are off their calibration: the tracked tube is shifted
    if realism == 'lab':
        assert 5e-5 < np.linalg.norm(offset) < 1e-3, offset
    else:
        assert np.linalg.norm(offset) < 3e-5, offset
    meas[:, 1:] -= offset
    t, tip, target = true[:, 0], true[:, 1:4], true[:, 4:7]
    err = np.linalg.norm(tip - target, axis=1)
    t_step, t_circle, t_end = fig['t_step'], fig['t_circle'], fig['t_end']
    before = t < t_step
    assert before.any()
    step = np.linalg.norm(target[~before][0] - tip[before][-1])
    assert step > (2e-3 if fixtures else 5e-3)          # from rest to the circle's first point
    # The controller drives the measured tip onto the target: its last 5 measurements before the
    # circle starts (the step phase lasts until 40 measurements arrived after the step, so a slow
    # pipeline has seen it) are within 0.1 mm of it in y and z (x is where the reachable
    # surface puts the tip: the target's x is the model's, and the lab's tube is not the model;
    # measured 0.27 mm along x with fixtures in the lab, 0.03 mm in y and z)
    m_hold = np.zeros(len(meas), bool)
    m_hold[np.flatnonzero(meas[:, 0] <= t_circle)[-5:]] = True
    assert m_hold.sum() == 5 and meas[m_hold, 0].min() > t_step
    m_target = np.stack([np.interp(meas[m_hold, 0], t, target[:, k]) for k in range(3)], 1)
    assert np.median(np.linalg.norm((meas[m_hold, 1:] - m_target)[:, 1:], axis=1)) < 1e-4
    assert np.median(np.linalg.norm(meas[m_hold, 1:] - m_target, axis=1)) < (
        5e-4 if realism == 'lab' else 1e-4
    )

    def truth_at(ts):
        return np.stack([np.interp(ts, t, tip[:, k]) for k in range(3)], 1)

    # The true tip is off by what the registered tracker is off (the lab's camera errors, less the
    # offset at the clamp: measured 0.05 mm in y, z for seed 1), and otherwise settled within 5 %
    # of the step (the truth is re-solved only when the currents change: the one in effect at the
    # window's start counts too).
    bias = float(np.median(np.linalg.norm(meas[m_hold, 1:] - truth_at(meas[m_hold, 0]), axis=1)))
    if realism == 'ideal':
        # the ideal lab's tracker: no calibration error
        assert bias < 1e-4
    # across the tube (y, z) the registration removes most of the tracker's error (offline: 0.21 →
    # 0.05 mm)
    else:
        d = meas[m_hold, 1:] - truth_at(meas[m_hold, 0])
        raw_yz = np.median(np.linalg.norm((d + offset)[:, 1:], axis=1))
        reg_yz = np.median(np.linalg.norm(d[:, 1:], axis=1))
        assert reg_yz < 0.5 * raw_yz, (reg_yz, raw_yz)
    hold = (t > t_circle - 3.0) & (t <= t_circle)
    hold[np.flatnonzero(t <= t_circle - 3.0)[-1]] = True
    assert err[hold].max() < 0.05 * step + bias, (err[hold], bias)
    assert err[hold][-1] < 1e-4 + bias
    # on the arc: tracking error
    arc = (t > t_circle + 0.5) & (t <= t_end)
    arc[np.flatnonzero(t <= t_circle + 0.5)[-1]] = True
    assert np.sqrt(np.mean(err[arc] ** 2)) < 1e-3 + bias
    # the tracker saw the same: its last measurements agree with the truth to about a millimetre
    assert len(meas) > 10
    tail = meas[-5:]
    assert np.median(np.linalg.norm(tail[:, 1:] - truth_at(tail[:, 0]), axis=1)) < 1.5e-3
