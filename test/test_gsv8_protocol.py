"""GSV-8 protocol: checksums, documented byte strings, codec round trips and parser properties."""
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prb_estimator.core.gsv8 import protocol as gsv8

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- independent references
def crc16_bitwise(data: bytes) -> int:
    """CRC-16/MODBUS straight from its definition (poly 0x8005 reflected = 0xA001, init 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def crc8_bitwise(data: bytes) -> int:
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def hand_frame_float32(values, status=0xB0, crc=False) -> bytes:
    """Return a float32 measurement frame assembled byte by byte from the specification's table."""
    n = len(values)
    hdr = (0b00 << 6) | ((0b11 if crc else 0b01) << 4) | (n - 1)
    body = bytes([hdr, status]) + b''.join(struct.pack('>f', v) for v in values)
    if crc:
        c = crc16_bitwise(body)
        body += bytes([c & 0xFF, c >> 8])          # low byte first
    return b'\xAA' + body + b'\x85'


# ---------------------------------------------------------------------------- checksums
def test_crc_check_values():
    assert gsv8.crc16_modbus(b'123456789') == 0x4B37
    assert gsv8.crc8(b'123456789') == 0xF4
    # the classic Modbus RTU example: 01 03 00 00 00 0A, CRC sent as C5 CD
    assert gsv8.crc16_modbus(bytes.fromhex('01030000000A')).to_bytes(2, 'little') == bytes.fromhex(
        'C5CD'
    )


@given(st.binary(max_size=64))
@FAST
def test_crc_tables_match_definition(data):
    assert gsv8.crc16_modbus(data) == crc16_bitwise(data)
    assert gsv8.crc8(data) == crc8_bitwise(data)


# ---------------------------------------------------------------- documented byte strings
@pytest.mark.parametrize('built, doc', [
    (gsv8.stop_transmission(), 'AA 90 23 85'),
    (gsv8.start_transmission(), 'AA 90 24 85'),
    (gsv8.get_value(), 'AA 90 3B 85'),
    (gsv8.set_zero(0), 'AA 91 0C 00 85'),
    (gsv8.set_zero(3), 'AA 91 0C 03 85'),
    (gsv8.read_data_rate(), 'AA 90 8A 85'),
    (gsv8.write_data_rate(1000.0), 'AA 94 8B 44 7A 00 00 85'),          # 1000.0f = 0x447A0000
    (gsv8.read_user_scale(2), 'AA 91 14 02 85'),
    (gsv8.write_user_scale(2, 1.0), 'AA 95 15 02 3F 80 00 00 85'),
    (gsv8.read_user_offset(5), 'AA 91 9A 05 85'),
    (gsv8.write_user_offset(5, -2.0), 'AA 95 9B 05 C0 00 00 00 85'),
    (gsv8.encode_response(), 'AA 50 00 85'),
])
def test_request_bytes_equal_documented(built, doc):
    assert built == bytes.fromhex(doc)


def test_request_with_crc8():
    r = gsv8.start_transmission(checksum=True)
    assert r[:3] == bytes.fromhex('AA B0 24') and r[-1] == 0x85 and len(r) == 5
    assert r[3] == crc8_bitwise(r[1:3])
    (f,) = gsv8.parse_all(r)
    assert isinstance(f, gsv8.RequestFrame) and f.command == 0x24 and f.checksum


def test_measurement_layout_examples():
    f = gsv8.encode_measurement([1.0, -2.5, 0.125])
    assert f[:3] == bytes.fromhex('AA 12 B0') and len(f) == 16 and f[-1] == 0x85
    assert f == hand_frame_float32([1.0, -2.5, 0.125])
    # ME's script reads 36 bytes
    assert len(gsv8.encode_measurement([0.0] * 8)) == 36
    assert len(gsv8.encode_measurement([0.0] * 3, checksum=True)) == 18
    assert gsv8.encode_measurement([0.0] * 3, checksum=True) == hand_frame_float32(
        [0.0] * 3, crc=True
    )
    assert len(gsv8.encode_measurement([0.0] * 3, gsv8.INT16)) == 4 + 6
    assert len(gsv8.encode_measurement([0.0] * 3, gsv8.INT24, checksum=True)) == 4 + 9 + 2


def test_read_user_scale_response_seen():
    raw = b'\xAA\x54\x00' + struct.pack('>f', 3.5) + b'\x85'                 # 8 bytes, as seen
    (r,) = gsv8.parse_all(raw)
    assert isinstance(r, gsv8.ResponseFrame) and r.ok and r.float_value() == 3.5


def test_binary_offset_integers():
    # int16 code 0x8000 + 0x4000 is half of +full scale: 0.5 · 1.05 · input range
    raw = b'\xAA\x10\x90' + struct.pack('>H', 0xC000) + b'\x85'
    (f,) = gsv8.parse_all(raw, input_range=2.0)
    assert f.values[0] == pytest.approx(0.5 * 1.05 * 2.0)
    raw = b'\xAA\x10\xA0' + (0x800000 - 0x200000).to_bytes(3, 'big') + b'\x85'
    (f,) = gsv8.parse_all(raw, input_range=3.5)
    assert f.values[0] == pytest.approx(-0.25 * 1.05 * 3.5)


def test_status_flags():
    f = gsv8.parse_all(
        gsv8.encode_measurement([0.1, 0.2], saturated=True, multi_axis_error=False)
    )[0]
    assert f.saturated and not f.multi_axis_error and f.data_type == gsv8.FLOAT32
    f = gsv8.parse_all(gsv8.encode_measurement([0.1, 0.2], gsv8.INT24, multi_axis_error=True))[0]
    assert f.multi_axis_error and not f.saturated and f.data_type == gsv8.INT24


def test_builders_refuse_bad_arguments():
    for bad in (
        lambda: gsv8.read_user_scale(0),
        lambda: gsv8.read_user_scale(9),
        lambda: gsv8.set_zero(9),
        lambda: gsv8.write_data_rate(0),
        lambda: gsv8.write_user_scale(1, float('nan')),
        lambda: gsv8.set_tx_mode(4),
        lambda: gsv8.set_tx_mapping(1),
        lambda: gsv8.encode_measurement([]),
        lambda: gsv8.encode_measurement([0.0] * 9),
        lambda: gsv8.encode_request(1, bytes(16)),
    ):
        with pytest.raises(gsv8.ProtocolError):
            bad()


# ----------------------------------------------------------------------- round trips
values_st = st.lists(st.floats(-3.625, 3.625, allow_nan=False, width=32), min_size=1, max_size=8)


@given(
    values_st,
    st.sampled_from([gsv8.INT16, gsv8.INT24, gsv8.FLOAT32]),
    st.booleans(),
    st.booleans(),
    st.booleans(),
)
@FAST
def test_measurement_round_trip(values, dtype, crc, sat, mae):
    frame = gsv8.encode_measurement(
        values, dtype, checksum=crc, saturated=sat, multi_axis_error=mae
    )
    (f,) = gsv8.parse_all(frame)
    assert isinstance(f, gsv8.MeasurementFrame)
    assert f.channels == len(values) and f.data_type == dtype and f.checksum == crc
    assert f.saturated == sat and f.multi_axis_error == mae
    if dtype == gsv8.FLOAT32:
        assert list(f.values) == values                         # float32 values are exact
    else:
        q = 1.05 * 3.5 / 2 ** (15 if dtype == gsv8.INT16 else 23)  # one code step
        assert all(abs(a - b) <= q / 2 + 1e-12 for a, b in zip(f.values, values))


@given(st.integers(0, 255), st.binary(max_size=15), st.booleans(), st.booleans())
@FAST
def test_short_frame_round_trip(third, payload, crc, is_request):
    if is_request:
        (f,) = gsv8.parse_all(gsv8.encode_request(third, payload, checksum=crc))
        assert isinstance(f, gsv8.RequestFrame) and f.command == third
    else:
        frames = gsv8.parse_all(gsv8.encode_response(third, payload, checksum=crc))
        # as ME's parser: a response needs a known error code
        if third not in gsv8.ERROR_CODES:
            assert frames == []
            return
        (f,) = frames
        assert isinstance(f, gsv8.ResponseFrame) and f.error == third
    assert f.payload == payload and f.checksum == crc


def test_commands_are_the_bytes_of_mes_library():
    """Byte strings as ME's gsv86lib/gsv8pypi builds them (GSV6_SeriallLib.py)."""
    # buildSetTXModeToFloat
    assert gsv8.set_tx_mode(gsv8.FLOAT32) == bytes.fromhex('AA 93 81 01 00 10 85')
    # buildSetTXModeToInt16
    assert gsv8.set_tx_mode(gsv8.INT16) == bytes.fromhex('AA 93 81 01 00 01 85')
    # buildGetInterface()
    assert gsv8.get_interface() == bytes.fromhex('AA 91 01 00 85')
    assert gsv8.get_serial_no() == bytes.fromhex('AA 90 1F 85')
    assert gsv8.get_firmware_version() == bytes.fromhex('AA 90 2B 85')
    assert gsv8.get_mode() == bytes.fromhex('AA 90 26 85')
    # getInputType(3, 0xFF)
    assert gsv8.get_input_type(3) == bytes.fromhex('AA 92 A2 03 FF 85')
    assert gsv8.set_input_type(0, gsv8.INPUT_BRIDGE_5V) == bytes.fromhex('AA 92 A3 00 01 85')
    assert (
        gsv8.write_data_rate(100.0)
        == bytes.fromhex('AA 94 8B') + struct.pack('>f', 100.0) + b'\x85'
    )
    assert gsv8.set_zero(0) == bytes.fromhex('AA 91 0C 00 85')


def test_error_table_success_codes():
    assert gsv8.is_success(0x00) and gsv8.is_success(0x01)
    for code in [0x40, 0x41, 0x42] + list(range(0x50, 0x5C)):
        assert not gsv8.is_success(code) and code in gsv8.ERROR_CODES
    ok, changed = gsv8.parse_all(gsv8.encode_response(0x00) + gsv8.encode_response(0x01))
    assert ok.ok and not ok.changed and changed.ok and changed.changed
    assert 'ERR_PAR_ABSBIG' in gsv8.error_text(0x54)


def test_tx_payloads_round_trip():
    for dt in (gsv8.INT16, gsv8.INT24, gsv8.FLOAT32):
        f = gsv8.parse_all(gsv8.set_tx_mode(dt))[0]
        index, code = gsv8.decode_index_value(f.payload)
        assert f.command == gsv8.CMD_SET_TX_MODE and index == 1
        assert gsv8.decode_tx_mode(struct.pack('>H', code)) == dt
    assert gsv8.decode_tx_mode(struct.pack('>H', gsv8.TX_MODE_INT32)) is None
    f = gsv8.parse_all(gsv8.set_tx_mapping(3))[0]
    assert f.command == gsv8.CMD_SET_TX_MAPPING and gsv8.decode_index_value(f.payload) == (0, 3)


def test_device_information_round_trip():
    info = gsv8.InterfaceInfo(gsv8.MODEL_GSV8, 8, True, gsv8.FLOAT32, False, True, 2)
    assert (
        gsv8.decode_interface(gsv8.encode_interface(info)) == info and info.model_name == 'GSV-8'
    )
    # gsv8pypi decodeGetInterface: byte 1 = objects << 4 | transmitting << 3 | data type
    assert gsv8.encode_interface(info)[1] == 0x80 | 0x08 | 3
    assert gsv8.decode_serial_no(struct.pack('>I', 21230042)) == '21230042'
    assert gsv8.decode_firmware_version(struct.pack('>HH', 1, 62)) == '1.62'
    t = gsv8.decode_input_type(bytes((1,)) + struct.pack('>I', 350))
    assert t.name == 'bridge 5 V' and abs(t.range_mvv - 3.5) < 1e-12
    assert gsv8.decode_mode(struct.pack('>I', 1)) & gsv8.MODE_MATRIX_ACTIVE


# --------------------------------------------------------------------------- parser
def frames_st(crc):
    one = st.tuples(
        st.lists(st.floats(-3.5, 3.5, allow_nan=False, width=32), min_size=3, max_size=3),
        st.sampled_from([gsv8.INT16, gsv8.INT24, gsv8.FLOAT32]),
    )
    return st.lists(one, min_size=1, max_size=6).map(
        lambda fs: [gsv8.encode_measurement(v, t, checksum=crc) for v, t in fs])


def measurements(frames):
    return [f for f in frames if isinstance(f, gsv8.MeasurementFrame)]


def decoded(frame_bytes):
    return gsv8.parse_all(frame_bytes)[0]


@given(st.binary(max_size=2000), st.lists(st.integers(1, 64), max_size=40))
@FAST
def test_random_bytes_never_crash(data, cuts):
    p = gsv8.StreamParser()
    k = 0
    for c in cuts:
        p.feed(data[k:k + c])
        k += c
    p.feed(data[k:])
    s = p.stats
    assert s.bytes_in == len(data)
    assert s.bytes_discarded + p.buffered <= len(data)
    assert p.buffered <= 38                     # never holds more than the longest frame


@given(st.binary(max_size=300), frames_st(crc=True))
@FAST
def test_garbage_then_frames_none_lost(garbage, frames):
    p = gsv8.StreamParser()
    allf = p.feed(garbage + b''.join(frames))
    want = [decoded(f) for f in frames]
    assert measurements(allf)[-len(want):] == want
    if len(allf) == len(want):                 # garbage produced no frame: one resync exactly
        assert p.stats.resyncs == (1 if garbage else 0)


@given(st.lists(st.tuples(st.binary(max_size=40), frames_st(crc=True)), min_size=1, max_size=5))
@FAST
def test_garbage_between_frames_none_lost(pieces):
    stream, want = b'', []
    for garbage, frames in pieces:
        stream += garbage + b''.join(frames)
        want += [decoded(f) for f in frames]
    out = measurements(gsv8.parse_all(stream))
    it = iter(out)                              # every valid frame appears, in order
    assert all(any(o == w for o in it) for w in want)


@given(st.binary(max_size=300).map(lambda b: b.replace(b'\xAA', b'\x00')), frames_st(crc=False))
@FAST
def test_garbage_then_unchecked_frames_none_lost(garbage, frames):
    """Without checksums too, after garbage free of 0xAA (no false candidates possible)."""
    p = gsv8.StreamParser()
    out = measurements(p.feed(garbage + b''.join(frames), final=True))
    assert out == [decoded(f) for f in frames]
    assert p.stats.resyncs == (1 if garbage else 0)
    assert p.stats.bytes_discarded == len(garbage)


@given(frames_st(crc=True), st.data())
@FAST
def test_truncated_frames_do_not_hide_the_next(frames, data):
    stream, want = b'', []
    for f in frames:
        if data.draw(st.booleans()):
            stream += f[:data.draw(st.integers(1, len(f) - 1))]          # truncated
        stream += f
        want.append(decoded(f))
    out = measurements(gsv8.parse_all(stream))
    assert out == want


@given(frames_st(crc=True), st.data())
@FAST
def test_bad_checksums_rejected_and_counted(frames, data):
    stream, want, bad = b'', [], 0
    for f in frames:
        if data.draw(st.booleans()):
            pos = data.draw(st.integers(3, len(f) - 2))                  # payload or CRC byte
            flip = data.draw(st.integers(1, 255))
            f = f[:pos] + bytes([f[pos] ^ flip]) + f[pos + 1:]
            bad += 1
        else:
            want.append(decoded(f))
        stream += f
    tail = gsv8.encode_measurement([1.0, 2.0, 3.0], checksum=True)    # a valid frame follows
    p = gsv8.StreamParser()
    out = measurements(p.feed(stream + tail))
    assert out == want + [decoded(tail)]          # every good frame, no corrupted one
    # the first corrupted frame is met in sync and counted; later ones may be skipped over while
    # resynchronising (e.g. inside a false unchecked candidate) and are not always counted
    assert (p.stats.crc_errors >= 1) == (bad >= 1)


@pytest.mark.parametrize('crc', [False, True])
def test_split_at_every_boundary(crc):
    frames = [gsv8.encode_measurement([0.1, -0.2, 0.3], gsv8.FLOAT32, checksum=crc),
              gsv8.encode_response(0, struct.pack('>f', 100.0), checksum=crc),
              gsv8.encode_measurement([1.0, 2.0, -3.0, 0.5], gsv8.INT24, checksum=crc),
              gsv8.encode_measurement([0.0] * 8, gsv8.INT16, checksum=crc, saturated=True)]
    stream = b''.join(frames)
    whole = gsv8.parse_all(stream)
    assert len(whole) == 4
    for k in range(len(stream) + 1):
        for j in range(k, len(stream) + 1, 7):
            p = gsv8.StreamParser()
            got = p.feed(stream[:k]) + p.feed(stream[k:j]) + p.feed(stream[j:])
            assert got == whole, (k, j)
            assert p.stats.resyncs == 0 and p.buffered == 0


@given(frames_st(crc=True), st.lists(st.integers(1, 25), min_size=1, max_size=60))
@FAST
def test_arbitrary_chunking(frames, cuts):
    stream = b''.join(frames)
    p = gsv8.StreamParser()
    out, k = [], 0
    for c in cuts:
        out += p.feed(stream[k:k + c])
        k += c
    out += p.feed(stream[k:])
    assert out == [decoded(f) for f in frames]


def test_counters_on_a_known_stream():
    good = gsv8.encode_measurement([0.5, 0.25, -1.0], checksum=True)
    broken = bytearray(good)
    broken[5] ^= 0x10                                   # payload bit error
    p = gsv8.StreamParser()
    out = p.feed(b'\x01\x02\x03' + good + bytes(broken) + good)
    assert len(out) == 2 and p.stats.crc_errors == 1
    assert p.stats.resyncs == 2                       # leading garbage, then the broken frame
    assert p.stats.bytes_discarded == 3 + len(broken)
