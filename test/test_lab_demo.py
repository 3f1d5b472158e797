"""
A shortened demo closes the whole pipeline.

Sim → coils → sensors, cameras → tracker, estimator, recorder, report; every node published and the
estimates track the truth.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from expected import EXPECTED
from graph import processes_naming

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo') / 'run'
    # step 3: the conductor stalls past the coil watchdog but within max_wait (re-settled, marked);
    # step 6: it stalls beyond max_wait (dropped: not marked, counted in the report). max_wait is
    # long enough for the other steps to settle beside a CPU-bound process at the machine's slow
    # moments (a step waits for an estimate and a tracked shape of its settled state; the first
    # step's outputs came more than 10 s after it settled in one such run)
    return run_demo(
        out, '10', 'ideal', '--max-wait', '20', '--stall', '3:0.7', '--stall', '6:20.5'
    )


def run_demo(out, steps, realism, *extra):
    # the suite's domain + 1: its own graph
    domain = str((int(os.environ['ROS_DOMAIN_ID']) + 1) % 102)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=domain)
    r = subprocess.run(
        [
            sys.executable,
            '-m',
            'prb_estimator.cli.main',
            'demo',
            '--out',
            str(out),
            '--steps',
            steps,
            '--domain-id',
            domain,
            '--realism',
            realism,
            *extra,
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out, r.stdout, json.loads((out / 'summary.json').read_text())


@pytest.fixture(scope='module')
def lab_demo(tmp_path_factory):
    # a step is marked once the bag holds a tracked shape of an image taken after the truth
    # settled: on a loaded machine the tracker delivers that shape seconds after the image's
    # stamp (each pair costs it a multiple of its unloaded time), so a short max_wait drops every
    # step, the calibration has no frame and the coverage no sample. The wait ends at that event;
    # max_wait is only its deadline, sized for the tracker beside a CPU-bound process
    return run_demo(
        tmp_path_factory.mktemp('demo') / 'lab',
        '6',
        'lab',
        '--calibration-steps',
        '4',
        '--max-wait',
        '30',
    )


def _log_tail(out, key, chars=4000):
    """Return the end of a node's log in the demo's logs/ (named after namespace/name)."""
    p = out / 'logs' / f'{key.replace("/", "_")}.log'
    return p.read_text(errors='replace')[-chars:] if p.exists() else f'(no log at {p})'


def test_every_node_published_and_exited_cleanly(demo):
    out, stdout, s = demo
    bad = {k: c for k, c in s['exit_codes'].items() if c != 0}
    assert s['exit_codes'] and not bad, (s['exit_codes'], {k: _log_tail(out, k) for k in bad})
    assert s['samples'] == 9 and not s['partial']                  # step 6 was dropped
    # each stall trips the coil watchdog; a slow machine's conductor can trip it once more itself
    assert s['frames_dropped'] == ['6'] and s['frames_excluded'] == [] and s['coil_lapses'] >= 2
    for k in ('F1y', 'F1z', 'F2y', 'F2z'):
        f = s['forces'][k]
        # estimator, sensors, sim
        assert f['est_vs_sensor_mN']['n'] == 9 and f['est_vs_truth_mN']['n'] == 9
    assert s['shape_error_mm']['tracker']['per_point_mean']['n'] >= 7                  # tracker
    for name in ('forces.png', 'shape_error.png', 'report.csv'):
        assert (out / name).stat().st_size > 0
    assert list((out / 'demo_bag').glob('*.mcap'))
    assert 'Reaction forces' in stdout and '1 dropped by the demo' in stdout


def test_foreign_readers_read_every_message_of_the_demo_bag(demo, tmp_path):
    """Check the bag with foreign readers: the mcap ROS 2 decoder and rosbag-doctor."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from prb_estimator.ros.bag.reader import BagReader
    bag = demo[0] / 'demo_bag'
    decoded = {}
    for path in bag.glob('*.mcap'):
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                assert msg is not None
                decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
    with BagReader(bag) as r:
        assert decoded == {t: i.count for t, i in r.topics.items()}
    assert sum(decoded.values()) > 10000
    doctor = tmp_path / 'doctor.json'
    r = subprocess.run([sys.executable, '-m', 'rosbag_doctor', str(bag), '--json', str(doctor)],
                       capture_output=True, text=True, timeout=300)
    found = json.loads(doctor.read_text())
    errors = [i for i in found['issues'] if i['severity'] == 'error']
    assert r.returncode == 0 and not errors, (errors, r.stdout[-2000:])
    # what it may warn of: gaps in the command stream where the test stalls the conductor (and
    # what follows from them), or a gap in a stream's log times (docs/demo.md)
    assert {i['code'] for i in found['issues']} <= {'large-gap'}, \
        found['issues']


def test_estimates_track_the_truth(demo):
    _, stdout, s = demo
    assert s['realism_label'] == 'model-form error only' and 'model-form error only' in stdout
    assert (demo[0] / 'report.txt').read_text().startswith('realism: model-form error only')
    # the PRB against the reference rod, through the whole pipeline: the contact forces here are
    # tens of mN (bounds: test/expected.py, about 2× the measured figures)
    est, sensor = (
        EXPECTED['demo_force_est_vs_truth_mae'].bound,
        EXPECTED['demo_force_sensor_vs_truth_mae'].bound,
    )
    for k in ('F1y', 'F1z', 'F2y', 'F2z'):
        assert s['forces'][k]['est_vs_truth_mN']['mae'] < est, (k, s['forces'][k])
        assert s['forces'][k]['sensor_vs_truth_mN']['mae'] < sensor, (k, s['forces'][k])
    assert (
        s['shape_error_mm']['truth']['per_point_mean']['mae']
        < EXPECTED['demo_shape_truth_mae'].bound
    )
    assert s['shape_error_mm']['tracker_vs_truth']['per_point_mean']['mae'] < \
        EXPECTED['demo_shape_tracker_vs_truth_mae'].bound


def test_no_stray_processes(demo):
    out, _, _ = demo
    stray = processes_naming(str(out))
    assert not stray, stray


def test_lab_realism_runs_the_pipeline_against_a_truth_it_does_not_know(lab_demo):
    """
    Run the demo's default.

    The truth drawn from seed 1 (E, |mu|, tilt, magnet, coils, fixtures, cameras off the nominal
    model). Positions-only estimates degrade to some mN (bench/bench_lab_gaps.py measures what each
    mismatch costs); the tracker stays near the truth.
    """
    out, stdout, s = lab_demo
    assert (
        s['realism'] == 'lab' and 'lab realism' in s['realism_label'] and 'lab realism' in stdout
    )
    bad = {k: c for k, c in s['exit_codes'].items() if c != 0}
    assert not bad, (s['exit_codes'], {k: _log_tail(out, k) for k in bad})
    # the Hall-probe calibration the coil node used
    assert (out / 'pty' / 'field_map.npz').stat().st_size > 0
    errs = [s['forces'][k]['est_vs_truth_mN']['mae'] for k in ('F1y', 'F1z', 'F2y', 'F2z')]
    assert max(errs) < 32.0, errs                             # measured 15-16 mN on this seed (F1)
    # the estimator does not know the truth
    assert min(errs) > 1.0, errs
    # measured 0.45 mm
    assert s['shape_error_mm']['tracker_vs_truth']['per_point_mean']['mae'] < 1.0


def test_lab_demo_calibrates_then_compares_positions_only_with_fused(lab_demo):
    """
    Check the lab demo: calibration first, then both estimators side by side.

    In `lab` a calibration run comes first (calibration_bag, then calibrated.yaml that the fused
    estimator loads; when no calibration step settles on a loaded machine, a warning and the
    nominal model), then both estimators run on the same experiment: the side-by-side table with
    the sensors and the paper, its plot, and the fused force covariances' coverage.
    """
    out, stdout, s = lab_demo
    assert (out / 'calibration_bag').is_dir()
    rows = s['comparison']['rows']
    fused = [k for k in rows if k.startswith('fused')]
    assert len(fused) == 1 and set(rows) == {
        'positions-only, uncalibrated',
        fused[0],
        'force sensors',
        'paper Sec. 4.3 (experiment)',
    }
    if fused[0] == 'fused, calibrated':
        cal = json.loads((out / 'calibration.json').read_text())
        assert cal['frames'] >= 1 and set(cal['values']) >= {
            'stiffness_scale',
            'dipole_moment',
            'magnet_mass',
        }
        assert (out / 'calibrated.yaml').stat().st_size > 0
    else:
        assert (out / 'calibration_failed.txt').exists() and 'calibration failed' in stdout
    for name in ('positions-only, uncalibrated', fused[0]):
        # both estimated every step
        assert rows[name]['force_truth'] > 0 and rows[name]['shape_truth'] > 0
    assert 0.0 <= rows[fused[0]]['inside_2sigma'] <= 1.0 and s['comparison']['coverage_n'] >= 8
    assert 'Lab comparison on the same run' in stdout and 'paper Sec. 4.3' in stdout
    assert (out / 'comparison.png').stat().st_size > 0 and (
        out / 'comparison.txt'
    ).stat().st_size > 0
