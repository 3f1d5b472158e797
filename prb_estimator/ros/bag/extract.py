"""
Topics of a bag as time series in prb_base, for the report, the coverage and calibration.

A :class:`BagIndex` reads a bag once: every message's CDR bytes with its log time, and (read from
the bytes, not decoded) the header stamp and frame id of the stamped ones. A message is decoded
only when a sample needs its value, and kept; so a report that samples a few hundred marked
frames of a long 100 Hz recording decodes a few thousand messages, not all of them.
:func:`bag_index` keeps the last bag's index for the next caller in the process (the demo's
reports and coverage read one bag), as long as its files are unchanged.

Vectors in `world` are taken into prb_base with the options' `base_pose`; other unknown frames
are left out (and said so in the notes).
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from msg_adapters import geometry as geo
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.core.bagfile.topics import WRENCH_STAMPED, detect_namespace, indexed, resolve
from prb_estimator.core.evaluation.report import ReportOptions
from prb_estimator.core.evaluation.sampling import LazyValues, Series
from prb_estimator.ros.bag.reader import BagReader, cdr_header, has_header, msg_class

# types no report, coverage or calibration reads: their topics are read only when asked for
BULKY_TYPES = frozenset({'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage',
                         'sensor_msgs/msg/PointCloud2'})


class _Topic:
    """One topic's messages: log times, CDR bytes and, made on first use, stamps and frames."""

    def __init__(self, name: str, msgtype: str):
        self.name, self.type = name, msgtype
        self.logs: list = []
        self.data: list = []
        self.log = None                 # (n,) int64, once the bag is read
        self.stamp = None               # (n,) int64 header stamps (log time where none)
        self.frame = None               # frame ids ('' where none)
        self.decoded: dict = {}         # index → message, None: it cannot be decoded
        self.bad = 0                    # messages that could not be decoded

    def finish(self) -> None:
        self.log = np.asarray(self.logs, dtype=np.int64)
        self.logs = None

    def headers(self) -> None:
        """Read the header stamps and frame ids from the bytes (decoding what is not plain CDR)."""
        if self.stamp is not None:
            return
        stamps, frames = self.log.copy(), [''] * len(self.log)
        if has_header(self.type):
            for k, d in enumerate(self.data):
                h = cdr_header(d)
                if h is None:           # not plain CDR: the decoder reads it
                    m = _header_msg(self, k)
                    if m is None:
                        continue
                    h = (int(m.stamp.sec) * 1_000_000_000 + int(m.stamp.nanosec), m.frame_id)
                stamps[k], frames[k] = h
        self.stamp, self.frame = stamps, frames


def _header_msg(topic: '_Topic', k: int):
    m = topic_message(topic, k)
    if m is None:
        return None
    return m if topic.type == 'std_msgs/msg/Header' else m.header


def topic_message(topic: '_Topic', k: int):
    """Return message k of a topic decoded (kept), None when it cannot be decoded."""
    from rclpy.serialization import deserialize_message
    k = int(k)
    if k in topic.decoded:
        return topic.decoded[k]
    m = None
    try:
        m = deserialize_message(bytes(topic.data[k]), msg_class(topic.type))
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types for bad CDR
        topic.bad += 1
        if topic.bad == 1:
            topic.first_error = str(exc)
    topic.decoded[k] = m
    return m


class BagIndex:
    """
    A bag's messages by topic, read once, decoded on demand.

    `topics` and `unknown_types` as :class:`~prb_estimator.ros.bag.reader.BagReader` lists them;
    `truncated` and :attr:`problems` say what could not be read.
    """

    def __init__(self, path, allow_truncated: bool = True, topics=None):
        """
        Read the bag at `path`: the topics in `topics`, by default every topic of a known type.

        Types in BULKY_TYPES are left out by default; a topic not read at first is read (in a pass
        of its own) when asked for.
        """
        self.path = Path(path)
        self.allow_truncated = allow_truncated
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        with BagReader(self.path, allow_truncated=allow_truncated) as reader:
            self.topics = reader.topics
            self.unknown_types = dict(reader.unknown_types)
            if topics is None:
                topics = [t for t, i in self.topics.items() if i.type not in BULKY_TYPES]
            self._read(reader, [t for t in dict.fromkeys(topics)
                                if t in self.topics and t not in self.unknown_types])
            self.truncated = reader.truncated
            self._reader_problems = list(reader.problems)

    def _read(self, reader: BagReader, topics) -> None:
        got = {t: _Topic(t, self.topics[t].type) for t in topics}
        for t, _ty, log_ns, data in reader.raw(topics):
            tp = got[t]
            tp.logs.append(log_ns)
            tp.data.append(data)
        for tp in got.values():
            tp.finish()
        self._topics.update(got)

    def prefetch(self, topics) -> None:
        """Read the topics of `topics` not read yet, in one pass over the bag."""
        with self._lock:
            self._prefetch(topics)

    def _prefetch(self, topics) -> None:
        todo = [t for t in dict.fromkeys(topics) if t not in self._topics and t in self.topics
                and t not in self.unknown_types]
        if not todo:
            return
        with BagReader(self.path, allow_truncated=self.allow_truncated) as reader:
            self._read(reader, todo)
            self.truncated = self.truncated or reader.truncated
            self._reader_problems += [p for p in reader.problems
                                      if p not in self._reader_problems]

    def _topic(self, name: str) -> _Topic:
        with self._lock:
            tp = self._topics.get(name)
            if tp is None:
                if name in self.unknown_types:
                    raise BagError(f'{name} has type {self.unknown_types[name]}, which this '
                                   'install cannot decode (not a ROS 2 Jazzy interface package '
                                   'here)')
                if name not in self.topics:
                    raise BagError(f'{self.path} has no topic {name}')
                self._prefetch([name])
                tp = self._topics[name]
            return tp

    @property
    def problems(self) -> list:
        """Return what could not be read or decoded (so far: messages are decoded on demand)."""
        return self.problems_of(None)

    def problems_of(self, topics) -> list:
        """Return what could not be read, and decoded of `topics` (None: of every topic)."""
        out = list(self._reader_problems)
        for t, tp in self._topics.items():
            if topics is not None and t not in topics:
                continue
            if tp.bad:
                out.append(f'{t}: a message could not be decoded as {tp.type} '
                           f'({getattr(tp, "first_error", "")})')
            if tp.bad > 1:
                out.append(f'{t}: {tp.bad} messages could not be decoded and were skipped')
        return out

    def type_of(self, topic: str) -> str | None:
        info = self.topics.get(topic)
        return info.type if info else None

    def log(self, topic: str) -> np.ndarray:
        """Return the log times (ns) of a topic's messages, in log order."""
        return self._topic(topic).log

    def headers(self, topic: str) -> tuple[np.ndarray, list]:
        """Return the header stamps (ns; the log time where a message has none) and frame ids."""
        tp = self._topic(topic)
        with self._lock:
            tp.headers()
        return tp.stamp, tp.frame

    def message(self, topic: str, k: int):
        """Return message k of `topic` decoded (None when it cannot be decoded)."""
        tp = self._topic(topic)
        with self._lock:
            return topic_message(tp, k)

    def decoded(self, topic: str) -> int:
        """Count the topic's messages decoded so far (0 for a topic not read)."""
        tp = self._topics.get(topic)
        return 0 if tp is None else len(tp.decoded)

    def messages(self, topic: str) -> LazyValues:
        """Return the topic's messages, each decoded on first use (None: cannot be decoded)."""
        tp = self._topic(topic)
        return LazyValues(len(tp.log), lambda k: self.message(topic, k))


_CACHE_LOCK = threading.Lock()
_CACHED: list = []              # [(key, BagIndex)]: the last bag read through bag_index


def _files_key(path: Path) -> tuple:
    """Return what identifies a bag's content: its path and its files' sizes and times."""
    p = path.resolve()
    files = [p] if p.is_file() else sorted(f for f in p.iterdir() if f.is_file())
    return (str(p),) + tuple((f.name, st.st_size, st.st_mtime_ns)
                             for f in files for st in [f.stat()])


def bag_index(path) -> BagIndex:
    """
    Return the :class:`BagIndex` of the bag at `path` (truncated bags salvaged).

    The last one is kept for the next call with the same, unchanged bag.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag {path} does not exist')
    key = _files_key(path)
    with _CACHE_LOCK:
        if _CACHED and _CACHED[0][0] == key:
            return _CACHED[0][1]
    index = BagIndex(path)
    with _CACHE_LOCK:
        _CACHED[:] = [(key, index)]
    return index


def forget_bag_index() -> None:
    """Drop the kept index (its memory)."""
    with _CACHE_LOCK:
        _CACHED.clear()


class BagTopics:
    """Topics of a bag as Series in prb_base, decoded where used; notes what was left out."""

    def __init__(self, index: BagIndex, opts: ReportOptions):
        self.index, self.opts = index, opts
        self.notes: list[str] = []
        self.used: set[str] = set()             # the topics read through this (their notes)
        self._seen: set[str] = set()
        self.ns = detect_namespace(index.topics) if opts.namespace is None else opts.namespace
        p, R = geo.pose7_to_np(opts.base_pose)
        self.base_p, self.base_R = p, R

    def topic(self, rel: str, msgtype: str) -> str | None:
        """Return the bag topic for a relative name: in the namespace, else at the root."""
        for ns in (self.ns, ''):
            t = resolve(rel, ns)
            ty = self.index.type_of(t)
            if ty is not None:
                if ty != msgtype:
                    self.notes.append(f'{t} has type {ty}, expected {msgtype}: not used')
                    return None
                return t
        return None

    def indexed(self, rel: str) -> dict[int, str]:
        """Return {i: topic} of the WrenchStamped topics matching `rel` with its `{i}`."""
        topics = self.index.topics
        found = indexed(rel, topics, self.ns) or indexed(rel, topics, '')
        out = {}
        for i, t in found.items():
            if self.index.type_of(t) != WRENCH_STAMPED:
                self.notes.append(f'{t} has type {self.index.type_of(t)}, expected '
                                  f'{WRENCH_STAMPED}: not used')
            else:
                out[i] = t
        return out

    def _frame_ok(self, topic: str, frame: str) -> bool:
        if frame in ('prb_base', '', 'world'):
            return True
        key = f'frame:{topic}:{frame}'
        if key not in self._seen:
            self._seen.add(key)
            self.notes.append(f'{topic}: frame {frame!r} is neither prb_base nor world: those '
                              'messages are left out')
        return False

    def _series(self, topic: str, filter_frames: bool, convert) -> Series:
        """Return the topic as a lazy series: convert(message, frame) → value (None: unusable)."""
        self.used.add(topic)
        log = self.index.log(topic)
        stamp, frames = self.index.headers(topic)
        keep = np.arange(len(log))
        if filter_frames:
            keep = np.array([k for k in keep if self._frame_ok(topic, frames[k])], dtype=np.int64)

        def load(j):
            k = int(keep[j])
            m = self.index.message(topic, k)
            return None if m is None else convert(m, frames[k])
        return Series(topic, log[keep], stamp[keep], LazyValues(len(keep), load))

    def vectors(self, topic: str, kind: str, sign: float = 1.0, R=None) -> Series:
        """Return WrenchStamped (kind 'force') or PoseStamped (position) as prb_base vectors."""
        base_p, base_R = self.base_p, self.base_R
        if kind == 'force':
            def convert(m, frame):
                v, _ = geo.wrench_to_np(m)
                if R is not None:                      # a sensor: its own frame
                    return sign * (R @ v)
                return sign * (base_R.T @ v if frame == 'world' else v)
            return self._series(topic, R is None, convert)

        def position(m, frame):
            v, _ = geo.pose_to_np(m.pose)
            return base_R.T @ (v - base_p) if frame == 'world' else v
        return self._series(topic, True, position)

    def shapes(self, topic: str) -> Series:
        """Return Path messages as prb_base point arrays (short or non-finite paths unusable)."""
        base_p, base_R = self.base_p, self.base_R

        def convert(m, frame):
            P, _ = geo.path_to_np(m)
            if len(P) < 2 or not np.all(np.isfinite(P)):
                return None
            return (P - base_p) @ base_R if frame == 'world' else P
        return self._series(topic, True, convert)

    def stamps(self, topic: str) -> Series:
        """Return the header stamps of a topic's messages, their frame ids as the values."""
        self.used.add(topic)
        stamp, frames = self.index.headers(topic)
        return Series(topic, self.index.log(topic), stamp, list(frames))

    def messages(self, topic: str) -> Series:
        """Return a topic's messages as a lazy series of the messages themselves."""
        self.used.add(topic)
        stamp, _ = self.index.headers(topic)
        return Series(topic, self.index.log(topic), stamp, self.index.messages(topic))
