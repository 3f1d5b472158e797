"""
The demo's offline steps: the calibration from its calibration bag, its reports and coverage.

    .venv/bin/python bench/bench_offline.py [--out out/demo] [--runs 3]

On the bags a `prb demo --out DIR` run left (DIR/calibration_bag, DIR/demo_bag), in this one
process as the demo runs them: `prb calibrate` with the demo's settings
(prb_estimator.lab.comparison.calibrate_bag: table1, the lab's base pose, fixtures at 30 and
60 mm, the catheter's magnet length and tube weight, marks on calibration/frame), then the
experiment's report (`report(bag, out, namespace='')`) and the lab comparison's two reports and
force coverage of the fused estimator (namespace /fused). Each run reads the bags afresh (the
kept BagIndex is dropped between runs); wall and CPU time per step, median over the runs (the
first run also pays for the imports), and the calibrated values of the last run.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import benchlib  # noqa: E402


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def calibrate(bag: Path, out: Path):
    from prb_estimator.core.model import catheter
    from prb_estimator.lab import graph as lab_graph
    from prb_estimator.lab.comparison import LAB_MODEL
    from prb_estimator.ros.bag.calibrate import CalibrationSettings, calibrate_bag
    overrides = ('prb_set:=table1', f'base_pose:={list(lab_graph.BASE_POSE)}',
                 f'contact_arc_lengths:={[float(s) for s in catheter.CONTACT_ARC_LENGTHS]}') + \
        tuple(f'{k}:={v}' for k, v in LAB_MODEL.items())
    settings = CalibrationSettings(overrides=overrides, frame_topic='calibration/frame')
    return calibrate_bag(bag, out / 'calibrated.yaml', settings, report=out / 'calibration.json')


def reports(bag: Path, out: Path) -> dict:
    from prb_estimator.ros.bag.report import report
    from prb_estimator.ros.bag.uncertainty import force_coverage
    steps = {}
    _, steps['report_experiment_s'], _ = timed(lambda: report(bag, out, namespace=''))
    _, steps['report_positions_only_s'], _ = timed(
        lambda: report(bag, out / 'positions_only', namespace=''))
    _, steps['report_fused_s'], _ = timed(lambda: report(bag, out / 'fused', namespace='/fused'))
    _, steps['coverage_s'], _ = timed(lambda: force_coverage(bag, '/fused'))
    return steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', default='out/demo', help="a demo's output folder (its bags)")
    ap.add_argument('--runs', type=int, default=3)
    benchlib.add_json_argument(ap, 'bench_offline')
    a = ap.parse_args(argv)
    demo = Path(a.out)
    cal_bag, demo_bag = demo / 'calibration_bag', demo / 'demo_bag'
    for b in (cal_bag, demo_bag):
        if not b.exists():
            sys.exit(f'{b} does not exist: run `prb demo --out {demo}` first')
    run = benchlib.Run('bench_offline', argv if argv is not None else sys.argv[1:])
    from prb_estimator.ros.bag.extract import forget_bag_index
    rows, last = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.runs):
            out = Path(tmp) / f'run{r}'
            out.mkdir()
            forget_bag_index()
            last, cw, cc = timed(lambda: calibrate(cal_bag, out))
            steps, rw, rc = timed(lambda: reports(demo_bag, out))
            rows.append({'calibration_s': cw, 'calibration_cpu_s': cc,
                         'calibration_solve_s': last.result.solve_time,
                         'reports_and_coverage_s': rw, 'reports_and_coverage_cpu_s': rc,
                         **steps})
            print(f'run {r + 1}: calibration {cw:.2f} s (CPU {cc:.2f} s, solve '
                  f'{last.result.solve_time:.2f} s); reports and coverage {rw:.2f} s '
                  f'(CPU {rc:.2f} s): ' + ', '.join(f'{k} {v:.2f}' for k, v in steps.items()),
                  flush=True)
    median = {k: statistics.median(row[k] for row in rows) for k in rows[0]}
    print('median: ' + ', '.join(f'{k} {v:.2f}' for k, v in median.items()))
    run.write({'runs': rows, 'median': median, 'calibrated': last.result.values,
               'chi2_per_dof': last.result.chi2_per_dof, 'iterations': last.result.iterations,
               'bags': {'calibration': str(cal_bag), 'experiment': str(demo_bag)}}, a.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
