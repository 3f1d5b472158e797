"""
Messages kept in their serialized (CDR) form and refilled in bulk.

For topics published at the field's rate (up to 1 kHz): writing the doubles and stamps of a
nav_msgs/Path of 25 poses into its bytes costs a small fraction of building and serialising its
PoseStamped objects in Python.

A template serialises the message once with sentinel values in the fields to be filled, finds
each sentinel's byte offset (so the layout comes from the middleware's own serializer, whatever
its alignment rules), and checks a fill against a round trip through deserialize_message.
`Publisher.publish` accepts the bytes (rclpy publishes them raw); subscribers and bags see the
ordinary message.

The other way, :func:`magnetic_field_from_cdr` reads the one input that arrives at the field's
rate straight from the bytes of a raw subscription (no message object is built), and
:func:`path_length_from_cdr` and :func:`image_size_from_cdr` read the sizes of the two inputs that
can be large, so an oversized one is refused before it is deserialized.
"""
from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
import rosidl_parser.definition as idl
from sensor_msgs.msg import MagneticField

from msg_adapters import magnetic as mag, time as tm
from msg_adapters.geometry import header

_SEC, _NSEC = 0x7A5A5A31, 0x3C5A5A62          # stamp sentinels (bit patterns found nowhere else)


def sentinels(n: int) -> np.ndarray:
    """Return n distinct float64 values found nowhere else in a message (a template's slots)."""
    return 1.2345e200 * (1.0 + np.arange(n) * 2.0 ** -30)


def sentinel_stamp() -> Time:
    """Return the stamp a template's headers carry (found and refilled by CdrTemplate.fill)."""
    return Time(sec=_SEC, nanosec=_NSEC)


# plain CDR sizes (and alignments) of the basic types
_BASIC_SIZE = {'boolean': 1, 'octet': 1, 'char': 1, 'uint8': 1, 'int8': 1, 'uint16': 2,
               'int16': 2, 'uint32': 4, 'int32': 4, 'float': 4, 'uint64': 8, 'int64': 8,
               'double': 8}


def padding_offsets(msg) -> list | None:
    """
    Return the byte offsets of the alignment padding in `msg`'s plain little-endian CDR.

    Offsets count from the start of the serialized bytes (the 4-byte encapsulation first). The
    serializer leaves padding unwritten (whatever its buffer held), so a template zeroes it for
    bytes that do not depend on the serializer's memory. Walks the message's fields (basic types,
    strings, nested messages, arrays and sequences); None for anything else (wide strings).
    """
    pad = []

    def align(at: int, n: int) -> int:
        to = -(-at // n) * n
        pad.extend(range(at, to))
        return to

    def value(t, v, at: int) -> int:
        if isinstance(t, idl.BasicType):
            n = _BASIC_SIZE[t.typename]
            return align(at, n) + n
        if isinstance(t, idl.AbstractString) and not isinstance(t, idl.AbstractWString):
            return align(at, 4) + 4 + len(v.encode('utf-8')) + 1
        if isinstance(t, idl.NamespacedType):
            for name, ft in zip(v.__slots__, v.SLOT_TYPES):
                at = value(ft, getattr(v, name), at)
            return at
        if isinstance(t, (idl.AbstractSequence, idl.Array)):
            if isinstance(t, idl.AbstractSequence):
                at = align(at, 4) + 4
            if isinstance(t.value_type, idl.BasicType):
                n = _BASIC_SIZE[t.value_type.typename]
                return (align(at, n) if len(v) else at) + n * len(v)
            for e in v:
                at = value(t.value_type, e, at)
            return at
        raise KeyError(type(t).__name__)
    try:
        end = value(idl.NamespacedType([], 'msg'), msg, 0)
    except KeyError:
        return None
    return [4 + p for p in pad] + [end + 4]          # the end: a check of the walk's length


def _find_all(buf: bytes, pattern: bytes) -> list:
    out, i = [], buf.find(pattern)
    while i >= 0:
        out.append(i)
        i = buf.find(pattern, i + 1)
    return out


class CdrTemplate:
    """
    The serialized form of `msg` with sentinels in the fields to be filled.

    Its float64 fields hold `sentinels` (in fill order) and every header stamp holds the stamp
    sentinels (`stamped`; a message without a header, such as Float64MultiArray, has none).
    :meth:`fill` writes a stamp and the values and returns the bytes to publish.
    """

    def __init__(self, msg, sentinels: np.ndarray, stamped: bool = True):
        self.msg_type = type(msg)
        buf = bytes(serialize_message(msg))
        if buf[:2] != b'\x00\x01':
            raise RuntimeError(f'unexpected CDR encapsulation {buf[:4].hex()} (expected '
                               'little-endian CDR)')
        self.buf = bytearray(buf)
        # padding zeroed, when the walk over the fields accounts for every byte and the message
        # reads back the same
        pad = padding_offsets(msg)
        if pad is not None and pad[-1] == len(buf):
            for p in pad[:-1]:
                self.buf[p] = 0
            if deserialize_message(bytes(self.buf), self.msg_type) != deserialize_message(
                    buf, self.msg_type):
                self.buf = bytearray(buf)
        buf = bytes(self.buf)
        offsets = []
        for v in np.asarray(sentinels, dtype=float):
            hits = _find_all(buf, struct.pack('<d', v))
            if len(hits) != 1 or (hits[0] - 4) % 8:
                raise RuntimeError(f'{self.msg_type.__name__}: sentinel found {len(hits)} times')
            offsets.append(hits[0])
        sec = _find_all(buf, struct.pack('<i', _SEC))
        nsec = _find_all(buf, struct.pack('<I', _NSEC))
        if bool(sec) != stamped or len(sec) != len(nsec) or any(o % 4 for o in sec + nsec):
            raise RuntimeError(f'{self.msg_type.__name__}: stamp sentinels ' + (
                'not found once per header' if stamped else 'in a message without a header'))
        n8 = (len(self.buf) - 4) // 8
        # doubles sit at 4 + 8k
        self._f64 = np.frombuffer(self.buf, dtype='<f8', count=n8, offset=4)
        self._i32 = np.frombuffer(self.buf, dtype='<i4', count=len(self.buf) // 4)
        self._u32 = np.frombuffer(self.buf, dtype='<u4', count=len(self.buf) // 4)
        self._idx = (np.asarray(offsets, dtype=np.int64) - 4) // 8
        self._sec = np.asarray(sec, dtype=np.int64) // 4
        self._nsec = np.asarray(nsec, dtype=np.int64) // 4
        self.n_values = len(offsets)

    def fill(self, stamp: Time | None, values) -> bytes:
        """
        Return the message with every header stamp = `stamp` and the values in fill order.

        `stamp` None for a template without a header.
        """
        if stamp is not None:
            self._i32[self._sec] = stamp.sec
            self._u32[self._nsec] = stamp.nanosec
        self._f64[self._idx] = values
        return bytes(self.buf)

    def check(self, rng=None):
        """
        Fill with random values and deserialize: return (message, values, stamp).

        For a caller that compares them field by field (the tests do).
        """
        rng = rng or np.random.default_rng(0)
        v = rng.normal(size=self.n_values)
        stamp = Time(sec=int(rng.integers(0, 2**31 - 1)), nanosec=int(rng.integers(0, 10**9)))
        if not len(self._sec):
            stamp = None
        return deserialize_message(self.fill(stamp, v), self.msg_type), v, stamp


class CdrBlock:
    """
    Several templates' messages side by side in one buffer, filled together.

    Each message starts 4 bytes past a multiple of 8, so the float64 fields of every one (4 + 8k
    bytes from its start, CdrTemplate) are aligned words of the block: :attr:`words` (float64)
    and :attr:`ints` (int32, the stamps) view the same memory, so one indexed assignment fills a
    field of every message at once. A value stays in the block until written again.
    :meth:`messages` returns each message's bytes.
    """

    def __init__(self, templates: list):
        starts, end = [], 4
        for t in templates:
            starts.append(end)
            end += len(t.buf)
            end += (4 - end) % 8
        self.words = np.zeros(-(-end // 8), dtype='<f8')
        self.ints = self.words.view('<i4')
        raw = self.words.view(np.uint8)
        for at, t in zip(starts, templates):
            raw[at:at + len(t.buf)] = np.frombuffer(bytes(t.buf), dtype=np.uint8)
        whole = memoryview(raw)
        self._views = [whole[at:at + len(t.buf)] for at, t in zip(starts, templates)]
        # word index of each template's values (fill order), int32 index of its stamps
        self.slots = [(at + 4) // 8 + t._idx for at, t in zip(starts, templates)]
        self.sec_at = np.concatenate([at // 4 + t._sec for at, t in zip(starts, templates)]
                                     ).astype(np.int64)
        self.nsec_at = np.concatenate([at // 4 + t._nsec for at, t in zip(starts, templates)]
                                      ).astype(np.int64)

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Write one stamp (int32 seconds, uint32 nanoseconds below 1e9) into every header."""
        self.ints[self.sec_at] = sec
        self.ints[self.nsec_at] = nanosec

    def messages(self) -> list:
        """Return the bytes of every message, in the templates' order (copies)."""
        return [bytes(v) for v in self._views]


def _stamped_header(frame_id: str):
    return header(sentinel_stamp(), frame_id)


def wrench_stamped_template(frame_id: str) -> CdrTemplate:
    """WrenchStamped; values (force x, y, z, torque x, y, z)."""
    s = sentinels(6)
    msg = WrenchStamped(header=_stamped_header(frame_id))
    f, m = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, m.x, m.y, m.z = (float(v) for v in s)
    return CdrTemplate(msg, s)


def pose_stamped_template(frame_id: str) -> CdrTemplate:
    """PoseStamped; values (position x, y, z, quaternion x, y, z, w)."""
    s = sentinels(7)
    msg = PoseStamped(header=_stamped_header(frame_id))
    _set_pose(msg.pose, s)
    return CdrTemplate(msg, s)


def path_template(frame_id: str, n: int) -> CdrTemplate:
    """Path of n PoseStamped (each with the same header); values (n, 7): position, quaternion."""
    s = sentinels(7 * n)
    msg = Path(header=_stamped_header(frame_id),
               poses=[PoseStamped(header=_stamped_header(frame_id)) for _ in range(n)])
    for k, ps in enumerate(msg.poses):
        _set_pose(ps.pose, s[7 * k:7 * k + 7])
    return CdrTemplate(msg, s)


def matrix3_template(row_label: str = 'row', col_label: str = 'col') -> CdrTemplate:
    """
    Float64MultiArray of a 3×3 matrix, as magnetic.np_to_matrix3 builds it (no header).

    Values: the nine entries, row-major.
    """
    s = sentinels(9)
    return CdrTemplate(mag.np_to_matrix3(s.reshape(3, 3), row_label, col_label), s,
                       stamped=False)


def _set_pose(pose, v) -> None:
    p, q = pose.position, pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = (float(a) for a in v)


_CDR_BYTE_ORDER = {b'\x00\x00': '>', b'\x00\x01': '<'}      # CDR (XCDR1) big / little endian


def magnetic_field_from_cdr(raw: bytes) -> tuple[np.ndarray, str, int]:
    """
    Return (B (3,) T, frame_id, stamp ns) of a serialized sensor_msgs/MagneticField.

    Plain CDR (XCDR1, either byte order) is read in place: stamp (int32 sec, uint32 nanosec),
    frame_id (uint32 length with the NUL, the bytes), then the vector's three float64 aligned to 8
    from the start of the data; any other encapsulation goes through deserialize_message. Raises
    ValueError for bytes that are not a MagneticField.
    """
    order = _CDR_BYTE_ORDER.get(bytes(raw[:2]))
    if order is None:
        try:
            msg = deserialize_message(bytes(raw), MagneticField)
        except Exception as exc:            # rclpy raises its own error types for bad bytes
            raise ValueError(f'not a sensor_msgs/MagneticField: {exc}') from None
        return mag.field_to_np(msg), msg.header.frame_id, tm.stamp_to_ns(msg.header.stamp)
    n = len(raw)
    if n < 16:
        raise ValueError(f'not a sensor_msgs/MagneticField: {n} bytes')
    sec, nsec, slen = struct.unpack_from(order + 'iII', raw, 4)
    end = 16 + slen
    # doubles align to 8 from the data's start (offset 4)
    vec = 4 + ((end - 4 + 7) & ~7)
    if slen < 1 or vec + 24 + 72 > n or raw[end - 1] != 0 or nsec >= 1_000_000_000:
        raise ValueError(f'not a sensor_msgs/MagneticField: {n} bytes, frame_id of {slen}')
    try:
        frame = bytes(raw[16:end - 1]).decode('utf-8')
    except UnicodeDecodeError:
        raise ValueError('not a sensor_msgs/MagneticField: frame_id is not UTF-8') from None
    return np.array(struct.unpack_from(order + '3d', raw, vec)), frame, sec * 1_000_000_000 + nsec


def header_stamp_from_cdr(raw: bytes) -> int | None:
    """
    Return the stamp (ns) of a serialized message that begins with a std_msgs/Header.

    Plain CDR, either byte order (int32 sec, uint32 nanosec first), read in place; None for other
    bytes.
    """
    order = _CDR_BYTE_ORDER.get(bytes(raw[:2]))
    if order is None or len(raw) < 12:
        return None
    sec, nsec = struct.unpack_from(order + 'iI', raw, 4)
    return sec * 1_000_000_000 + nsec if nsec < 1_000_000_000 else None


def path_length_from_cdr(raw: bytes) -> int | None:
    """
    Return the number of poses of a serialized nav_msgs/Path, read before anything else of it.

    Plain CDR, either byte order (the header's stamp and frame_id, then the sequence length aligned
    to 4), read in place; None for other bytes.
    """
    order = _CDR_BYTE_ORDER.get(bytes(raw[:2]))
    if order is None or len(raw) < 16:
        return None
    slen = struct.unpack_from(order + 'I', raw, 12)[0]
    at = 4 + ((12 + slen + 3) & ~3)           # 4-aligned from the data's start (offset 4)
    if at + 4 > len(raw):
        return None
    return struct.unpack_from(order + 'I', raw, at)[0]


def image_size_from_cdr(raw: bytes) -> tuple[int, int, int, int, int] | None:
    """
    Return (stamp ns, width, height, step, data bytes) of a serialized sensor_msgs/Image.

    Plain CDR, either byte order, read in place without touching the pixels: the header (stamp,
    frame_id), height, width, encoding, is_bigendian, step and the data's length, each uint32
    aligned to 4 from the data's start (offset 4). None for bytes that are not laid out so.
    """
    order = _CDR_BYTE_ORDER.get(bytes(raw[:2]))
    n = len(raw)
    if order is None or n < 16:
        return None
    sec, nsec = struct.unpack_from(order + 'iI', raw, 4)
    at = 12

    def u32() -> int:
        nonlocal at
        at = 4 + ((at - 4 + 3) & ~3)
        if at + 4 > n:
            raise ValueError
        v = struct.unpack_from(order + 'I', raw, at)[0]
        at += 4
        return v
    try:
        skip = u32()                             # frame_id
        at += skip
        height, width = u32(), u32()
        skip = u32()                             # encoding
        at += skip + 1                           # and is_bigendian
        step, n_data = u32(), u32()
    except ValueError:
        return None
    if nsec >= 1_000_000_000 or at + n_data > n:
        return None
    return sec * 1_000_000_000 + nsec, width, height, step, n_data


def path_from_cdr(raw: bytes) -> tuple[np.ndarray, np.ndarray, str, int] | None:
    """
    Return (positions (n, 3), quaternions (n, 4) x y z w, frame_id, stamp ns) of a nav_msgs/Path.

    Plain CDR, either byte order, read in place (no message object per pose): the header, the
    pose count, then each PoseStamped's header (stamp, frame_id) and its seven float64 aligned to
    8 from the data's start. None for bytes that are not laid out so (the caller deserializes).
    """
    order = _CDR_BYTE_ORDER.get(bytes(raw[:2]))
    n_raw = len(raw)
    if order is None or n_raw < 16:
        return None
    sec, nsec, slen = struct.unpack_from(order + 'iII', raw, 4)
    at = 4 + ((12 + slen + 3) & ~3)
    if nsec >= 1_000_000_000 or slen < 1 or at + 4 > n_raw or raw[15 + slen] != 0:
        return None
    try:
        frame = bytes(raw[16:15 + slen]).decode('utf-8')
    except UnicodeDecodeError:
        return None
    n = struct.unpack_from(order + 'I', raw, at)[0]
    at += 4
    if n * 64 > n_raw - at:                    # a pose takes at least 64 bytes
        return None
    out = np.empty((n, 7))
    seven = order + '7d'
    for k in range(n):
        at = 4 + ((at - 4 + 3) & ~3)           # the pose's header: stamp, frame_id length
        if at + 12 > n_raw:
            return None
        flen = struct.unpack_from(order + 'I', raw, at + 8)[0]
        at = 4 + ((at + 12 + flen - 4 + 7) & ~7)
        if at + 56 > n_raw:
            return None
        out[k] = struct.unpack_from(seven, raw, at)
        at += 56
    return out[:, :3], out[:, 3:], frame, sec * 1_000_000_000 + nsec
