"""
Drive the drivers as managed (lifecycle) nodes through the lifecycle services.

The drivers as managed (lifecycle) nodes, each in its own process, driven through the standard
lifecycle services (`<node>/change_state`, `<node>/get_state`) from this process, as
`ros2 lifecycle set` would: what each publishes in each state, the serial port released on
cleanup, failing configures that leave the node alive and unconfigured with the reason.
"""
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import TransitionEvent
from nav_msgs.msg import Path as PathMsg
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from msg_adapters.diagnostics import msg_to_status
from msg_adapters.magnetic import array_to_np, np_to_field
from msg_adapters.time import stamp_to_ns
from prb_estimator.ros.bringup import Bringup, LifecycleClient
from prb_estimator.core.gsv8.emulator import Gsv8Emulator

pytestmark = pytest.mark.graph

COIL = 'prb_estimator.ros.nodes.coil_field_node'
K3D40 = 'prb_estimator.ros.nodes.k3d40_node'
RATE = 50.0                                   # coil publish rate, Hz
B_CMD = np.array([0.0, 0.004, 0.003])         # 5 mT: well within the coils


class Probe:
    """The separate client process's side: a node in its own context, spun here."""

    def __init__(self, domain: int, name: str):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diags, self.events = [], []
        self.node.create_subscription(
            DiagnosticArray,
            '/diagnostics',
            lambda m: self.diags.extend(msg_to_status(s) for s in m.status),
            100,
        )
        # called every spin step (e.g. to re-send a command)
        self.before_spin = None

    def spin_until(self, pred, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.before_spin is not None:
                self.before_spin()
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(pred())

    def lifecycle(self, fqn: str) -> LifecycleClient:
        client = LifecycleClient(self.node, fqn)
        self.node.create_subscription(
            TransitionEvent, f'{client.fqn}/transition_event', self.events.append, 20
        )
        assert self.spin_until(client.ready), f'{fqn}: no lifecycle services'
        return client

    def call(self, future, timeout: float = 20.0):
        assert self.spin_until(future.done, timeout), 'no answer from the service'
        return future.result()

    def transition(
        self, client: LifecycleClient, label: str, timeout: float = 30.0, log=None
    ) -> None:
        """
        Make a transition expected to succeed, judged by the node's state.

        A transition expected to succeed, judged by the node's state should Fast DDS drop the
        answer (LifecycleClient.transition), this probe spinning while it waits; `log()`: the
        node's log, shown should it fail.
        """
        try:
            client.transition(label, timeout, wait=lambda f, s: self.spin_until(f.done, s))
        except RuntimeError as exc:
            raise AssertionError(f'{exc}\n{log()[-2000:] if log else ""}') from None

    def state(self, client: LifecycleClient) -> str:
        return self.call(client.get_state()).current_state.label

    def status(self, name_part: str, pred=lambda st: True, timeout: float = 20.0):
        """Return the first /diagnostics status from now on with `name_part` satisfying pred."""
        start = len(self.diags)
        found = []

        def seen():
            found.extend(st for st in self.diags[start:] if name_part in st.name and pred(st))
            return bool(found)
        assert self.spin_until(seen, timeout), f'no such status of {name_part}: {self.diags[-3:]}'
        return found[0]

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def probe(ros_domain_id):
    p = Probe(ros_domain_id, 'lifecycle_probe')
    yield p
    p.close()


# ----------------------------------------------------------------------------------
# coil_field_node
def test_coil_node_drives_only_while_active_and_deactivate_zeroes_at_once(
    ros_domain_id, probe, tmp_path
):
    with Bringup(ros_domain_id, tmp_path) as b:
        proc = b.start(
            'coils',
            COIL,
            params={
                'start_active': False,
                'start_enabled': True,
                'publish_rate': RATE,
                'max_current_rate': 0.0,
                'command_timeout': 0.5,
                'diagnostics_period': 0.2,
            },
        )
        currents, fields = [], []
        n = probe.node
        n.create_subscription(
            Float64MultiArray, 'coil_currents', lambda m: currents.append(array_to_np(m)), 100
        )
        n.create_subscription(MagneticField, 'field', fields.append, 100)
        pub = n.create_publisher(MagneticField, 'field_command', 10)
        # commanded throughout
        probe.before_spin = lambda: pub.publish(np_to_field(B_CMD, Time(), 'world'))
        lc = probe.lifecycle('/coils')
        assert probe.state(lc) == 'unconfigured'
        assert probe.status('coils', lambda st: st.values.get('lifecycle_state') == 'unconfigured')

        probe.transition(lc, 'configure')
        assert probe.state(lc) == 'inactive'
        # enabled and commanded, but inactive: only zero currents (20 periods of them)
        k = len(currents)
        assert probe.spin_until(lambda: len(currents) >= k + 20)
        assert all(not np.any(c) for c in currents[k:])
        st = probe.status('coils', lambda st: st.values.get('lifecycle_state') == 'inactive')
        assert 'inactive' in st.message

        probe.transition(lc, 'activate')
        # driving now
        assert probe.spin_until(lambda: len(currents) > 0 and np.any(currents[-1]))
        probe.status(
            'coils',
            lambda st: st.values.get('lifecycle_state') == 'active' and 'commanding' in st.message,
        )

        # deactivate while commanding: the zeros are published inside the transition, before its
        # answer
        k_cur, k_field = len(currents), len(fields)
        t_request = probe.node.get_clock().now().nanoseconds
        fut = lc.change_state('deactivate')
        assert probe.spin_until(fut.done) and fut.result().success
        t_answer = probe.node.get_clock().now().nanoseconds
        assert probe.spin_until(
            lambda: len(currents) >= k_cur + 10
            and any(
                not np.any(f.magnetic_field.x or f.magnetic_field.y or f.magnetic_field.z)
                for f in fields[k_field:]
            )
        )
        first_zero = next(i for i in range(k_cur, len(currents)) if not np.any(currents[i]))
        # zero from then on, every period
        assert all(not np.any(c) for c in currents[first_zero:])
        zero_field = next(
            f
            for f in fields[k_field:]
            if not (f.magnetic_field.x or f.magnetic_field.y or f.magnetic_field.z)
        )
        # zeros before the answer
        assert t_request <= stamp_to_ns(zero_field.header.stamp) <= t_answer

        # cleanup, then shutdown from unconfigured: the process stays up until asked to stop
        probe.transition(lc, 'cleanup')
        assert probe.state(lc) == 'unconfigured'
        probe.transition(lc, 'shutdown')
        assert probe.state(lc) == 'finalized'
        assert proc.poll() is None
        # transition_event: each transition through its intermediate state, in order
        labels = [e.goal_state.label for e in probe.events]
        assert labels == [
            'configuring',
            'inactive',
            'activating',
            'active',
            'deactivating',
            'inactive',
            'cleaningup',
            'unconfigured',
            'shuttingdown',
            'finalized',
        ], labels
        codes = b.stop()
    assert codes['coils'] == 0, b.log_text('coils')


def test_coil_node_with_a_bad_coil_file_stays_alive_unconfigured(ros_domain_id, probe, tmp_path):
    bad = tmp_path / 'coils.yaml'
    bad.write_text('coils: [1, 2\n')                     # not YAML
    with Bringup(ros_domain_id, tmp_path) as b:
        proc = b.start(
            'coils_bad', COIL, params={'coil_config': str(bad), 'diagnostics_period': 0.2}
        )
        lc = probe.lifecycle('/coils_bad')
        st = probe.status(
            'coils_bad', lambda st: st.level == 2 and 'configure failed' in st.message
        )
        assert 'coils.yaml' in st.message or 'coil model' in st.message, st.message
        assert st.values['lifecycle_state'] == 'unconfigured'
        assert probe.state(lc) == 'unconfigured'
        assert not probe.call(lc.change_state('configure')).success       # the transition's result
        # alive, still unconfigured
        assert probe.state(lc) == 'unconfigured' and proc.poll() is None
        assert 'configure failed' in b.log_text('coils_bad')
        codes = b.stop()
    assert codes['coils_bad'] == 0


# ---------------------------------------------------------------------------------- k3d40_node
def _open_elsewhere(port: str) -> bool:
    """Another process opens the serial port as the driver does (exclusive lock)."""
    code = ('import serial, sys\n'
            'try:\n    serial.Serial(sys.argv[1], 115200, exclusive=True).close()\n'
            'except Exception:\n    sys.exit(3)\n')
    return subprocess.run([sys.executable, '-c', code, port], timeout=30).returncode == 0


def test_k3d40_node_releases_the_port_on_cleanup_and_reopens_it(ros_domain_id, probe, tmp_path):
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, checksum=True, channels=8)
    emu.start()
    wrenches = []
    probe.node.create_subscription(
        WrenchStamped, '/fx/wrench', wrenches.append, QoSProfile(depth=500)
    )
    try:
        with Bringup(ros_domain_id, tmp_path) as b:
            b.start(
                'k3d40_node',
                K3D40,
                namespace='fx',
                params={
                    'port': emu.path,
                    'start_active': False,
                    'diagnostics_period': 0.2,
                    'data_timeout': 0.5,
                    'reconnect_interval': 0.1,
                },
            )
            lc = probe.lifecycle('/fx/k3d40_node')
            assert probe.state(lc) == 'unconfigured'
            assert _open_elsewhere(emu.path)                     # unconfigured: the port is free
            # configure, stream, clean up; twice
            for round_ in range(2):
                probe.transition(lc, 'configure', log=lambda: b.log_text('fx/k3d40_node'))
                assert not _open_elsewhere(emu.path)             # the driver holds it
                # inactive: frames arrive and are counted, nothing is published
                st = probe.status(
                    'fx/k3d40_node', lambda st: int(st.values.get('held while inactive', 0)) > 20
                )
                assert st.values['lifecycle_state'] == 'inactive' and not wrenches
                probe.transition(lc, 'activate')
                assert probe.spin_until(lambda: len(wrenches) >= 10)
                probe.transition(lc, 'deactivate')
                probe.transition(lc, 'cleanup')
                assert probe.state(lc) == 'unconfigured'
                assert _open_elsewhere(emu.path), f'round {round_}: port not released on cleanup'
                wrenches.clear()
            codes = b.stop()
        assert codes['fx/k3d40_node'] == 0
    finally:
        emu.close()


def test_k3d40_node_with_a_missing_port_stays_alive_unconfigured(ros_domain_id, probe, tmp_path):
    with Bringup(ros_domain_id, tmp_path) as b:
        proc = b.start('k3d40_node', K3D40, namespace='fy', params={
            'port': str(tmp_path / 'no_such_tty'), 'diagnostics_period': 0.2})
        lc = probe.lifecycle('/fy/k3d40_node')
        st = probe.status(
            'fy/k3d40_node', lambda st: st.level == 2 and 'configure failed' in st.message
        )
        assert 'no_such_tty' in st.message
        assert probe.state(lc) == 'unconfigured'
        assert not probe.call(lc.change_state('configure')).success
        assert probe.state(lc) == 'unconfigured' and proc.poll() is None
        codes = b.stop()
    assert codes['fy/k3d40_node'] == 0


# ----------------------------------------------------------------------------------
# stereo_tracker_node
def test_tracker_deactivated_publishes_no_shape(ros_domain_id, probe, tmp_path):
    from test_nodes_stereo_tracker_node import CONFIG, Client, LENGTH, NS
    from prb_estimator.core.vision import curves
    from prb_estimator.core.vision.renderer import Renderer
    shapes = []
    with Bringup(ros_domain_id, tmp_path) as b:
        b.start(
            'stereo_tracker_node',
            'prb_estimator.ros.nodes.stereo_tracker_node',
            namespace=NS,
            params_file=CONFIG,
            params={'tube_length': LENGTH, 'diagnostics_period': 0.2, 'start_active': False},
        )
        c = Client(probe.node)
        probe.node.create_subscription(PathMsg, f'/{NS}/tracker/shape', shapes.append, 10)
        lc = probe.lifecycle(f'/{NS}/stereo_tracker_node')
        probe.transition(lc, 'configure')
        images = Renderer(list(c.cams)).render(curves.planar_arc(LENGTH, 0.9, plane_angle=0.6))
        stamp = [0]

        def send():                  # stamped now: within the node's stamp window, increasing
            stamp[0] = max(stamp[0] + 1, time.time_ns())
            c.send(images, stamp[0])
        probe.before_spin = send
        # inactive: the images arrive (counted in diagnostics), no shape
        st = probe.status(NS, lambda st: int(st.values.get('images_while_inactive', 0)) >= 10)
        assert st.values['lifecycle_state'] == 'inactive' and not shapes
        probe.transition(lc, 'activate')
        assert probe.spin_until(lambda: len(shapes) > 0, 60.0)            # tracking now
        probe.transition(lc, 'deactivate')
        # the shapes of pairs sent after the answer: none (a pair in flight may still be finished)
        t_off = stamp[0]
        before = probe.status(NS, lambda st: st.values.get('lifecycle_state') == 'inactive')
        n0 = int(before.values['images_while_inactive'])
        probe.status(NS, lambda st: int(st.values.get('images_while_inactive', 0)) >= n0 + 10)
        assert all(stamp_to_ns(s.header.stamp) <= t_off for s in shapes)
        probe.before_spin = None
        codes = b.stop()
    assert codes[f'{NS}/stereo_tracker_node'] == 0
