"""
A bag read once and decoded where sampled (prb_estimator.ros.bag.extract.BagIndex).

Header stamps and frame ids read from the CDR bytes equal the decoded ones; a report decodes the
messages near its marks only, gives the numbers of a report that decodes everything, skips an
undecodable message and an unusable path as if they were not there, and the index of one bag is
kept for the next report while the bag is unchanged.
"""
import shutil

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Header

from msg_adapters import geometry as geo, time as tm
from prb_estimator.ros.bag.extract import BagIndex, bag_index
from prb_estimator.ros.bag.reader import cdr_header, has_header
from prb_estimator.ros.bag.report import report
from prb_estimator.ros.bag.writer import BagWriter
from test_bag_report import MS, N, NS, R1, T0, arc, build_bag


def test_header_read_from_the_bytes_equals_the_decoded_one():
    for cls in (Header, WrenchStamped, PoseStamped, Path, MagneticField):
        for sec, nsec, frame in ((0, 0, ''), (1_700_000_000, 999_999_999, 'prb_base'),
                                 (-3, 5, 'fixture_12'), (7, 1, 'wörld/ü' * 9)):
            m = cls()
            h = m if cls is Header else m.header
            h.stamp.sec, h.stamp.nanosec, h.frame_id = sec, nsec, frame
            if cls is Path:
                m.poses = [PoseStamped(header=Header(frame_id='x' * k)) for k in range(3)]
            data = serialize_message(m)
            d = deserialize_message(data, cls)
            dh = d if cls is Header else d.header
            assert cdr_header(data) == (tm.stamp_to_ns(dh.stamp), dh.frame_id)
    assert has_header('nav_msgs/msg/Path') and has_header('std_msgs/msg/Header')
    assert not has_header('std_msgs/msg/String')
    assert not has_header('std_msgs/msg/Float64MultiArray')
    assert cdr_header(b'\x00\x01\x00\x00\x01') is None


def test_a_report_decodes_near_its_marks_only(tmp_path):
    bag = build_bag(tmp_path / 'bag')
    w = BagWriter(tmp_path / 'long')            # the same with 100 Hz of fields and shapes
    idx = BagIndex(bag)
    for t, info in idx.topics.items():
        w.add_topic(t, info.type)
    with_extra = [(log, t, bytes(idx._topic(t).data[k]))
                  for t in idx.topics for k, log in enumerate(idx.log(t))]
    P = arc()
    for j in range(100 * N):
        log = T0 + j * 10 * MS + 3 * MS
        st = tm.ns_to_stamp(log - 2 * MS)
        with_extra.append((log, f'{NS}/sim/shape', serialize_message(
            geo.np_to_path(P + 1.0, np.stack([np.eye(3)] * len(P)), st, 'prb_base'))))
    for log, t, data in sorted(with_extra, key=lambda x: x[0]):
        w.write(t, data, log)
    w.close()
    idx = BagIndex(tmp_path / 'long')
    r = report(tmp_path / 'long', None, sensor_rotations={1: R1}, sensor_window=4, index=idx)
    assert r.n_samples == N + 1
    assert 0 < idx.decoded(f'{NS}/sim/shape') <= N + 1 < len(idx.log(f'{NS}/sim/shape')) // 50


def test_unusable_messages_are_skipped_as_if_absent(tmp_path):
    """An undecodable estimate and a one-point truth shape: the one before them is sampled."""
    bag = build_bag(tmp_path / 'bag')
    ref = report(bag, None, sensor_rotations={1: R1}, sensor_window=4, index=BagIndex(bag))
    idx = BagIndex(bag)
    w = BagWriter(tmp_path / 'bad')
    for t, info in idx.topics.items():
        w.add_topic(t, info.type)
    msgs = sorted((log, t, bytes(idx._topic(t).data[k]))
                  for t in idx.topics for k, log in enumerate(idx.log(t)))
    frames = idx.log(f'{NS}/experiment/frame')
    for log, t, data in msgs:
        w.write(t, data, log)
    # just before frame 3: an estimate that cannot be decoded, a truth shape of one point
    log = int(frames[3]) - MS
    w.write(f'{NS}/prb/contact_1/wrench', b'\x00\x01\x00\x00garbage', log)
    one = geo.np_to_path(arc()[:1], np.eye(3)[None], tm.ns_to_stamp(log), 'prb_base')
    w.write(f'{NS}/sim/shape', serialize_message(one), log)
    w.close()
    bad = report(tmp_path / 'bad', None, sensor_rotations={1: R1}, sensor_window=4,
                 index=BagIndex(tmp_path / 'bad'))
    for k in ref.forces:
        assert bad.forces[k] == ref.forces[k]
    assert bad.shape == ref.shape
    assert any('could not be decoded' in n for n in bad.notes)


def test_the_index_of_one_bag_is_kept_while_it_is_unchanged(tmp_path):
    bag = build_bag(tmp_path / 'bag')
    a = bag_index(bag)
    assert bag_index(bag) is a
    r1 = report(bag, None, sensor_rotations={1: R1}, sensor_window=4)
    assert bag_index(bag) is a and a.decoded(f'{NS}/prb/shape') > 0
    build_bag(tmp_path / 'other')
    assert bag_index(tmp_path / 'other') is not a
    shutil.rmtree(bag)
    build_bag(bag, lapse=3)                     # rewritten: read again
    b = bag_index(bag)
    assert b is not a and f'{NS}/coil_state' in b.topics
    assert report(bag, None, sensor_rotations={1: R1}, sensor_window=4).n_samples != r1.n_samples
