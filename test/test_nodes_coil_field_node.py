"""
Graph test of coil_field_node: the node in its own process (Bringup), a client in this one.

What the node publishes is checked against the coil model evaluated here (B = A_B I, G = A_G I,
F = Gᵀ μ), never against numbers the node reports about itself.
"""
import contextlib
import time

import numpy as np
import pytest

import rclpy  # a pinned dependency: a broken install must fail here, not skip

from builtin_interfaces.msg import Time                               # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray                        # noqa: E402
from geometry_msgs.msg import PoseStamped, Vector3Stamped               # noqa: E402
from rclpy.context import Context                                      # noqa: E402
from rclpy.executors import SingleThreadedExecutor                     # noqa: E402
from sensor_msgs.msg import MagneticField                              # noqa: E402
from std_msgs.msg import Float64MultiArray, Header, String             # noqa: E402
from std_srvs.srv import SetBool                                       # noqa: E402

from msg_adapters.geometry import pose_stamped, vector3_stamped        # noqa: E402
from msg_adapters.magnetic import (  # noqa: E402
    array_to_np,
    field_to_np,
    gradient_to_np,
    np_to_field,
)
from prb_estimator.ros.bringup import Bringup, call_service                # noqa: E402
from prb_estimator.core.coils import dipole_wrench, load_coil_config        # noqa: E402

pytestmark = pytest.mark.graph

NODE = 'prb_estimator.ros.nodes.coil_field_node'
RATE, TIMEOUT, MAX_RATE = 50.0, 0.5, 400.0
LIMITS = np.array([20.0, 20.0, 10.0, 20.0, 20.0, 20.0])               # coil_3 derated
NAMES = ['coil_2', 'coil_1', 'coil_3', 'coil_4', 'coil_6', 'coil_5']  # output order ≠ model order
MAGNET = np.array([0.01, -0.005, 0.02])


class Client:
    def __init__(self, node, executor):
        self.node, self.ex = node, executor
        self.currents, self.fields, self.gradients, self.diags = [], [], [], []
        node.create_subscription(
            Float64MultiArray, 'coil_currents', lambda m: self.currents.append(m), 50
        )
        node.create_subscription(MagneticField, 'field', lambda m: self.fields.append(m), 50)
        node.create_subscription(
            Float64MultiArray, 'field_gradient', lambda m: self.gradients.append(m), 50
        )
        node.create_subscription(
            DiagnosticArray, '/diagnostics', lambda m: self.diags.append(m), 50
        )
        self.pub_field = node.create_publisher(MagneticField, 'field_command', 10)
        self.pub_force = node.create_publisher(Vector3Stamped, 'force_command', 10)
        self.pub_pose = node.create_publisher(PoseStamped, 'tip_pose', 10)
        self.enable_cli = node.create_client(SetBool, 'enable')
        self.pub_heartbeat = node.create_publisher(Header, 'heartbeat', 10)
        self.states = []
        node.create_subscription(
            String,
            'coil_state',
            lambda m: self.states.append(m.data),
            rclpy.qos.QoSProfile(depth=1, durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL),
        )
        self.command = None                       # (B, frame, stamp) re-sent every spin step
        self.force = None
        self.beating = False                      # heartbeats (newer stamp each) every spin step
        self.last_beat = None                     # monotonic time of the last heartbeat sent

    def spin(self, seconds, until=None):
        end = time.monotonic() + seconds
        next_cmd = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_cmd:
                if self.command is not None:
                    B, frame, stamp = self.command
                    self.pub_field.publish(np_to_field(B, stamp, frame))
                if self.force is not None:
                    self.pub_force.publish(vector3_stamped(self.force, Time(), 'world'))
                if self.beating:
                    self.pub_heartbeat.publish(Header(stamp=self.node.get_clock().now().to_msg()))
                    self.last_beat = time.monotonic()
                next_cmd = now + 0.02
            self.ex.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return until is None

    def last_currents(self, k=1):
        return [array_to_np(m) for m in self.currents[-k:]]

    def steady(self, seconds=3.0, k=5, nonzero=False):
        """
        Spin until the last k current vectors are identical; return the latest.

        Spin until the last k current vectors are identical (and, with `nonzero`, not the zero
        vector the node publishes before a new command has reached it); return the latest.
        """
        def same():
            c = self.last_currents(k)
            return (len(c) == k and all(np.array_equal(c[0], x) for x in c[1:])
                    and not (nonzero and np.all(c[0] == 0)))
        self.currents.clear()
        assert self.spin(seconds, same), 'currents did not settle'
        return self.last_currents()[0]

    def enable(self, on: bool):
        # sent again should Fast DDS drop the answer (bringup.call_service)
        res = call_service(
            self.enable_cli, SetBool.Request(data=on), 10.0, wait=lambda f, s: self.spin(s, f.done)
        )
        assert res.success

    def last_status(self):
        ns = self.node.get_namespace().strip('/')
        for arr in reversed(self.diags):
            for s in arr.status:
                if 'coil currents' in s.name and s.name.startswith(
                    f'{ns}/' if ns else 'coil_field_node'
                ):
                    return s
        return None


@pytest.fixture(scope='module')
def cfg():
    return load_coil_config()


@pytest.fixture(scope='module')
def rig(ros_domain_id, tmp_path_factory):
    params = {
        'publish_rate': RATE,
        'command_timeout': TIMEOUT,
        'max_current_rate': MAX_RATE,
        'coil_names': NAMES,
        'max_current': LIMITS.tolist(),
        'magnet_position': MAGNET.tolist(),
        'dipole_direction': [0.0, 0.0, 1.0],
        'diagnostics_period': 0.2,
        # these tests command 1 T, stamp at 1234 s and put the magnet into a coil: the
        # plausibility limits off (test_nodes_implausible_inputs checks them)
        'max_field_command': 0.0,
        'max_stamp_age': 0.0,
        'max_extent': 0.0,
    }
    bringup = Bringup(ros_domain_id, log_dir=tmp_path_factory.mktemp('coil_node'))
    bringup.start('coil_field_node', NODE, params=params)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('coil_field_test_client', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    client = Client(node, ex)
    assert client.spin(15.0, lambda: len(client.currents) > 3), bringup.log_text('coil_field_node')
    yield client, bringup
    bringup.stop()
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def _model_order(I_out, cfg):
    """Currents in coil_names order → model (config) order."""
    amps = np.zeros(len(cfg.names))
    for k, name in enumerate(NAMES):
        amps[cfg.names.index(name)] = I_out[k]
    return amps


@contextlib.contextmanager
def own_node(rig, tmp_path, name: str, namespace: str, params: dict):
    """
    Start one more coil_field_node in its own namespace, with its own client; yield the client.

    Its own namespace and client: the module's node publishes coil_currents too. The node must
    exit cleanly at the end.
    """
    ctx = rig[0].node.context
    with Bringup(int(rig[1].env["ROS_DOMAIN_ID"]), log_dir=tmp_path) as b:
        b.start(name, NODE, params=params, namespace=namespace)
        node = rclpy.create_node(f'{name}_client', namespace=namespace, context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        client = Client(node, ex)
        assert client.spin(15.0, lambda: len(client.currents) > 3), \
            b.log_text(f'{namespace}/{name}')
        yield client
        client.command = None
        ex.remove_node(node)
        node.destroy_node()
        assert b.stop()[f'{namespace}/{name}'] == 0


def test_zero_until_enabled(rig):
    client, _ = rig
    client.command = (np.array([0.0, 0.01, 0.0]), 'world', Time(sec=5))
    client.currents.clear()
    client.spin(1.0)
    assert len(client.currents) >= 0.2 * RATE
    assert all(np.all(c == 0) for c in client.last_currents(len(client.currents)))
    msg = client.currents[-1]
    assert [d.label for d in msg.layout.dim] == ['coils'] and msg.layout.dim[0].size == 6
    assert np.all(field_to_np(client.fields[-1]) == 0)


def test_interfaces_are_those_of_the_access_policy(rig):
    """
    Check the running node's interfaces against its SROS2 policy.

    What the running node publishes, subscribes and serves is what the generated SROS2 policy
    allows it (prb_estimator.lab.access_policy.NODE_INTERFACES; heartbeat only with
    require_heartbeat).
    """
    from prb_estimator.lab.access_policy import LIFECYCLE_NODE, NODE_INTERFACES
    client, _ = rig
    n, ifc = client.node, NODE_INTERFACES['coil_field_node']

    def absolute(names):
        return {'/' + x.replace('~', 'coil_field_node/').lstrip('/') for x in names}

    def graph():
        pubs = {t for t, _ in n.get_publisher_names_and_types_by_node('coil_field_node', '/')}
        subs = {t for t, _ in n.get_subscriber_names_and_types_by_node('coil_field_node', '/')}
        srvs = {t for t, _ in n.get_service_names_and_types_by_node('coil_field_node', '/')}
        lifecycle = absolute(LIFECYCLE_NODE.reply)
        return (pubs - {'/rosout', '/parameter_events'}, subs - {'/parameter_events'},
                {s for s in srvs if not s.startswith('/coil_field_node/') or s in lifecycle})
    want = (
        absolute(ifc.publish + LIFECYCLE_NODE.publish),
        absolute(ifc.subscribe) - {'/heartbeat'},
        absolute(ifc.reply + LIFECYCLE_NODE.reply),
    )
    assert client.spin(5.0, lambda: graph() == want), (graph(), want)


def test_enable_produces_commanded_field_with_ramp(rig, cfg):
    client, _ = rig
    B = np.array([0.012, -0.004, 0.008])
    client.command = (B, 'world', Time(sec=1234, nanosec=5678))
    client.enable(True)
    client.currents.clear()
    I_out = client.steady()
    ramp = np.array([array_to_np(m) for m in client.currents])
    amps = _model_order(I_out, cfg)
    model = cfg.dipole_model()
    np.testing.assert_allclose(model.field(MAGNET, amps), B, atol=1e-9)
    # published field and gradient are A_B I and A_G I at the magnet, stamped with the command
    client.fields.clear()
    client.gradients.clear()
    client.spin(0.3)
    np.testing.assert_allclose(
        field_to_np(client.fields[-1]), model.field(MAGNET, amps), atol=1e-12
    )
    np.testing.assert_allclose(
        gradient_to_np(client.gradients[-1]), model.gradient(MAGNET, amps), atol=1e-10
    )
    assert client.fields[-1].header.frame_id == 'world'
    assert (client.fields[-1].header.stamp.sec, client.fields[-1].header.stamp.nanosec) == (
        1234,
        5678,
    )
    # rate limit: no coil moved by more than max_current_rate over two periods per message
    if len(ramp) > 1:
        assert np.abs(np.diff(ramp, axis=0)).max() <= 2 * MAX_RATE / RATE + 1e-9


def test_infeasible_command_never_exceeds_limits(rig, cfg):
    client, _ = rig
    B = np.array([0.0, 0.6, 0.8])                       # 1 T
    client.command = (B, 'world', Time())
    client.currents.clear()
    I_out = client.steady()
    seen = np.array([array_to_np(m) for m in client.currents])
    assert np.all(np.abs(seen) <= LIMITS + 1e-9)
    assert np.max(np.abs(I_out) / LIMITS) == pytest.approx(1.0, rel=1e-9)
    Bm = cfg.dipole_model().field(MAGNET, _model_order(I_out, cfg))
    assert Bm @ B / np.linalg.norm(Bm) == pytest.approx(1.0, abs=1e-9)        # direction kept
    assert client.spin(
        2.0, lambda: (s := client.last_status()) is not None and 'beyond capability' in s.message
    )


def test_bad_commands_rejected(rig, cfg):
    client, _ = rig
    good = np.array([-0.005, 0.01, 0.0])
    client.command = (good, 'world', Time())
    I_good = client.steady()
    for bad in ((np.array([np.nan, 0.0, 0.0]), 'world'), (np.array([0.0, 0.0, np.inf]), 'world'),
                (np.array([0.0, 0.02, 0.0]), 'prb_base'), (np.array([0.0, 0.02, 0.0]), '')):
        client.diags.clear()
        client.command = None
        client.pub_field.publish(np_to_field(bad[0], Time(), bad[1]))
        client.spin(0.1)
        client.command = (good, 'world', Time())          # the valid stream goes on
        client.spin(
            0.3, lambda: (s := client.last_status()) is not None and 'rejected' in s.message
        )
        assert np.array_equal(client.last_currents()[0], I_good)
        s = client.last_status()
        # WARN
        assert s is not None and 'rejected field_command' in s.message and s.level[0] == 1, s


def test_force_command_with_tip_pose(rig, cfg):
    client, _ = rig
    p, R = np.array([-0.01, 0.015, 0.0]), np.eye(3)[:, [1, 2, 0]]        # dipole along world y
    client.pub_pose.publish(pose_stamped(p, R, Time(), 'world'))
    B, F = np.array([0.0, 0.005, 0.0]), np.array([0.002, 0.0, -0.003])     # feasible (peak 8.4 A)
    client.command = (B, 'world', Time())
    client.force = F
    client.spin(0.3)
    amps = _model_order(client.steady(), cfg)
    model = cfg.dipole_model()
    Bm, Gm = model.field(p, amps), model.gradient(p, amps)
    Fm, _ = dipole_wrench(0.176 * R[:, 0], Bm, Gm)
    np.testing.assert_allclose(Bm, B, atol=1e-9)
    np.testing.assert_allclose(Fm, F, atol=1e-9)
    client.force = None
    # a pose inside a coil: the node cannot model the field there and zeroes the currents
    client.pub_pose.publish(pose_stamped(cfg.positions[0], R, Time(), 'world'))
    assert client.spin(1.0, lambda: np.all(client.last_currents()[0] == 0))
    client.pub_pose.publish(pose_stamped(MAGNET, np.eye(3)[:, [2, 0, 1]], Time(), 'world'))
    client.spin(0.2)


def test_watchdog_zeroes_after_timeout(rig):
    client, _ = rig
    client.command = (np.array([0.0, 0.0, 0.01]), 'world', Time())
    assert np.any(client.steady(nonzero=True) != 0)
    client.command = None
    t0 = time.monotonic()
    assert client.spin(TIMEOUT + 1.0, lambda: np.all(client.last_currents()[0] == 0))
    assert time.monotonic() - t0 > 0.8 * TIMEOUT
    client.currents.clear()
    client.spin(0.3)
    assert all(np.all(c == 0) for c in client.last_currents(len(client.currents)))
    # a fresh command brings the currents back
    client.command = (np.array([0.0, 0.0, 0.01]), 'world', Time())
    assert np.any(client.steady(nonzero=True) != 0)


def test_disable_zeroes_at_once(rig):
    client, _ = rig
    client.command = (np.array([0.01, 0.0, 0.0]), 'world', Time())
    assert np.any(client.steady() != 0)
    client.enable(False)
    client.currents.clear()
    client.spin(0.3)
    assert client.currents and all(
        np.all(c == 0) for c in client.last_currents(len(client.currents))
    )


def test_shutdown_publishes_zeros(rig):
    client, bringup = rig
    client.enable(True)
    client.command = (np.array([0.01, 0.0, 0.0]), 'world', Time())
    assert np.any(client.steady() != 0)
    client.command = None
    codes = bringup.stop()
    client.spin(0.5)
    assert codes['coil_field_node'] == 0, bringup.log_text('coil_field_node')
    assert np.all(client.last_currents()[0] == 0)


def test_bad_parameters_refused(ros_domain_id, tmp_path):
    """
    Check that a value the schema refuses ends the process (exit 2 with the reason).

    One only the coil model can refuse fails the configure transition: the node stays up,
    unconfigured, with the reason in its log (and on /diagnostics, test_managed_nodes).
    """
    with Bringup(ros_domain_id, log_dir=tmp_path) as b:
        proc = b.start('coil_bad', NODE, params={'publish_rate': 0.0})
        assert proc.wait(timeout=30) == 2
        assert 'publish_rate' in b.log_text('coil_bad')
        # > 20 A
        for name, params, why in [('coil_bad2', {'max_current': 50.0}, 'exceeds the coil rating'),
                                  ('coil_bad3', {'coil_names': ['a', 'b']}, 'permutation')]:
            proc = b.start(name, NODE, params=params)
            deadline = time.monotonic() + 30
            while (
                'configure failed' not in b.log_text(name)
                and time.monotonic() < deadline
                and proc.poll() is None
            ):
                time.sleep(0.05)
            assert 'configure failed' in b.log_text(name) and why in b.log_text(name), b.log_text(
                name
            )
            assert proc.poll() is None


def test_field_map_model_and_tip_pose_in_base_frame(rig, cfg, tmp_path):
    """
    Check that a calibrated field map (.npz) drives the node.

    The tip pose arrives in prb_base and is mapped to world with base_pose (here: 5 mm along x, 90°
    about z).
    """
    from prb_estimator.core.coils import sample_field_map
    fmap = sample_field_map(cfg.dipole_model(), [-0.03] * 3, 0.005, (13, 13, 13))
    fmap.save_npz(tmp_path / 'map.npz')
    s = float(np.sqrt(0.5))
    base = [0.005, 0.0, 0.0, 0.0, 0.0, s, s]
    params = {'field_map': str(tmp_path / 'map.npz'), 'start_enabled': True, 'publish_rate': RATE,
              'max_current_rate': 0.0, 'base_pose': base}
    with own_node(rig, tmp_path, 'coil_map', 'map', params) as client:
        p_base = np.array([0.01, 0.0, 0.0])
        p_world = np.array([0.005, 0.01, 0.0])                           # Rz(90°) · p_base + t
        R = np.eye(3)
        for _ in range(5):
            client.pub_pose.publish(pose_stamped(p_base, R, Time(), 'prb_base'))
            client.spin(0.05)
        B = np.array([0.0, -0.01, 0.004])
        client.command = (B, 'world', Time())
        # model order: default names
        # (the node publishes zeros until the command has reached it)
        amps = client.steady(10.0, nonzero=True)
        np.testing.assert_allclose(fmap.field(p_world, amps), B, atol=1e-10)
        client.fields.clear()
        client.spin(0.2)
        np.testing.assert_allclose(
            field_to_np(client.fields[-1]), fmap.field(p_world, amps), atol=1e-12
        )


HEARTBEAT_TIMEOUT = 0.3


@pytest.fixture()
def pedal(rig, ros_domain_id, tmp_path):
    """Start a coil_field_node (namespace hb) that requires the heartbeat; yield its client."""
    client, _ = rig
    b = Bringup(ros_domain_id, log_dir=tmp_path)
    b.start(
        'coil_field_node',
        NODE,
        namespace='hb',
        params={
            'publish_rate': RATE,
            'command_timeout': TIMEOUT,
            'max_current_rate': 0.0,
            'magnet_position': MAGNET.tolist(),
            'start_enabled': True,
            'require_heartbeat': True,
            'heartbeat_timeout': HEARTBEAT_TIMEOUT,
            'diagnostics_period': 0.2,
        },
    )
    node = rclpy.create_node('coil_pedal_client', namespace='hb', context=client.node.context)
    ex = SingleThreadedExecutor(context=client.node.context)
    ex.add_node(node)
    hb = Client(node, ex)
    assert hb.spin(15.0, lambda: len(hb.currents) > 3), b.log_text('hb/coil_field_node')
    yield hb, b
    b.stop()
    ex.remove_node(node)
    node.destroy_node()


def test_heartbeat_gates_the_currents(pedal):
    """
    `require_heartbeat`: no heartbeat, no current.

    Currents stop within heartbeat_timeout of the last heartbeat (the commands go on), a replayed
    heartbeat does not reopen, new ones do.
    """
    hb, b = pedal
    hb.command = (np.array([0.0, 0.01, 0.0]), 'world', Time())
    hb.currents.clear()
    hb.spin(3 * HEARTBEAT_TIMEOUT)                        # commands but no heartbeat yet: zero
    assert hb.currents and all(np.all(c == 0) for c in hb.last_currents(len(hb.currents)))
    assert hb.spin(2.0, lambda: hb.states and hb.states[-1].startswith('no heartbeat')), hb.states
    hb.beating = True
    assert np.any(hb.steady(nonzero=True) != 0), b.log_text('hb/coil_field_node')
    assert hb.spin(2.0, lambda: hb.states[-1].startswith('commanding')), hb.states
    # the pedal is released; commands continue
    hb.beating = False
    t_last = hb.last_beat
    assert hb.spin(5 * HEARTBEAT_TIMEOUT, lambda: np.all(hb.last_currents()[0] == 0))
    lag = time.monotonic() - t_last
    assert 0.8 * HEARTBEAT_TIMEOUT < lag < HEARTBEAT_TIMEOUT + 0.25, lag
    assert hb.spin(2.0, lambda: hb.states[-1].startswith('no heartbeat')), hb.states
    old = Header(stamp=hb.node.get_clock().now().to_msg())
    hb.pub_heartbeat.publish(old)                         # one new heartbeat, then it is replayed
    t_replay = time.monotonic() + 2 * HEARTBEAT_TIMEOUT
    while time.monotonic() < t_replay:
        hb.pub_heartbeat.publish(old)
        hb.spin(0.02)
    hb.currents.clear()
    hb.diags.clear()
    hb.spin(HEARTBEAT_TIMEOUT)
    assert hb.currents and all(np.all(c == 0) for c in hb.last_currents(len(hb.currents)))
    assert hb.spin(2.0, lambda: hb.last_status() is not None)
    s = hb.last_status()
    vals = {kv.key: kv.value for kv in s.values}
    assert s.level[0] == 1 and 'no heartbeat' in s.message and 'not newer' in s.message, s.message
    assert int(vals['heartbeat_lapses']) >= 1 and int(vals['rejected.heartbeat.stale_stamp']) >= 1
    hb.beating = True                                     # pressed again: currents come back
    assert np.any(hb.steady(nonzero=True) != 0)


def test_a_relaxed_aim_reports_the_field_at_the_newest_pose(rig, cfg, tmp_path):
    """
    With tip_pose_gain 0.5 the currents aim halfway to a new tip pose; `field` is at the pose.

    The aim makes the commanded field at its own point; the field the magnet feels, which the
    estimator takes, is the one at the newest tip pose.
    """
    params = {'start_enabled': True, 'publish_rate': RATE, 'max_current_rate': 0.0,
              'coil_names': NAMES, 'max_current': LIMITS.tolist(),
              'magnet_position': MAGNET.tolist(), 'dipole_direction': [0.0, 0.0, 1.0],
              'tip_pose_gain': 0.5, 'max_stamp_age': 0.0}
    with own_node(rig, tmp_path, 'coil_relaxed', 'relaxed', params) as client:
        R = np.eye(3)[:, [2, 0, 1]]                        # dipole along world z
        p1, p2 = np.array([0.0, 0.0, 0.01]), np.array([0.006, 0.0, 0.01])
        client.pub_pose.publish(pose_stamped(p1, R, Time(), 'world'))   # the first: taken whole
        B = np.array([0.0, 0.004, 0.002])
        client.command = (B, 'world', Time())
        model = cfg.dipole_model()
        amps = _model_order(client.steady(10.0, nonzero=True), cfg)
        np.testing.assert_allclose(model.field(p1, amps), B, atol=1e-9)
        client.pub_pose.publish(pose_stamped(p2, R, Time(), 'world'))
        aim = p1 + 0.5 * (p2 - p1)

        def aimed():
            c = client.last_currents()
            return bool(c) and np.allclose(model.field(aim, _model_order(c[0], cfg)), B,
                                           atol=1e-9)
        assert client.spin(5.0, aimed), 'the aim did not move halfway'
        amps = _model_order(client.steady(5.0, nonzero=True), cfg)
        np.testing.assert_allclose(model.field(aim, amps), B, atol=1e-9)
        client.fields.clear()
        client.spin(0.2)
        got = field_to_np(client.fields[-1])
        np.testing.assert_allclose(got, model.field(p2, amps), atol=1e-12)
        # not the aim's field: 3 mm apart it differs by 43 µT (measured)
        assert np.linalg.norm(got - B) > 2e-5
