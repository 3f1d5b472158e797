"""
Check that a bag recorded from a live graph replays to the live estimates.

A bag recorded by the project from a live graph (estimator_node in its own process),
replayed offline, reproduces the live estimates; the bag carries what ros2 bag needs.
"""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, WrenchStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from expected import EXPECTED
from graph import (diag_value, publish_until, spin_for, spin_until, wait_for_kernels_warm,
                   wait_for_subscribers)
from msg_adapters import geometry as geo, magnetic as mag, time as tm
from prb_estimator.core.bagfile.errors import TruncatedBagError
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.record import BagRecorder
from prb_estimator.ros.bag.replay import load_values, replay
from prb_estimator.ros.bag.report import report
from prb_estimator.ros.bringup import Bringup
from prb_estimator.cli import api
from prb_estimator.ros.bag.writer import typestore

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
NS = 'bag_test'


def node_params():
    # the stamps are fixed values far behind the node's clock: no stamp window
    return {**api.scenario_node_values(SCENARIO), 'diagnostics_period': 0.5, 'max_stamp_age': 0.0}


@pytest.fixture(scope='module')
def recorded(ros_domain_id, tmp_path_factory):
    """Record a live session: constraints, two gradients, 12 fields, and the node's estimates."""
    import rclpy
    from rclpy.context import Context
    tmp = tmp_path_factory.mktemp('bag_live')
    bag = tmp / 'live'
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('bag_test_client', context=ctx)
    try:
        with Bringup(ros_domain_id, tmp / 'logs') as b:
            b.start(
                'estimator_node',
                'prb_estimator.ros.nodes.estimator_node',
                namespace=NS,
                params=node_params(),
            )
            live, diag = [], []
            node.create_subscription(WrenchStamped, f'/{NS}/prb/contact_2/wrench', live.append, 50)
            node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 50)

            def accepted_gradients() -> int:
                return int(
                    diag_value(
                        [
                            s
                            for a in diag
                            for s in a.status
                            if NS in s.name and 'estimator' in s.name
                        ],
                        'accepted.field_gradient',
                        0,
                    )
                )
            pub_field = node.create_publisher(MagneticField, f'/{NS}/field', 10)
            pub_grad = node.create_publisher(Float64MultiArray, f'/{NS}/field_gradient', 10)
            pub_con = node.create_publisher(PoseArray, f'/{NS}/constraints', LATCHED)
            P = np.array([c['position'] for c in SCENARIO['contacts']])
            pub_con.publish(
                geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0), 'prb_base')
            )
            rec = BagRecorder(node, bag, namespace=NS)
            want = [
                'field',
                'field_gradient',
                'constraints',
                'prb/contact_1/wrench',
                'prb/contact_2/wrench',
                'prb/shape',
                'prb/tip_pose',
                'prb/tip_wrench',
            ]
            assert spin_until(node, lambda: rec.recording(want), 20), (
                rec.topics,
                b.log_text(f'{NS}/estimator_node'),
            )
            assert wait_for_subscribers(node, pub_field) and wait_for_subscribers(node, pub_grad)
            # a field refused while the kernels warm up would be in the bag twice
            wait_for_kernels_warm(node, NS)
            G0 = np.reshape(SCENARIO['field_gradient'], (3, 3))
            stamps = []
            for k in range(12):
                # the gradient changes between fields: wait until the node took it
                if k in (0, 6):
                    n0, g = accepted_gradients(), mag.np_to_gradient(G0 * (1.0 if k == 0 else 1.5))
                    assert publish_until(
                        node, lambda: pub_grad.publish(g), lambda: accepted_gradients() > n0
                    )
                B = np.asarray(SCENARIO['field']) * (1.0 + 0.05 * k) + [
                    0.0,
                    0.0,
                    0.0005 * np.sin(k),
                ]
                s = 1_700_000_000_000_000_000 + k * 10_000_000
                stamps.append(s)
                # best effort: again if it was missed
                f = mag.np_to_field(B, tm.ns_to_stamp(s), 'world')
                assert publish_until(
                    node,
                    lambda: pub_field.publish(f),
                    lambda: any(tm.stamp_to_ns(w.header.stamp) == s for w in live),
                    30,
                    3.0,
                ), b.log_text(f'{NS}/estimator_node')
            # the recorder has every estimate the client has
            assert spin_until(
                node, lambda: rec.counts.get(f'/{NS}/prb/contact_2/wrench', 0) >= len(live), 10
            )
            rec.close()
            counts = rec.counts
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return bag, stamps, counts, tmp


def _forces(bag, topic):
    with BagReader(bag) as r:
        return {tm.stamp_to_ns(m.header.stamp): (geo.wrench_to_np(m)[0], m.header.frame_id)
                for _, m, _ in r.messages([topic])}


def test_replay_reproduces_live_estimates(recorded):
    bag, stamps, counts, tmp = recorded
    # a field sent again if the first one was missed
    assert counts[f'/{NS}/field'] >= len(stamps)
    assert counts[f'/{NS}/constraints'] == 1 and counts[f'/{NS}/field_gradient'] >= 2
    out = tmp / 'replayed'
    stats = replay(bag, out, load_values(None, node_params()))
    assert stats.fields == stats.estimates == counts[f'/{NS}/field'] and stats.not_converged == 0
    assert stats.frames_per_s > 0
    for i in (1, 2):
        live = _forces(out, f'/{NS}/live/prb/contact_{i}/wrench')
        again = _forces(out, f'/{NS}/prb/contact_{i}/wrench')
        assert sorted(live) == sorted(again) == stamps                       # same stamps
        for s in stamps:
            # identical: one session, same inputs
            np.testing.assert_array_equal(again[s][0], live[s][0])
            assert again[s][1] == live[s][1] == 'prb_base'
    # the two gradients give different estimates (the replay followed the gradient change)
    f = _forces(out, f'/{NS}/prb/contact_1/wrench')
    assert np.linalg.norm(f[stamps[6]][0] - f[stamps[5]][0]) > 1e-4
    # log order gives the same result here (the fields arrived in stamp order)
    stats2 = replay(
        bag, tmp / 'replayed_log', load_values(None, node_params()), order='log', live_prefix=None
    )
    assert stats2.estimates == counts[f'/{NS}/field']
    g = _forces(tmp / 'replayed_log', f'/{NS}/prb/contact_1/wrench')
    for s in stamps:
        np.testing.assert_allclose(g[s][0], f[s][0], rtol=0, atol=1e-12)
    with BagReader(tmp / 'replayed_log') as r:
        assert not any('/live/' in t for t in r.topics)


def test_recorded_bag_is_a_jazzy_rosbag2(recorded):
    """
    What ros2 bag info / play read.

    Metadata.yaml v9, mcap with the message definitions and type hashes, and the publishers' QoS
    (transient local for the latched constraints).
    """
    bag, _, _, _ = recorded
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['live.mcap'] and (bag / 'live.mcap').exists()
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    ts = typestore()
    for name, t in topics.items():
        md = t['topic_metadata']
        assert md['serialization_format'] == 'cdr'
        assert md['type_description_hash'] == ts.hash_rihs01(md['type'])
        assert md['offered_qos_profiles'], name
    con = topics[f'/{NS}/constraints']['topic_metadata']['offered_qos_profiles']
    assert con[0]['durability'] == 'transient_local' and con[0]['reliability'] == 'reliable'
    with BagReader(bag) as r:
        assert not r.truncated and not r.problems
        info = r.topics[f'/{NS}/field']
        assert info.type == 'sensor_msgs/msg/MagneticField' and info.msgdef_format == 'ros2msg'
        assert (
            'geometry_msgs/Vector3 magnetic_field' in info.msgdef
            and 'MSG: std_msgs/Header' in info.msgdef
        )


def test_report_of_a_live_bag_is_partial_and_measures_latency(recorded):
    bag, stamps, _, tmp = recorded
    rep = report(bag, tmp / 'rep', plots=False)
    assert rep.n_samples == len(stamps) and rep.partial
    assert any('fixture_1/wrench' in m for m in rep.missing)
    assert rep.latency_ms is not None and rep.latency_ms.n == len(stamps)
    assert (
        0.0 < rep.latency_median_ms < EXPECTED['bag_latency_median'].bound
    ), rep.latency_median_ms
    assert (tmp / 'rep' / 'report.csv').read_text().count('\n') == len(stamps) + 1


def test_cli_record_stops_cleanly_on_sigint_and_a_killed_one_is_salvaged(
    ros_domain_id, rclpy_node, tmp_path
):
    """
    `prb bag record` in its own process.

    Records what the graph publishes, and Ctrl-C (SIGINT) finishes the bag (metadata.yaml and the
    MCAP summary are written). A second recorder killed with SIGKILL leaves no metadata: its
    flushed chunks are still read (allow_truncated).
    """
    import os
    import signal
    import subprocess
    import sys
    from prb_estimator.ros.bringup import ros_env
    procs = {}
    for name in ('cli', 'killed'):
        procs[name] = subprocess.Popen(
            [
                sys.executable,
                '-m',
                'prb_estimator.cli.main',
                'bag',
                'record',
                '--out',
                str(tmp_path / name),
                '--namespace',
                'cli_ns',
                '--topics',
                'field',
                'fixture_{i}/wrench',
            ],
            env=ros_env(ros_domain_id),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        pub_f = rclpy_node.create_publisher(MagneticField, '/cli_ns/field', 10)
        pub_w = rclpy_node.create_publisher(WrenchStamped, '/cli_ns/fixture_3/wrench', 10)
        assert wait_for_subscribers(rclpy_node, pub_f, 2, timeout=20) and wait_for_subscribers(
            rclpy_node, pub_w, 2
        )
        spin_for(rclpy_node, 0.3)
        for k in range(20):
            pub_f.publish(mag.np_to_field([0.0, 0.01, k * 1e-4], tm.ns_to_stamp(k + 1), 'world'))
            pub_w.publish(
                geo.wrench_stamped(
                    [0.0, k * 1e-3, 0.0], np.zeros(3), tm.ns_to_stamp(k + 1), 'fixture_3'
                )
            )
            spin_for(rclpy_node, 0.01)
        spin_for(rclpy_node, 1.5)                  # > the recorder's flush period
        os.killpg(procs['killed'].pid, signal.SIGKILL)
        os.killpg(procs['cli'].pid, signal.SIGINT)
        out, _ = procs['cli'].communicate(timeout=15)
        procs['killed'].wait(timeout=5)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    assert procs['cli'].returncode == 0, out.decode()
    bag = tmp_path / 'cli'
    assert (bag / 'metadata.yaml').exists()
    with BagReader(bag) as r:
        assert not r.truncated
        assert (
            r.topics['/cli_ns/field'].count == 20
            and r.topics['/cli_ns/fixture_3/wrench'].count == 20
        )
        ys = [geo.wrench_to_np(m)[0][1] for _, m, _ in r.messages(['/cli_ns/fixture_3/wrench'])]
    np.testing.assert_allclose(ys, np.arange(20) * 1e-3)
    killed = tmp_path / 'killed'
    assert not (killed / 'metadata.yaml').exists()
    with pytest.raises(TruncatedBagError):
        BagReader(killed)
    with BagReader(killed, allow_truncated=True) as r:
        assert r.truncated
        ys = [geo.wrench_to_np(m)[0][1] for _, m, _ in r.messages(['/cli_ns/fixture_3/wrench'])]
    np.testing.assert_allclose(ys, np.arange(20) * 1e-3)
