"""The plot of a closed-loop run: target vs measured vs true path, errors over time, the step."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def plot(rec: dict, target, t0: float, t_circle: float, t_end: float, out: Path,
         figures: dict, label: str) -> Path:
    """
    Write out/closed_loop.png of the run and return its path.

    rec, target and figures as prb_estimator.core.sim.closed_loop_figures.analyse takes and
    returns them; label names the measurement.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(16, 5))
    tt, mm = rec['true'], rec['meas']
    offset = figures.get('registration_offset_mm')
    if isinstance(offset, str) and offset.startswith('['):   # the controller's registration
        mm = mm.copy()
        mm[:, 2:5] -= np.array(json.loads(offset)) * 1e-3
        label = f'{label}, registered'

    def sel(a):
        return (a[:, 0] >= t_circle) & (a[:, 0] <= t_end)
    ring = np.vstack([target.path, target.path[:1]]) * 1e3
    ax[0].plot(ring[:, 1], ring[:, 2], 'k-', lw=2, label='target')
    ax[0].plot(mm[sel(mm), 3] * 1e3, mm[sel(mm), 4] * 1e3, '.', ms=2, color='tab:orange',
               label=f'measured ({label})')
    ax[0].plot(tt[sel(tt), 3] * 1e3, tt[sel(tt), 4] * 1e3, '-', color='tab:blue', lw=1,
               label='true tip (sim)')
    rms = figures.get('true_circle_rms_mm', float('nan'))
    ax[0].set(xlabel='y in prb_base (mm)', ylabel='z in prb_base (mm)', aspect='equal',
              title=f'circle: RMS {rms:.3f} mm (true tip)')
    ax[0].legend(fontsize=8)
    for a, name, c in ((tt, 'true tip', 'tab:blue'), (mm, f'measured ({label})', 'tab:orange')):
        e = np.linalg.norm(a[:, 2:5] - target(a[:, 0]), axis=1) * 1e3
        ax[1].plot(a[:, 0] - t0, e, color=c, lw=1, label=name)
    ax[1].axvline(t_circle - t0, color='k', ls=':', lw=1)
    ax[1].axhline(figures['settle_band_mm'], color='gray', ls='--', lw=1, label='settling band')
    settling = figures.get('true_settling_time_s', float('nan'))
    ax[1].set(xlabel='time from the step (s)', ylabel='|tip − target| (mm)', yscale='log',
              title=f'settling {settling:.2f} s (true tip)')
    ax[1].legend(fontsize=8)
    m = tt[:, 0] <= t_circle
    for k, c in zip(range(3), ('tab:red', 'tab:green', 'tab:purple')):
        ax[2].plot(tt[m, 0] - t0, tt[m, 2 + k] * 1e3, color=c, label=f'true {"xyz"[k]}')
        ax[2].axhline(target.path[0, k] * 1e3, color=c, ls='--', lw=1)
    ax[2].set(xlabel='time from the step (s)', ylabel='tip (mm, prb_base)',
              title='step response (dashed: target)')
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    path = out / 'closed_loop.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
