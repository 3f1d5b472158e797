"""
The figures of a closed-loop run: step settling time and the circle's tracking error.

Pure numpy over the recorded samples: `rec['true']` and `rec['meas']` are rows (stamp s,
received s, x, y, z) of the true tip and of the measurement the loop closed on, `rec['cmd']`
rows (stamp s, bx, by, bz) of the commanded field; the target is a
prb_estimator.core.sim.closed_loop_path.Target.
"""
from __future__ import annotations

import numpy as np

# the figures a comparison of two feedback modes lists: (key, label)
COMPARED = [('true_circle_rms_mm', 'circle RMS, true tip (mm)'),
            ('true_circle_max_mm', 'circle max, true tip (mm)'),
            ('true_step_final_error_mm', 'step: final error, true tip (mm)'),
            ('true_settling_time_s', 'step: settling time, true tip (s)'),
            ('meas_circle_rms_mm', 'circle RMS, measured (mm)'),
            ('max_field_mT', 'largest field commanded (mT)')]


def settling_time(t, err, t0, t_end, band) -> float:
    """Return the first time after t0 from which |err| stays ≤ band until t_end (nan if never)."""
    m = (t >= t0) & (t <= t_end)
    t, e = t[m], err[m]
    if len(t) == 0 or e[-1] > band:
        return float('nan')
    out = np.flatnonzero(e > band)
    return float((t[out[-1] + 1] if len(out) else t[0]) - t0)


def analyse(rec: dict, target, t0: float, t_circle: float, t_end: float,
            start_tip: np.ndarray, settle_band: float, settle_floor: float) -> dict:
    """
    Return the figures of the run: step settling time and the circle's errors.

    Both for the true tip and the measurement; the step is settled once |error| stays within
    settle_band times the step size, never a band narrower than settle_floor (m).
    """
    res = {}
    step = float(np.linalg.norm(target.path[0] - start_tip))
    band = max(settle_band * step, settle_floor)
    res['step_size_mm'] = step * 1e3
    res['settle_band_mm'] = band * 1e3
    for key in ('true', 'meas'):
        a = rec[key]
        t = a[:, 0]
        e = np.linalg.norm(a[:, 2:5] - target(t), axis=1)
        res[f'{key}_settling_time_s'] = settling_time(t, e, t0, t_circle, band)
        m = (t >= t_circle) & (t <= t_end)
        if np.any(m):
            res[f'{key}_circle_rms_mm'] = float(np.sqrt(np.mean(e[m] ** 2)) * 1e3)
            res[f'{key}_circle_max_mm'] = float(np.max(e[m]) * 1e3)
            dy = a[m, 2:5] - target(t[m])
            res[f'{key}_circle_rms_yz_mm'] = float(
                np.sqrt(np.mean(np.sum(dy[:, 1:] ** 2, axis=1))) * 1e3)
            res[f'{key}_circle_samples'] = int(m.sum())
        ms = (t >= t_circle - 2.0) & (t < t_circle)
        ms[np.flatnonzero(t < t_circle - 2.0)[-1:]] = True   # and the state in effect at its start
        if np.any(ms):
            res[f'{key}_step_final_error_mm'] = float(np.mean(e[ms]) * 1e3)
            dy = a[ms, 2:5] - target(t[ms])
            res[f'{key}_step_final_error_yz_mm'] = float(
                np.mean(np.linalg.norm(dy[:, 1:], axis=1)) * 1e3)
            res[f'{key}_step_final_error_xyz_mm'] = (np.mean(dy, axis=0) * 1e3).tolist()
    # measurement vs truth (the truth interpolated to the measurement stamps)
    tt, mm = rec['true'], rec['meas']
    if len(tt) > 2 and len(mm) > 2:
        m = (mm[:, 0] >= tt[0, 0]) & (mm[:, 0] <= tt[-1, 0])
        truth_at = np.stack([np.interp(mm[m, 0], tt[:, 0], tt[:, 2 + k]) for k in range(3)], 1)
        d = np.linalg.norm(mm[m, 2:5] - truth_at, axis=1)
        res['measurement_vs_true_median_mm'] = float(np.median(d) * 1e3)
        # includes the cameras' lag while the tip moves
        res['measurement_vs_true_rms_mm'] = float(np.sqrt(np.mean(d ** 2)) * 1e3)
    if len(rec['cmd']):
        res['max_field_mT'] = float(np.max(np.linalg.norm(rec['cmd'][:, 1:4], axis=1)) * 1e3)
    return res


def comparison_table(figures: dict, title: str) -> str:
    """Return the Markdown table of COMPARED for {feedback mode: figures}, headed by title."""
    head = f'| {title} |' + ''.join(f' feedback: {fb} |' for fb in figures) + \
        '\n|---|' + '---:|' * len(figures) + '\n'
    rows = ''.join(f'| {label} |'
                   + ''.join(f' {figures[fb].get(key, float("nan")):.3f} |' for fb in figures)
                   + '\n'
                   for key, label in COMPARED)
    return head + rows
