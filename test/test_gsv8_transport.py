"""
GSV-8 transport against the emulator on a pty (no ROS).

Configure only what differs, refusals, resynchronisation on line noise, reconnect after silence and
after unplug.
"""
import threading
import time

import numpy as np
import pytest

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.emulator import Gsv8Emulator
from prb_estimator.core.gsv8.transport import FAILED, STREAMING, DeviceConfig, Gsv8Transport

WRITES = {
    'WriteDataRate',
    'SetTXMode',
    'SetTXmapping',
    'WriteUserScale',
    'WriteUserOffset',
    'SetZero',
}


class Sink:
    def __init__(self):
        self.frames, self.states = [], []
        self.lock = threading.Lock()

    def on_frames(self, frames, t):
        with self.lock:
            self.frames.extend(frames)

    def on_state(self, state, msg):
        self.states.append((time.monotonic(), state, msg))

    def wait(self, pred, timeout):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return True
            time.sleep(0.01)
        return pred()

    def count(self):
        with self.lock:
            return len(self.frames)


@pytest.fixture
def emu(tmp_path):
    e = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=200.0, checksum=True, channels=4)
    e.set_mvv([0.1, -0.2, 0.3, 0.4])
    e.start()
    yield e
    e.close()


def run(emu, config=None, **kw):
    sink = Sink()
    tr = Gsv8Transport(emu.path, on_frames=sink.on_frames, on_state=sink.on_state, config=config,
                       reconnect_interval=0.05, **kw)
    tr.start()
    return tr, sink


def test_no_config_writes_nothing(emu):
    tr, sink = run(emu)
    try:
        assert sink.wait(lambda: sink.count() > 20, 5.0)
        assert not WRITES & set(emu.requests), emu.requests
        assert tr.device_rate == pytest.approx(200.0)
        f = sink.frames[-1]
        np.testing.assert_allclose(f.values, [0.1, -0.2, 0.3, 0.4], rtol=1e-6)
    finally:
        tr.stop()


def test_config_equal_to_device_writes_nothing(emu):
    cfg = DeviceConfig(data_rate=200.0, data_type=gsv8.FLOAT32, tx_channels=4, user_scale={1: 3.5})
    tr, sink = run(emu, cfg)
    try:
        assert sink.wait(lambda: sink.count() > 20, 5.0)
        assert not WRITES & set(emu.requests), emu.requests
        assert tr.stats.config_writes == 0
    finally:
        tr.stop()


def test_config_that_differs_is_written_and_verified(emu):
    cfg = DeviceConfig(data_rate=500.0, data_type=gsv8.INT24, tx_channels=3, user_offset={2: 0.0})
    tr, sink = run(emu, cfg)
    try:
        assert sink.wait(lambda: sink.count() > 50, 5.0)
        assert (emu.rate, emu.data_type, emu.channels) == (500.0, gsv8.INT24, 3)
        assert emu.requests['WriteDataRate'] == 1 and emu.requests['SetTXMode'] == 1
        assert emu.requests['SetTXmapping'] == 1 and emu.requests['WriteUserOffset'] == 0
        f = sink.frames[-1]
        assert f.data_type == gsv8.INT24 and f.channels == 3
        np.testing.assert_allclose(f.values, [0.1, -0.2, 0.3], atol=1.05 * 3.5 / 2 ** 23)
    finally:
        tr.stop()


def test_busy_refusal_is_reported_and_retried(emu):
    emu.refuse_commands.add(gsv8.CMD_WRITE_DATA_RATE)
    emu.refuse_code = 0x92                           # ERR_RET_BUSY: may pass next time
    tr, sink = run(emu, DeviceConfig(data_rate=1000.0))
    try:
        assert sink.wait(lambda: tr.stats.setup_failures >= 2, 5.0)
        assert sink.count() == 0 and tr.state != STREAMING
        assert (
            'refused WriteDataRate' in tr.stats.last_error
            and 'ERR_RET_BUSY' in tr.stats.last_error
        )
        emu.refuse_commands.clear()                  # the device accepts it now: streaming follows
        assert sink.wait(lambda: sink.count() > 10, 5.0)
        assert emu.rate == 1000.0
    finally:
        tr.stop()


@pytest.mark.parametrize(
    'config, emu_kw, words',
    [
        (DeviceConfig(data_rate=20000.0), {}, ['WriteDataRate', 'ERR_PAR_ABSBIG', 'data_rate']),
        (
            DeviceConfig(data_type=gsv8.FLOAT32),
            {'refuse': gsv8.CMD_SET_TX_MODE},
            ['SetTXMode float32', 'data_type'],
        ),
        (DeviceConfig(channels=(1, 2, 7)), {}, ['sends 4 channels', 'tx_channels']),
        (DeviceConfig(), {'matrix': True}, ['six-axis matrix']),
    ],
)
def test_device_that_cannot_produce_the_data_fails_once_with_a_clear_message(
    emu, config, emu_kw, words
):
    if 'refuse' in emu_kw:
        emu.refuse_commands.add(emu_kw['refuse'])
        emu.data_type = gsv8.INT16
    if emu_kw.get('matrix'):
        emu.mode_flags = gsv8.MODE_MATRIX_ACTIVE
    tr, sink = run(emu, config)
    try:
        assert sink.wait(lambda: tr.state == FAILED, 5.0)
        time.sleep(0.3)                              # no retry storm: one attempt only
        assert tr.stats.setup_failures == 1 and tr.stats.connects == 0 and sink.count() == 0
        for w in words:
            assert w in tr.state_message, tr.state_message
    finally:
        tr.stop()
    assert tr.state == FAILED


def test_float32_from_a_device_that_starts_in_int16(tmp_path):
    with Gsv8Emulator(
        link=str(tmp_path / 'gsv8'), rate=200.0, data_type=gsv8.INT16, channels=4
    ) as emu:
        emu.set_mvv([0.1, -0.2, 0.3, 0.4])
        tr, sink = run(emu, DeviceConfig(data_type=gsv8.FLOAT32))
        try:
            assert sink.wait(lambda: sink.count() > 20, 5.0)
            assert emu.data_type == gsv8.FLOAT32 and emu.requests['SetTXMode'] == 1
            # what the device said at connect
            assert tr.identity.tx_data_type == gsv8.INT16
            f = sink.frames[-1]
            assert f.data_type == gsv8.FLOAT32
            np.testing.assert_allclose(f.values, [0.1, -0.2, 0.3, 0.4], rtol=1e-6)
        finally:
            tr.stop()


def test_ok_parameters_changed_answers_are_success(tmp_path):
    with Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=200.0, data_type=gsv8.INT16, channels=4,
                      answer_changed=True, checksum=True) as emu:
        cfg = DeviceConfig(
            data_rate=500.0, data_type=gsv8.FLOAT32, tx_channels=3, user_offset={2: 0.5}
        )
        tr, sink = run(emu, cfg)
        try:
            assert sink.wait(lambda: sink.count() > 20, 5.0)
            assert tr.stats.changed_answers == 4 and tr.stats.setup_failures == 0
            assert tr.stats.connects == 1 and tr.stats.disconnects == 0          # no reconnect
            assert (emu.rate, emu.data_type, emu.channels) == (500.0, gsv8.FLOAT32, 3)
        finally:
            tr.stop()


def test_identity_is_read_at_connect(emu):
    emu.serial_no, emu.firmware = 21239876, (1, 58)
    tr, sink = run(emu, DeviceConfig(channels=(1, 2, 3)))
    try:
        assert sink.wait(lambda: sink.count() > 5, 5.0)
        ident = tr.identity
        assert ident.serial_no == '21239876' and ident.firmware == '1.58'
        assert ident.interface.model_name == 'GSV-8' and ident.interface.frame_objects == 4
        assert ident.tx_data_type == gsv8.FLOAT32 and not ident.matrix_active
        assert sorted(ident.input_types) == [1, 2, 3]
        assert ident.input_types[1].range_mvv == pytest.approx(3.5)
        assert '21239876' in ident.summary()
    finally:
        tr.stop()


def test_line_noise_resyncs_without_losing_later_frames(emu):
    tr, sink = run(emu)
    try:
        assert sink.wait(lambda: sink.count() > 10, 5.0)
        good = gsv8.encode_measurement([1.0, 2.0, 3.0, 4.0], checksum=True)
        bad = bytearray(good)
        bad[6] ^= 0x40
        emu.inject(b'\x00\xAA\x32\x13' + bytes(bad) + good[:7] + good)
        assert sink.wait(lambda: any(f.values == (1.0, 2.0, 3.0, 4.0) for f in sink.frames), 3.0)
        assert tr.parser.stats.resyncs >= 1 and tr.parser.stats.crc_errors >= 1
        n = sink.count()
        assert sink.wait(lambda: sink.count() > n + 20, 3.0)          # the stream goes on
    finally:
        tr.stop()


def test_silent_device_is_reopened(emu):
    tr, sink = run(emu, data_timeout=0.3)
    try:
        assert sink.wait(lambda: sink.count() > 10, 5.0)
        with emu._lock:
            emu.streaming = False                  # stops sending without closing the port
        assert sink.wait(lambda: tr.stats.stale_timeouts >= 1, 3.0)
        n = sink.count()
        assert sink.wait(lambda: sink.count() > n + 10, 3.0)        # setup sent StartTransmission
        assert tr.stats.connects >= 2
    finally:
        tr.stop()


def test_unplug_replug(emu):
    tr, sink = run(emu)
    try:
        assert sink.wait(lambda: sink.count() > 10, 5.0)
        emu.unplug()
        assert sink.wait(lambda: tr.state == 'disconnected', 2.0)
        time.sleep(0.3)
        n = sink.count()
        t0 = time.monotonic()
        emu.replug()
        assert sink.wait(lambda: sink.count() > n, 2.0)
        assert time.monotonic() - t0 < 2.0
        assert tr.stats.disconnects == 1 and tr.stats.connects == 2 and tr.stats.open_failures >= 1
    finally:
        tr.stop()
    assert tr.state == 'stopped'


def test_missing_port_never_blocks(tmp_path):
    tr = Gsv8Transport(str(tmp_path / 'nothing'), reconnect_interval=0.05)
    tr.start()
    time.sleep(0.3)
    t0 = time.monotonic()
    tr.stop()
    assert time.monotonic() - t0 < 1.0
    assert tr.stats.open_failures >= 2 and 'cannot open' in tr.stats.last_error


@pytest.mark.parametrize(
    'checksum, request_checksum', [(False, False), (True, True), (False, True)]
)
def test_both_interfaces_configure_and_stream(tmp_path, checksum, request_checksum):
    """
    Measurement frames with or without CRC-16.

    Requests with or without CRC-8 (answered alike).
    """
    with Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=200.0, channels=4, checksum=checksum,
                      data_type=gsv8.INT16) as e:
        e.set_mvv([0.1, -0.2, 0.3, 0.4])
        tr, sink = run(e, DeviceConfig(data_type=gsv8.FLOAT32, data_rate=300.0, channels=(1, 2)),
                       request_checksum=request_checksum)
        try:
            assert sink.wait(lambda: sink.count() > 20, 5.0)
            assert (e.data_type, e.rate) == (
                gsv8.FLOAT32,
                300.0,
            ) and tr.identity.serial_no == f'{e.serial_no:08d}'
            f = sink.frames[-1]
            assert f.checksum == checksum and tr.parser.stats.crc_errors == 0
            np.testing.assert_allclose(f.values, [0.1, -0.2, 0.3, 0.4], rtol=1e-6)
        finally:
            tr.stop()


def test_user_scale_other_than_mvv_is_seen_at_connect(emu):
    # channel 1, e.g. scaled to N by a previous user, stored on the device
    emu.user_scale[0] = 10.0
    emu.user_offset[1] = 0.25                      # channel 2
    tr, sink = run(emu, DeviceConfig(channels=(1, 2, 3)))
    try:
        assert sink.wait(lambda: sink.count() > 5, 5.0)
        bad = tr.identity.not_mvv()
        assert (
            sorted(bad) == [1, 2]
            and bad[1][0] == pytest.approx(10.0)
            and bad[2][1] == pytest.approx(0.25)
        )
    finally:
        tr.stop()
