"""
GSV-6/GSV-8 serial protocol: frame codecs, command builders and a streaming parser.

Pure Python (no serial port, no rclpy). Facts from ME-Meßsysteme's "GSV Communication Protocol
Specification GSV-6/GSV-8" (see docs/gsv8-protocol.md):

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

Where the values come from. "seen": in bytes or code of ME-Systeme's own Python libraries
(gsv86lib 0.1.1 on PyPI, wrapped from ME's gsv8pypi_python3: command numbers, request layouts,
the error table, SetTXMode codes, GetInterface and GetMode decoding) or in the specification
excerpts of the design notes. "INFERRED": derived from the rules or chosen by us, never seen;
each such value says so where it is defined, and docs/gsv8-protocol.md (Still inferred) lists
them. The frame layouts of responses (AA 5n <error> <n bytes> 85) and serial measurements
(channels × (data type + 1) bytes) are those ME's parser (GSV6_Protocol.checkForCompleteFrame)
reads; the checksum variants come from the specification only (ME's parser refuses them).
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

# command numbers (all seen in ME's gsv86lib / gsv8pypi command table, GSV6_AnfrageCodes.py)
CMD_GET_INTERFACE = 0x01
CMD_SET_ZERO = 0x0C
CMD_READ_USER_SCALE = 0x14
CMD_WRITE_USER_SCALE = 0x15
CMD_GET_SERIAL_NO = 0x1F
CMD_STOP_TRANSMISSION = 0x23
CMD_START_TRANSMISSION = 0x24
CMD_GET_MODE = 0x26
CMD_SET_MODE = 0x27
CMD_GET_FIRMWARE_VERSION = 0x2B
CMD_GET_VALUE = 0x3B
CMD_GET_LAST_PROTOCOL_ERROR = 0x42   # from the specification (design notes), not in ME's table
CMD_GET_LAST_VALUE_ERROR = 0x43      # from the specification (design notes), not in ME's table
CMD_SET_TX_MAPPING = 0x4A            # from the specification (design notes), not in ME's table
CMD_GET_TX_MODE = 0x80
CMD_SET_TX_MODE = 0x81
CMD_READ_DATA_RATE = 0x8A
CMD_WRITE_DATA_RATE = 0x8B
CMD_READ_USER_OFFSET = 0x9A
CMD_WRITE_USER_OFFSET = 0x9B
CMD_GET_INPUT_TYPE = 0xA2
CMD_SET_INPUT_TYPE = 0xA3

COMMAND_NAMES = {
    CMD_GET_INTERFACE: 'GetInterface', CMD_SET_ZERO: 'SetZero',
    CMD_READ_USER_SCALE: 'ReadUserScale',
    CMD_WRITE_USER_SCALE: 'WriteUserScale', CMD_GET_SERIAL_NO: 'GetSerialNo',
    CMD_STOP_TRANSMISSION: 'StopTransmission', CMD_START_TRANSMISSION: 'StartTransmission',
    CMD_GET_MODE: 'GetMode', CMD_SET_MODE: 'SetMode',
    CMD_GET_FIRMWARE_VERSION: 'GetFirmwareVersion',
    CMD_GET_VALUE: 'GetValue', CMD_GET_LAST_PROTOCOL_ERROR: 'GetLastProtokollError',
    CMD_GET_LAST_VALUE_ERROR: 'GetLastValueError', CMD_SET_TX_MAPPING: 'SetTXmapping',
    CMD_GET_TX_MODE: 'GetTXMode', CMD_SET_TX_MODE: 'SetTXMode', CMD_READ_DATA_RATE: 'ReadDataRate',
    CMD_WRITE_DATA_RATE: 'WriteDataRate', CMD_READ_USER_OFFSET: 'ReadUserOffset',
    CMD_WRITE_USER_OFFSET: 'WriteUserOffset', CMD_GET_INPUT_TYPE: 'GetInputType',
    CMD_SET_INPUT_TYPE: 'SetInputType',
}

# Response error codes: ME's table (GSV6_ErrorCodes.py in gsv86lib, = pp. 17-18 of the
# specification), seen. 0x00 and 0x01 are both success: 0x01 = "OK, parameters changed" (the
# device adjusted something, e.g. a data rate rounded to what it can do).
ERR_OK = 0x00
ERR_OK_CHANGED = 0x01
ERR_CMD_NOTKNOWN = 0x40
ERR_CMD_NOTIMPL = 0x41
ERR_FRAME_ERROR = 0x42
ERR_PAR = 0x50
ERR_PAR_ADR = 0x51
ERR_PAR_DAT = 0x52
ERR_PAR_BITS = 0x53
ERR_PAR_ABSBIG = 0x54
ERR_PAR_ABSSMALL = 0x55
ERR_PAR_COMBI = 0x56
ERR_PAR_RELBIG = 0x57
ERR_PAR_RELSMALL = 0x58
ERR_PAR_NOTIMPL = 0x59
ERR_PAR_TIMEOUT = 0x5A
ERR_WRONG_PAR_NUM = 0x5B
SUCCESS_CODES = frozenset((ERR_OK, ERR_OK_CHANGED))

ERROR_CODES = {   # code -> (ME's short name, meaning; English after ME's German texts)
    0x00: ('ERR_OK', 'command executed without error'),
    0x01: ('ERR_OK_CHANGED', 'command executed without error, parameters were changed'),
    0x40: ('ERR_CMD_NOTKNOWN', 'command unknown'),
    0x41: ('ERR_CMD_NOTIMPL', 'command known but not supported by this device'),
    0x42: ('ERR_FRAME_ERROR', 'the command frame is malformed'),
    0x50: ('ERR_PAR', 'wrong parameter'),
    0x51: ('ERR_PAR_ADR', 'wrong index or address'),
    0x52: ('ERR_PAR_DAT', 'wrong data in a parameter'),
    0x53: ('ERR_PAR_BITS', 'wrong bits in a parameter'),
    0x54: ('ERR_PAR_ABSBIG', 'absolute value of a parameter too large'),
    0x55: ('ERR_PAR_ABSMALL', 'absolute value of a parameter too small'),
    0x56: ('ERR_PAR_COMBI', 'parameter combination is wrong'),
    0x57: ('ERR_PAR_RELBIG', 'a parameter is too large relative to the others'),
    0x58: ('ERR_PAR_RELSMALL', 'a parameter is too small relative to the others'),
    0x59: ('ERR_PAR_NOTIMPL', 'the command does not support this parameter'),
    0x5A: ('ERR_PAR_TIMEOUT', 'the parameters did not arrive within 200 ms'),
    0x5B: ('ERR_WRONG_PAR_NUM', 'number of parameters does not fit the command'),
    0x5C: ('ERR_PAR_NOFIT_SETTINGS', 'parameter does not fit the settings'),
    0x5E: ('ERR_MEMORY_WRONG_COND', 'memory access condition not met'),
    0x5F: ('ERR_MEMORY_ACCESS_DENIED', 'memory access denied'),
    0x70: ('ERR_ACC_DEN', 'not executed: permission missing'),
    0x71: ('ERR_ACC_BLK', 'not executed: blocking is set'),
    0x72: ('ERR_ACC_PWD', 'password wrong or missing'),
    0x74: ('ERR_ACC_MAXWR', 'maximum number of executions exceeded'),
    0x75: ('ERR_ACC_PORT', 'no write permission on this port'),
    0x80: ('ERR_INTERNA', 'internal exception'),
    0x81: ('ERR_ARITH', 'internal arithmetic error'),
    0x82: ('ERR_INTER_ADC', 'ADC misbehaves'),
    0x83: ('ERR_MWERT_ERR', 'error in the measured value'),
    0x84: ('ERR_EEPROM', 'EEPROM error'),
    0x91: ('ERR_RET_TXBUF', 'transmit buffer overflow'),
    0x92: ('ERR_RET_BUSY', 'CPU busy'),
    0x99: ('ERR_RET_RXBUF', 'receive buffer full'),
}


def is_success(code: int) -> bool:
    """Tell success: 0x00 (OK) and 0x01 (OK, parameters changed); everything else is an error."""
    return code in SUCCESS_CODES


def error_text(code: int) -> str:
    """Return e.g. '0x50 ERR_PAR (wrong parameter)' for logs and error messages."""
    name, meaning = ERROR_CODES.get(code, ('unknown error code', 'not in ME\'s table'))
    return f'0x{code:02X} {name} ({meaning})'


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
    """
    Check a CRC-16/MODBUS: True when it leaves residue 0 over buf[start:start+length].

    The bytes are the data followed by its CRC, low byte first; residue 0 means the checksum is
    right. Processes 16 bits per table lookup.
    """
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
    """
    A response: error code and payload bytes.

    Error code 0x00 is OK, 0x01 OK with parameters changed, anything else an error (see
    ERROR_CODES).
    """

    error: int
    payload: bytes
    checksum: bool = False

    @property
    def ok(self) -> bool:
        return self.error in SUCCESS_CODES

    @property
    def changed(self) -> bool:
        """Whether the device accepted the command and changed parameters (0x01)."""
        return self.error == ERR_OK_CHANGED

    def float_value(self) -> float:
        """Return the payload as one big-endian float32 (ReadDataRate, ReadUserScale, ...)."""
        if len(self.payload) != 4:
            raise ProtocolError(f'response payload has {len(self.payload)} bytes, '
                                'a float32 needs 4')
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


def encode_measurement(values: Sequence[float], data_type: int = FLOAT32, *,
                       checksum: bool = False,
                       saturated: bool = False, multi_axis_error: bool = False,
                       input_range=DEFAULT_INPUT_RANGE) -> bytes:
    """
    Build a measurement frame from channel values in mV/V.

    Integer types are clipped to their code range (and should then carry `saturated`);
    `input_range` (mV/V) is one value or one per channel.
    """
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
        ranges = [float(input_range)] * n if isinstance(input_range,
                                                        (int, float)) else list(input_range)[:n]
        offset = _int_scale(data_type, 1.0)[0]
        top = 2 * offset - 1
        codes = [min(top, max(0, int(round(v / _int_scale(data_type, r)[1])) + offset))
                 for v, r in zip(values, ranges)]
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
    """`StartTransmission` (volatile): AA 90 24 85."""
    return encode_request(CMD_START_TRANSMISSION, checksum=checksum)


def stop_transmission(*, checksum: bool = False) -> bytes:
    """`StopTransmission` (volatile): AA 90 23 85."""
    return encode_request(CMD_STOP_TRANSMISSION, checksum=checksum)


def get_value(*, checksum: bool = False) -> bytes:
    """`GetValue`: AA 90 3B 85; answered by one measurement frame (no response frame)."""
    return encode_request(CMD_GET_VALUE, checksum=checksum)


def read_data_rate(*, checksum: bool = False) -> bytes:
    """`ReadDataRate`: AA 90 8A 85; answered with a float32 in Hz."""
    return encode_request(CMD_READ_DATA_RATE, checksum=checksum)


def write_data_rate(rate_hz: float, *, checksum: bool = False) -> bytes:
    """`WriteDataRate`: AA 94 8B <float32 Hz> 85."""
    if not float(rate_hz) > 0:
        raise ProtocolError(f'data rate must be > 0 Hz, got {rate_hz}')
    return encode_request(CMD_WRITE_DATA_RATE, _f32(rate_hz), checksum=checksum)


def read_user_scale(channel: int, *, checksum: bool = False) -> bytes:
    """`ReadUserScale`: AA 91 14 ch 85 (channel 1..8)."""
    return encode_request(CMD_READ_USER_SCALE, bytes((_channel(channel),)), checksum=checksum)


def write_user_scale(channel: int, scale: float, *, checksum: bool = False) -> bytes:
    """`WriteUserScale`: AA 95 15 ch <float32> 85."""
    return encode_request(CMD_WRITE_USER_SCALE, bytes((_channel(channel),)) + _f32(scale),
                          checksum=checksum)


def read_user_offset(channel: int, *, checksum: bool = False) -> bytes:
    """`ReadUserOffset`: AA 91 9A ch 85."""
    return encode_request(CMD_READ_USER_OFFSET, bytes((_channel(channel),)), checksum=checksum)


def write_user_offset(channel: int, offset: float, *, checksum: bool = False) -> bytes:
    """`WriteUserOffset`: AA 95 9B ch <float32> 85."""
    return encode_request(CMD_WRITE_USER_OFFSET, bytes((_channel(channel),)) + _f32(offset),
                          checksum=checksum)


def set_zero(channel: int = 0, *, checksum: bool = False) -> bytes:
    """
    `SetZero`: AA 91 0C ch 85 (0 = all channels).

    Acts on the device and is stored non-volatile: callers must keep it opt-in.
    """
    return encode_request(CMD_SET_ZERO, bytes((_channel(channel, allow_all=True),)),
                          checksum=checksum)


# SetTXMode (0x81): payload = index (uint8) + value (uint16 big-endian); index 1 = data type of the
# measured values. Seen in ME's library: float32 `AA 93 81 01 00 10 85` (buildSetTXModeToFloat),
# int16 value 0x0001, int32 value 0x0004 (gsv8pypi buildSetTXModeToInt16 / ToInt32).
TX_MODE_INDEX_DATA_TYPE = 1
TX_MODE_INT32 = 0x0004            # seen; no measurement-frame data type carries int32 on serial
TX_MODE_CODES = {INT16: 0x0001,   # seen
                 INT24: 0x0002,   # INFERRED (the bit between int16 0x0001 and int32 0x0004)
                 FLOAT32: 0x0010}  # seen
TX_MODE_DATA_TYPE = {v: k for k, v in TX_MODE_CODES.items()}
# SetTXmapping (0x4A): index 0 = number of channels sent; payload layout (index uint8, value
# uint16) INFERRED from SetTXMode's, not seen in ME's code.
TX_MAPPING_INDEX_COUNT = 0


def set_tx_mode(data_type: int, *, checksum: bool = False) -> bytes:
    """
    `SetTXMode` index 1 = data type, ME's codes.

    int16 AA 93 81 01 00 01 85, float32 AA 93 81 01 00 10 85 (seen), int24 AA 93 81 01 00 02 85
    (inferred).
    """
    if data_type not in TX_MODE_CODES:
        raise ProtocolError(f'unknown data type {data_type!r} (1 int16, 2 int24, 3 float32)')
    return encode_request(CMD_SET_TX_MODE,
                          struct.pack('>BH', TX_MODE_INDEX_DATA_TYPE, TX_MODE_CODES[data_type]),
                          checksum=checksum)


def get_tx_mode(index: int = TX_MODE_INDEX_DATA_TYPE, *, checksum: bool = False) -> bytes:
    """
    `GetTXMode` (0x80) with one index byte.

    AA 91 80 01 85; answered with the uint16 value of that index (INFERRED from SetTXMode's layout;
    ME's gsv8pypi builds this request with the SetTXMode number 0x81 by mistake, which a device
    answers with 0x5B).
    """
    if not 0 <= int(index) <= 0xFF:
        raise ProtocolError(f'TX mode index must be 0..255, got {index!r}')
    return encode_request(CMD_GET_TX_MODE, bytes((int(index),)), checksum=checksum)


def decode_tx_mode(payload: bytes) -> Optional[int]:
    """
    Decode a GetTXMode answer (uint16, ME's codes) → data type INT16 / INT24 / FLOAT32.

    None for a code no measurement frame carries (int32) or an unknown one.
    """
    if len(payload) != 2:
        raise ProtocolError(f'GetTXMode answer has 2 bytes, got {len(payload)}')
    return TX_MODE_DATA_TYPE.get(struct.unpack('>H', payload)[0])


def set_tx_mapping(n_channels: int, *, checksum: bool = False) -> bytes:
    """
    `SetTXmapping` index 0 = number of channels sent (2..8 on USB).

    AA 93 4A 00 00 n 85 (payload layout inferred).
    """
    if not isinstance(n_channels, int) or not 2 <= n_channels <= MAX_CHANNELS:
        raise ProtocolError(f'number of channels sent must be 2..{MAX_CHANNELS}, '
                            f'got {n_channels!r}')
    return encode_request(CMD_SET_TX_MAPPING,
                          struct.pack('>BH', TX_MAPPING_INDEX_COUNT, n_channels),
                          checksum=checksum)


def decode_index_value(payload: bytes) -> tuple:
    """Decode a SetTXMode/SetTXmapping payload: (index, value)."""
    if len(payload) != 3:
        raise ProtocolError(f'index/value payload has 3 bytes, got {len(payload)}')
    return struct.unpack('>BH', payload)


# ------------------------------------------------------------------------ device information

class InterfaceInfo(NamedTuple):
    """`GetInterface` index 0 (4 bytes), decoded as gsv8pypi's decodeGetInterface does (seen)."""

    model: int               # byte 0 bits 5:0: 0x06 GSV-6, 0x08 GSV-8
    frame_objects: int       # byte 1 bits 7:4: objects (channels) per measurement frame
    transmitting: bool       # byte 1 bit 3: measurement transmission on
    data_type: int           # byte 1 bits 2:0: 1 int16, 2 int24, 3 float32
    write_protected_port: bool   # byte 2 bit 7
    write_protected: bool        # byte 2 bit 6
    descriptors: int         # byte 3

    @property
    def model_name(self) -> str:
        return {0x06: 'GSV-6', 0x08: 'GSV-8'}.get(self.model, f'model 0x{self.model:02X}')


MODEL_GSV8 = 0x08


def get_interface(*, checksum: bool = False) -> bytes:
    """`GetInterface` index 0: AA 91 01 00 85 (seen: gsv8pypi buildGetInterface())."""
    return encode_request(CMD_GET_INTERFACE, b'\x00', checksum=checksum)


def encode_interface(info: InterfaceInfo) -> bytes:
    return bytes((info.model & 0x3F,
                  ((info.frame_objects & 0x0F) << 4) | (0x08 if info.transmitting else 0)
                  | (info.data_type & 0x07),
                  (0x80 if info.write_protected_port else 0)
                  | (0x40 if info.write_protected else 0), info.descriptors & 0xFF))


def decode_interface(payload: bytes) -> InterfaceInfo:
    if len(payload) < 4:
        raise ProtocolError(f'GetInterface answer has 4 bytes, got {len(payload)}')
    b = payload
    return InterfaceInfo(b[0] & 0x3F, (b[1] & 0xF0) >> 4, bool(b[1] & 0x08), b[1] & 0x07,
                         bool(b[2] & 0x80), bool(b[2] & 0x40), b[3])


def get_serial_no(*, checksum: bool = False) -> bytes:
    """`GetSerialNo`: AA 90 1F 85 (seen: gsv8pypi buildGetSerialNo)."""
    return encode_request(CMD_GET_SERIAL_NO, checksum=checksum)


def decode_serial_no(payload: bytes) -> str:
    """
    Decode the serial number as text.

    Answer layout INFERRED: uint32 big-endian (ME prints 8 digits); other lengths are shown as hex
    so nothing is silently misread.
    """
    if len(payload) == 4:
        return f'{struct.unpack(">I", payload)[0]:08d}'
    if not payload:
        raise ProtocolError('GetSerialNo answer is empty')
    return payload.hex().upper()


def get_firmware_version(*, checksum: bool = False) -> bytes:
    """`GetFirmwareVersion`: AA 90 2B 85 (seen: gsv8pypi buildgetFirmwareVersion)."""
    return encode_request(CMD_GET_FIRMWARE_VERSION, checksum=checksum)


def decode_firmware_version(payload: bytes) -> str:
    """
    Decode the firmware version as text.

    Answer layout INFERRED: uint16 major, uint16 minor ('1.56'); other lengths as hex.
    """
    if len(payload) == 4:
        major, minor = struct.unpack('>HH', payload)
        return f'{major}.{minor:02d}'
    if not payload:
        raise ProtocolError('GetFirmwareVersion answer is empty')
    return payload.hex().upper()


# GetMode bit 0 of byte 3: six-axis matrix on (seen: isSixAxisMatrixActive)
MODE_MATRIX_ACTIVE = 0x00000001


def get_mode(*, checksum: bool = False) -> bytes:
    """`GetMode`: AA 90 26 85, answered with 4 bytes of mode flags (seen)."""
    return encode_request(CMD_GET_MODE, checksum=checksum)


def decode_mode(payload: bytes) -> int:
    if len(payload) != 4:
        raise ProtocolError(f'GetMode answer has 4 bytes, got {len(payload)}')
    return struct.unpack('>I', payload)[0]


# Input types (SetInputType 0xA3 / GetInputType 0xA2 type byte; numbers and names seen in
# gsv86lib's setInputTypeTo* methods). Input ranges of the bridge types: 5 V = 3.5 mV/V (design
# notes); 8.75 V = 2.0 and 2.5 V = 7.0 mV/V are INFERRED (the same ±17.5 mV input span).
(INPUT_BRIDGE_8V75, INPUT_BRIDGE_5V, INPUT_BRIDGE_2V5, INPUT_SINGLE_ENDED, INPUT_PT1000,
 INPUT_K_TYPE) = range(6)
INPUT_TYPE_NAMES = {0: 'bridge 8.75 V', 1: 'bridge 5 V', 2: 'bridge 2.5 V', 3: 'single-ended',
                    4: 'PT1000', 5: 'thermocouple K'}
BRIDGE_INPUT_RANGE_MVV = {INPUT_BRIDGE_8V75: 2.0, INPUT_BRIDGE_5V: 3.5, INPUT_BRIDGE_2V5: 7.0}
# GetInputType index: "the type set now" (seen: getInputType(ch, 0xFF))
INPUT_TYPE_CURRENT = 0xFF
# GetInputType range value in 0.01 mV/V: INFERRED from gsv8pypi's setUserScaleBySensor, which
# scales by (value / 100)
INPUT_RANGE_UNIT = 0.01


class InputTypeInfo(NamedTuple):
    input_type: int          # answer byte 0
    range_code: int          # answer bytes 1..4, uint32

    @property
    def range_mvv(self) -> float:
        return self.range_code * INPUT_RANGE_UNIT

    @property
    def name(self) -> str:
        return INPUT_TYPE_NAMES.get(self.input_type, f'type {self.input_type}')


def get_input_type(channel: int, index: int = INPUT_TYPE_CURRENT, *,
                   checksum: bool = False) -> bytes:
    """`GetInputType`: AA 92 A2 ch index 85 (seen: buildReadInputType); index 0xFF: current."""
    return encode_request(CMD_GET_INPUT_TYPE, bytes((_channel(channel), int(index) & 0xFF)),
                          checksum=checksum)


def decode_input_type(payload: bytes) -> InputTypeInfo:
    if len(payload) != 5:
        raise ProtocolError(f'GetInputType answer has 5 bytes, got {len(payload)}')
    return InputTypeInfo(payload[0], struct.unpack('>I', payload[1:5])[0])


def set_input_type(channel: int, input_type: int, *, checksum: bool = False) -> bytes:
    """`SetInputType`: AA 92 A3 ch type 85 (seen: buildSetInputTypeGSV8; channel 0 = all)."""
    if input_type not in INPUT_TYPE_NAMES:
        raise ProtocolError(f'input type must be 0..5 ({INPUT_TYPE_NAMES}), got {input_type!r}')
    return encode_request(CMD_SET_INPUT_TYPE,
                          bytes((_channel(channel, allow_all=True), input_type)),
                          checksum=checksum)


def get_last_value_error(*, checksum: bool = False) -> bytes:
    """
    `GetLastValueError`: AA 90 43 85.

    Answer INFERRED: two bytes, channel bit masks (bit 0 = channel 1) of input saturation and of a
    broken bridge.
    """
    return encode_request(CMD_GET_LAST_VALUE_ERROR, checksum=checksum)


def decode_last_value_error(payload: bytes) -> tuple:
    """Decode → (saturated channels, broken-bridge channels), 1-based lists (layout inferred)."""
    if len(payload) != 2:
        raise ProtocolError(f'GetLastValueError answer has 2 bytes (inferred), got {len(payload)}')
    return ([c + 1 for c in range(8) if payload[0] >> c & 1],
            [c + 1 for c in range(8) if payload[1] >> c & 1])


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
    """
    Find GSV frames in an arbitrary byte stream.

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

    def __init__(self, input_range: float = DEFAULT_INPUT_RANGE, *,
                 max_channels: int = MAX_CHANNELS,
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

    # -- format table: key = header << 8 | third byte (it only matters for measurements)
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
        """
        Drop buffered bytes after flushing a quiet port.

        The next byte then starts a frame (`synced`); counters are kept. Use synced=False when
        joining a running stream.
        """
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
        """
        Look for a frame with a checksum starting at j, i < j < stop.

        Returns the first j whose frame is complete in buf[:n] and valid, else -2 if one is still
        incomplete (its header is plausible), else -1.
        """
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
        """
        Append `data` (bytes-like) and return the list of frames completed by it.

        With `final`, the data ends the stream: an unchecked frame at its very end is not held
        back.
        """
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
            if buf[end - 1] != 0x85 or (f.kind == RESPONSE and buf[i + 2] not in ERROR_CODES):
                # (ME's parser likewise refuses a response whose error code is not in the table)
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
    """Yield the frames in an iterable of byte chunks (e.g. reads from a file)."""
    parser = parser or StreamParser()
    for chunk in chunks:
        yield from parser.feed(chunk)


def parse_all(data, **kw) -> list:
    """Return the frames in one complete byte string (convenience for tests and tools)."""
    return StreamParser(**kw).feed(data, final=True)
