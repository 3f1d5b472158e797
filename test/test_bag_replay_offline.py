"""
Check replay and report on a bag written directly with rosbags.

Offline: a bag written directly with rosbags (not through the project) holding typical
lab topics is accepted by replay and report; truncated bags, missing topics and unknown types give
clear errors or a partial report.
"""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from msg_adapters import geometry as geo
from prb_estimator.core.bagfile.errors import BagError, TruncatedBagError
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.replay import load_values, replay
from prb_estimator.ros.bag.report import report
from prb_estimator.cli import api
from prb_estimator.cli.main import main as prb
from prb_estimator.core.screw import rotation_to_quaternion

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
T0 = 1_650_000_000_000_000_000


def scenario_values():
    return load_values(None, api.scenario_node_values(SCENARIO))


@pytest.fixture(scope='module')
def reference():
    est, kw = api.scenario_estimator(SCENARIO)
    return est.estimate(**kw)


def _qos(latched=False):
    t = QosTime(0, 0)
    return [Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
                QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE, t, t,
                QosLiveliness.AUTOMATIC, t, False)]


def write_lab_bag(
    path, ref, storage=StoragePlugin.MCAP, n_fields=20, with_field=True, custom=True
):
    """
    Return a bag as a lab's own tooling would write it with rosbags.

    Root namespace, sensors in their own frames, a tracker path, and one topic of a lab-specific
    type.
    """
    ts = get_typestore(Stores.ROS2_JAZZY)
    if custom:
        ts.register(get_types_from_msg('float64 value\nstring note', 'lab_msgs/msg/Thing'))
    T = ts.types
    Time, Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
    V3, Pt, Q = (
        T['geometry_msgs/msg/Vector3'],
        T['geometry_msgs/msg/Point'],
        T['geometry_msgs/msg/Quaternion'],
    )
    Pose, PoseSt = T['geometry_msgs/msg/Pose'], T['geometry_msgs/msg/PoseStamped']

    def hdr(ns, frame):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    def pose(p, q=(0.0, 0.0, 0.0, 1.0)):
        return Pose(
            position=Pt(x=p[0], y=p[1], z=p[2]), orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3])
        )

    def wrench(ns, frame, f):
        return T['geometry_msgs/msg/WrenchStamped'](
            header=hdr(ns, frame),
            wrench=T['geometry_msgs/msg/Wrench'](
                force=V3(x=f[0], y=f[1], z=f[2]), torque=V3(x=0.0, y=0.0, z=0.0)
            ),
        )

    with Writer(path, version=9, storage_plugin=storage) as w:
        c = {}
        for topic, ty, latched in (('/constraints', 'geometry_msgs/msg/PoseArray', True),
                                   ('/field_gradient', 'std_msgs/msg/Float64MultiArray', False),
                                   ('/field', 'sensor_msgs/msg/MagneticField', False),
                                   ('/fixture_1/wrench', 'geometry_msgs/msg/WrenchStamped', False),
                                   ('/fixture_2/wrench', 'geometry_msgs/msg/WrenchStamped', False),
                                   ('/tracker/shape', 'nav_msgs/msg/Path', False),
                                   ('/lab/thing', 'lab_msgs/msg/Thing', False)):
            if (topic == '/field' and not with_field) or (topic == '/lab/thing' and not custom):
                continue
            c[topic] = w.add_connection(
                topic, ty, typestore=ts, offered_qos_profiles=_qos(latched)
            )

        def put(topic, msg, log_ns):
            w.write(c[topic], log_ns, ts.serialize_cdr(msg, msg.__msgtype__))

        P = [x['position'] for x in SCENARIO['contacts']]
        put('/constraints', T['geometry_msgs/msg/PoseArray'](header=hdr(0, 'prb_base'),
                                                             poses=[pose(p) for p in P]), T0)
        dims = [T['std_msgs/msg/MultiArrayDimension'](label='B_i', size=3, stride=9),
                T['std_msgs/msg/MultiArrayDimension'](label='x_j', size=3, stride=3)]
        put('/field_gradient', T['std_msgs/msg/Float64MultiArray'](
            layout=T['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=0),
            data=np.asarray(SCENARIO['field_gradient'], dtype=np.float64)), T0 + 1000)
        for k in range(n_fields):
            t = T0 + 10_000_000 * (k + 1)
            if with_field:
                put(
                    '/field',
                    T['sensor_msgs/msg/MagneticField'](
                        header=hdr(t, 'world'),
                        magnetic_field=V3(
                            x=SCENARIO['field'][0], y=SCENARIO['field'][1], z=SCENARIO['field'][2]
                        ),
                        magnetic_field_covariance=np.zeros(9),
                    ),
                    t,
                )
            # a sensor measures the force on itself: −(force on the manipulator)
            for i in (1, 2):
                for j in range(3):
                    put(
                        f'/fixture_{i}/wrench',
                        wrench(t + j, f'fixture_{i}', -ref.contact_forces[i - 1]),
                        t + j,
                    )
            q = rotation_to_quaternion(ref.shape_frames)
            poses = [
                PoseSt(header=hdr(t, 'prb_base'), pose=pose(p, q[n]))
                for n, p in enumerate(ref.shape_points)
            ]
            put(
                '/tracker/shape',
                T['nav_msgs/msg/Path'](header=hdr(t, 'prb_base'), poses=poses),
                t + 5,
            )
            if custom:
                put('/lab/thing', T['lab_msgs/msg/Thing'](value=float(k), note='x'), t + 7)
    return path


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_foreign_bag_replays_and_reports(tmp_path, reference, storage):
    bag = write_lab_bag(tmp_path / 'lab', reference, storage)
    out = tmp_path / 'lab_replayed'
    stats = replay(bag, out, scenario_values())
    assert stats.namespace == '' and stats.fields == 20 and stats.estimates == 20
    with BagReader(out) as r:
        # copied, but not decoded
        assert r.unknown_types == {'/lab/thing': 'lab_msgs/msg/Thing'}
        assert r.topics['/lab/thing'].count == 20 and r.topics['/fixture_1/wrench'].count == 60
        with pytest.raises(BagError, match='lab_msgs/msg/Thing'):
            list(r.messages(['/lab/thing']))
        # skipped when not asked for
        assert '/lab/thing' not in {t for t, _, _ in r.messages()}
        forces = [geo.wrench_to_np(m)[0] for _, m, _ in r.messages(['/prb/contact_2/wrench'])]
    assert len(forces) == 20
    for f in forces:          # the same physics as `prb estimate` on the scenario
        np.testing.assert_allclose(f, reference.contact_forces[1], rtol=1e-7, atol=1e-9)
    rep = report(out, tmp_path / 'rep', plots=False)
    # the sensors read exactly −(the reference force, solved to 1e-9): the estimate agrees to the
    # node's solver precision (solver_tolerance 1e-7 from a cold start: 4.8e-6 mN measured)
    for i in (1, 2):
        for a in 'yz':
            e = rep.forces[(i, a, 'sensor')]
            assert e.n == 20 and e.mae < 1e-5          # mN
    sm, mn = rep.shape['tracker']
    assert mn.n == 20 and mn.max < 1e-6                  # mm: the tracker saw the reference shape
    assert rep.tip['tracker'].max < 1e-6
    assert any('lab_msgs/msg/Thing' in n for n in rep.notes)
    assert any('sim/contact_1/wrench' in m for m in rep.missing)


def test_an_estimator_whose_inputs_were_remapped_replays_from_them(tmp_path, reference):
    """The estimator's own topics in one namespace, its inputs in another (the demo's `fused`)."""
    bag = write_lab_bag(tmp_path / 'lab', reference, custom=False)
    with pytest.raises(BagError, match='/fused/field'):
        replay(bag, tmp_path / 'nowhere', scenario_values(), namespace='/fused')
    root = replay(bag, tmp_path / 'root', scenario_values())
    out = tmp_path / 'remapped'
    stats = replay(bag, out, scenario_values(), namespace='/fused', inputs_namespace='')
    assert stats.namespace == '/fused' and stats.estimates == root.estimates == 20
    with BagReader(tmp_path / 'root') as r0, BagReader(out) as r1:
        assert '/prb/contact_1/wrench' not in r1.topics
        for i in (1, 2):
            a = [d for *_, d in r0.raw([f'/prb/contact_{i}/wrench'])]
            b = [d for *_, d in r1.raw([f'/fused/prb/contact_{i}/wrench'])]
            assert len(a) == 20 and a == b


def test_truncated_bag(tmp_path, reference):
    from prb_estimator.ros.bag.writer import BagWriter
    src = write_lab_bag(tmp_path / 'full', reference, n_fields=40, custom=False)
    # re-record through BagWriter with a flush every few fields (as the recorder does each second)
    bag = tmp_path / 'killed'
    w = BagWriter(bag)
    with BagReader(src) as r:
        for t, info in r.topics.items():
            w.add_topic(t, info.type, info.qos)
        for k, (t, _ty, log_ns, data) in enumerate(r.raw()):
            w.write(t, data, log_ns)
            if k % 50 == 49:
                w.flush()
    w.flush()
    # "kill" the recorder: no metadata.yaml, no MCAP summary, and the file cut in a chunk
    mcap = bag / 'killed.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(TruncatedBagError, match='truncated'):
        BagReader(bag)
    with BagReader(bag, allow_truncated=True) as r:
        assert r.truncated and any('truncated' in p for p in r.problems)
        n_field = r.topics['/field'].count
        assert 0 < n_field < 40
        logs = [lg for _, _, lg in r.messages()]
        assert logs == sorted(logs)
    with pytest.raises(BagError, match='truncated'):
        replay(bag, tmp_path / 'out', scenario_values())
    stats = replay(bag, tmp_path / 'out', scenario_values(), allow_truncated=True)
    assert stats.fields == n_field and stats.estimates == n_field
    rep = report(tmp_path / 'out', plots=False)      # a partial report of what was readable
    assert rep.n_samples == n_field
    rep = report(bag, plots=False)
    assert rep.truncated and rep.partial and any('truncated' in n for n in rep.notes)
    # the same cut with metadata.yaml present (a cut copy of a finished bag)
    full = tmp_path / 'cut'
    shutil.copytree(src, full)
    f = full / 'full.mcap'
    f.write_bytes(f.read_bytes()[:-200])
    with pytest.raises(TruncatedBagError):
        BagReader(full)
    assert prb(['report', str(bag), '--out', str(tmp_path / 'rep_cli'), '--no-plots']) == 0
    assert (tmp_path / 'rep_cli' / 'report.csv').exists()


def test_not_a_bag_and_missing_topics(tmp_path, reference, capsys):
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk.mcap').write_bytes(b'this is not an mcap file at all' * 10)
    with pytest.raises(BagError, match='cannot read|not'):
        BagReader(junk)
    with pytest.raises(BagError, match='does not exist'):
        BagReader(tmp_path / 'nowhere')
    assert prb(['report', str(junk)]) == 2
    assert 'error' in capsys.readouterr().err
    # no field: nothing to estimate, said clearly; the report is partial (sensors and tracker only)
    bag = write_lab_bag(tmp_path / 'nofield', reference, with_field=False, custom=False)
    with pytest.raises(BagError, match='no /field'):
        replay(bag, tmp_path / 'o', scenario_values())
    rep = report(bag, plots=False)
    assert rep.partial and rep.n_samples > 0 and not rep.forces
    assert any('prb/contact_1/wrench' in m for m in rep.missing)
    assert any('prb/shape' in m for m in rep.missing)
    # fixtures in the model but no constraints in the bag
    ts = get_typestore(Stores.ROS2_JAZZY)
    only = tmp_path / 'onlyfield'
    with Writer(only, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/field', 'sensor_msgs/msg/MagneticField', typestore=ts)
        m = ts.types['sensor_msgs/msg/MagneticField'](
            header=ts.types['std_msgs/msg/Header'](
                stamp=ts.types['builtin_interfaces/msg/Time'](sec=1, nanosec=0), frame_id='world'
            ),
            magnetic_field=ts.types['geometry_msgs/msg/Vector3'](x=0.0, y=0.01, z=0.0),
            magnetic_field_covariance=np.zeros(9),
        )
        w.write(c, 1, ts.serialize_cdr(m, m.__msgtype__))
        u = w.add_connection('/unrelated', 'std_msgs/msg/String', typestore=ts)
        w.write(
            u,
            2,
            ts.serialize_cdr(ts.types['std_msgs/msg/String'](data='hi'), 'std_msgs/msg/String'),
        )
    with pytest.raises(BagError, match='constraints'):
        replay(only, tmp_path / 'o2', scenario_values())
    free = scenario_values() | {'contact_arc_lengths': []}
    stats = replay(only, tmp_path / 'o3', free)        # a free manipulator needs no constraints
    assert stats.estimates == 1 and any('gradient stays zero' in p for p in stats.problems)
    # a bag with nothing a report compares
    with pytest.raises(BagError, match='none of the topics'):
        report(only, plots=False)
    # a topic of the wrong type
    wrong = tmp_path / 'wrong'
    with Writer(wrong, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/field', 'std_msgs/msg/String', typestore=ts)
        w.write(
            c,
            1,
            ts.serialize_cdr(ts.types['std_msgs/msg/String'](data='B'), 'std_msgs/msg/String'),
        )
    with pytest.raises(BagError, match='expected sensor_msgs/msg/MagneticField'):
        replay(wrong, tmp_path / 'o4', scenario_values())
