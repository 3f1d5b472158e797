"""
A report's outputs: the comparison table, the JSON summary, the CSV and the plots.

The plots follow the paper's Figs. 7 (reaction forces) and 8 (shape error).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from prb_estimator.core.evaluation.stats import ErrorStats, NO_STATS

TABLE_AXES = 'yz'            # the paper's Fig. 7 compares y and z (x is the free direction)


def _stats_dict(e: ErrorStats | None):
    if e is None or e.n == 0:
        return None

    def c(v):
        return None if not np.isfinite(v) else float(v)
    return {'mae': c(e.mae), 'rms': c(e.rms), 'bias': c(e.bias), 'max': c(e.max), 'n': e.n}


def summary(rep) -> dict:
    """Return a report's numbers as a JSON-friendly dict (NaN → None): mN, and mm."""
    st = _stats_dict
    forces = {}
    for (i, a, ref), e in sorted(rep.forces.items()):
        forces.setdefault(f'F{i}{a}', {})[f'est_vs_{ref}_mN'] = st(e)
    for (i, a), e in sorted(rep.sensor_vs_truth.items()):
        forces.setdefault(f'F{i}{a}', {})['sensor_vs_truth_mN'] = st(e)
    latency = None
    if rep.latency_ms is not None and rep.latency_ms.n:
        latency = {'median': rep.latency_median_ms, 'p95': rep.latency_p95_ms,
                   'max': rep.latency_ms.max, 'mean': rep.latency_ms.mae, 'n': rep.latency_ms.n}
    return {
        'bag': rep.bag, 'namespace': rep.namespace, 'sampling': rep.sampling,
        'samples': rep.n_samples, 'partial': rep.partial, 'truncated': rep.truncated,
        'forces': forces,
        'shape_error_mm': {k: {'sum': st(v[0]), 'per_point_mean': st(v[1])}
                           for k, v in rep.shape.items()},
        'tip_error_mm': {k: st(v) for k, v in rep.tip.items()},
        'latency_ms': latency,
        'frames_dropped': list(rep.frames_dropped), 'frames_excluded': list(rep.frames_excluded),
        'frames_left_out': {k: list(v) for k, v in rep.left_out.items()},
        'realism': rep.realism, 'realism_label': rep.realism_label,
        'missing': list(rep.missing), 'notes': list(rep.notes), 'files': dict(rep.files)}


def table(rep) -> str:
    """Return a report as the text table the demo prints."""
    def f(v):
        return '   —   ' if not np.isfinite(v) else f'{v:7.2f}'
    L = [f'PRB report: {rep.bag}  (namespace {rep.namespace or "/"}; {rep.n_samples} samples, '
         f'{rep.sampling})' + ('  [PARTIAL]' if rep.partial else '')]
    if rep.realism_label:
        L.append(f'simulated lab: {rep.realism_label}')
    if rep.forces or rep.sensor_vs_truth:
        L.append('')
        L.append('Reaction forces, mN          est−sensor MAE   RMS    est−truth MAE   RMS    '
                 'sensor−truth MAE    n')
        keys = sorted({(i, a) for i, a, _ in rep.forces}
                      | {(i, a) for i, a in rep.sensor_vs_truth})
        for i, a in keys:
            if a not in TABLE_AXES:
                continue
            s = rep.forces.get((i, a, 'sensor'), NO_STATS)
            t = rep.forces.get((i, a, 'truth'), NO_STATS)
            st = rep.sensor_vs_truth.get((i, a), NO_STATS)
            n = max(s.n, t.n, st.n)
            L.append(f'  F{i} {a}                        {f(s.mae)} {f(s.rms)}       '
                     f'{f(t.mae)} {f(t.rms)}        {f(st.mae)}    {n:5d}')
    if rep.shape:
        L.append('')
        L.append('Shape error, Eq. 29, mm     per-point mean: mean    max   '
                 '| sum of 25: mean    max    n')
        names = {'tracker': 'estimate vs tracker', 'truth': 'estimate vs truth',
                 'tracker_vs_truth': 'tracker vs truth'}
        for k in ('tracker', 'truth', 'tracker_vs_truth'):
            if k in rep.shape:
                sm, mn = rep.shape[k]
                L.append(f'  {names[k]:26s}           {f(mn.mae)} {f(mn.max)}   |          '
                         f'{f(sm.mae)} {f(sm.max)} {mn.n:5d}')
    if rep.tip:
        L.append('')
        L.append('Tip position error, mm       mean     RMS     max      n')
        for k, v in rep.tip.items():
            L.append(f'  estimate vs {k:14s}  {f(v.mae)} {f(v.rms)} {f(v.max)}  {v.n:5d}')
    if rep.latency_ms is not None and rep.latency_ms.n:
        lt = rep.latency_ms
        L.append('')
        L.append(f'Estimator latency (field → last contact wrench), ms: '
                 f'median {rep.latency_median_ms:.2f}, p95 {rep.latency_p95_ms:.2f}, '
                 f'max {lt.max:.2f}, mean {lt.mae:.2f} (n = {lt.n})')
    if rep.frames_dropped or rep.frames_excluded:
        L.append('')
        L.append(f'Frames left out of every figure above: {len(rep.frames_dropped)} dropped by '
                 f'the demo (not marked), {len(rep.frames_excluded)} marked while coil_state '
                 'was not commanding')
        for reason, steps in rep.left_out.items():
            shown = ', '.join(map(str, steps[:20])) + (', …' if len(steps) > 20 else '')
            L.append(f'  {reason}: {len(steps)} (step{"s" if len(steps) > 1 else ""} {shown})')
    if rep.missing:
        L.append('')
        L += [f'missing: {m}' for m in rep.missing]
    if rep.notes:
        L += [f'note: {n}' for n in rep.notes]
    if rep.files:
        L.append('')
        L += [f'wrote {k}: {v}' for k, v in rep.files.items()]
    return '\n'.join(L)


def _cell(v) -> str:
    """Return CSV text: numbers in full precision, missing values empty."""
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ''
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return str(v)


def write_outputs(rep, out: Path, plots: bool = True) -> None:
    """Write report.csv, the plots (if `plots`) and report.txt into `out`; note them in files."""
    out.mkdir(parents=True, exist_ok=True)
    cols = list(dict.fromkeys(k for r in rep.rows for k in r))
    csv_path = out / 'report.csv'
    with open(csv_path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rep.rows:
            w.writerow([_cell(r.get(c, '')) for c in cols])
    rep.files['csv'] = str(csv_path)
    if plots:
        rep.files.update(_plots(rep, out))
    txt = out / 'report.txt'
    rep.files['table'] = str(txt)
    txt.write_text(table(rep) + '\n')


def _plots(rep, out: Path) -> dict:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    files = {}
    contacts = rep.contacts
    if contacts and rep.rows:
        x = np.arange(len(rep.rows))
        fig, axs = plt.subplots(len(TABLE_AXES), len(contacts),
                                figsize=(5.0 * len(contacts), 6.0), squeeze=False, sharex=True)
        for c, i in enumerate(contacts):
            for r_, a in enumerate(TABLE_AXES):
                ax = axs[r_][c]
                for src, style, label in (('est', '-o', 'estimate'), ('sensor', 's', 'sensor'),
                                          ('truth', '--', 'truth')):
                    y = np.array([row.get(f'F{i}{a}_{src}_mN', np.nan) for row in rep.rows],
                                 dtype=float)
                    if np.any(np.isfinite(y)):
                        ax.plot(x, y, style, ms=3, lw=1.2, label=label,
                                mfc='none' if src == 'sensor' else None)
                ax.set_title(f'F{i} {a}')
                ax.set_ylabel('force on manipulator, mN')
                ax.grid(alpha=0.3)
                if r_ == len(TABLE_AXES) - 1:
                    at_frames = rep.sampling.startswith('at each experiment')
                    ax.set_xlabel('frame' if at_frames else 'sample')
                ax.legend(fontsize=8)
        fig.suptitle('Reaction forces (cf. Fig. 7)')
        fig.tight_layout()
        p = out / 'forces.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files['forces_plot'] = str(p)
    series = [(k, lab) for k, lab in (('tracker', 'estimate vs tracker'),
                                      ('truth', 'estimate vs truth'),
                                      ('tracker_vs_truth', 'tracker vs truth')) if k in rep.shape]
    if series:
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        data = [np.array([r.get(f'shape_err_{k}_mean_mm', np.nan) for r in rep.rows],
                         dtype=float) for k, _ in series]
        data = [d[np.isfinite(d)] for d in data]
        hi = max((d.max() for d in data if d.size), default=1.0)
        bins = np.linspace(0.0, hi * 1.05 if hi > 0 else 1.0, 21)
        for d, (_, lab) in zip(data, series):
            if d.size:
                ax.hist(d, bins=bins, alpha=0.55, label=f'{lab} (n = {d.size})')
        ax.set_xlabel('shape error per point (Eq. 29 / 25), mm')
        ax.set_ylabel('samples')
        ax.set_title('Shape error (cf. Fig. 8)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = out / 'shape_error.png'
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files['shape_plot'] = str(p)
    return files
