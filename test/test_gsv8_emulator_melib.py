"""
ME-Systeme's own GSV-8 library (gsv86lib 0.1.1, test-only dependency) against our emulator.

gsv86lib waits for every answer without a timeout (Queue.get()), and its parser drops any
response whose error code is not in ME's table, so a wrong answer blocks it forever: each
operation therefore runs in its own subprocess with a timeout. Every operation must succeed
(or raise ME's own exception for a refused value) and none may block.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.emulator import Gsv8Emulator

pytestmark = pytest.mark.graph

TIMEOUT_S = 20.0

# Runs in a subprocess: connect with gsv86lib, do one operation, print its result as JSON.
DRIVER = r'''
import json, os, sys, time
from gsv86lib import gsv86
from gsv86lib.GSV_Exceptions import GSV_CommunicationException

port, op = sys.argv[1], sys.argv[2]
dev = gsv86(port, 115200)              # sends StopTransmission and waits for the answer
out = {'connected': True}


def raw(cmd, payload=()):
    """A command gsv86lib names but has no method for: ME's own frame builder and parser."""
    dev._gsvSerialPort.write(dev._gsvLib.encode_anfrage_frame(cmd, list(payload)))
    a = dev._antwortQueue.get(timeout=5)
    return [a.getAntwortErrorCode(), list(a.getPayload())]


def refused(fn, *args):
    try:
        fn(*args)
    except GSV_CommunicationException as exc:
        return str(exc)
    return None


if op == 'start_stop':
    dev.StartTransmission()
    time.sleep(0.5)
    frames = dev.ReadMultiple()
    dev.StopTransmission()
    out['frames'] = len(frames)
    out['last'] = [frames[-1][1]['channel%d' % i] for i in range(3)] if frames else None
elif op == 'data_rate':
    out['write'] = dev.writeDataRate(500.0)
    out['read'] = dev.readDataRate()
    out['refused_0'] = refused(dev.writeDataRate, 0.0)
    out['refused_20000'] = refused(dev.writeDataRate, 20000.0)
elif op == 'one_shot':
    m = dev.ReadValue()
    out['values'] = [m.getChannel1(), m.getChannel2(), m.getChannel3()]
elif op == 'zero':
    out['zero'] = dev.SetZero(0)
    m = dev.ReadValue()
    out['values'] = [m.getChannel1(), m.getChannel2(), m.getChannel3()]
elif op == 'tx_mode':
    out['float'] = dev.setTXmodefloat()
    m = dev.ReadValue()
    out['values'] = [m.getChannel1(), m.getChannel2(), m.getChannel3()]
elif op == 'device_info':
    out['input_type'] = dev.getInputType(1, 0xFF)
    out['input_5v'] = dev.getInputTypeForBridge_5V(2)
    out['set_5v'] = dev.setInputTypeToBridge_5V(0)
    out['refused_pt1000'] = refused(dev.setInputTypeToTEMP_PT1000, 1)
    out['matrix'] = dev.isSixAxisMatrixActive()
    out['serial'] = raw(0x1F)
    out['firmware'] = raw(0x2B)
    out['interface'] = raw(0x01, [0x00])
    out['tx_mode'] = raw(0x80, [0x01])
    out['unknown'] = raw(0x7F)
print(json.dumps(out), flush=True)
os._exit(0)                            # gsv86lib's reader threads never end on their own
'''


def me(port, op, timeout=TIMEOUT_S):
    """One gsv86lib operation in a subprocess; fails (never hangs) when it blocks."""
    try:
        r = subprocess.run(
            [sys.executable, '-c', DRIVER, port, op],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f'gsv86lib blocked in {op!r} for {timeout:g} s: {exc.stderr!r}')
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


U = [0.0612345, -0.1181234, 0.1834567]


@pytest.fixture
def emu(tmp_path):
    # device defaults, 100 Hz
    e = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, channels=8)
    e.set_mvv(U + [0.7] * 5)
    e.start()
    yield e
    e.close()


def test_connect_start_stop(emu):
    out = me(emu.path, 'start_stop')
    assert out['connected'] and not emu.streaming                       # stopped again
    assert 30 <= out['frames'] <= 70                                     # 0.5 s at 100 frames/s
    np.testing.assert_allclose(out['last'], U, rtol=1e-6)
    assert emu.requests['StopTransmission'] == 2 and emu.requests['StartTransmission'] == 1


def test_data_rate(emu):
    out = me(emu.path, 'data_rate')
    assert out['write'] == [0, 'ERR_OK'] and out['read'] == 500.0 and emu.rate == 500.0
    assert '0x55' in out['refused_0']                                    # ERR_PAR_ABSMALL
    # ERR_PAR_ABSBIG: > 12 000 (float32)
    assert '0x54' in out['refused_20000']


def test_one_shot_value(emu):
    out = me(emu.path, 'one_shot')
    np.testing.assert_allclose(out['values'], U, rtol=1e-6)
    assert emu.requests['GetValue'] == 1


def test_zeroing(emu):
    out = me(emu.path, 'zero')
    assert out['zero'] == [0, 'ERR_OK']
    np.testing.assert_allclose(out['values'], 0.0, atol=1e-9)
    np.testing.assert_allclose(emu.zero[:3], U)


def test_tx_mode_float_from_int16(tmp_path):
    with Gsv8Emulator(
        link=str(tmp_path / 'gsv8'), rate=100.0, channels=8, data_type=gsv8.INT16
    ) as e:
        e.set_mvv(U + [0.7] * 5)
        out = me(e.path, 'tx_mode')
        assert out['float'] == [0, 'ERR_OK'] and e.data_type == gsv8.FLOAT32
        np.testing.assert_allclose(out['values'], U, rtol=1e-6)


def test_device_information(emu):
    out = me(emu.path, 'device_info')
    assert out['input_type'] == [0, 'ERR_OK', 350]                       # 3.5 mV/V in 0.01 mV/V
    assert out['input_5v'] == [0, 'ERR_OK', 350]
    assert out['set_5v'] == [0, 'ERR_OK']
    # bridge-only model: ERR_PAR_NOTIMPL
    assert '0x59' in out['refused_pt1000']
    assert out['matrix'] is False
    code, payload = out['serial']
    assert code == 0 and int.from_bytes(bytes(payload), 'big') == emu.serial_no
    code, payload = out['firmware']
    assert code == 0 and len(payload) == 4
    # gsv8pypi decodeGetInterface
    code, b = out['interface']
    assert code == 0 and b[0] & 0x3F == 0x08 and (b[1] & 0xF0) >> 4 == 8 and b[1] & 0x07 == 3
    assert out['tx_mode'] == [0, [0x00, 0x10]]                           # float32 in ME's code
    # 0x40, as a device answers
    assert out['unknown'] == [gsv8.ERR_CMD_NOTKNOWN, []]


def test_an_answer_outside_mes_table_blocks_gsv86lib(emu):
    """
    Check that the harness is not vacuous.

    The old emulator's 0x02 refusal (not in ME's table) blocks gsv86lib, and the subprocess timeout
    turns that into a failure instead of a hang.
    """
    emu.refuse_commands.add(gsv8.CMD_SET_TX_MODE)
    emu.refuse_code = 0x02
    with pytest.raises(pytest.fail.Exception, match='blocked'):
        me(emu.path, 'tx_mode', timeout=3.0)
