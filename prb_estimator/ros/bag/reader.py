"""
Read rosbag2 bags into rclpy messages, without a ROS install.

Read rosbag2 bags (mcap or sqlite3, a bag directory or a single storage file) into rclpy
messages, without a ROS install.

`BagReader(path)` lists the topics and iterates ``(topic, message, log_time_ns)`` in log-time
or header-stamp order. A truncated bag (a recording that was killed: no metadata.yaml and/or an
MCAP file without its summary) is salvaged up to the last complete record when
``allow_truncated`` is true (``truncated`` is then set and ``problems`` says what was lost), and
is a clear :class:`TruncatedBagError` otherwise. Topics of types rclpy cannot import are listed
in ``unknown_types`` and skipped. :func:`cdr_header` reads a stamped message's header stamp and
frame id from its CDR bytes without decoding it (what
:class:`~prb_estimator.ros.bag.extract.BagIndex` indexes a bag by).
"""
from __future__ import annotations

import importlib
import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path

from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, ReaderError

from prb_estimator.core.bagfile.errors import BagError, TruncatedBagError
from prb_estimator.core.bagfile.mcap_salvage import salvage

_CLASSES: dict[str, type | None] = {}


def msg_class(msgtype: str):
    """Return the rclpy message class for 'pkg/msg/Name' (None when it cannot be imported)."""
    if msgtype not in _CLASSES:
        cls = None
        parts = msgtype.split('/')
        if len(parts) == 3 and parts[1] == 'msg':
            try:
                cls = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2], None)
            except ImportError:
                cls = None
        _CLASSES[msgtype] = cls
    return _CLASSES[msgtype]


def has_header(msgtype: str) -> bool:
    """Whether a message of this type starts with a std_msgs/Header (a Header itself counts)."""
    if msgtype == 'std_msgs/msg/Header':
        return True
    cls = msg_class(msgtype)
    if cls is None:
        return False
    fields = cls.get_fields_and_field_types()
    first = next(iter(fields.items()), None)
    return first == ('header', 'std_msgs/Header')


def cdr_header(data) -> tuple[int, str] | None:
    """
    Return (stamp ns, frame_id) of a serialized message that starts with a std_msgs/Header.

    Read from the CDR bytes without decoding the message: after the 4-byte encapsulation
    header come the stamp's int32 sec and uint32 nanosec, then frame_id as a uint32 length
    (with its terminating NUL) and its bytes. None when the bytes are not plain CDR or too short.
    """
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        return None
    end = '<' if data[1] == 1 else '>'
    sec, nsec, n = struct.unpack_from(end + 'iII', data, 4)
    if n > len(data) - 16:
        return None
    try:
        frame = bytes(data[16:16 + max(n - 1, 0)]).decode('utf-8')
    except UnicodeDecodeError:
        return None
    return sec * 1_000_000_000 + nsec, frame


def header_stamp_ns(msg) -> int | None:
    """Return the header stamp of a message (a Header itself counts), None when it has none."""
    h = getattr(msg, 'header', None)
    if h is None and hasattr(msg, 'stamp') and hasattr(msg, 'frame_id'):
        h = msg
    if h is None or not hasattr(h, 'stamp'):
        return None
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


@dataclass
class TopicInfo:
    name: str
    type: str
    count: int
    msgdef: str = ''          # the stored message definition ('' if the bag has none)
    msgdef_format: str = ''   # 'ros2msg' / 'ros2idl'
    digest: str = ''          # RIHS01 type hash
    qos: list = None          # offered QoS profiles (rosbags Qos)


_FMT = {1: 'ros2msg', 2: 'ros2idl'}


class BagReader:
    """An open bag. Use as a context manager, or call close()."""

    def __init__(self, path, allow_truncated: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'bag {self.path} does not exist')
        self.allow_truncated = allow_truncated
        self.truncated = False
        self.problems: list[str] = []
        self.topics: dict[str, TopicInfo] = {}
        self._reader = None
        self._salvage = None
        try:
            self._reader = Reader(self.path)
            self._reader.open()
            self._load_topics_rosbags()
        except FileNotFoundError:          # a bag directory without metadata.yaml
            self._reader = None
            self._open_storage_file(allow_truncated, 'metadata.yaml is missing')
        except (ReaderError, sqlite3.DatabaseError, struct.error, ValueError, KeyError) as exc:
            self._reader = None
            self._open_storage_file(allow_truncated, str(exc))
        self.unknown_types = {t: i.type for t, i in self.topics.items()
                              if msg_class(i.type) is None}
        for t, ty in self.unknown_types.items():
            self.problems.append(f'{t}: type {ty} is unknown to this install; its messages are '
                                 'skipped')

    # -- opening ----------------------------------------------------------------------------------
    def _load_topics_rosbags(self) -> None:
        for c in self._reader.connections:
            qos = list(getattr(c.ext, 'offered_qos_profiles', []) or [])
            info = self.topics.get(c.topic)
            if info is None:
                self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount, c.msgdef.data,
                                                 _FMT.get(c.msgdef.format.value, ''), c.digest,
                                                 qos)
            else:
                if info.type != c.msgtype:
                    self.problems.append(f'{c.topic} holds several types ({info.type}, '
                                         f'{c.msgtype}); only {info.type} is read')
                info.count += c.msgcount

    def _storage_file(self) -> Path | None:
        if self.path.is_file():
            return self.path
        files = sorted(self.path.glob('*.mcap')) + sorted(self.path.glob('*.db3'))
        return files[0] if files else None

    def _open_storage_file(self, allow_truncated: bool, why: str) -> None:
        """Open a bag rosbags could not open: the storage file alone, else salvaged."""
        f = self._storage_file()
        if f is None:
            raise BagError(f'{self.path} is not a rosbag2 bag ({why}; no .mcap or .db3 file in '
                           'it)')
        if f != self.path:
            try:                           # a complete storage file without metadata.yaml
                self._reader = Reader(f)
                self._reader.open()
                self._load_topics_rosbags()
                self.problems.append(f'{self.path}: {why}; read {f.name} directly')
                return
            except (ReaderError, sqlite3.DatabaseError, struct.error, ValueError, KeyError,
                    FileNotFoundError):
                self._reader = None
                self.topics.clear()
        if f.suffix != '.mcap':
            raise BagError(f'cannot read {f}: {why}')
        s = salvage(f)
        if not s.channels and not s.complete:
            raise TruncatedBagError(f'cannot read {f}: {why}; '
                                    f'{s.problem or "no complete record"}; '
                                    'nothing can be recovered')
        msg = (f'{f} is truncated ({why}): {s.problem}; {len(s.messages)} message(s) up to byte '
               f'{s.stopped_at} of {s.size} are readable')
        if not allow_truncated:
            raise TruncatedBagError(msg)
        self.truncated = True
        self.problems.append(msg)
        self._salvage = s
        counts = {}
        for _, cid, _ in s.messages:
            counts[cid] = counts.get(cid, 0) + 1
        for cid, (topic, sid, _enc, _meta) in s.channels.items():
            name, enc, data = s.schemas.get(sid, ('', '', ''))
            if topic not in self.topics:
                self.topics[topic] = TopicInfo(topic, name, counts.get(cid, 0), data, enc, '', [])
            else:
                self.topics[topic].count += counts.get(cid, 0)

    # -- reading ----------------------------------------------------------------------------------
    def type_of(self, topic: str) -> str | None:
        info = self.topics.get(topic)
        return info.type if info else None

    def raw(self, topics=None):
        """
        Yield (topic, msgtype, log_ns, CDR bytes) in log-time order.

        A read error midway ends the iteration with a TruncatedBagError (or, with allow_truncated,
        a note in problems).
        """
        want = set(self.topics) if topics is None else set(topics) & set(self.topics)
        if not want:
            return
        if self._salvage is not None:
            chans = {cid: c[0] for cid, c in self._salvage.channels.items()}
            for log_ns, cid, data in self._salvage.messages:
                t = chans.get(cid)
                if t in want:
                    yield t, self.topics[t].type, log_ns, data
            return
        conns = [c for c in self._reader.connections if c.topic in want
                 and c.msgtype == self.topics[c.topic].type]
        n = 0
        try:
            for c, log_ns, data in self._reader.messages(connections=conns):
                n += 1
                yield c.topic, c.msgtype, log_ns, data
        except (ReaderError, sqlite3.DatabaseError, struct.error, EOFError, OSError,
                ValueError) as exc:
            msg = f'{self.path}: read error after {n} message(s): {exc}'
            if not self.allow_truncated:
                raise TruncatedBagError(msg) from exc
            self.truncated = True
            self.problems.append(msg)

    def messages(self, topics=None, order: str = 'log'):
        """
        Yield (topic, rclpy message, log_ns).

        order='log' streams in log-time order; order='stamp' sorts by header stamp (log time for
        messages without a header) and holds the messages in memory. topics=None reads every topic
        of a known type; naming a topic of an unknown type is a BagError. Undecodable messages are
        skipped and counted in problems.
        """
        if order not in ('log', 'stamp'):
            raise ValueError(f"order must be 'log' or 'stamp', got {order!r}")
        if topics is not None:
            asked = set(topics)
            for t in sorted(asked & set(self.unknown_types)):
                raise BagError(f'{t} has type {self.unknown_types[t]}, which this install cannot '
                               'decode (not a ROS 2 Jazzy interface package here)')
        it = self._decoded(topics)
        if order == 'log':
            yield from it
            return
        items = []
        for k, (t, m, log_ns) in enumerate(it):
            s = header_stamp_ns(m)
            items.append((log_ns if s is None else s, log_ns, k, t, m))
        items.sort(key=lambda x: x[:3])
        for _, log_ns, _, t, m in items:
            yield t, m, log_ns

    def _decoded(self, topics):
        bad = {}
        for t, ty, log_ns, data in self.raw(topics):
            cls = msg_class(ty)
            if cls is None:
                continue
            try:
                m = deserialize_message(bytes(data), cls)
            except Exception as exc:  # rclpy raises several types for bad CDR
                bad[t] = bad.get(t, 0) + 1
                if bad[t] == 1:
                    self.problems.append(f'{t}: a message could not be decoded as {ty} ({exc})')
                continue
            yield t, m, log_ns
        for t, n in bad.items():
            if n > 1:
                self.problems.append(f'{t}: {n} messages could not be decoded and were skipped')

    def close(self) -> None:
        if self._reader is not None and self._reader.is_open:
            self._reader.close()
        self._reader = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def summary(self) -> str:
        lines = [f'{self.path}: {len(self.topics)} topic(s)'
                 + (' (TRUNCATED)' if self.truncated else '')]
        for t in sorted(self.topics):
            i = self.topics[t]
            lines.append(f'  {t:40s} {i.type:40s} {i.count:8d}')
        lines += [f'  note: {p}' for p in self.problems]
        return '\n'.join(lines)
