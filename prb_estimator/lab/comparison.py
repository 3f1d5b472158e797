"""
The demo's lab comparison: positions-only against fused with calibration, on one experiment.

A calibration run comes first; then, side by side on the same experiment, positions-only
without calibration (the graph's estimator_node, its default mode) and fused with calibration
(a second estimator_node in namespace `fused` reading the same inputs), the sensors, and the
paper's Sec. 4.3 figures.

Calibration: the calibration sweep (prb_estimator.core.sim.experiment.calibration_sequence) is
recorded into `calibration_bag` with a `calibration/frame` mark per settled step; the
calibration `prb calibrate` runs (prb_estimator.ros.bag.calibrate) turns it into
`calibrated.yaml` (stiffness scale, |μ|, tilt, magnet mass, tracked-shape offset), which the
fused estimator loads over the nominal configuration. Nothing of the simulated truth is read:
the calibration sees what the lab measures (field and gradient from the coil node,
constraints, tracked shapes, force sensors).
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from prb_estimator.core.bagfile.errors import BagError

from prb_estimator.core.model import catheter
from prb_estimator.lab import graph as lab_graph

FUSED_NS = 'fused'
# Sec. 4.3: reaction-force mean errors and shape error (Eq. 29 per point)
PAPER = {'force_mN': {'F1y': 140.0, 'F1z': 27.0, 'F2y': 45.0, 'F2z': 32.0},
         'force_mN_mean': 61.0, 'shape_mm': 1.2}
INPUTS = ('field', 'field_gradient', 'constraints', 'tracker/shape')
# what the calibration reads, and every node's parameters
CALIBRATION_TOPICS = ['field', 'field_gradient', 'constraints', 'tracker/shape',
                      'fixture_{i}/wrench', 'calibration/frame', 'coil_state', '/**/parameters']
# s of fields before each mark that the positions-only replay estimates (the report samples the
# newest estimate before the mark)
MARK_WINDOW = 0.3
# what a lab knows of its catheter beyond the paper's model (nominal: the datasheet's magnet
# length, the tube weighed), for the calibration and the fused estimator; never the drawn truth
LAB_MODEL = {'magnet_length': catheter.MAGNET_LENGTH,
             'tube_linear_density': catheter.TUBE_LINEAR_DENSITY}


def recorded_topics() -> list:
    """Return the fused estimator's outputs (absolute names in `fused`) for the recorder."""
    from prb_estimator.core.bagfile.topics import (FLOAT64_ARRAY, PATH, POSE_STAMPED,
                                                   WRENCH_STAMPED, TopicSpec)
    ns = '/' + FUSED_NS
    return [TopicSpec(f'{ns}/prb/contact_{{i}}/wrench', WRENCH_STAMPED),
            TopicSpec(f'{ns}/prb/estimate_inputs', FLOAT64_ARRAY),
            TopicSpec(f'{ns}/prb/contact_{{i}}/force_covariance', FLOAT64_ARRAY),
            TopicSpec(f'{ns}/prb/tip_wrench', WRENCH_STAMPED),
            TopicSpec(f'{ns}/prb/tip_pose', POSE_STAMPED),
            TopicSpec(f'{ns}/prb/shape', PATH)]


def fused_estimator_spec(prb_set: str, contacts, calibrated: dict) -> lab_graph.NodeSpec:
    """
    Return estimator_node in namespace `fused`, mode fused, with the calibration.

    Its parameters are the nominal configuration with the calibrated values over it; its
    inputs are remapped to the lab's (root) topics.
    """
    params = {'base_pose': list(lab_graph.BASE_POSE), 'prb_set': prb_set,
              'contact_arc_lengths': [float(s) for s in contacts], 'mode': 'fused',
              **LAB_MODEL, **calibrated}
    spec = lab_graph.NodeSpec('estimator_node', namespace=FUSED_NS, params=params,
                              remaps={t: '/' + t for t in INPUTS})
    spec.values()                                   # checked by the one loader, as the node will
    return spec


def calibrate_bag(bag: Path, out: Path, prb_set: str, contacts, quiet: bool) -> dict:
    """
    Calibrate from the calibration bag over the graph's nominal estimator parameters.

    Writes out/calibrated.yaml and out/calibration.json as `prb calibrate` does and returns the
    calibrated estimator parameters (the file's content).
    """
    from prb_estimator.ros.bag.calibrate import CalibrationSettings
    from prb_estimator.ros.bag.calibrate import calibrate_bag as calibrate_from_bag
    overrides = (f'prb_set:={prb_set}', f'base_pose:={list(lab_graph.BASE_POSE)}',
                 f'contact_arc_lengths:={[float(s) for s in contacts]}') + \
        tuple(f'{k}:={v}' for k, v in LAB_MODEL.items())
    settings = CalibrationSettings(overrides=overrides, frame_topic='calibration/frame')
    run = calibrate_from_bag(bag, out / 'calibrated.yaml', settings,
                             report=out / 'calibration.json', log=print,
                             progress=None if quiet else lambda line: print(line, flush=True))
    return run.node


def calibration_phase(c, b, out: Path, opts, run_steps, steps, contacts, recorders: list,
                      phases: dict) -> dict:
    """
    Run the calibration sweep, calibrate, start the fused estimator; return the calibration.

    The sweep runs on the conductor `c`, recorded by a `prb bag record` process of its own into
    out/calibration_bag (its key added to `recorders`); the calibration runs while the coils
    hold zero field; then the fused estimator starts with the result and this waits for its
    first estimate. `phases` gets the seconds of the sweep and of the fit.
    """
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    from prb_estimator.lab.demo import ESTIMATOR_NICE, start_recorder
    n = c.node
    pub = n.create_publisher(Header, 'calibration/frame',
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    key = 'calibration_recorder'
    recorders.append(key)
    t = time.monotonic()
    start_recorder(b, key, out / 'calibration_bag', CALIBRATION_TOPICS)
    c.wait_recording(key, ['/field', '/tracker/shape', '/fixture_1/wrench', '/constraints',
                           '/calibration/frame'], 60, b.dead)
    run_steps(c, steps, opts, lambda i: pub.publish(Header(stamp=n.get_clock().now().to_msg(),
                                                           frame_id=f'cal_{i}')))
    # every mark has reached the recorder before it stops (it takes the rest within its drain);
    # waited for in short calls, which hold the interpreter while they wait (the command stream
    # of the conductor's spin thread goes on between them)
    deadline = time.monotonic() + 10
    while not pub.wait_for_all_acked(Duration(nanoseconds=5_000_000)) and \
            time.monotonic() < deadline:
        time.sleep(0.005)
    c.command(np.zeros(3), np.zeros(3))
    b.stop(keys=[key])
    phases['calibration sweep'] = time.monotonic() - t
    t = time.monotonic()
    result, error = {}, []

    def work():
        try:
            result.update(
                calibrate_bag(out / 'calibration_bag', out, opts.prb_set, contacts, opts.quiet)
            )
        except Exception as exc:   # noqa: BLE001 - reported below, in the main thread
            error.append(exc)
    th = threading.Thread(target=work, daemon=True)
    th.start()
    while th.is_alive():     # keep the coil watchdog fed (zero field) while calibrating
        c.command(np.zeros(3), np.zeros(3))
        th.join(0.1)
    phases['calibration fit'] = time.monotonic() - t
    if error:       # e.g. no step settled: the fused estimator runs uncalibrated
        print(f'warning: calibration failed ({error[0]}); the fused estimator uses the '
              'nominal model', flush=True)
        (out / 'calibration_failed.txt').write_text(f'{error[0]}\n')
    b.start_node(fused_estimator_spec(opts.prb_set, contacts, result), nice=ESTIMATOR_NICE)
    c.wait_for_estimates(FUSED_NS)
    # up: it has published an estimate (its compiled kernels are warm)
    deadline = time.monotonic() + 120
    while not all(t in c.newest_stamp_ns for t in c.estimates):
        if time.monotonic() > deadline or b.dead():
            raise RuntimeError('the fused estimator did not come up:\n'
                               + b.log_text(f'{FUSED_NS}/estimator_node')[-2000:])
        c.command(np.zeros(3), np.zeros(3))
        time.sleep(0.1)
    return result


def replay_positions_only(bag: Path, out_bag: Path, graph: list) -> Path:
    """
    Replay positions-only from `bag` into `out_bag` with the graph's nominal estimator_node.

    The estimator_node of `graph` (the lab graph with its estimator: the shipped config and the
    lab's overrides, uncalibrated) estimates offline the fields just before each experiment
    step's mark (what the report samples), as it would have live; returns `out_bag`.
    """
    from prb_estimator.ros.bag.replay import replay
    spec = next(s for s in graph if s.executable == 'estimator_node')
    stats = replay(bag, out_bag, spec.values(), params_label='the lab graph\'s estimator_node '
                   '(nominal, uncalibrated)', namespace='', live_prefix=None,
                   near_marks=('experiment/frame', MARK_WINDOW),
                   keep_topics=lambda t: not t.startswith(f'/{FUSED_NS}/'))
    if not stats.estimates:
        raise BagError(f'{bag}: positions-only replay made no estimate')
    return out_bag


def _force_mean(summary: dict, ref: str) -> float:
    vals = [v[f'est_vs_{ref}_mN']['mae'] for k, v in summary['forces'].items()
            if k[-1] in 'yz' and v.get(f'est_vs_{ref}_mN')]
    return float(np.mean(vals)) if vals else float('nan')


def _shape(summary: dict, ref: str) -> float:
    s = summary.get('shape_error_mm', {}).get(ref)
    return float('nan') if not s or not s.get('per_point_mean') else s['per_point_mean']['mae']


def compare(bag: Path, out: Path, calibrated: dict | None, positions_only: dict) -> dict:
    """
    Report the live fused estimator of `bag` against positions-only, the sensors and the paper.

    `positions_only`: the summary of the positions-only report (replayed from the bag). The
    fused report (out/fused), the coverage of its covariance, the side-by-side table (printed
    and in comparison.txt), comparison.png and comparison.json.
    """
    from prb_estimator.ros.bag.extract import bag_index
    from prb_estimator.ros.bag.report import report
    from prb_estimator.ros.bag.uncertainty import force_coverage
    index = bag_index(bag)
    pos = positions_only
    fus = report(bag, out / 'fused', index=index, namespace='/' + FUSED_NS).summary()
    cov = force_coverage(bag, '/' + FUSED_NS, index=index)
    sensors = [v['sensor_vs_truth_mN']['mae'] for k, v in pos['forces'].items()
               if k[-1] in 'yz' and v.get('sensor_vs_truth_mN')]
    fused_name = 'fused, calibrated' if calibrated else 'fused, uncalibrated (calibration failed)'
    rows = {
        'positions-only, uncalibrated': dict(
            force_truth=_force_mean(pos, 'truth'),
            force_sensor=_force_mean(pos, 'sensor'),
            shape_truth=_shape(pos, 'truth'),
        ),
        fused_name: dict(
            force_truth=_force_mean(fus, 'truth'),
            force_sensor=_force_mean(fus, 'sensor'),
            shape_truth=_shape(fus, 'truth'),
            inside_2sigma=cov.inside_2sigma,
            mean_sigma=cov.mean_sigma_mN,
        ),
        'force sensors': dict(force_truth=float(np.mean(sensors)) if sensors else float('nan')),
        'paper Sec. 4.3 (experiment)': dict(
            force_sensor=PAPER['force_mN_mean'], shape_tracker=PAPER['shape_mm']
        ),
    }
    for name, s in (('positions-only, uncalibrated', pos), (fused_name, fus)):
        rows[name]['shape_tracker'] = _shape(s, 'tracker')
        rows[name]['per_axis_vs_truth'] = {
            k: v['est_vs_truth_mN']['mae']
            for k, v in s['forces'].items()
            if k[-1] in 'yz' and v.get('est_vs_truth_mN')
        }

    def f(v):
        return '   —  ' if v is None or not np.isfinite(v) else f'{v:6.2f}'
    lines = [
        'Lab comparison on the same run (mean per-axis y/z force error, mN; shape error per '
        'point, Eq. 29, mm)',
        f'{"":<30} {"F vs truth":>10} {"F vs sensor":>11} {"shape vs truth":>14} '
        f'{"shape vs tracker":>16} {"in 2σ":>6} {"mean σ":>7}',
    ]
    for name, r in rows.items():
        ins = r.get('inside_2sigma')
        lines.append(f'{name:<30} {f(r.get("force_truth")):>10} {f(r.get("force_sensor")):>11} '
                     f'{f(r.get("shape_truth")):>14} {f(r.get("shape_tracker")):>16} '
                     f'{"" if ins is None else f"{100 * ins:.0f} %":>6}'
                     f'{"" if r.get("mean_sigma") is None else f(r["mean_sigma"]):>8}')
    lines.append(
        'the paper compares its estimate with its sensors and its tracked shape (no truth there); '
        f'its per-axis force errors: {PAPER["force_mN"]}'
    )
    if calibrated:
        lines.append('calibrated: ' + ', '.join(f'{k} = {v}' for k, v in calibrated.items()))
    text = '\n'.join(lines)
    (out / 'comparison.txt').write_text(text + '\n')
    result = dict(
        rows=rows, coverage_n=cov.n, calibrated=calibrated, positions_only=pos, fused=fus
    )
    (out / 'comparison.json').write_text(json.dumps(result, indent=2, default=float))
    _plot(out / 'comparison.png', rows, cov)
    result['table'] = text
    return result


def _plot(path: Path, rows: dict, cov) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    names = list(rows)
    colors = ['tab:gray', 'tab:green', 'tab:orange', 'tab:red']
    forces = [rows[n].get('force_truth', rows[n].get('force_sensor')) for n in names]
    ax[0].bar(
        range(len(names)),
        [v if v is not None and np.isfinite(v) else 0 for v in forces],
        color=colors,
    )
    ax[0].set_yscale('log')
    ax[0].set_ylabel('mean per-axis contact-force error, mN')
    ax[0].set_title('force error (vs truth; paper: vs its sensors)', fontsize=9)
    shapes = [rows[n].get('shape_truth', rows[n].get('shape_tracker')) for n in names]
    ax[1].bar(
        range(len(names)),
        [v if v is not None and np.isfinite(v) else 0 for v in shapes],
        color=colors,
    )
    ax[1].set_yscale('log')
    ax[1].set_ylabel('shape error per point (Eq. 29), mm')
    ax[1].set_title('shape error (vs truth; paper: vs its tracker)', fontsize=9)
    for a in ax[:2]:
        a.set_xticks(
            range(len(names)),
            [n.replace(', ', '\n').replace(' (', '\n(') for n in names],
            fontsize=7,
        )
    if cov.errors is not None:
        e, s = cov.errors.ravel(), cov.sigmas.ravel()
        ok = np.isfinite(e) & np.isfinite(s) & (s > 0)
        z = e[ok] / s[ok]
        ax[2].hist(z, bins=30, range=(-4, 4), color='tab:green', alpha=0.8)
        for v in (-2, 2):
            ax[2].axvline(v, color='k', ls='--')
        ax[2].set_xlabel('force error / its σ (fused, y and z)')
        ax[2].set_title(f'{100 * cov.inside_2sigma:.0f} % inside 2σ (n = {cov.n})', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
