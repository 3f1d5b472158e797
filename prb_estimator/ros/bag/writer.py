"""
Write rosbag2 bags (mcap by default) without a ROS install, as Jazzy's `ros2 bag record`.

The bags are written through rosbags. Every connection carries its message definition and RIHS01
type hash from the ROS 2 Jazzy type store, and the publishers' offered QoS, so that `ros2 bag info`
/ `ros2 bag play` read the bag. Like rosbag2_storage_mcap on Jazzy, each mcap channel also holds
its `topic_type_hash`, each message its publish time (the publisher's source timestamp when known,
else its log time), and metadata.yaml says `ros_distro: jazzy`. ``compression='zstd'`` compresses
the mcap chunks (the storage-level compression of `ros2 bag record --storage-preset-profile
zstd_fast`; metadata then names no file or message compression, as rosbag2's does). Data are CDR
bytes (what an rclpy raw subscription receives, or ``rclpy.serialization.serialize_message``).
"""
from __future__ import annotations

import threading
from io import BytesIO
from pathlib import Path

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from prb_estimator.core.bagfile.errors import BagError

_TYPESTORE = None
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
COMPRESSIONS = ('none', 'zstd')
ROS_DISTRO = 'jazzy'


def typestore():
    """Return the ROS 2 Jazzy type store, loaded once: message definitions and hashes."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _time(ns: int) -> QosTime:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return QosTime(sec, nsec)


def qos_from_profile(profile) -> Qos:
    """
    Convert an rclpy QoSProfile (for example a publisher's) to rosbags Qos.

    A publisher's profile comes from get_publishers_info_by_topic.
    """
    def enum(cls, value, default):
        try:
            return cls[value.name]
        except (KeyError, AttributeError):
            try:
                return cls(int(value))
            except (ValueError, TypeError):
                return default
    return Qos(history=enum(QosHistory, profile.history, QosHistory.UNKNOWN),
               depth=int(profile.depth),
               reliability=enum(QosReliability, profile.reliability, QosReliability.UNKNOWN),
               durability=enum(QosDurability, profile.durability, QosDurability.UNKNOWN),
               deadline=_time(profile.deadline.nanoseconds),
               lifespan=_time(profile.lifespan.nanoseconds),
               liveliness=enum(QosLiveliness, profile.liveliness, QosLiveliness.UNKNOWN),
               liveliness_lease_duration=_time(profile.liveliness_lease_duration.nanoseconds),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def default_qos(reliable: bool = True, transient_local: bool = False, depth: int = 10) -> Qos:
    """Return what rclpy's publishers offer by default (infinite deadlines), for offline bags."""
    inf = _time(9223372036854775807)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE, inf,
               inf, QosLiveliness.AUTOMATIC, inf, False)


class BagWriter:
    """A rosbag2 bag being written; thread-safe. ``path`` is the bag directory (must not exist)."""

    def __init__(self, path, storage: str = 'mcap', custom_data: dict | None = None,
                 compression: str = 'none'):
        if storage not in STORAGES:
            raise BagError(f'storage must be one of {sorted(STORAGES)}, got {storage!r}')
        if compression not in COMPRESSIONS:
            raise BagError(f'compression must be one of {", ".join(COMPRESSIONS)}, got '
                           f'{compression!r}')
        if compression != 'none' and storage != 'mcap':
            raise BagError('zstd chunk compression needs the mcap storage')
        self.path = Path(path)
        self._lock = threading.Lock()
        self._publish_ns = None
        try:
            self._w = Writer(self.path, version=Writer.VERSION_LATEST,
                             storage_plugin=STORAGES[storage])
            if compression == 'zstd':
                self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            for k, v in (custom_data or {}).items():
                self._w.set_custom_data(str(k), str(v))
            self._w.open()
        except WriterError as exc:
            raise BagError(f'cannot create bag {self.path}: {exc}') from exc
        if storage == 'mcap':
            self._as_jazzy_mcap(self._w.storage)
        self._conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.bytes = 0
        self.closed = False

    def _as_jazzy_mcap(self, st) -> None:
        """
        Make a rosbags McapWriter write what rosbag2_storage_mcap on Jazzy writes.

        What rosbag2_storage_mcap on Jazzy writes and rosbags 0.11 does not: the channel's
        topic_type_hash metadata, the message's publish time, ros_distro in the summary's copy of
        the metadata. Wraps methods of rosbags' McapWriter instance (its record layout is mcap's).
        """
        from rosbags.rosbag2 import storage_mcap as sm
        add_connection, close = st.add_connection, st.close

        def add_connection_with_hash(connection, offered_qos_profiles):
            add_connection(connection, offered_qos_profiles)
            ch = st.channels[-1]
            meta = BytesIO()
            sm.write_string(meta, 'offered_qos_profiles')
            sm.write_string(meta, offered_qos_profiles)
            sm.write_string(meta, 'topic_type_hash')
            sm.write_string(meta, connection.digest)
            st.channels[-1] = ch._replace(metadata=meta.getvalue())
            # the channel record already in the pending chunk: rewrite it with the new metadata
            bio = st.chunk.bio
            data = bio.getvalue()
            old_rec, new_rec = BytesIO(), BytesIO()
            sm.write_channel(old_rec, ch, st.schemas)
            sm.write_channel(new_rec, st.channels[-1], st.schemas)
            if data.endswith(old_rec.getvalue()):
                bio.seek(len(data) - len(old_rec.getvalue()))
                bio.truncate()
                bio.write(new_rec.getvalue())

        def write_with_publish_time(connection, timestamp, data):
            publish = self._publish_ns if self._publish_ns is not None else timestamp
            st.message_start_time = min(timestamp, st.message_start_time)
            st.message_end_time = max(timestamp, st.message_end_time)
            st.channel_stats[connection.id] += 1
            st.chunk.message_start_time = min(timestamp, st.chunk.message_start_time)
            st.chunk.message_end_time = max(timestamp, st.chunk.message_end_time)
            st.chunk.msgs[connection.id].append((timestamp, st.chunk.bio.tell()))
            rec = BytesIO()
            sm.write_uint16(rec, connection.id)
            sm.write_uint32(rec, 0)
            sm.write_uint64(rec, timestamp)          # log time
            sm.write_uint64(rec, int(publish))       # publish time
            rec.write(data)
            sm.write_record(st.chunk.bio, 0x05, rec)
            if st.chunk.bio.tell() > 2 ** 20:
                st.close_chunk()

        def close_as_jazzy(version, metadata):
            close(version, metadata.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}'))

        st.add_connection = add_connection_with_hash
        st.write = write_with_publish_time
        st.close = close_as_jazzy

    def has(self, topic: str) -> bool:
        return topic in self._conns

    def add_topic(self, topic: str, msgtype: str, qos=(), msgdef: str | None = None,
                  digest: str | None = None) -> None:
        """
        Declare a topic (once).

        The definition comes from the Jazzy type store unless both msgdef and digest are given (a
        copy from another bag).
        """
        with self._lock:
            if topic in self._conns:
                return
            kw = {'msgdef': msgdef,
                  'rihs01': digest} if msgdef and digest else {'typestore': typestore()}
            if 'typestore' in kw and msgtype not in typestore().fielddefs:
                raise BagError(f'type {msgtype!r} of {topic} is not a ROS 2 Jazzy standard type; '
                               'its message definition is unknown')
            try:
                self._conns[topic] = self._w.add_connection(topic, msgtype,
                                                            offered_qos_profiles=list(qos), **kw)
            except WriterError as exc:
                raise BagError(f'cannot add {topic} ({msgtype}): {exc}') from exc
            self.counts[topic] = 0

    def write(self, topic: str, data: bytes, log_ns: int, publish_ns: int | None = None) -> None:
        """
        Write one message: log time = reception, publish time = the publisher's send time.

        The publisher's send time when known (mcap only; else the log time).
        """
        with self._lock:
            if self.closed:
                return
            self._publish_ns = int(publish_ns) if publish_ns else None
            self._w.write(self._conns[topic], int(log_ns), data)
            self.counts[topic] += 1
            self.bytes += len(data)

    def flush(self) -> None:
        """
        Put the messages written so far on disk (mcap: close the pending chunk).

        A recording that is killed thus keeps them (salvaged by BagReader). Uses rosbags'
        McapWriter internals; a no-op for other storages.
        """
        with self._lock:
            st = getattr(self._w, 'storage', None)
            chunk = getattr(st, 'chunk', None)
            if chunk is None or not getattr(chunk, 'msgs', None):
                return
            st.close_chunk()
            st.bio.flush()

    def close(self) -> None:
        """Finish the file and write metadata.yaml (idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._w.close()
            meta = self.path / 'metadata.yaml'
            if meta.exists():
                meta.write_text(meta.read_text().replace('ros_distro: rosbags',
                                                         f'ros_distro: {ROS_DISTRO}'))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
