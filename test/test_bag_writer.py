"""
Check that bags are written as `ros2 bag record` on Jazzy writes them.

Bags as `ros2 bag record` on Jazzy writes them, checked by reading the mcap records directly
(not through rosbags): `ros_distro: jazzy`, the RIHS01 type hash on each channel, the publish
time of each message, zstd-compressed chunks as an option; rosbags still reads the bag.
"""
import struct

import pytest
import yaml
from rclpy.serialization import serialize_message
from std_msgs.msg import Header

from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.writer import BagWriter, typestore


def _str(b, i):
    n, = struct.unpack_from('<I', b, i)
    return b[i + 4:i + 4 + n].decode(), i + 4 + n


def _records(b, i=0):
    while i + 9 <= len(b):
        op, n = struct.unpack_from('<BQ', b, i)
        yield op, b[i + 9:i + 9 + n]
        i += 9 + n


def mcap_contents(path):
    """
    Read an mcap file's channels, message times and chunk compressions.

    ({topic: channel metadata}, [(topic, log_ns, publish_ns)], {chunk compressions}) from the
    records of an mcap file (the spec's layout: opcode u8, length u64, then the fields).
    """
    from backports import zstd
    raw = path.read_bytes()
    assert raw[:8] == b'\x89MCAP0\r\n'
    channels, messages, compressions, every_channel = {}, [], set(), []

    def walk(b):
        for op, rec in _records(b):
            if op == 0x04:                                   # Channel
                cid, _schema = struct.unpack_from('<HH', rec, 0)
                topic, i = _str(rec, 4)
                _enc, i = _str(rec, i)
                n, = struct.unpack_from('<I', rec, i)
                i, end, meta = i + 4, i + 4 + n, {}
                while i < end:
                    k, i = _str(rec, i)
                    meta[k], i = _str(rec, i)
                channels[cid] = (topic, meta)
                every_channel.append(meta)
            elif op == 0x05:                                 # Message
                cid, _seq, log, pub = struct.unpack_from('<HIQQ', rec, 0)
                messages.append((cid, log, pub))
            elif op == 0x06:                                 # Chunk
                _s, _e, size, _crc = struct.unpack_from('<QQQI', rec, 0)
                comp, i = _str(rec, 28)
                n, = struct.unpack_from('<Q', rec, i)
                data = rec[i + 8:i + 8 + n]
                compressions.add(comp)
                walk(zstd.decompress(data) if comp == 'zstd' else data)
    walk(raw[8:])
    # each channel is written twice (in its chunk and in the summary): both carry the hash
    assert len(every_channel) == 2 * len(channels) and all(
        'topic_type_hash' in m for m in every_channel
    )
    return (
        {t: m for t, m in channels.values()},
        [(channels[c][0], log, pub) for c, log, pub in messages],
        compressions,
    )


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_bag_is_written_as_jazzy_writes_it(tmp_path, compression):
    out = tmp_path / 'bag'
    with BagWriter(out, compression=compression) as w:
        w.add_topic('/a', 'std_msgs/msg/Header')
        w.add_topic('/b', 'std_msgs/msg/Header')
        for k in range(5):
            w.write(
                '/a', serialize_message(Header(frame_id=f'a{k}')), 2000 + k, publish_ns=1000 + k
            )
        # publish time unknown
        w.write('/b', serialize_message(Header(frame_id='b')), 3000)
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['ros_distro'] == 'jazzy'
    # storage-level, as rosbag2
    assert meta['compression_mode'] == '' and meta['compression_format'] == ''
    channels, messages, compressions = mcap_contents(out / 'bag.mcap')
    want_hash = typestore().hash_rihs01('std_msgs/msg/Header')
    assert want_hash.startswith('RIHS01_')
    assert {t: m['topic_type_hash'] for t, m in channels.items()} == {
        '/a': want_hash,
        '/b': want_hash,
    }
    assert all('offered_qos_profiles' in m for m in channels.values())
    assert messages == [('/a', 2000 + k, 1000 + k) for k in range(5)] + [('/b', 3000, 3000)]
    assert compressions == ({'zstd'} if compression == 'zstd' else {''})
    got = [
        (t, m.frame_id, log) for t, m, log in BagReader(out).messages(['/a', '/b'], order='log')
    ]
    assert got == [('/a', f'a{k}', 2000 + k) for k in range(5)] + [('/b', 'b', 3000)]


def test_zstd_needs_mcap(tmp_path):
    with pytest.raises(BagError, match='mcap'):
        BagWriter(tmp_path / 'x', storage='sqlite3', compression='zstd')
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'y', compression='lz4')
