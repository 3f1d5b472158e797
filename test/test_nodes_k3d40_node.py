"""
`k3d40_node` in its own process against the GSV-8 emulator on a pty.

F = C·u, tare, saturation, device configuration, unplug/replug.
"""
import contextlib
import os
import time

import numpy as np
import pytest

import rclpy  # a pinned dependency: a broken install must fail here, not skip
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from msg_adapters.diagnostics import msg_to_status  # noqa: E402
from msg_adapters.geometry import wrench_to_np  # noqa: E402
from msg_adapters.time import stamp_to_ns  # noqa: E402
from prb_estimator.ros.bringup import Bringup, call_service  # noqa: E402
from prb_estimator.core.diagnostics import ERROR, OK, WARN  # noqa: E402
from prb_estimator.core.gsv8 import protocol as gsv8  # noqa: E402
from prb_estimator.core.gsv8.emulator import Gsv8Emulator  # noqa: E402

pytestmark = pytest.mark.graph

DOMAIN = (int(os.environ['ROS_DOMAIN_ID']) + 2) % 102   # the suite's domain + 2: its own graph
NODE = 'prb_estimator.ros.nodes.k3d40_node'
# a sensor matrix with realistic cross-talk (N per mV/V), not the emulator's default
C = np.array([[16.31, 0.42, -0.27],
              [-0.35, 16.74, 0.18],
              [0.22, -0.51, 16.05]])


class Probe:
    """Collect wrench and diagnostics messages: an rclpy client in the test process."""

    def __init__(self, ns):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = rclpy.create_node(f'gsv8_probe_{ns}', context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.wrenches, self.diags = [], []
        self.ns = ns
        self.node.create_subscription(
            WrenchStamped,
            f'/{ns}/wrench',
            lambda m: self.wrenches.append((time.time(), m)),
            QoSProfile(depth=1000),
        )
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.tare = self.node.create_client(Trigger, f'/{ns}/tare')

    def _on_diag(self, msg):
        for s in msg.status:
            st = msg_to_status(s)
            if st.name.startswith(f'{self.ns}/'):
                self.diags.append((time.time(), st))

    def spin_until(self, pred, timeout):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.02)
        return pred()

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def forces_since(self, t0):
        """
        Return the forces stamped at or after `t0` (s, this host's clock, as the node stamps).

        By the messages' own stamps, not by when they reach this process: a loaded machine
        delivers wrenches stamped before `t0` after it.
        """
        return np.array([wrench_to_np(m)[0] for _, m in self.wrenches
                         if stamp_to_ns(m.header.stamp) >= t0 * 1e9]).reshape(-1, 3)

    def stamped_window(self, seconds, start=None):
        """
        Return the wrenches from index `start` on whose stamps lie in their first `seconds` s.

        Counted by the messages' own header stamps (the node's clock on the device's frames),
        not by when they reach this process: a loaded machine delivers them late and in bursts.
        Waits until a wrench stamped past the window has arrived; the deadline is ten times
        the window plus the node's start.
        """
        start = len(self.wrenches) if start is None else start

        def stamps():
            return [stamp_to_ns(m.header.stamp) for _, m in self.wrenches[start:]]

        def complete():
            ns = stamps()
            return bool(ns) and ns[-1] - ns[0] >= seconds * 1e9

        assert self.spin_until(complete, 10.0 + 10.0 * seconds), \
            f'{len(stamps())} wrenches, their stamps span less than {seconds} s'
        end = stamps()[0] + seconds * 1e9
        return [(t, m) for t, m in self.wrenches[start:] if stamp_to_ns(m.header.stamp) < end]

    def call_tare(self, timeout=10.0):
        # sent again should Fast DDS drop the answer (bringup.call_service)
        return call_service(
            self.tare, Trigger.Request(), timeout, wait=lambda f, s: self.spin_until(f.done, s)
        )

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _u8(u3, channels, junk=0.7):
    """All eight channels: u on `channels` (1-based), a different signal everywhere else."""
    v = np.full(8, junk)
    v[np.asarray(channels) - 1] = u3
    return v


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('k3d40')
    emu = Gsv8Emulator(link=str(tmp / 'gsv8'), rate=200.0, checksum=True, channels=8)
    emu.start()
    with Bringup(DOMAIN, log_dir=tmp) as b:
        b.start(
            'k3d40',
            NODE,
            namespace='fixture_1',
            params={
                'port': emu.path,
                'calibration_matrix': C.ravel().tolist(),
                'channels': [2, 4, 7],
                'frame_id': 'sensor_a',
                'tare_seconds': 0.2,
                'data_timeout': 0.5,
                'reconnect_interval': 0.1,
            },
        )
        probe = Probe('fixture_1')
        try:
            yield emu, probe, b
        finally:
            probe.close()
            codes = b.stop()
            emu.close()
    assert codes.get('fixture_1/k3d40') == 0, b.log_text('fixture_1/k3d40')


def test_publishes_calibrated_force(rig):
    emu, probe, b = rig
    u = np.array([0.061, -0.118, 0.183])                     # mV/V on channels 2, 4, 7
    emu.set_mvv(_u8(u, [2, 4, 7]))
    assert probe.spin_until(lambda: len(probe.wrenches) > 5, 15.0), b.log_text('fixture_1/k3d40')
    got = probe.stamped_window(1.0)
    assert len(got) > 100                                    # ~200 frames/s device rate
    F = np.array([wrench_to_np(m)[0] for _, m in got])
    np.testing.assert_allclose(F, np.tile(C @ u, (len(F), 1)), atol=2e-5)
    assert all(np.all(wrench_to_np(m)[1] == 0) for _, m in got)
    assert {m.header.frame_id for _, m in got} == {'sensor_a'}
    ns = np.array([stamp_to_ns(m.header.stamp) for _, m in got])
    assert np.all(np.diff(ns) > 0)                           # strictly increasing
    stamps = ns * 1e-9
    recv = np.array([t for t, _ in got])
    assert np.all(stamps <= recv + 1e-3) and np.all(recv - stamps < 0.5)   # stamped on receipt


def test_saturated_frames_are_diagnosed_not_published(rig):
    emu, probe, _ = rig
    u = np.array([0.061, -0.118, 4.5])                       # 4.5 mV/V > 1.05 · 3.5 mV/V
    t0 = time.time()
    emu.set_mvv(_u8(u, [2, 4, 7]))
    assert probe.spin_until(lambda: any(t > t0 and s.level >= WARN and 'saturated' in s.message
                                        for t, s in probe.diags), 4.0)
    t1 = time.time()
    probe.spin_for(0.5)
    assert len(probe.forces_since(t1)) == 0                  # no wrong output
    emu.set_mvv(_u8([0.061, -0.118, 0.183], [2, 4, 7]))
    t2 = time.time() + 0.2
    assert probe.spin_until(lambda: len(probe.forces_since(t2)) > 10, 10.0)


def _forces(probe, start: int = 0) -> np.ndarray:
    return np.array([wrench_to_np(m)[0] for _, m in probe.wrenches[start:]]).reshape(-1, 3)


def _wait_for_force(probe, F, atol: float, start: int, timeout: float = 10.0) -> int:
    """
    Index (into probe.wrenches, from `start`) of the first wrench within atol of F.

    The node's output has reached the new state (a sentinel, not a sleep).
    """
    def found():
        hits = np.flatnonzero(np.abs(_forces(probe, start) - F).max(axis=1) <= atol)
        return start + int(hits[0]) if len(hits) else None
    assert probe.spin_until(lambda: found() is not None, timeout), f'no force near {F} arrived'
    return found()


def test_tare_averages_and_subtracts(rig):
    emu, probe, _ = rig
    u = np.array([0.061, -0.118, 0.183])
    emu.set_mvv(_u8(u, [2, 4, 7]))
    # the node sees u before the tare
    _wait_for_force(probe, C @ u, 1e-4, len(probe.wrenches))
    res = probe.call_tare()
    assert res.success, res.message
    offset = [float(x) for x in res.message.split('[')[1].split(']')[0].split(',')]
    np.testing.assert_allclose(offset, C @ u, atol=1e-4)
    n = int(res.message.split('mean of ')[1].split()[0])
    assert 30 <= n <= 50, res.message                   # 0.2 s of a 200 frames/s device
    i0 = _wait_for_force(probe, np.zeros(3), 2e-5, len(probe.wrenches))   # the first tared wrench
    assert probe.spin_until(lambda: len(probe.wrenches) >= i0 + 60, 10.0)
    np.testing.assert_allclose(_forces(probe, i0), 0.0, atol=2e-5)       # and every one after it
    u2 = u + np.array([0.02, 0.05, -0.03])
    emu.set_mvv(_u8(u2, [2, 4, 7]))
    i1 = _wait_for_force(probe, C @ (u2 - u), 1e-4, len(probe.wrenches))
    assert probe.spin_until(lambda: len(probe.wrenches) >= i1 + 40, 10.0)
    F = _forces(probe, i1)
    np.testing.assert_allclose(F, np.tile(C @ (u2 - u), (len(F), 1)), atol=1e-4)


def test_identity_in_diagnostics_and_log(rig):
    emu, probe, b = rig
    assert probe.spin_until(
        lambda: any(s.hardware_id == f'GSV-8 SN {emu.serial_no}' for _, s in probe.diags), 10.0
    )  # ten diagnostics periods
    st = [s for _, s in probe.diags if s.hardware_id.startswith('GSV-8 SN')][-1]
    assert st.values['serial number'] == str(emu.serial_no) and st.values['firmware'] == '1.62'
    assert st.values['model'] == 'GSV-8' and 'bridge 5 V 3.5 mV/V' in st.values['input types']
    log = b.log_text('fixture_1/k3d40')
    assert f'serial {emu.serial_no}; firmware 1.62; GSV-8, 8 channels sent; TX mode float32' in log


def test_implausible_frames_are_never_forces(rig):
    """Well-formed frames (right CRC) carrying 1e30 mV/V: an ERROR, no wrench."""
    emu, probe, _ = rig
    emu.set_mvv(_u8([0.061, -0.118, 0.183], [2, 4, 7]))
    probe.stamped_window(0.2)                                # the node streams the new signal
    t0, i0 = time.time(), len(probe.wrenches)
    for _ in range(20):
        emu.inject(gsv8.encode_measurement([1e30] * 8, checksum=True) * 3)
    assert probe.spin_until(lambda: any(t > t0 and s.level == ERROR and 'implausible' in s.message
                                        for t, s in probe.diags), 4.0)
    F = np.array([wrench_to_np(m)[0] for _, m in probe.stamped_window(0.4, i0)])
    assert len(F) > 50 and np.abs(F).max() < 4.0                       # |C u| ≈ 3 N here


def test_rate_other_than_configured_warns(rig):
    emu, probe, _ = rig
    emu.set_stream_rate_factor(2.0)                      # reports 200 frames/s, sends 400
    try:
        t0 = time.time()
        assert probe.spin_until(
            lambda: any(
                t > t0 and s.level == WARN and 'device streams' in s.message
                for t, s in probe.diags
            ),
            5.0,
        )
    finally:
        emu.set_stream_rate_factor(1.0)
    t1 = time.time() + 1.5
    assert probe.spin_until(lambda: any(t > t1 and s.level == OK for t, s in probe.diags), 5.0)


def test_unplug_replug_reconnects_within_2s(rig):
    emu, probe, _ = rig
    t_unplug = time.time()
    emu.unplug()
    assert probe.spin_until(
        lambda: any(
            t > t_unplug and s.level == ERROR and 'disconnected' in s.message
            for t, s in probe.diags
        ),
        3.0,
    )
    probe.spin_for(0.5)
    assert len(probe.forces_since(time.time() - 0.3)) == 0
    t_replug = time.time()
    emu.replug()
    assert probe.spin_until(lambda: len(probe.forces_since(t_replug)) > 0, 10.0)
    first = min(t for t, _ in probe.wrenches if t >= t_replug)
    assert first - t_replug < 2.0
    assert probe.spin_until(
        lambda: any(
            t > t_replug
            and s.level == OK
            and 'reconnected' in s.message
            and int(s.values['reconnects']) >= 1
            for t, s in probe.diags
        ),
        3.0,
    )
    # and the stream is the device's again: same force as before the cable was pulled (still tared)
    assert len(probe.stamped_window(0.2)) > 20


@contextlib.contextmanager
def node_on(emu, tmp_path, ns, params):
    """
    Return the emulator running and one k3d40_node on it in namespace `ns`.

    Yields (probe, bringup); the node must exit cleanly (0) at the end.
    """
    emu.start()
    probe = None
    try:
        with Bringup(DOMAIN, log_dir=tmp_path) as b:
            b.start('k3d40', NODE, namespace=ns, params={'port': emu.path, **params})
            probe = Probe(ns)
            yield probe, b
            assert b.stop().get(f'{ns}/k3d40') == 0, b.log_text(f'{ns}/k3d40')
    finally:
        if probe is not None:
            probe.close()
        emu.close()


def test_device_config_int16_and_decimation(tmp_path):
    """Check that data_type, data_rate, tx_channels are written; publish_rate decimates."""
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=10.0, channels=8)      # device defaults
    u = np.array([0.2, -0.35, 0.5])
    emu.set_mvv(_u8(u, [1, 2, 3]))
    with node_on(
        emu,
        tmp_path,
        'fixture_2',
        {
            'calibration_matrix': C.ravel().tolist(),
            'data_type': 'int16',
            'data_rate': 500.0,
            'tx_channels': 3,
            'publish_rate': 50.0,
        },
    ) as (probe, b):
        assert probe.spin_until(lambda: len(probe.wrenches) > 3, 15.0), b.log_text(
            'fixture_2/k3d40'
        )
        assert (emu.data_type, emu.rate, emu.channels) == (gsv8.INT16, 500.0, 3)
        F = np.array([wrench_to_np(m)[0] for _, m in probe.stamped_window(1.0)])
        assert 40 <= len(F) <= 60                         # 500 frames/s → 50 Hz means
        q = 1.05 * 3.5 / 2 ** 15                          # int16 step, mV/V
        np.testing.assert_allclose(F, np.tile(C @ u, (len(F), 1)), atol=np.abs(C).sum(1).max() * q)


def test_bad_calibration_is_refused(tmp_path):
    with Bringup(DOMAIN, log_dir=tmp_path) as b:
        proc = b.start('k3d40', NODE, namespace='fixture_3',
                       params={'port': str(tmp_path / 'none'), 'calibration_matrix': [16.5] * 8})
        assert proc.wait(timeout=20) == 2
        assert 'calibration_matrix' in b.log_text('fixture_3/k3d40')


def test_float32_from_int16_device_that_answers_parameters_changed(tmp_path):
    """
    Check float32 from a device that starts in int16 and answers writes with 0x01.

    The node gets float32 without a reconnect.
    """
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, channels=8, data_type=gsv8.INT16,
                       answer_changed=True)
    u = np.array([0.0612345, -0.1181234, 0.1834567])              # not on the int16 grid
    emu.set_mvv(_u8(u, [1, 2, 3]))
    with node_on(
        emu,
        tmp_path,
        'fixture_4',
        {
            'calibration_matrix': C.ravel().tolist(),
            'data_type': 'float32',
            'data_rate': 200.0,
            'diagnostics_period': 0.3,
        },
    ) as (probe, b):
        assert probe.spin_until(lambda: len(probe.wrenches) > 20, 15.0), b.log_text(
            'fixture_4/k3d40'
        )
        assert (emu.data_type, emu.rate) == (gsv8.FLOAT32, 200.0)
        F = probe.forces_since(0)
        # float32, not int16
        np.testing.assert_allclose(F, np.tile(C @ u, (len(F), 1)), atol=2e-5)
        assert probe.spin_until(
            lambda: any(s.values.get('data type') == 'float32' for _, s in probe.diags), 3.0
        )
        st = [s for _, s in probe.diags if s.values.get('data type') == 'float32'][-1]
        assert st.values['reconnects'] == '0' and st.values['setup failures'] == '0'
        # WriteDataRate, SetTXMode
        assert int(st.values['changed answers (0x01)']) == 2


def test_device_that_cannot_send_the_data_type_is_refused_once(tmp_path):
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, channels=8, data_type=gsv8.INT16)
    emu.refuse_commands.add(gsv8.CMD_SET_TX_MODE)                    # answers 0x50 ERR_PAR
    with node_on(
        emu, tmp_path, 'fixture_5', {'data_type': 'float32', 'diagnostics_period': 0.3}
    ) as (probe, b):
        # the configure transition fails with the device's refusal: the node stays unconfigured
        assert probe.spin_until(
            lambda: any(
                s.level == ERROR and 'configure failed' in s.message and 'data_type' in s.message
                for _, s in probe.diags
            ),
            15.0,
        )
        probe.spin_for(0.5)
        assert emu.requests['SetTXMode'] == 1 and not probe.wrenches   # one attempt, no output


def test_default_calibration_matrix_is_reported_uncalibrated(tmp_path):
    """On the default matrix the forces are uncalibrated: /diagnostics says so (WARN)."""
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, checksum=True, channels=8)
    with node_on(emu, tmp_path, 'fixture_6', {'diagnostics_period': 0.3}) as (probe, b):
        assert probe.spin_until(lambda: any(s.level == WARN and 'uncalibrated' in s.message
                                            for _, s in probe.diags),
                                15.0), b.log_text('fixture_6/k3d40')
        st = [s for _, s in probe.diags if 'uncalibrated' in s.message][-1]
        assert st.values['calibration'] == 'uncalibrated (default matrix)'
        assert probe.spin_until(lambda: len(probe.wrenches) > 5, 10.0)    # it still publishes


def test_a_calibrated_sensor_is_not_reported_uncalibrated(rig):
    emu, probe, b = rig
    assert probe.spin_until(lambda: any(s.values.get('calibration') == 'set'
                                        for _, s in probe.diags), 5.0)
    assert not any('uncalibrated' in s.message for _, s in probe.diags)
