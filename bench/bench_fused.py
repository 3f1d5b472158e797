"""
Benchmark fused estimation and calibration against the Cosserat rod.

Fused estimation and calibration against the Cosserat rod with lab-like mismatches,
without the ROS graph: the pure cores the estimator node and `prb calibrate` run.

    .venv/bin/python bench/bench_fused.py [OUT_DIR] [--seeds 5] [--frames 20]
        [--calibration-frames 8]

Per seed the truth is drawn, unknown to the estimator: E ±10 %, |μ| ±5 %, a dipole tilt up to 3°,
magnet mass ±5 %, coils 3 % off (one gain per run), fixture positions measured once with 0.2 mm
of error, a camera calibration error (0.25 mm offset, 3 mrad rotation, 1σ), 0.1 mm tracker noise,
force sensors with 2 mN noise (calibration only). A calibration run (a field sweep, its own frames)
comes first; then the estimation frames are estimated by
- positions-only, nominal model (today's `constraints` mode: the fixtures exact),
- fused (fixtures with 0.2 mm, tracked shape with 0.1 mm and registration), nominal model,
- fused with the calibrated model.
Mean per-axis contact-force error (y, z), shape error by Eq. 29 (mean of 25 points) and the
fraction of force errors inside their 2σ go to OUT_DIR/summary.json and fused_bench.png
(default out/bench_fused/). The truth is the rod, a different model (model-form error), and
shares no perturbed parameter with the estimator.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from prb_estimator.core.estimation.calibration import calibrate  # noqa: E402
from prb_estimator.core.estimation.fused import FusedEstimator  # noqa: E402
from prb_estimator.core.evaluation.rod_frames import (  # noqa: E402
    Priors,
    RodTruth,
    calibration_measurements,
    frame_errors,
    fused_measurements,
    lab_frame,
    nominal_config,
    positions_only_measurements,
    rest_positions,
)
from prb_estimator.core.model import catheter  # noqa: E402

ARCS = catheter.CONTACT_ARC_LENGTHS
MASS, MU = catheter.MAGNET_MASS, catheter.DIPOLE_MOMENT
NOMINAL = nominal_config(ARCS)
PRIORS = Priors(field_sigma=0.03, stiffness_sigma=0.03)


def lab_truth(rng) -> RodTruth:
    stiffness = 1 + rng.uniform(-0.1, 0.1)
    mu = MU * (1 + rng.uniform(-0.05, 0.05))
    tilt = rng.uniform(-1, 1, 2) * math.radians(3.0) / math.sqrt(2)
    mass = MASS * (1 + rng.uniform(-0.05, 0.05))
    gain = 1 + rng.uniform(-0.03, 0.03)
    return RodTruth(stiffness, mu, tuple(tilt), mass, gain,
                    tuple(rng.normal(0, 0.25e-3, 3)), tuple(rng.normal(0, 3e-3, 3)))


def frames_of(truth, rng, n, phase, targets, measured):
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n + phase
        b = 0.004 + 0.004 * (1 + np.sin(3 * a)) / 2
        B = b * np.array([0.3 * np.cos(1.3 * a), np.cos(a), np.sin(a)])
        G = 0.05 * np.array([[0, np.sin(a), 0], [np.sin(a), 0, np.cos(a)], [0, np.cos(a), 0]])
        f = lab_frame(truth, ARCS, targets, measured, B, G, rng, PRIORS.shape_sigma,
                      PRIORS.force_sigma)
        if f is not None:
            out.append(f)
    return out


def measurement(f, mode, cal=None):
    """
    Return the estimator's inputs for frame f.

    Positions only, or fused (with the calibration's registration applied and its sigmas as the
    per-frame registration priors, when given).
    """
    if mode == 'positions':
        return positions_only_measurements(f)
    if cal is None or cal.registration is None:
        return fused_measurements(f, PRIORS)
    nv = cal.node_values(NOMINAL.rod.youngs_modulus)
    return fused_measurements(f, PRIORS, cal.registration,
                              stiffness_sigma=nv['stiffness_sigma'],
                              shape_offset_sigma=nv['shape_offset_sigma'],
                              shape_rotation_sigma=nv['shape_rotation_sigma'])


def run_seed(seed, n_frames, n_cal):
    rng = np.random.default_rng(seed)
    truth = lab_truth(rng)
    targets = rest_positions(truth, ARCS)
    measured = targets + np.c_[np.zeros(2), rng.normal(0, PRIORS.position_sigma, (2, 2))]
    # x slides: keep inside the reach check
    measured[:, 0] *= 0.98
    cal = frames_of(truth, rng, n_cal, 0.0, targets, measured)
    cal_meas = [calibration_measurements(f, PRIORS) for f in cal]
    t0 = time.perf_counter()
    res = calibrate(NOMINAL, cal_meas, registration=True)
    t_cal = time.perf_counter() - t0
    est_frames = frames_of(truth, rng, n_frames, 0.37, targets, measured)
    rows = {}
    for label, cfg, mode, c in (('positions-only, uncalibrated', NOMINAL, 'positions', None),
                                ('fused, uncalibrated', NOMINAL, 'fused', None),
                                ('fused, calibrated', res.config, 'fused', res)):
        fe = FusedEstimator(cfg)
        ferr, shp, inside, times = [], [], [], []
        for f in est_frames:
            est = fe.estimate(measurement(f, mode, c))
            if not est.converged:
                continue
            times.append(est.solve_time)
            err = frame_errors(est, f)
            ferr.append(err.force_error)
            if mode == 'fused':
                inside.append(err.inside_2sigma)
            shp.append(err.shape_error)
        rows[label] = dict(
            force_mN=1e3 * float(np.mean(ferr)),
            force_max_mN=1e3 * float(np.max(ferr)),
            shape_mm=1e3 * float(np.mean(shp)),
            inside_2sigma=float(np.mean(inside)) if inside else None,
            frames=len(ferr),
            solve_ms=1e3 * float(np.mean(times)),
        )
    return dict(
        seed=seed,
        truth=truth.summary(),
        calibration=dict(
            values=res.values, sigmas=res.sigmas, seconds=t_cal, chi2_per_dof=res.chi2_per_dof
        ),
        results=rows,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('out', nargs='?', default='out/bench_fused')
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--frames', type=int, default=20)
    ap.add_argument('--calibration-frames', type=int, default=8)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for s in range(a.seeds):
        r = run_seed(s, a.frames, a.calibration_frames)
        runs.append(r)
        print(
            f'seed {s}: '
            + '; '.join(
                f'{k}: {v["force_mN"]:.2f} mN, {v["shape_mm"]:.3f} mm'
                + (
                    f', {100 * v["inside_2sigma"]:.0f} % in 2σ'
                    if v['inside_2sigma'] is not None
                    else ''
                )
                for k, v in r['results'].items()
            ),
            flush=True,
        )
    labels = list(runs[0]['results'])
    summary = {}
    for k in labels:
        f = [r['results'][k]['force_mN'] for r in runs]
        sh = [r['results'][k]['shape_mm'] for r in runs]
        ins = [
            r['results'][k]['inside_2sigma']
            for r in runs
            if r['results'][k]['inside_2sigma'] is not None
        ]
        summary[k] = dict(force_mN_mean=float(np.mean(f)), force_mN_worst_seed=float(np.max(f)),
                          shape_mm_mean=float(np.mean(sh)), shape_mm_worst_seed=float(np.max(sh)),
                          inside_2sigma=float(np.mean(ins)) if ins else None)
    summary['paper Sec. 4.3'] = dict(force_mN_mean=61.0, shape_mm_mean=1.2)
    (out / 'summary.json').write_text(json.dumps(dict(summary=summary, runs=runs), indent=2))
    print(
        f'{"":<30} {"force mN (mean / worst seed)":>30} {"shape mm (mean / worst)":>26} '
        f'{"in 2σ":>7}'
    )
    for k, v in summary.items():
        fw = f'{v["force_mN_mean"]:.2f} / {v.get("force_mN_worst_seed", float("nan")):.2f}'
        sw = f'{v["shape_mm_mean"]:.3f} / {v.get("shape_mm_worst_seed", float("nan")):.3f}'
        ins = '' if v.get('inside_2sigma') is None else f'{100 * v["inside_2sigma"]:.0f} %'
        print(f'{k:<30} {fw:>30} {sw:>26} {ins:>7}')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(labels) + 1)
    names = labels + ['paper Sec. 4.3']
    for j, (key, unit) in enumerate((('force_mN_mean', 'mean per-axis contact-force error, mN'),
                                     ('shape_mm_mean', 'shape error per point (Eq. 29), mm'))):
        vals = [summary[k][key] for k in names]
        ax[j].bar(x, vals, color=['tab:gray', 'tab:blue', 'tab:green', 'tab:red'])
        for r in runs:
            ax[j].plot(
                x[:-1], [r['results'][k][key.replace('_mean', '')] for k in labels], 'k.', ms=4
            )
        ax[j].set_xticks(x, [n.replace(', ', '\n') for n in names], fontsize=8)
        ax[j].set_yscale('log')
        ax[j].set_ylabel(unit)
    fig.suptitle(f'Cosserat rod with lab mismatches, {a.seeds} seeds (dots: seeds)')
    fig.tight_layout()
    fig.savefig(out / 'fused_bench.png', dpi=120)
    print(f'wrote {out / "summary.json"} and {out / "fused_bench.png"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
