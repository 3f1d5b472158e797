"""GSV-6/GSV-8 serial protocol: frame codecs, command builders and a streaming parser.

Pure Python (no serial port, no rclpy). Facts from ME-Meßsysteme's "GSV Communication Protocol
Specification GSV-6/GSV-8" (see /work/shared/design/gsv8-protocol.md):

    byte 0   0xAA start
    byte 1   header: bits 7:6 frame type (00 measurement, 01 response, 10 request),
             bits 5:4 interface (01 serial, 11 serial with checksum),
             bits 3:0 payload length (request/response) or channel count − 1 (measurement)
    byte 2   measurement: status; response: error code; request: command number
    ...      payload, big-endian
    opt.     checksum (interface bits 11): CRC-16/MODBUS low byte first on measurement frames,
             CRC-8 (poly 0x07, init 0) on request/response frames; covers all bytes but 0xAA,
             0x85 and the checksum
    last     0x85 end

Measurement values are decoded to mV/V: float32 frames carry scaled values (normalised raw ×
UserScale + UserOffset, mV/V with the default scale); integer frames are binary offset and are
converted with (raw − 0x8000) · 1.05 / 2^15 · input range (int16; int24 likewise with 2^23).
"""
from __future__ import annotations

import struct
from typing import Iterable, NamedTuple, Optional, Sequence

START = 0xAA
END = 0x85

# frame types (header bits 7:6)
MEASUREMENT, RESPONSE, REQUEST = 0, 1, 2
# interface field (header bits 5:4)
IFACE_SERIAL, IFACE_SERIAL_CRC = 0b01, 0b11

# data types (status bits 6:4)
INT16, INT24, FLOAT32 = 1, 2, 3
DATA_TYPE_NAMES = {INT16: 'int16', INT24: 'int24', FLOAT32: 'float32'}
DATA_TYPE_BY_NAME = {v: k for k, v in DATA_TYPE_NAMES.items()}
VALUE_SIZE = {INT16: 2, INT24: 3, FLOAT32: 4}
MAX_RATE = {INT16: 48000.0, INT24: 24000.0, FLOAT32: 12000.0}   # frames/s (device maximum)

STATUS_SERIAL = 0x80           # status bit 7: always 1 on serial
STATUS_MULTI_AXIS_ERROR = 0x02
STATUS_SATURATION = 0x01

MAX_CHANNELS = 8               # GSV-8
DEFAULT_INPUT_RANGE = 3.5      # mV/V
INT_FULL_SCALE = 1.05          # integer full scale is 1.05 × input range

# command numbers
CMD_STOP_TRANSMISSION = 0x23
CMD_START_TRANSMISSION = 0x24
CMD_GET_VALUE = 0x3B
CMD_SET_ZERO = 0x0C
CMD_READ_USER_SCALE = 0x14
CMD_WRITE_USER_SCALE = 0x15
CMD_READ_DATA_RATE = 0x8A
CMD_WRITE_DATA_RATE = 0x8B
CMD_READ_USER_OFFSET = 0x9A
CMD_WRITE_USER_OFFSET = 0x9B
CMD_SET_TX_MODE = 0x81
CMD_SET_TX_MAPPING = 0x4A
CMD_SET_INPUT_TYPE = 0xA3
CMD_GET_LAST_VALUE_ERROR = 0x43
CMD_GET_LAST_PROTOCOL_ERROR = 0x42

COMMAND_NAMES = {
    CMD_STOP_TRANSMISSION: 'StopTransmission', CMD_START_TRANSMISSION: 'StartTransmission',
    CMD_GET_VALUE: 'GetValue', CMD_SET_ZERO: 'SetZero', CMD_READ_USER_SCALE: 'ReadUserScale',
    CMD_WRITE_USER_SCALE: 'WriteUserScale', CMD_READ_DATA_RATE: 'ReadDataRate',
    CMD_WRITE_DATA_RATE: 'WriteDataRate', CMD_READ_USER_OFFSET: 'ReadUserOffset',
    CMD_WRITE_USER_OFFSET: 'WriteUserOffset', CMD_SET_TX_MODE: 'SetTXMode',
    CMD_SET_TX_MAPPING: 'SetTXmapping', CMD_SET_INPUT_TYPE: 'SetInputType',
    CMD_GET_LAST_VALUE_ERROR: 'GetLastValueError', CMD_GET_LAST_PROTOCOL_ERROR: 'GetLastProtokollError',
}

# response error codes we name ourselves (the full list is on pp. 17–18 of the specification)
ERR_OK = 0x00


class ProtocolError(ValueError):
    """A frame or command cannot be built from the given arguments."""


# --------------------------------------------------------------------------------- checksums

def _crc16_table() -> list:
    table = []
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1   # 0xA001 = 0x8005 reflected
        table.append(crc)
    return table


def _crc8_table() -> list:
    table = []
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC16 = _crc16_table()
_CRC8 = _crc8_table()
_CRC16_WORD = None   # 65536-entry table: two bytes per step (built on first use)


def crc16_modbus(data, crc: int = 0xFFFF) -> int:
    """CRC-16/MODBUS (poly 0x8005 reflected, init 0xFFFF, no final xor). Check: 0x4B37."""
    t = _CRC16
    for b in data:
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def crc8(data, crc: int = 0x00) -> int:
    """CRC-8 (poly 0x07, init 0x00, no reflection, no final xor). Check: 0xF4."""
    t = _CRC8
    for b in data:
        crc = t[crc ^ b]
    return crc


def _word_table() -> list:
    global _CRC16_WORD
    if _CRC16_WORD is None:
        t = _CRC16
        out = [0] * 65536
        for x in range(65536):
            c = (x >> 8) ^ t[x & 0xFF]
            out[x] = (c >> 8) ^ t[c & 0xFF]
        _CRC16_WORD = out
    return _CRC16_WORD


_WORD_STRUCTS: dict = {}


def _crc16_residue_ok(buf, start: int, length: int) -> bool:
    """True when CRC-16/MODBUS over buf[start:start+length] (data followed by its CRC, low byte
    first) leaves residue 0, i.e. the checksum is right. Processes 16 bits per table lookup."""
    wt = _CRC16_WORD or _word_table()
    n2 = length >> 1
    s = _WORD_STRUCTS.get(n2)
    if s is None:
        s = _WORD_STRUCTS[n2] = struct.Struct('<%dH' % n2)
    crc = 0xFFFF
    for w in s.unpack_from(buf, start):
        crc = wt[crc ^ w]
    if length & 1:
        crc = (crc >> 8) ^ _CRC16[(crc ^ buf[start + length - 1]) & 0xFF]
    return crc == 0


# ------------------------------------------------------------------------------------ frames

class MeasurementFrame(NamedTuple):
    """One measurement frame: channel values in mV/V (lowest channel first) and the status byte."""

    values: tuple
    status: int
    checksum: bool = False

    @property
    def data_type(self) -> int:
        return (self.status >> 4) & 0x07

    @property
    def channels(self) -> int:
        return len(self.values)

    @property
    def saturated(self) -> bool:
        return bool(self.status & STATUS_SATURATION)

    @property
    def multi_axis_error(self) -> bool:
        return bool(self.status & STATUS_MULTI_AXIS_ERROR)


class ResponseFrame(NamedTuple):
    """A response: error code (0 = OK) and payload bytes."""

    error: int
    payload: bytes
    checksum: bool = False

    @property
    def ok(self) -> bool:
        return self.error == ERR_OK

    def float_value(self) -> float:
        """The payload as one big-endian float32 (ReadDataRate, ReadUserScale, ...)."""
        if len(self.payload) != 4:
            raise ProtocolError(f'response payload has {len(self.payload)} bytes, a float32 needs 4')
        return struct.unpack('>f', self.payload)[0]


class RequestFrame(NamedTuple):
    """A request (what the PC sends): command number and payload bytes."""

    command: int
    payload: bytes
    checksum: bool = False

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f'0x{self.command:02X}')


def _int_scale(data_type: int, input_range: float) -> tuple:
    if data_type == INT16:
        return 0x8000, INT_FULL_SCALE / 2 ** 15 * input_range
    return 0x800000, INT_FULL_SCALE / 2 ** 23 * input_range


def encode_measurement(values: Sequence[float], data_type: int = FLOAT32, *, checksum: bool = False,
                       saturated: bool = False, multi_axis_error: bool = False,
                       input_range: float = DEFAULT_INPUT_RANGE) -> bytes:
    """Build a measurement frame from channel values in mV/V. Integer types are clipped to their
    code range (and should then carry `saturated`)."""
    n = len(values)
    if not 1 <= n <= MAX_CHANNELS:
        raise ProtocolError(f'a measurement frame carries 1..{MAX_CHANNELS} channels, got {n}')
    if data_type not in VALUE_SIZE:
        raise ProtocolError(f'unknown data type {data_type!r} (1 int16, 2 int24, 3 float32)')
    status = STATUS_SERIAL | (data_type << 4)
    if multi_axis_error:
        status |= STATUS_MULTI_AXIS_ERROR
    if saturated:
        status |= STATUS_SATURATION
    iface = IFACE_SERIAL_CRC if checksum else IFACE_SERIAL
    body = bytearray((((MEASUREMENT << 6) | (iface << 4) | (n - 1)), status))
    if data_type == FLOAT32:
        body += struct.pack('>%df' % n, *values)
    else:
        offset, k = _int_scale(data_type, input_range)
        top = 2 * offset - 1
        codes = [min(top, max(0, int(round(v / k)) + offset)) for v in values]
        if data_type == INT16:
            body += struct.pack('>%dH' % n, *codes)
        else:
            for c in codes:
                body += c.to_bytes(3, 'big')
    if checksum:
        body += crc16_modbus(body).to_bytes(2, 'little')
    return bytes((START,)) + bytes(body) + bytes((END,))


def _encode_short(ftype: int, third: int, payload: bytes, checksum: bool) -> bytes:
    payload = bytes(payload)
    if len(payload) > 15:
        raise ProtocolError(f'payload of {len(payload)} bytes does not fit the 4-bit length field')
    if not 0 <= third <= 0xFF:
        raise ProtocolError(f'byte value {third} out of range')
    iface = IFACE_SERIAL_CRC if checksum else IFACE_SERIAL
    body = bytes(((ftype << 6) | (iface << 4) | len(payload), third)) + payload
    if checksum:
        body += bytes((crc8(body),))
    return bytes((START,)) + body + bytes((END,))


def encode_request(command: int, payload: bytes = b'', *, checksum: bool = False) -> bytes:
    return _encode_short(REQUEST, command, payload, checksum)


def encode_response(error: int = ERR_OK, payload: bytes = b'', *, checksum: bool = False) -> bytes:
    return _encode_short(RESPONSE, error, payload, checksum)


# ---------------------------------------------------------------------------- command builders

def _channel(ch: int, allow_all: bool = False) -> int:
    lo = 0 if allow_all else 1
    if not isinstance(ch, int) or not lo <= ch <= MAX_CHANNELS:
        raise ProtocolError(f'channel must be an integer in {lo}..{MAX_CHANNELS}, got {ch!r}')
    return ch


def _f32(v: float) -> bytes:
    v = float(v)
    if v != v or v in (float('inf'), float('-inf')):
        raise ProtocolError(f'value must be finite, got {v}')
    return struct.pack('>f', v)


def start_transmission(*, checksum: bool = False) -> bytes:
    """StartTransmission (volatile): AA 90 24 85."""
    return encode_request(CMD_START_TRANSMISSION, checksum=checksum)


def stop_transmission(*, checksum: bool = False) -> bytes:
    """StopTransmission (volatile): AA 90 23 85."""
    return encode_request(CMD_STOP_TRANSMISSION, checksum=checksum)


def get_value(*, checksum: bool = False) -> bytes:
    """GetValue: AA 90 3B 85; answered by one measurement frame (no response frame)."""
    return encode_request(CMD_GET_VALUE, checksum=checksum)


def read_data_rate(*, checksum: bool = False) -> bytes:
    """ReadDataRate: AA 90 8A 85; answered with a float32 in Hz."""
    return encode_request(CMD_READ_DATA_RATE, checksum=checksum)


def write_data_rate(rate_hz: float, *, checksum: bool = False) -> bytes:
    """WriteDataRate: AA 94 8B <float32 Hz> 85."""
    if not float(rate_hz) > 0:
        raise ProtocolError(f'data rate must be > 0 Hz, got {rate_hz}')
    return encode_request(CMD_WRITE_DATA_RATE, _f32(rate_hz), checksum=checksum)


def read_user_scale(channel: int, *, checksum: bool = False) -> bytes:
    """ReadUserScale: AA 91 14 ch 85 (channel 1..8)."""
    return encode_request(CMD_READ_USER_SCALE, bytes((_channel(channel),)), checksum=checksum)


def write_user_scale(channel: int, scale: float, *, checksum: bool = False) -> bytes:
    """WriteUserScale: AA 95 15 ch <float32> 85."""
    return encode_request(CMD_WRITE_USER_SCALE, bytes((_channel(channel),)) + _f32(scale), checksum=checksum)


def read_user_offset(channel: int, *, checksum: bool = False) -> bytes:
    """ReadUserOffset: AA 91 9A ch 85."""
    return encode_request(CMD_READ_USER_OFFSET, bytes((_channel(channel),)), checksum=checksum)


def write_user_offset(channel: int, offset: float, *, checksum: bool = False) -> bytes:
    """WriteUserOffset: AA 95 9B ch <float32> 85."""
    return encode_request(CMD_WRITE_USER_OFFSET, bytes((_channel(channel),)) + _f32(offset), checksum=checksum)


def set_zero(channel: int = 0, *, checksum: bool = False) -> bytes:
    """SetZero: AA 91 0C ch 85 (0 = all channels). Acts on the device and is stored
    non-volatile: callers must keep it opt-in."""
    return encode_request(CMD_SET_ZERO, bytes((_channel(channel, allow_all=True),)), checksum=checksum)


# SetTXMode / SetTXmapping: the command numbers and indices are from the specification; the
# payload layout (index uint8, value uint16 big-endian) is inferred, not seen in ME's scripts.
TX_MODE_INDEX_DATA_TYPE = 1
TX_MAPPING_INDEX_COUNT = 0


def set_tx_mode(data_type: int, *, checksum: bool = False) -> bytes:
    """SetTXMode index 1 = data type (1 int16, 2 int24, 3 float32): AA 93 81 01 00 dt 85."""
    if data_type not in VALUE_SIZE:
        raise ProtocolError(f'unknown data type {data_type!r} (1 int16, 2 int24, 3 float32)')
    return encode_request(CMD_SET_TX_MODE, struct.pack('>BH', TX_MODE_INDEX_DATA_TYPE, data_type),
                          checksum=checksum)


def set_tx_mapping(n_channels: int, *, checksum: bool = False) -> bytes:
    """SetTXmapping index 0 = number of channels sent (2..8 on USB): AA 93 4A 00 00 n 85."""
    if not isinstance(n_channels, int) or not 2 <= n_channels <= MAX_CHANNELS:
        raise ProtocolError(f'number of channels sent must be 2..{MAX_CHANNELS}, got {n_channels!r}')
    return encode_request(CMD_SET_TX_MAPPING, struct.pack('>BH', TX_MAPPING_INDEX_COUNT, n_channels),
                          checksum=checksum)


def decode_index_value(payload: bytes) -> tuple:
    """Inverse of the SetTXMode/SetTXmapping payload: (index, value)."""
    if len(payload) != 3:
        raise ProtocolError(f'index/value payload has 3 bytes, got {len(payload)}')
    return struct.unpack('>BH', payload)


# ------------------------------------------------------------------------------------ parser

class _Fmt(NamedTuple):
    length: int          # whole frame length in bytes
    kind: int            # MEASUREMENT / RESPONSE / REQUEST
    crc: bool
    unpack: object       # struct.Struct.unpack_from for float32/int16 values, else None
    n: int               # channels (measurement) or payload length
    dtype: int
    offset: int          # binary offset (integers)
    k: float             # scale to mV/V (integers)


class ParserStats:
    """Counters of a :class:`StreamParser` (all cumulative)."""

    __slots__ = ('bytes_in', 'measurements', 'responses', 'requests', 'resyncs', 'crc_errors',
                 'bytes_discarded')

    def __init__(self):
        for s in self.__slots__:
            setattr(self, s, 0)

    def as_dict(self) -> dict:
        return {s: getattr(self, s) for s in self.__slots__}

    def __repr__(self):
        return f'ParserStats({self.as_dict()})'


class StreamParser:
    """Finds GSV frames in an arbitrary byte stream.

    ``feed(data)`` returns the complete frames found so far (MeasurementFrame, ResponseFrame,
    RequestFrame) and keeps an incomplete tail for the next call. A candidate frame is accepted
    when its header and status are valid, its end byte is 0x85 and its checksum (if it carries
    one) is right; otherwise the parser advances one byte and searches for the next 0xAA, so a
    valid frame that follows garbage is never swallowed by a false candidate (for frames with a
    checksum). A frame without a checksum is refused when a checksummed frame starts inside it,
    and, unless it directly follows a frame (or a reset), when it is not followed by 0xAA (it is
    held until the next byte arrives); that makes false unchecked frames rare but, as with any
    unchecked framing, not impossible.

    Counters: ``resyncs`` counts runs of discarded bytes (one per loss of synchronisation),
    ``crc_errors`` candidates that were framed correctly but failed their checksum.
    """

    def __init__(self, input_range: float = DEFAULT_INPUT_RANGE, *, max_channels: int = MAX_CHANNELS,
                 kinds: Iterable[int] = (MEASUREMENT, RESPONSE, REQUEST), synced: bool = False):
        if not input_range > 0:
            raise ValueError(f'input range must be > 0 mV/V, got {input_range}')
        self.input_range = float(input_range)
        self.max_channels = int(max_channels)
        self.kinds = frozenset(kinds)
        self.stats = ParserStats()
        self._buf = bytearray()
        self._discarding = False   # inside a run of discarded bytes (for counting resyncs)
        # the next byte should start a frame: after a frame, after reset() of a quiet line, or
        # from the start when `synced` (a new parser may be joining a running stream)
        self._synced = bool(synced)
        self._fmts: dict = {}
        self._build_formats()

    # -- format table: key = header << 8 | third byte (the third byte only matters for measurements)
    def _build_formats(self):
        fm = self._fmts
        fm.clear()
        for crc in (False, True):
            iface = IFACE_SERIAL_CRC if crc else IFACE_SERIAL
            if MEASUREMENT in self.kinds:
                for n in range(1, self.max_channels + 1):
                    hdr = (MEASUREMENT << 6) | (iface << 4) | (n - 1)
                    for dt, size in VALUE_SIZE.items():
                        length = 4 + n * size + (2 if crc else 0)
                        if dt == FLOAT32:
                            unpack, off, k = struct.Struct('>%df' % n).unpack_from, 0, 1.0
                        else:
                            off, k = _int_scale(dt, self.input_range)
                            unpack = struct.Struct('>%dH' % n).unpack_from if dt == INT16 else None
                        f = _Fmt(length, MEASUREMENT, crc, unpack, n, dt, off, k)
                        base = STATUS_SERIAL | (dt << 4)
                        for flags in range(16):   # bits 3:0 (saturation, multi-axis, reserved)
                            fm[(hdr << 8) | base | flags] = f
            for kind in (RESPONSE, REQUEST):
                if kind not in self.kinds:
                    continue
                for n in range(16):
                    hdr = (kind << 6) | (iface << 4) | n
                    fm[hdr] = _Fmt(4 + n + (1 if crc else 0), kind, crc, None, n, 0, 0, 0.0)

    def reset(self, synced: bool = True) -> None:
        """Drop buffered bytes after flushing a quiet port (the next byte starts a frame, so
        `synced`); counters are kept. Use synced=False when joining a running stream."""
        self._buf.clear()
        self._discarding = False
        self._synced = bool(synced)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def _discard(self, nbytes: int) -> None:
        self._synced = False
        self.stats.bytes_discarded += nbytes
        if not self._discarding:
            self._discarding = True
            self.stats.resyncs += 1

    def _checked_frame_inside(self, buf, i: int, stop: int, n: int) -> int:
        """Look for a frame with a checksum starting at j, i < j < stop: returns the first j
        whose frame is complete in buf[:n] and valid, else -2 if one is still incomplete (its
        header is plausible), else -1."""
        fmts = self._fmts
        stop = min(stop, n - 1)
        pending = -1
        j = buf.find(0xAA, i + 1, stop)
        while 0 <= j < stop:
            if j + 3 > n:
                pending = -2                     # header not here yet
                break
            hdr = buf[j + 1]
            f = fmts.get(hdr) if hdr & 0xC0 else fmts.get((hdr << 8) | buf[j + 2])
            if f is not None and f.crc:
                if n - j < f.length:
                    pending = -2
                elif buf[j + f.length - 1] == 0x85:
                    if f.kind == MEASUREMENT:
                        good = _crc16_residue_ok(buf, j + 1, f.length - 2)
                    else:
                        good = crc8(memoryview(buf)[j + 1:j + f.length - 1]) == 0
                    if good:
                        return j
            j = buf.find(0xAA, j + 1, stop)
        return pending

    def feed(self, data, final: bool = False) -> list:
        """Append `data` (bytes-like) and return the list of frames completed by it. With
        `final`, the data ends the stream: an unchecked frame at its very end is not held back."""
        buf = self._buf
        buf += data
        self.stats.bytes_in += len(data)
        out = []
        append = out.append
        n = len(buf)
        pos = 0
        fmts = self._fmts
        find = buf.find
        st = self.stats
        while True:
            i = find(0xAA, pos)
            if i < 0:
                if n > pos:
                    self._discard(n - pos)
                pos = n
                break
            if i > pos:
                self._discard(i - pos)
                pos = i
            if n - i < 3:
                break
            hdr = buf[i + 1]
            if hdr & 0xC0:
                f = fmts.get(hdr)
            else:
                f = fmts.get((hdr << 8) | buf[i + 2])
            if f is None:
                self._discard(1)
                pos = i + 1
                continue
            length = f.length
            if n - i < length:
                # incomplete: wait for more bytes, unless a complete checksummed frame starts
                # inside the pending candidate (then the candidate was a false start)
                j = self._checked_frame_inside(buf, i, n, n)
                if j < 0:
                    pos = i
                    break
                self._discard(j - i)
                pos = j
                continue
            end = i + length
            if buf[end - 1] != 0x85:
                self._discard(1)
                pos = i + 1
                continue
            if f.crc:
                if f.kind == MEASUREMENT:
                    good = _crc16_residue_ok(buf, i + 1, length - 2)
                else:
                    good = crc8(memoryview(buf)[i + 1:end - 1]) == 0
                if not good:
                    st.crc_errors += 1
                    self._discard(1)
                    pos = i + 1
                    continue
            else:
                # no checksum. Not right after a frame (stream start, garbage): only trusted when
                # followed by a frame start, so wait for the next byte. Overlapping a frame whose
                # checksum is right: the checked frame wins, this was a false start.
                if buf.find(0xAA, i + 1, end) >= 0:
                    j = self._checked_frame_inside(buf, i, end, n)
                    if j >= 0:
                        self._discard(1)
                        pos = i + 1
                        continue
                    if j == -2 and not final:     # decide when that checked frame is complete
                        pos = i
                        break
                if not self._synced:
                    if end == n and not final:
                        pos = i
                        break
                    if end < n and buf[end] != 0xAA:
                        self._discard(1)
                        pos = i + 1
                        continue
            if f.kind == MEASUREMENT:
                if f.unpack is not None:
                    vals = f.unpack(buf, i + 3)
                    if f.dtype != FLOAT32:
                        off, k = f.offset, f.k
                        vals = tuple([(v - off) * k for v in vals])
                else:   # int24
                    off, k = f.offset, f.k
                    vals = tuple([(int.from_bytes(buf[j:j + 3], 'big') - off) * k
                                  for j in range(i + 3, i + 3 + 3 * f.n, 3)])
                append(MeasurementFrame(vals, buf[i + 2], f.crc))
                st.measurements += 1
            elif f.kind == RESPONSE:
                append(ResponseFrame(buf[i + 2], bytes(buf[i + 3:i + 3 + f.n]), f.crc))
                st.responses += 1
            else:
                append(RequestFrame(buf[i + 2], bytes(buf[i + 3:i + 3 + f.n]), f.crc))
                st.requests += 1
            self._discarding = False
            self._synced = True
            pos = end
        if pos:
            del buf[:pos]
        return out


def iter_frames(chunks: Iterable, parser: Optional['StreamParser'] = None):
    """Generator over the frames in an iterable of byte chunks (e.g. reads from a file)."""
    parser = parser or StreamParser()
    for chunk in chunks:
        yield from parser.feed(chunk)


def parse_all(data, **kw) -> list:
    """Frames in one complete byte string (convenience for tests and tools)."""
    return StreamParser(**kw).feed(data, final=True)
