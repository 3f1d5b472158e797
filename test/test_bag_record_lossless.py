"""
`prb bag record` as its own process keeps every message of 18 topics at 100 Hz.

A publisher process (test/rate_publisher.py) sends a known number of messages per topic, reliable
and depth 10 as the package's nodes publish, once the recorder is subscribed to every topic, and
counts them as it publishes; the bag must hold every one, in order, on a quiet machine and with a
CPU-bound process on one core. The test waits for the publisher to end (all acknowledged), not
for a time.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bringup import Bringup

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
TOPICS, RATE, SECONDS = 18, 100.0, 15.0


def _hog():
    """Start a CPU-bound process pinned to core 0."""
    return subprocess.Popen([sys.executable, '-c', 'import os\nos.sched_setaffinity(0, {0})\n'
                             'while True: pass'])


@pytest.mark.parametrize('loaded', [False, True], ids=['quiet', 'cpu_hog'])
def test_recorder_process_keeps_every_message(tmp_path, loaded):
    domain = (int(os.environ['ROS_DOMAIN_ID']) + 4 + loaded) % 102
    hog = _hog() if loaded else None
    try:
        with Bringup(domain, tmp_path / 'logs') as b:
            rec = b.start_tool('prb_bag_recorder', 'prb_estimator.cli.main',
                               ['bag', 'record', '--out', tmp_path / 'bag', '--topics',
                                '/rate_test/t{i}'])
            counts = tmp_path / 'counts.json'
            pub = subprocess.run(
                [sys.executable, str(ROOT / 'test' / 'rate_publisher.py'), '--topics',
                 str(TOPICS), '--rate', str(RATE), '--duration', str(SECONDS), '--counts',
                 str(counts)], env=b.env, capture_output=True, text=True, timeout=600)
            assert pub.returncode == 0, pub.stderr[-2000:]
            codes = b.stop()
            assert codes['prb_bag_recorder'] == 0 and rec.returncode == 0, \
                b.log_text('prb_bag_recorder')[-2000:]
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    sent = json.loads(counts.read_text())
    assert sent['acked']
    assert sum(sent['counts'].values()) == TOPICS * int(RATE * SECONDS)
    seqs = {}
    with BagReader(tmp_path / 'bag') as r:
        assert {t: r.topics[t].count for t in sent['counts']} == sent['counts']
        for topic, msg, _ in r.messages(list(sent['counts'])):
            seq = int(msg.data[0]) if hasattr(msg, 'data') else int(msg.header.frame_id)
            seqs.setdefault(topic, []).append(seq)
    # every message once, in the order sent
    for topic, got in seqs.items():
        assert got == list(range(sent['counts'][topic])), topic
