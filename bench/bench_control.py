"""
Tip control, three parts (--only picks some).

- timings: the IFT tip Jacobian against a finite-difference Jacobian of the equilibrium (the
  baseline), and inverse statics cold against warm-started (a moving target, as in the
  controller). Medians and p99 over repeated runs, ratios in the same run.
- mismatch: the default controller (Smith predictor + integral) against the Cosserat rod off the
  model (prb_estimator.core.sim.mismatch: stiffness ±15 %, |μ| ±5 %, tilted dipole, unmodelled
  gravity, free and with fixtures), a step from rest, 0.2 s latency, 5 Hz measurements: the
  feed-forward's steady error (= feedback 'none'), the error after 5/10/15 s, overshoot and the
  time to 0.1 mm; plot bench/results/bench_control_mismatch.png.
- circle: the closed-loop circle without the pipeline
  (prb_estimator.core.sim.mismatch.circle_response, the lab's seed-1 rod, 0.5 s latency,
  regular or loaded-tracker measurement timing), the
  scenario's gains against ki 0.5, a fixed lead, holding the field when stale, and no feedback.
- registration: the lab tracker's tip error against the truth, raw and registered against the
  clamp (prb_estimator.core.control.registration), seeds `--seeds`, free and with fixtures,
  12 fields each, no ROS (the lab draws rendered and tracked as sim_rig_node and
  stereo_tracker_node do).
- closed-loop: `prb control --compare none` in the simulated lab (`--realism lab|ideal|both`,
  `--seeds`, `--fixtures free|fixtures|both`), the 10 mm circle's true-tip RMS and the step's
  final error, each against feedback 'none', with the load average around each run (about 4
  minutes a run; the pipeline runs in real time, so a loaded machine degrades it); a table in
  OUT/closed_loop_table.md.

    .venv/bin/python bench/bench_control.py [--only timings mismatch closed-loop] [--seeds 1 2 3]

Results: bench/results/bench_control.json (benchlib).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from prb_estimator.core.control.tip import TipStatics, inverse_statics
from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.model.params import TABLE1, RodSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402

ROD = RodSpec(0.082, 300e6, 6.836e-13)
FIXTURES = [np.array([0.0299, 0.0008, -0.0010]), np.array([0.0597, 0.0015, -0.0035])]


def timed(fn, n):
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99))


def timings() -> dict:
    out = {}
    for fixtures in (False, True):
        cfg = ManipulatorConfig(
            ROD, TABLE1, (0.03, 0.06) if fixtures else (), 0.176, 1.52e-3, (0.0, 0.0, -9.81)
        )
        st = TipStatics(cfg, FIXTURES if fixtures else ())
        B = np.array([0.001, 0.004, -0.003])
        x = st.solve(B).x

        def fd():
            for k in range(3):
                for s in (1, -1):
                    e = np.zeros(3)
                    e[k] = s * 1e-6
                    st.tip(B + e, x0=x)
        jac = timed(lambda: st.jacobian(B, x0=x), 50)
        base = timed(fd, 20)
        label = 'two fixtures' if fixtures else 'free'
        print(
            f'[{label}] dtip/dB, IFT (one solve + one linear solve): median {jac[0]:.2f} ms, p99 '
            f'{jac[1]:.2f} ms'
        )
        print(
            f'[{label}] dtip/dB, central differences (6 solves):     median {base[0]:.2f} ms, p99 '
            f'{base[1]:.2f} ms'
            f'  -> IFT {base[0] / jac[0]:.1f}x faster'
        )
        targets = [
            st.tip(np.array([0.0, 0.003 * np.cos(a), 0.003 * np.sin(a)]))
            for a in np.linspace(0, 1, 30)
        ]
        cold = timed(
            lambda: [
                inverse_statics(TipStatics(cfg, FIXTURES if fixtures else ()), t, 0.02)
                for t in targets[:5]
            ],
            3,
        )
        warm_st = TipStatics(cfg, FIXTURES if fixtures else ())
        state = {'B': None}

        def warm():
            for t in targets:
                r = inverse_statics(warm_st, t, 0.02, field0=state['B'])
                state['B'] = r.field
        w = timed(warm, 3)
        print(
            f'[{label}] inverse statics cold: median {cold[0] / 5:.1f} ms per target; warm along '
            'a path: '
            f'{w[0] / len(targets):.1f} ms per target  -> warm '
            f'{cold[0] / 5 / (w[0] / len(targets)):.1f}x faster'
        )
        out[label] = {
            'jacobian_ift_median_ms': jac[0],
            'jacobian_fd_median_ms': base[0],
            'inverse_cold_ms_per_target': cold[0] / 5,
            'inverse_warm_ms_per_target': w[0] / len(targets),
        }
    return out


def mismatch(plot_path: Path) -> dict:
    from prb_estimator.core.control.loop import ControllerSettings
    from prb_estimator.core.sim.mismatch import Mismatch, step_response
    dt, delay, n = 0.2, 1, 100                     # 5 Hz, 0.2 s latency, 20 s
    LAB_SEED1 = Mismatch(
        stiffness=1.091, dipole=1.013, tilt_deg=2.16, tube_density=2.03e-3, magnet_length=0.008
    )
    cases = [
        (Mismatch(stiffness=0.85), [0.0, 4e-3, 3e-3]),
        (Mismatch(stiffness=1.15), [0.0, 4e-3, 3e-3]),
        (Mismatch(stiffness=0.85, fixtures=True), [0.0, 8e-3, 6e-3]),
        (Mismatch(stiffness=1.15, fixtures=True), [0.0, 8e-3, 6e-3]),
        (Mismatch(dipole=0.95), [0.0, -4e-3, 4e-3]),
        (Mismatch(dipole=1.05), [0.0, -4e-3, 4e-3]),
        (Mismatch(tilt_deg=3.0), [0.0, -4e-3, 4e-3]),
        (Mismatch(tilt_deg=8.0), [0.0, -4e-3, 4e-3]),
        (Mismatch(gravity_in_model=False), [0.0, -4e-3, 4e-3]),
        (Mismatch(stiffness=1.15, dipole=0.95, tilt_deg=3.0, fixtures=True), [0.0, 8e-3, 6e-3]),
        # the simulated lab's draw for seed 1 (prb_estimator.core.sim.realism), less its coils
        # and cameras
        (LAB_SEED1, [0.0, 4e-3, 3e-3]),
        (
            dataclasses.replace(LAB_SEED1, fixtures=True, fixture_compliance=1e-3),
            [0.0, 8e-3, 6e-3],
        ),
    ]
    res, curves = {}, {}
    print(
        f'{"plant vs model":60s} {"step":>7s} {"ff only":>8s} {"5 s":>8s} {"10 s":>8s} '
        f'{"20 s":>8s} '
        f'{"overshoot":>9s} {"to 0.1 mm":>9s}'
    )
    for m, B in cases:
        t0 = time.perf_counter()
        r = step_response(m, B, ControllerSettings(actuation_delay=delay * dt), n, dt, delay)
        e = r.error
        row = {
            'step_mm': float(np.linalg.norm(r.target - r.start)) * 1e3,
            'ff_only_error_mm': r.ff_miss * 1e3,
            'error_5s_um': float(e[int(5 / dt) - 1]) * 1e6,
            'error_10s_um': float(e[int(10 / dt) - 1]) * 1e6,
            'error_20s_um': float(e[-1]) * 1e6,
            'overshoot_pct': r.overshoot() * 100,
            'time_to_0.1mm_s': r.settling_time(1e-4),
            'run_s': time.perf_counter() - t0,
        }
        res[m.label()] = row
        curves[m.label()] = (r.t, e)
        print(
            f'{m.label():60s} {row["step_mm"]:5.2f}mm {row["ff_only_error_mm"]:6.3f}mm '
            f'{row["error_5s_um"]:6.1f}µm '
            f'{row["error_10s_um"]:6.2f}µm {row["error_20s_um"]:6.3f}µm '
            f'{row["overshoot_pct"]:8.1f}% '
            f'{row["time_to_0.1mm_s"]:8.1f}s',
            flush=True,
        )
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 5.5))
    for label, (t, e) in curves.items():
        ax.semilogy(t, np.maximum(e, 1e-9) * 1e3, label=label, lw=1.2)
    ax.axhline(0.1, color='gray', ls='--', lw=1)
    ax.set(
        xlabel='time from the step (s)',
        ylabel='|plant tip − target| (mm)',
        ylim=(1e-5, 30),
        title='default controller (Smith predictor + integral) vs a Cosserat rod that is not its '
              'model',
    )
    ax.legend(fontsize=7, loc='upper right')
    fig.tight_layout()
    plot_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(plot_path, dpi=110)
    plt.close(fig)
    print(f'plot: {plot_path}')
    return res


def circle() -> dict:
    """
    Run the closed-loop circle without the pipeline.

    The closed-loop circle without the pipeline (prb_estimator.core.sim.mismatch.circle_response):
    the lab's seed-1 rod, 0.5 s latency, measurements 0.3 s late every 0.4 s or, like the loaded
    tracker, mostly 0.4 s with 1 s gaps and 4 s stalls; the scenario's gains against changes.
    """
    from prb_estimator.core.control.loop import ControllerSettings
    from prb_estimator.core.sim.mismatch import Mismatch, circle_response
    lab1 = Mismatch(
        stiffness=1.091, dipole=1.013, tilt_deg=2.16, tube_density=2.03e-3, magnet_length=0.008
    )
    scenario = dict(
        ki=1.0,
        target_lead=0.8,
        actuation_delay=0.7,
        delay_spread=0.4,
        adaptive_lead=True,
        hold_on_stale=False,
    )
    variants = [
        ('scenario (ki 1, adaptive lead)', {}),
        ('ki 0.5', {'ki': 0.5}),
        ('fixed lead 0.8 s', {'adaptive_lead': False}),
        ('holding the field when stale', {'hold_on_stale': True}),
        ('feedback none', {'feedback': 'none'}),
    ]
    res = {}
    for timing, intervals in (
        ('every 0.4 s', (0.4,)),
        ('loaded (0.4/1/4 s)', (0.4,) * 6 + (1.0,) * 3 + (4.0,)),
    ):
        for name, change in variants:
            r = circle_response(
                lab1,
                ControllerSettings(**{**scenario, **change}),
                intervals=intervals,
                seed=1,
                bias=(0.0, 3e-5, -3e-5),
            )
            row = {
                'circle_rms_mm': r.circle_rms() * 1e3,
                'circle_rms_yz_mm': r.circle_rms(slice(1, 3)) * 1e3,
                'step_error_mm': r.step_error() * 1e3,
            }
            res[f'{timing}: {name}'] = row
            print(
                f'{timing:20s} {name:32s} circle RMS {row["circle_rms_mm"]:.3f} mm (y z '
                f'{row["circle_rms_yz_mm"]:.3f}), '
                f'step {row["step_error_mm"]:.3f} mm',
                flush=True,
            )
    return res


def registration(seeds=(1, 2, 3), n_fields: int = 12, fixtures=(False, True)) -> dict:
    """
    Measure the tracker's tip error against the truth, raw and registered.

    The tracker's tip error against the truth, raw and registered against the clamp
    (prb_estimator.core.control.registration), over fields up to ~10 mT: the lab draws rendered by
    the truth's cameras and tracked with the calibrated ones, as sim_rig_node and
    stereo_tracker_node do (no ROS; the same core objects).
    """
    from prb_estimator.core.coils.model import load_coil_config
    from prb_estimator.core.control.registration import clamp_offset
    from prb_estimator.ros.nodes.stereo_tracker_node import tracker_config
    from prb_estimator.core.parameters import load
    from prb_estimator.core.parameters.files import config_path
    from prb_estimator.core.parameters.sim_rig_node import SCHEMA as SIM
    from prb_estimator.core.parameters.stereo_tracker_node import SCHEMA as TRK
    from prb_estimator.core.sim.realism import LAB_VALUES, LabProfile, Nominal, draw_truth
    from prb_estimator.core.sim.rig import RigConfig, SimRig
    from prb_estimator.core.vision.camera import load_stereo_cameras, pose7_rotation
    from prb_estimator.core.vision.renderer import Effects, Renderer
    from prb_estimator.core.vision.tracker import StereoTracker
    sv, tv = load(SIM, [], {}).values, load(TRK, [config_path('stereo_tracker.yaml')], {}).values
    coil_cfg = load_coil_config(config_path('coils.yaml'))
    profile = LabProfile.from_values({n: sv[f'lab.{n}'] for n, *_ in LAB_VALUES})
    nominal = Nominal(sv['youngs_modulus'], sv['dipole_moment'], sv['magnet_mass'])
    cams = load_stereo_cameras(config_path('stereo_tracker.yaml'))
    poses = [(pose7_rotation(np.asarray(tv[f'{c}_pose'])), np.asarray(tv[f'{c}_pose'])[:3])
             for c in ('camera_top', 'camera_side')]
    base = np.array([-0.08, 0.0, 0.0])
    res = {}
    print(
        f'{"lab draw":22s} {"frames":>6s} {"raw yz":>8s} {"reg. yz":>8s} {"max":>7s} '
        f'{"raw 3D":>8s} {"reg. 3D":>8s} (mm, RMS)'
    )
    for seed in seeds:
        for fx in fixtures:
            arcs = (0.03, 0.06) if fx else ()
            lab = draw_truth(profile, seed, nominal, len(coil_cfg.names), len(arcs))
            coils = lab.coil_model(coil_cfg)
            rig = SimRig(
                RigConfig(
                    youngs_modulus=lab.youngs_modulus,
                    contact_arc_lengths=arcs,
                    fixture_offsets=((0.0, 0.0, 0.0),) * len(arcs),
                    dipole_moment=lab.dipole_moment,
                    magnet_mass=lab.magnet_mass,
                    base_position=tuple(base),
                    steps=8,
                    magnet_length=lab.magnet_length,
                    dipole_direction=tuple(lab.dipole_direction),
                    linear_density=lab.linear_density,
                    fixture_compliance=lab.fixture_compliance,
                ),
                coils,
            )
            renderer = Renderer(lab.render_cameras(cams))
            tracker = StereoTracker(
                *[c.with_pose(*p) for c, p in zip(lab.calibrated_cameras(cams), poses)],
                tracker_config(tv),
            )
            rng = np.random.default_rng(0)
            raw, reg = [], []
            for k in range(n_fields):
                Bw = np.zeros(3) if k == 0 else rng.normal(0, 0.007, 3) + [0, 0, 0.004]
                tip_w = (
                    rig.truth.tip_position if rig.truth is not None else np.array([0.08, 0, -0.01])
                ) + base
                amps = np.linalg.lstsq(coils.field_matrix(tip_w[None])[0], Bw, rcond=None)[0]
                truth = rig.step(amps)
                images = renderer.render(
                    truth.shape,
                    Effects(noise_sigma=sv['image_noise'], blur_sigma=sv['image_blur'], seed=k),
                )
                r = tracker.process(*images)
                if not r.ok:
                    continue
                e = r.tip_position - truth.tip_position
                raw.append(e)
                reg.append(e - clamp_offset(r.points))
            raw, reg = np.array(raw), np.array(reg)

            def rms(a):
                return float(np.sqrt(np.mean(np.sum(a ** 2, axis=1))) * 1e3)

            name = f'seed {seed} {"fixtures" if fx else "free"}'
            row = {
                'frames': len(raw),
                'raw_yz_rms_mm': rms(raw[:, 1:]),
                'registered_yz_rms_mm': rms(reg[:, 1:]),
                'registered_yz_max_mm': float(np.max(np.linalg.norm(reg[:, 1:], axis=1)) * 1e3),
                'raw_rms_mm': rms(raw),
                'registered_rms_mm': rms(reg),
            }
            res[name] = row
            print(
                f'{name:22s} {row["frames"]:6d} {row["raw_yz_rms_mm"]:8.3f} '
                f'{row["registered_yz_rms_mm"]:8.3f} '
                f'{row["registered_yz_max_mm"]:7.3f} {row["raw_rms_mm"]:8.3f} '
                f'{row["registered_rms_mm"]:8.3f}',
                flush=True,
            )
    return res


TABLE = [
    ('true_circle_rms_mm', 'circle RMS, true tip (mm)'),
    ('true_circle_rms_yz_mm', 'circle RMS in y, z (mm)'),
    ('true_step_final_error_mm', 'step: final error, true tip (mm)'),
    ('true_step_final_error_yz_mm', 'step: final error in y, z (mm)'),
    ('meas_circle_samples', 'tracker samples on the circle'),
    ('max_field_mT', 'largest |B| commanded (mT)'),
]


def closed_loop(
    out: Path, domain_id: int, seeds=(1,), fixtures=(False,), realisms=('lab',)
) -> dict:
    """
    `prb control --compare none` for every realism × seed × free/fixtures.

    The load average before and after each run (the pipeline runs in real time); a markdown table.
    """
    from prb_estimator.lab.closed_loop import compare
    from prb_estimator.lab.closed_loop_options import ClosedLoopOptions
    res, lines = {}, []
    for realism in realisms:
        for seed in (seeds if realism == 'lab' else seeds[:1]):
            for fx in fixtures:
                name = f'{realism}_seed{seed}_{"fixtures" if fx else "free"}'
                load0 = benchlib.loadavg()
                opts = ClosedLoopOptions(
                    out=out / name,
                    domain_id=domain_id,
                    realism=realism,
                    realism_seed=seed,
                    fixtures=fx,
                    quiet=True,
                )
                try:
                    figs = compare(opts, 'none')
                except ValueError as exc:          # no realism profile in this build
                    print(f'closed loop, {name}: skipped ({exc})')
                    continue
                res[name] = {
                    fb: {k: v for k, v in f.items() if isinstance(v, (int, float, str, bool))}
                    for fb, f in figs.items()
                }
                res[name]['loadavg'] = [load0, benchlib.loadavg()]
                row = ' | '.join(
                    f'{figs[fb].get(k, float("nan")):.3f}' for k, _ in TABLE[:4] for fb in figs
                )
                lines.append(
                    f'| {name} | {row} | {load0[0]:.1f}–{res[name]["loadavg"][1][0]:.1f} |'
                )
                print(lines[-1], flush=True)
    head = (
        '| run | '
        + ' | '.join(f'{label}: {fb}' for _, label in TABLE[:4] for fb in ('predictor', 'none'))
        + ' | load (1 min) |\n|---|'
        + '---:|' * 9
    )
    table = head + '\n' + '\n'.join(lines) + '\n'
    out.mkdir(parents=True, exist_ok=True)
    (out / 'closed_loop_table.md').write_text(table)
    print(table)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--only',
        nargs='+',
        choices=('timings', 'mismatch', 'circle', 'registration', 'closed-loop'),
        default=['timings', 'mismatch'],
    )
    ap.add_argument('--out', default='out/bench_control', help='closed-loop runs (plots, samples)')
    ap.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 80)))
    ap.add_argument('--seeds', type=int, nargs='+', default=[1], help="closed-loop: the lab draws")
    ap.add_argument(
        '--fixtures',
        choices=('free', 'fixtures', 'both'),
        default='free',
        help='closed-loop variants',
    )
    ap.add_argument(
        '--realism', choices=('lab', 'ideal', 'both'), default='lab', help='closed-loop profiles'
    )
    benchlib.add_json_argument(ap, 'bench_control')
    a = ap.parse_args(argv)
    run = benchlib.Run('bench_control', argv if argv is not None else sys.argv[1:])
    results = {}
    if 'timings' in a.only:
        results['timings'] = timings()
    if 'mismatch' in a.only:
        results['mismatch'] = mismatch(benchlib.RESULTS / 'bench_control_mismatch.png')
    if 'circle' in a.only:
        results['circle'] = circle()
    if 'registration' in a.only:
        results['registration'] = registration(a.seeds)
    if 'closed-loop' in a.only:
        results['closed_loop'] = closed_loop(
            Path(a.out), a.domain_id, a.seeds,
            {'free': (False,), 'fixtures': (True,), 'both': (False, True)}[a.fixtures],
            {'lab': ('lab',), 'ideal': ('ideal',), 'both': ('ideal', 'lab')}[a.realism])
    run.write(results, a.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
