"""
Check that `prb bag replay BAG`, with no option, reproduces the live estimates bit for bit.

estimator_node runs in its own process (positions only, and fused with a tracked shape), fed
fields at 100 Hz, gradients, constraints and a tracked shape from the test, its parameters
changed during the run, everything recorded by BagRecorder. The bag then holds every node's
parameter snapshot (`<node>/parameters`, a managed driver's too) and the estimator's record of
each estimate's inputs (`prb/estimate_inputs`); the replay through `prb`'s main estimates the
fields the node estimated, in its order, with its inputs and parameters: the same bytes. An
override changes the estimates and the summary says so. Without processes: the snapshot text
round trip through the one loader, the recorder's topic patterns, and a record whose fields are
stamped far from the bag's clock.
"""
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from msg_adapters import estimate_inputs as record, geometry as geo, magnetic as mag, time as tm
from prb_estimator.cli.main import main as prb
from prb_estimator.core.bagfile.topics import DEFAULT_TOPICS, PARAMETERS, match
from prb_estimator.core.parameters import NODES, SCHEMAS
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.replay import load_values, replay, session_from_values
from prb_estimator.ros.parameters import (load_snapshot, snapshot_digest, snapshot_node,
                                          snapshot_yaml)

from graph import spin_until, wait_for_kernels_warm

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
FIXTURES = np.array([c['position'] for c in SCENARIO['contacts']])
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# the estimator as the rig runs it: the shipped PRB set (table3), the scenario's fixtures, magnet
NODE_PARAMS = {'contact_arc_lengths': [c['arc_length'] for c in SCENARIO['contacts']],
               'dipole_moment': SCENARIO['dipole_moment'], 'magnet_mass': SCENARIO['magnet_mass'],
               'gravity': SCENARIO['gravity'], 'diagnostics_period': 0.5}
G0 = np.reshape(SCENARIO['field_gradient'], (3, 3))
FIELD_RATE = 100.0          # Hz, as coil_field_node publishes


def field_at(k: int) -> np.ndarray:
    """Return the k-th field of a slow sweep (T, world)."""
    return np.asarray(SCENARIO['field']) * (1.0 + 0.2 * np.sin(0.05 * k)) \
        + [0.0, 0.0, 0.001 * np.cos(0.07 * k)]


def tracked_shape(values: dict) -> np.ndarray:
    """Return the positions-only estimate's shape for the first field: a plausible tracked one."""
    s = session_from_values({**values, 'mode': 'constraints'})
    s.on_gradient(G0)
    s.on_constraints(FIXTURES, np.stack([np.eye(3)] * len(FIXTURES)), 'prb_base', 0)
    return s.on_field(field_at(0), 'world', 1).estimate.shape_points


# ---------------------------------------------------------------------------------- live runs
class LiveRun:
    """An estimator_node process fed from this test and recorded by BagRecorder."""

    def __init__(self, domain: int, tmp: Path, ns: str, params: dict, shapes: bool,
                 driver: bool = False):
        import rclpy
        from rclpy.context import Context
        from geometry_msgs.msg import PoseArray
        from nav_msgs.msg import Path as PathMsg
        from sensor_msgs.msg import MagneticField
        from std_msgs.msg import Float64MultiArray
        from prb_estimator.ros.bringup import Bringup
        self.ns, self.tmp, self.bag = ns, tmp, tmp / 'live'
        self.n_contacts = len(params.get('contact_arc_lengths',
                                         NODE_PARAMS['contact_arc_lengths']))
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(f'replay_test_{ns}', context=self.ctx)
        self.bringup = Bringup(domain, tmp / 'logs')
        self.bringup.start('estimator_node', 'prb_estimator.ros.nodes.estimator_node',
                           namespace=ns, params=params)
        if driver:          # a managed driver left unconfigured: its snapshot comes all the same
            self.bringup.start('k3d40_node', 'prb_estimator.ros.nodes.k3d40_node',
                               namespace=f'{ns}/fixture_1',
                               params={'start_active': False, 'port': str(tmp / 'no_tty')})
        n = self.node
        self.pub_field = n.create_publisher(MagneticField, f'/{ns}/field', 10)
        self.pub_grad = n.create_publisher(Float64MultiArray, f'/{ns}/field_gradient', 10)
        self.pub_con = n.create_publisher(PoseArray, f'/{ns}/constraints', LATCHED)
        self.pub_shape = n.create_publisher(PathMsg, f'/{ns}/tracker/shape', 10) if shapes \
            else None
        self.records, self.written_counts = [], {}

    def written(self, topic: str, data: bytes) -> None:
        """Note each record and estimate the recorder put in the bag (as its callback)."""
        if topic.endswith('/prb/estimate_inputs'):
            from rclpy.serialization import deserialize_message
            from std_msgs.msg import Float64MultiArray
            self.records.append(record.from_msg(deserialize_message(data, Float64MultiArray)))
        else:
            self.written_counts[topic] = self.written_counts.get(topic, 0) + 1

    def log(self) -> str:
        return self.bringup.log_text(f'{self.ns}/estimator_node')[-3000:]

    def set_parameter(self, name: str, value) -> None:
        """Ask the node to set one parameter (answered while the test spins)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        cli = self.node.create_client(SetParameters, f'/{self.ns}/estimator_node/set_parameters')
        assert spin_until(self.node, cli.service_is_ready, 20)
        self._pending = getattr(self, '_pending', [])
        self._pending.append(cli.call_async(
            SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])))

    def run(self, n_fields: int, shape=None, changes=None, recorder_topics=(), field=field_at,
            gradient=G0):
        """
        Record `n_fields` fields at FIELD_RATE (and a tracked shape at a fifth of it).

        `field(k)`: the k-th field (T, world); `gradient`: the gradient the stream alternates
        with 1.5 times it.
        """
        from prb_estimator.ros.bag.record import BagRecorder
        n, ns = self.node, self.ns
        rec = BagRecorder(n, self.bag, namespace=ns, on_written=self.written)
        want = ['field', 'field_gradient', 'constraints',
                *(f'prb/contact_{i}/wrench' for i in range(1, self.n_contacts + 1)),
                'prb/tip_wrench', 'prb/tip_pose', 'prb/shape',
                'prb/estimate_inputs', 'estimator_node/parameters', *recorder_topics]
        assert spin_until(n, lambda: rec.recording(want), 60), (rec.topics, self.log())
        assert spin_until(n, lambda: self.pub_field.get_subscription_count() >= 2, 20)
        wait_for_kernels_warm(n, ns)        # (fields before it are not estimated)
        self.pub_con.publish(geo.np_to_pose_array(FIXTURES, np.stack([np.eye(3)] * 2),
                                                  tm.ns_to_stamp(0), 'prb_base'))
        changes = dict(changes or {})
        stamps = []

        def send(k: int) -> None:
            now = n.get_clock().now().nanoseconds
            if shape is not None and k % 5 == 0:
                P = shape + [0.0, 0.0, 2e-5 * np.sin(0.3 * k)]
                self.pub_shape.publish(geo.np_to_path(P, np.stack([np.eye(3)] * len(P)),
                                                      tm.ns_to_stamp(now), 'prb_base'))
            self.pub_field.publish(mag.np_to_field(field(k), tm.ns_to_stamp(now), 'world'))
            stamps.append(now)

        t_next = [time.monotonic()]
        for k in range(n_fields):
            if k in changes:
                self.set_parameter(*changes[k])
            if k % 20 == 0:                       # another gradient (best effort)
                self.pub_grad.publish(mag.np_to_gradient(gradient * (1.0 + 0.5 * (k // 20 % 2))))
            send(k)
            t_next[0] += 1.0 / FIELD_RATE
            spin_until(n, lambda: time.monotonic() >= t_next[0],
                       max(0.0, t_next[0] - time.monotonic()))

        def taken_last() -> bool:
            return bool(self.records) and self.records[-1].field_stamp_ns == stamps[-1]

        # fields until the node has taken the newest one (a best-effort field can be lost)
        k = n_fields
        while not spin_until(n, taken_last, 1.0):
            assert k < n_fields + 30, (len(self.records), self.log())
            send(k)
            k += 1

        outputs = [f'/{ns}/{t}' for t in want if t.startswith('prb/') and 'inputs' not in t]
        # (fused: the covariances, published after the wrenches, too)
        outputs += [t for t in rec.topics if t.endswith('/force_covariance')]

        def published_all() -> bool:    # every output of every estimate the record names
            published = sum(r.outcome == record.PUBLISHED for r in self.records)
            # a found contact's topics: with the estimate of each new tracked shape only
            searched = sum(r.outcome == record.PUBLISHED and r.tracked_shape_stamp_ns != (
                self.records[i - 1].tracked_shape_stamp_ns if i else None)
                for i, r in enumerate(self.records))
            return all(self.written_counts.get(t, 0) >= (searched if '/found_' in t else
                                                         published) for t in outputs)
        assert spin_until(n, published_all, 30), (len(self.records), self.written_counts,
                                                  self.log())
        assert all(f.done() for f in getattr(self, '_pending', [])), 'a parameter change pends'
        assert all(f.result().results[0].successful for f in getattr(self, '_pending', []))
        rec.close()
        return stamps

    def close(self):
        import rclpy
        codes = self.bringup.stop()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
        return codes


def _estimates(bag: Path, prefix: str) -> dict:
    """Return {topic (without the prefix): [message, ...]} of the estimate topics, log order."""
    out = {}
    with BagReader(bag) as r:
        topics = [t for t in r.topics if t.startswith(prefix + '/') and re.fullmatch(
            r'/prb/(contact_\d+/(wrench|force_covariance)|tip_wrench|tip_pose|shape'
            r'|found_\d+/(wrench|point|arc_length|state|force_covariance))',
            t[len(prefix):])]
        for t, m, _log in r.messages(topics):
            out.setdefault(t[len(prefix):], []).append(m)
    return out


def _by_stamp(items: list) -> dict:
    return {tm.stamp_to_ns(m.header.stamp): m for m in items}


def assert_bit_for_bit(out: Path, ns: str, fused: bool,
                       required=('/prb/contact_1/wrench', '/prb/contact_2/wrench', '/prb/shape')):
    """
    Check that every live estimate has its replayed twin with the same values, and no other.

    Messages compare field by field (==: every double equal). Their bytes are not compared: CDR
    alignment padding is whatever the serializer left there.
    """
    live = _estimates(out, f'/{ns}/live')
    again = _estimates(out, f'/{ns}')
    again = {t: v for t, v in again.items() if not t.startswith('/live/')}
    assert set(live) == set(again), (sorted(live), sorted(again))
    assert set(required) <= set(live)
    if fused:
        assert '/prb/contact_1/force_covariance' in live
    for t in live:
        assert len(live[t]) == len(again[t]), (t, len(live[t]), len(again[t]))
        if t.endswith('force_covariance'):       # no header: in publishing order
            assert all(a == b for a, b in zip(live[t], again[t])), t
            continue
        lv, ag = _by_stamp(live[t]), _by_stamp(again[t])
        assert len(lv) == len(live[t])            # one estimate per stamp
        assert lv.keys() == ag.keys(), t
        differ = [s for s in lv if lv[s] != ag[s]]
        assert not differ, f'{t}: {len(differ)} of {len(lv)} estimates differ'
    return live


@pytest.fixture(scope='module')
def positions_only(ros_domain_id, tmp_path_factory):
    """Record a positions-only run; solver_tolerance and marker_rate change on the way."""
    tmp = tmp_path_factory.mktemp('reproduce_constraints')
    run = LiveRun(ros_domain_id, tmp, 'rp_con', NODE_PARAMS, shapes=False, driver=True)
    try:
        stamps = run.run(150, changes={40: ('marker_rate', 5.0), 90: ('solver_tolerance', 1e-9)},
                         recorder_topics=['fixture_1/k3d40_node/parameters'])
    finally:
        codes = run.close()
    assert codes[f'{run.ns}/estimator_node'] == 0, run.log()
    return run, stamps


@pytest.mark.graph
def test_positions_only_replay_reproduces_the_live_estimates(positions_only, tmp_path, capsys):
    run, stamps = positions_only
    out = tmp_path / 'replayed'
    assert prb(['bag', 'replay', str(run.bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'record order' in text, text
    assert f'parameters: recorded by /{run.ns}/estimator_node' in text, text
    assert 'overrides' not in text.split('parameters:')[1].splitlines()[0]
    assert 'every replayed field ended as it did live' in text, text
    live = assert_bit_for_bit(out, run.ns, fused=False)
    published = [r for r in run.records if r.outcome == record.PUBLISHED]
    with BagReader(run.bag) as r:
        fields = r.topics[f'/{run.ns}/field'].count
    print(f'positions only: {fields} fields sent, {len(run.records)} taken by the node, '
          f'{len(published)} estimates')
    assert len(live['/prb/shape']) == len(published) >= 20
    # the run changed its parameters: three snapshots; the model rebuilt once (solver_tolerance)
    with BagReader(run.bag) as r:
        snaps = [m.data for _, m, _ in r.messages([f'/{run.ns}/estimator_node/parameters'])]
    assert len(snaps) == 3, snaps
    assert {r.reconfigurations for r in run.records} == {0, 1}
    assert len({r.parameters_crc32 for r in run.records}) == 3
    assert {snapshot_digest(s) for s in snaps} == {r.parameters_crc32 for r in run.records}
    last = load_snapshot(SCHEMAS['estimator_node'], snaps[-1]).values
    assert last['solver_tolerance'] == 1e-9 and last['marker_rate'] == 5.0
    assert 'parameter changes 2' in text, text


@pytest.mark.graph
def test_an_override_changes_the_estimates_and_the_summary_says_so(positions_only, tmp_path,
                                                                   capsys):
    run, _ = positions_only
    out = tmp_path / 'table1'
    assert prb(['bag', 'replay', str(run.bag), '--out', str(out), '--param',
                'prb_set:=table1']) == 0
    text = capsys.readouterr().out
    assert f'recorded by /{run.ns}/estimator_node' in text
    assert '+ overrides prb_set:=table1' in text, text
    live = _estimates(out, f'/{run.ns}/live')['/prb/contact_2/wrench']
    again = _estimates(out, f'/{run.ns}')['/prb/contact_2/wrench']
    lv, ag = _by_stamp(live), _by_stamp(again)
    assert lv.keys() == ag.keys()
    f_live = np.array([geo.wrench_to_np(lv[s])[0] for s in lv])
    f_again = np.array([geo.wrench_to_np(ag[s])[0] for s in lv])
    assert np.all(np.linalg.norm(f_live - f_again, axis=1) > 1e-6)   # another PRB model


@pytest.mark.graph
def test_every_node_snapshot_is_in_the_bag_and_metadata_names_the_package(positions_only):
    run, _ = positions_only
    with BagReader(run.bag) as r:
        topic = f'/{run.ns}/fixture_1/k3d40_node/parameters'
        assert r.type_of(topic) == 'std_msgs/msg/String', sorted(r.topics)
        data = [m.data for _, m, _ in r.messages([topic])]
    assert len(data) == 1 and snapshot_node(data[0]) == f'/{run.ns}/fixture_1/k3d40_node'
    v = load_snapshot(SCHEMAS['k3d40_node'], data[0]).values
    assert v['start_active'] is False and v['port'] == str(run.tmp / 'no_tty')
    meta = yaml.safe_load((run.bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    custom = meta['custom_data']
    assert custom['prb_estimator_version'] == re.search(
        r'<version>(.*)</version>', (ROOT / 'package.xml').read_text()).group(1)
    head = custom['prb_estimator_git_commit']
    assert head == 'unknown' or re.fullmatch(r'[0-9a-f]{40}', head), head


@pytest.mark.graph
def test_fused_replay_with_a_tracked_shape_reproduces_the_live_estimates(ros_domain_id,
                                                                         tmp_path, capsys):
    params = {**NODE_PARAMS, 'mode': 'fused'}
    run = LiveRun(ros_domain_id, tmp_path, 'rp_fused', params, shapes=True)
    try:
        run.run(100, shape=tracked_shape(load_values(None, params)),
                recorder_topics=['tracker/shape', 'prb/contact_1/force_covariance'])
    finally:
        codes = run.close()
    assert codes[f'{run.ns}/estimator_node'] == 0, run.log()
    used = [r for r in run.records if r.outcome == record.PUBLISHED]
    # (a shape goes stale when the node is starved for tracked_shape_timeout: none is used then)
    assert 2 * sum(r.tracked_shape_stamp_ns is not None for r in used) > len(used) >= 10
    # every field in stamp order first: the estimates the node did not make change the warm
    # start (and this process's kept spline operators, which the replay below must not see)
    stamp = replay(run.bag, tmp_path / 'stamp_order', order='stamp')
    with BagReader(run.bag) as r:
        fields = r.topics[f'/{run.ns}/field'].count
    assert stamp.estimates == fields
    out = tmp_path / 'replayed'
    assert prb(['bag', 'replay', str(run.bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'record order' in text and 'every replayed field ended as it did live' in text, text
    live = assert_bit_for_bit(out, run.ns, fused=True)
    assert len(live['/prb/shape']) == len(used)
    print(f'fused: {fields} fields sent, {len(run.records)} taken by the node, '
          f'{len(used)} estimates')
    if len(run.records) < fields:      # the node skipped fields: every field is another run
        lv = _by_stamp(live['/prb/shape'])
        other = _by_stamp(_estimates(tmp_path / 'stamp_order', f'/{run.ns}')['/prb/shape'])
        assert any(other[s] != lv[s] for s in lv)


@pytest.mark.graph
def test_contact_search_replay_reproduces_the_live_estimates(ros_domain_id, tmp_path, capsys):
    """max_contacts: the searched shapes' found contacts and the held fields between, again."""
    import sys
    sys.path.insert(0, str(ROOT / 'bench'))
    import bench_contact_search as bench
    # a frame of the Cosserat rod with one contact (27 mN at 65.7 mm), the node told of none
    frame = bench.draw_frame(0, 1, 41)
    params = {'mode': 'tracked_shape', 'max_contacts': 2, 'contact_arc_lengths': [],
              'prb_set': 'table1', 'diagnostics_period': 0.5, 'tracked_shape_timeout': 5.0}
    run = LiveRun(ros_domain_id, tmp_path, 'rp_found', params, shapes=True)
    found = [f'prb/found_{i}/{w}' for i in (1, 2)
             for w in ('wrench', 'point', 'arc_length', 'state', 'force_covariance')]
    try:
        run.run(100, shape=frame['tracked'], recorder_topics=['tracker/shape', *found],
                field=lambda k: frame['field'] * (1.0 + 0.01 * np.sin(0.05 * k)),
                gradient=frame['gradient'])
    finally:
        codes = run.close()
    assert codes[f'{run.ns}/estimator_node'] == 0, run.log()
    out = tmp_path / 'replayed'
    assert prb(['bag', 'replay', str(run.bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'every replayed field ended as it did live' in text, text
    live = assert_bit_for_bit(out, run.ns, fused=False, required=[f'/{t}' for t in found])
    states = [m.vector.x for m in live['/prb/found_1/state']]
    assert len(states) >= 5 and any(x > 0 for x in states), states      # a contact was found
    assert len(live['/prb/shape']) > 2 * len(states)    # the fields between the shapes too


# ---------------------------------------------------------------------------------- no processes
@pytest.mark.parametrize('node', NODES)
def test_snapshot_text_round_trips_through_the_one_loader(node, tmp_path):
    schema = SCHEMAS[node]
    values = schema.defaults()
    for p in schema.params:           # a value other than the default where one is easy to make
        if p.type == 'double' and not p.read_only and p.range and p.range[0] < 1e-9 < p.range[1]:
            values[p.name] = 1e-9
    fqn = f'/lab/{node}'
    text = snapshot_yaml(fqn, {**values, 'use_sim_time': True})
    assert snapshot_node(text) == fqn
    doc = yaml.safe_load(text)
    assert list(doc) == [fqn] and 'ros__parameters' in doc[fqn]
    assert doc[fqn]['ros__parameters']['use_sim_time'] is True
    loaded = load_snapshot(schema, text)
    assert loaded.values == values
    assert all(type(loaded.values[k]) is type(values[k]) for k in values)
    assert set(loaded.non_default().values()) <= {f'snapshot of {fqn}'}
    # the same text from a file, as a params file of that node only
    f = tmp_path / 'p.yaml'
    f.write_text(text)
    from prb_estimator.core.parameters import load
    assert load(schema, [f], namespace='/lab').values == values
    with pytest.raises(Exception, match='no section'):
        load(schema, [f], namespace='/elsewhere')
    assert snapshot_digest(text) == snapshot_digest(snapshot_yaml(fqn, {**values,
                                                                        'use_sim_time': True}))


def test_dotted_names_nest_and_overrides_apply_on_top():
    schema = SCHEMAS['sim_rig_node']
    values = schema.defaults()
    values['lab.coil_length'] = 0.05
    text = snapshot_yaml('/sim_rig_node', values)
    tree = yaml.safe_load(text)['/sim_rig_node']['ros__parameters']
    assert tree['lab']['coil_length'] == 0.05 and tree['realism'] == values['realism']
    assert load_snapshot(schema, text, ['realism:=ideal']).values['realism'] == 'ideal'


def test_default_topics_hold_every_snapshot_and_the_record():
    spec = {t.name: t for t in DEFAULT_TOPICS}
    assert spec[PARAMETERS].type == 'std_msgs/msg/String' and spec[PARAMETERS].group == 'core'
    assert spec['prb/estimate_inputs'].type == 'std_msgs/msg/Float64MultiArray'
    for topic in ('/estimator_node/parameters', '/fused/estimator_node/parameters',
                  '/fixture_1/k3d40_node/parameters', '/a/b/c/sim_rig_node/parameters'):
        assert match(PARAMETERS, topic, 'ns') == 0, topic
    for topic in ('/parameters', '/parameter_events', '/estimator_node/parameters/x'):
        assert match(PARAMETERS, topic, 'ns') is None, topic
    assert match('prb/estimate_inputs', '/ns/prb/estimate_inputs', 'ns') == 0


def _offline_bag(path: Path, values: dict, taken, far: float):
    """
    Write a bag as a live run would leave it, its fields stamped `far` s from the log times.

    Fields every 10 ms; the record names only the fields in `taken` (the node coalesced the
    others), with the gradient and constraints they used. Returns the record entries.
    """
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from prb_estimator.ros.bag.writer import BagWriter, default_qos
    t0 = 1_700_000_000_000_000_000
    w = BagWriter(path)
    q = [default_qos()]
    for topic, ty in (('/field', 'sensor_msgs/msg/MagneticField'),
                      ('/field_gradient', 'std_msgs/msg/Float64MultiArray'),
                      ('/constraints', 'geometry_msgs/msg/PoseArray'),
                      ('/prb/estimate_inputs', 'std_msgs/msg/Float64MultiArray'),
                      ('/estimator_node/parameters', 'std_msgs/msg/String')):
        w.add_topic(topic, ty, q)
    text = snapshot_yaml('/estimator_node', values)
    w.write('/estimator_node/parameters', bytes(serialize_message(String(data=text))), t0)
    w.write('/constraints', bytes(serialize_message(geo.np_to_pose_array(
        FIXTURES, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0), 'prb_base'))), t0 + 1)
    w.write('/field_gradient', bytes(serialize_message(mag.np_to_gradient(G0))), t0 + 2)
    writer, entries = record.EstimateInputsWriter(), []
    for k in range(30):
        log = t0 + (k + 1) * 10_000_000
        stamp = log + int(far * 1e9)
        B = field_at(k)
        w.write('/field', bytes(serialize_message(mag.np_to_field(B, tm.ns_to_stamp(stamp),
                                                                  'world'))), log)
        if k in taken:
            data = writer.cdr(len(entries), record.PUBLISHED, stamp, B, 'world', G0, 0, None, 0,
                              snapshot_digest(text))
            w.write('/prb/estimate_inputs', data, log + 1_000_000)
            entries.append((stamp, B))
    w.close()
    return entries


def test_a_record_is_followed_whatever_the_bag_clock(tmp_path, capsys):
    """
    Check the record order against a session fed directly, with stamps outside the window.

    The fields are stamped 1000 s after their log times: 'stamp' order refuses them all (the
    stamp window, the bag's log time as the clock); the record replays the fields it names, and
    only those, as a session given the same calls estimates them.
    """
    values = load_values(None, NODE_PARAMS)
    taken = [0, 1, 2, 5, 6, 9, 14, 15, 16, 22, 29]
    entries = _offline_bag(tmp_path / 'in', values, set(taken), far=1000.0)
    stats = replay(tmp_path / 'in', tmp_path / 'out', order='auto')
    assert stats.order == 'record' and stats.estimates == stats.fields == len(taken), \
        stats.summary()
    assert stats.parameters.startswith('recorded by /estimator_node')
    ses = session_from_values(values)
    ses.on_gradient(G0)
    ses.on_constraints(FIXTURES, np.stack([np.eye(3)] * 2), 'prb_base', 0)
    want = [ses.on_field(B, 'world', s).estimate.contact_forces for s, B in entries]
    with BagReader(tmp_path / 'out') as r:
        got = [geo.wrench_to_np(m)[0] for _, m, _ in r.messages(['/prb/contact_2/wrench'])]
    assert len(got) == len(want)
    for g, f in zip(got, want):
        assert np.array_equal(g, f[1])
    st = replay(tmp_path / 'in', tmp_path / 'out_stamp', order='stamp')
    assert st.estimates == 0 and st.fields == 30
    assert any('rejected' in p for p in st.problems), st.problems
    # without a snapshot and with a file: the summary says which parameters
    st = replay(tmp_path / 'in', tmp_path / 'out_file', load_values(None, NODE_PARAMS),
                params_label='params file x.yaml', order='record')
    assert st.parameters == 'params file x.yaml' and st.estimates == len(taken)
    assert prb(['bag', 'replay', str(tmp_path / 'in'), '--out', str(tmp_path / 'cli'),
                '--order', 'stamp', '--no-params-file', '--param', 'max_stamp_age:=0.0',
                '--param', 'max_stamp_lead:=0.0', '--param',
                'contact_arc_lengths:=[0.03, 0.06]']) == 0
    text = capsys.readouterr().out
    assert 'parameters: the declared defaults + overrides max_stamp_age:=0.0' in text, text
    assert 'stamp order' in text
