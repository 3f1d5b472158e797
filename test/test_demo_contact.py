"""
`prb demo --scenario contact`, shortened, closes the pipeline for contacts of unknown location.

sim_rig_node with rings the estimator is not told about, coils, tracker, estimator_node searching
every tracked shape, the recorder, and the report: frames marked, the truth with and without
contacts, the found contacts matched to the truth's, the locations-given comparison beside it.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
STEPS = '12'


@pytest.fixture(scope='module')
def contact_demo(tmp_path_factory, ros_domain_id):
    out = tmp_path_factory.mktemp('demo_contact') / 'run'
    domain = str((ros_domain_id + 1) % 102)       # the suite's domain + 1: its own graph
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=domain)
    r = subprocess.run(
        [sys.executable, '-m', 'prb_estimator.cli.main', 'demo', '--scenario', 'contact',
         '--out', str(out), '--steps', STEPS, '--domain-id', domain, '--realism', 'ideal',
         '--seed', '1'],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out, r.stdout, json.loads((out / 'summary.json').read_text())


def test_every_node_exits_cleanly(contact_demo):
    _, _, summary = contact_demo
    codes = summary['exit_codes']
    assert {'sim_rig_node', 'coil_field_node', 'stereo_tracker_node',
            'estimator_node'} <= set(codes)
    assert not any(k.endswith('k3d40_node') for k in codes)      # no fixtures, no sensors
    assert all(v == 0 for v in codes.values()), codes


def test_frames_marked_with_and_without_contact(contact_demo):
    _, _, summary = contact_demo
    c = summary['contact']
    assert c['marked'] >= int(STEPS) - 2
    assert c['frames'] >= c['marked'] - 1
    assert c['frames_with_contact'] >= 2 and c['frames_free'] >= 2


def test_found_contacts_against_truth(contact_demo):
    # measured over 12-step runs (ideal, seed 1): right count 0.83 (two false alarms in 12
    # frames); 3 contacts matched per run (a mean over so few is not a stable figure), each within
    # 0.15 of its stated arc-length sigma (0.04–0.37 mm off, sigma 2.0–2.8 mm), mean force error
    # 3.6–4.7 mN. A matched contact's arc error beyond 3 stated sigmas would be a wrong sigma
    # (0.3 % of contacts if it is right)
    _, _, summary = contact_demo
    c = summary['contact']
    assert c['right_count_fraction'] >= 0.4
    if c['matched']:
        for e in matched(contact_demo):
            assert abs(e['arc_error']) <= 3.0 * e['arc_sigma'], e
        assert c['force_error_mN'] <= 10.0
        assert 0.0 <= c['arc_inside_2sigma'] <= 1.0


def matched(contact_demo) -> list:
    out, _, _ = contact_demo
    frames = json.loads((out / 'contact_frames.json').read_text())
    return [e for f in frames for e in f['matches']]


def test_locations_given_beside(contact_demo):
    out, stdout, summary = contact_demo
    g = summary['contact']['given']
    assert g['contacts'] == summary['contact']['truth_contacts'] > 0
    assert g['force_error_mN'] is not None and 0.0 <= g['force_inside_2sigma'] <= 1.0
    text = (out / 'report.txt').read_text()
    assert 'locations given' in text and 'right count per frame' in text
    assert 'locations given' in stdout
    assert (out / 'contacts.png').stat().st_size > 0
    frames = json.loads((out / 'contact_frames.json').read_text())
    assert len(frames) == summary['contact']['frames']


def test_rate_table_shows_searched_shapes(contact_demo):
    _, _, summary = contact_demo
    rates = summary['rates']
    assert rates['/prb/found_1/state']['nominal_hz'] == rates['/tracker/shape']['nominal_hz']
    assert rates['/prb/found_1/state']['in_bag'] > 0
    live = summary['contact']['live']
    assert live['searched_hz'] > 0 and live['tracked_hz'] > 0
