"""
`prb demo` interrupted: every process stops, the report covers the steps done, marked partial.

Ctrl-C (SIGINT) exits 130 and SIGTERM 143, with no traceback; the waits are for the demo's own
progress lines, not for times.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graph import processes_naming

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent


def _interrupted_demo(out: Path, sig: int, domain: int, after: str):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    # a step ends at its outputs' arrival; max_wait is only the deadline of a step that never
    # gets them, sized for a tracker beside a CPU-bound process (the default 5 s dropped the first
    # three steps in one such run)
    p = subprocess.Popen([sys.executable, '-u', '-m', 'prb_estimator.cli.main', 'demo', '--out',
                          str(out), '--steps', '40', '--realism', 'ideal', '--max-wait', '20',
                          '--domain-id', str(domain)], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    deadline = time.monotonic() + 600
    for line in p.stdout:                   # the demo's progress: 'step 10/40'
        lines.append(line)
        if after in line:
            p.send_signal(sig)
            break
        assert time.monotonic() < deadline, ''.join(lines[-30:])
    rest, err = p.communicate(timeout=300)
    return p.returncode, ''.join(lines) + rest, err


@pytest.mark.parametrize('sig, code', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_demo_stops_everything_and_reports_the_steps_done(tmp_path, sig, code):
    out = tmp_path / 'run'
    domain = (int(os.environ['ROS_DOMAIN_ID']) + 2 + (sig == signal.SIGTERM)) % 102
    rc, stdout, stderr = _interrupted_demo(out, sig, domain, 'step 10/40')
    assert rc == code, stdout[-3000:] + stderr[-3000:]
    assert 'Traceback' not in stderr and 'Traceback' not in stdout, stderr[-3000:]
    s = json.loads((out / 'summary.json').read_text())
    assert s['partial'] and s['interrupted'] == signal.Signals(sig).name
    assert s['exit_status'] == code and 10 <= s['steps_done'] < 40
    # the report covers the steps marked before the stop
    assert 8 <= s['samples'] <= s['steps_done']
    text = (out / 'report.txt').read_text()
    assert text.startswith('realism: model-form error only\nPARTIAL: interrupted by')
    assert 'PARTIAL' in stdout
    # every node stopped: none exited by force, no process of the run is left
    assert s['exit_codes'] and all(c == 0 for c in s['exit_codes'].values()), s['exit_codes']
    stray = processes_naming(str(out))
    assert not stray, stray
