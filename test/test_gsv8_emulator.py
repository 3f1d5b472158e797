"""Check that the GSV-8 emulator answers as ME's library expects a device to (bytes on the pty)."""
import struct
import time

import pytest
import serial

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.emulator import Gsv8Emulator


@pytest.fixture
def port(tmp_path):
    with Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, channels=8, streaming=False) as emu:
        with serial.Serial(emu.path, 115200, timeout=0.1) as ser:
            yield emu, ser


def ask(ser, request):
    """One request → its response frame (bounded wait)."""
    ser.reset_input_buffer()
    ser.write(request)
    # quiet line: a frame next
    parser = gsv8.StreamParser(kinds=(gsv8.RESPONSE, gsv8.MEASUREMENT), synced=True)
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        for f in parser.feed(ser.read(64)):
            if type(f) is gsv8.ResponseFrame:
                return f
    pytest.fail(f'no answer to {request.hex(" ")}')


@pytest.mark.parametrize(
    'request_bytes, code',
    [
        # unknown command
        (gsv8.encode_request(0x7F), gsv8.ERR_CMD_NOTKNOWN),
        # gsv8pypi's GetTXMode
        (gsv8.encode_request(gsv8.CMD_SET_TX_MODE, b'\x01'), gsv8.ERR_WRONG_PAR_NUM),
        (
            gsv8.encode_request(gsv8.CMD_SET_TX_MODE, struct.pack('>BH', 1, gsv8.TX_MODE_INT32)),
            gsv8.ERR_PAR_NOTIMPL,
        ),
        (
            gsv8.encode_request(gsv8.CMD_SET_TX_MODE, struct.pack('>BH', 1, 0x0003)),
            gsv8.ERR_PAR_DAT,
        ),
        (
            gsv8.encode_request(gsv8.CMD_SET_TX_MODE, struct.pack('>BH', 2, 0x0010)),
            gsv8.ERR_PAR_ADR,
        ),
        # float32 max 12 000
        (gsv8.write_data_rate(20000.0), gsv8.ERR_PAR_ABSBIG),
        (
            gsv8.encode_request(gsv8.CMD_WRITE_DATA_RATE, struct.pack('>f', 0.0)),
            gsv8.ERR_PAR_ABSSMALL,
        ),
        # channel 9
        (gsv8.read_user_scale(1)[:3] + b'\x09\x85', gsv8.ERR_PAR_ADR),
        # bridges only
        (gsv8.set_input_type(1, gsv8.INPUT_PT1000), gsv8.ERR_PAR_NOTIMPL),
        (gsv8.set_tx_mode(gsv8.FLOAT32), gsv8.ERR_OK),
    ],
)
def test_error_codes_are_mes(port, request_bytes, code):
    _, ser = port
    r = ask(ser, request_bytes)
    assert r.error == code and code in gsv8.ERROR_CODES


def test_device_information_answers(port):
    emu, ser = port
    assert gsv8.decode_serial_no(ask(ser, gsv8.get_serial_no()).payload) == f'{emu.serial_no:08d}'
    assert gsv8.decode_firmware_version(ask(ser, gsv8.get_firmware_version()).payload) == '1.62'
    info = gsv8.decode_interface(ask(ser, gsv8.get_interface()).payload)
    assert (info.model_name, info.frame_objects, info.transmitting, info.data_type) == (
        'GSV-8',
        8,
        False,
        gsv8.FLOAT32,
    )
    assert gsv8.decode_mode(ask(ser, gsv8.get_mode()).payload) == 0
    assert gsv8.decode_tx_mode(ask(ser, gsv8.get_tx_mode()).payload) == gsv8.FLOAT32
    t = gsv8.decode_input_type(ask(ser, gsv8.get_input_type(4)).payload)
    assert t.input_type == gsv8.INPUT_BRIDGE_5V and t.range_mvv == pytest.approx(3.5)


def test_input_type_changes_the_range(port):
    emu, ser = port
    assert ask(ser, gsv8.set_input_type(2, gsv8.INPUT_BRIDGE_2V5)).ok
    assert gsv8.decode_input_type(
        ask(ser, gsv8.get_input_type(2)).payload
    ).range_mvv == pytest.approx(7.0)
    assert gsv8.decode_input_type(
        ask(ser, gsv8.get_input_type(1)).payload
    ).range_mvv == pytest.approx(3.5)
    # beyond 1.05 × 3.5 on channel 1, within 7.0 on channel 2
    emu.set_mvv([5.0, 5.0])
    ser.write(gsv8.get_value())
    f = gsv8.parse_all(ser.read(36))[0]
    assert (
        f.saturated
        and f.values[0] == pytest.approx(1.05 * 3.5)
        and f.values[1] == pytest.approx(5.0)
    )
    sat, broken = gsv8.decode_last_value_error(ask(ser, gsv8.get_last_value_error()).payload)
    assert sat == [1] and broken == []
    # cleared
    assert gsv8.decode_last_value_error(ask(ser, gsv8.get_last_value_error()).payload) == ([], [])


def test_parameters_changed_and_checksum_answers(port):
    emu, ser = port
    emu.answer_changed = True
    r = ask(ser, gsv8.write_data_rate(250.0, checksum=True))
    # CRC-8 answered with CRC-8
    assert r.error == gsv8.ERR_OK_CHANGED and r.ok and r.checksum
    emu.answer_changed = False
    # float32's maximum; int16 allows it, so nothing changes
    emu.rate = 12000.0
    assert ask(ser, gsv8.set_tx_mode(gsv8.INT16)).error == gsv8.ERR_OK
    emu.rate = 40000.0
    # rate brought down to 12 000
    assert ask(ser, gsv8.set_tx_mode(gsv8.FLOAT32)).error == gsv8.ERR_OK_CHANGED
    assert emu.rate == 12000.0
