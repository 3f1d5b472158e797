"""
Requests from an unfriendly process on the domain: every one answered, none ends a driver.

Each managed driver runs in its own process (Bringup); this process sends it every transition
its current state does not have (by label and by id, internal and unknown ones too), calls its
services in the wrong states and sends parameters it refuses. Each request must be answered, a
refused transition with ``success: false``, and the node must stay in its state, alive, with the
refusal on /diagnostics. Then the coil node's heartbeat window: a heartbeat stamped far in the
future is refused and the real heartbeats that follow enable the currents.
"""
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import SetBool, Trigger

from msg_adapters.diagnostics import msg_to_status
from msg_adapters.magnetic import array_to_np, np_to_field
from prb_estimator.core.gsv8.emulator import Gsv8Emulator
from prb_estimator.ros.bringup import Bringup

pytestmark = pytest.mark.graph

COIL = 'prb_estimator.ros.nodes.coil_field_node'
K3D40 = 'prb_estimator.ros.nodes.k3d40_node'
TRACKER = 'prb_estimator.ros.nodes.stereo_tracker_node'
TRACKER_CONFIG = Path(__file__).resolve().parent.parent / 'config' / 'stereo_tracker.yaml'
ANSWER = 60.0           # s: generous deadline for one answer on a loaded machine
ATTEMPT = 5.0           # s: a request unanswered this long is sent again (a lost response)
B_CMD = np.array([0.0, 0.004, 0.003])              # 5 mT: well within the coils

# the transitions each primary state does not have: by label, and by id (lifecycle_msgs/Transition:
# 1 configure, 2 cleanup, 3 activate, 4 deactivate, 5/6/7 shutdown from unconfigured / inactive /
# active, 10.. the internal transition_success / _failure / _error), unknown ones, an empty request
INVALID = {
    'unconfigured': [('activate', 0), ('deactivate', 0), ('cleanup', 0), ('', 3), ('', 4), ('', 2),
                     ('', 6), ('', 7), ('', 10), ('transition_success', 0), ('', 60),
                     ('no_such_transition', 0), ('', 99), ('', 0)],
    'inactive': [('configure', 0), ('deactivate', 0), ('', 1), ('', 4), ('', 5), ('', 7),
                 ('', 31), ('transition_failure', 0)],
    'active': [('configure', 0), ('activate', 0), ('cleanup', 0), ('', 1), ('', 2), ('', 3),
               ('', 5), ('', 6), ('', 40)],
    'finalized': [('configure', 0), ('activate', 0), ('shutdown', 0), ('', 1), ('', 5), ('', 7),
                  ('', 8)],
}
# the valid transition (by label) from each state to the next one of the walk
WALK = (('unconfigured', 'configure'), ('inactive', 'activate'), ('active', 'shutdown'),
        ('finalized', None))


class Hostile:
    """The unfriendly process: a node in its own context, spun here while it waits."""

    def __init__(self, domain: int, name: str):
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.diags = []
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: self.diags.extend(msg_to_status(s) for s in m.status), 100)
        self.clients = {}
        self.before_spin = None
        self.watched = None          # (process, its log): a call fails at once when it has died

    def watch(self, proc, log) -> None:
        """Fail every later call at once, with `log()`, should `proc` exit."""
        self.watched = proc, log

    def spin_until(self, pred, timeout: float = ANSWER) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.before_spin is not None:
                self.before_spin()
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(pred())

    def call(self, srv_type, name: str, request, timeout: float = ANSWER):
        """Send `request` until it is answered (each of ours may be repeated); its response."""
        key = (srv_type, name)
        if key not in self.clients:
            self.clients[key] = self.node.create_client(srv_type, name)
        client = self.clients[key]
        assert self.spin_until(client.service_is_ready, timeout), f'{name}: no service'
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.watched is not None and self.watched[0].poll() is not None:
                raise AssertionError(f'{name}: the node died (exit {self.watched[0].returncode})'
                                     f'\n{self.watched[1]()[-3000:]}')
            fut = client.call_async(request)
            if self.spin_until(fut.done, min(ATTEMPT, max(0.0, end - time.monotonic()))):
                return fut.result()
            client.remove_pending_request(fut)
        raise AssertionError(f'{name}: no answer within {timeout:g} s')

    def change_state(self, fqn: str, label: str = '', id_: int = 0) -> bool:
        req = ChangeState.Request()
        req.transition.label, req.transition.id = label, id_
        return self.call(ChangeState, f'{fqn}/change_state', req).success

    def state(self, fqn: str) -> str:
        return self.call(GetState, f'{fqn}/get_state', GetState.Request()).current_state.label

    def status(self, name_part: str, pred, timeout: float = ANSWER):
        """Return the first /diagnostics status from now on naming `name_part` with pred true."""
        seen_up_to = [len(self.diags)]
        found = []

        def seen():
            new, seen_up_to[0] = self.diags[seen_up_to[0]:], len(self.diags)
            found.extend(st for st in new if name_part in st.name and pred(st))
            return bool(found)
        assert self.spin_until(seen, timeout), f'no such status of {name_part}: {self.diags[-2:]}'
        return found[0]

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def hostile(ros_domain_id):
    h = Hostile(ros_domain_id, 'hostile_client')
    yield h
    h.close()


def _refused(st) -> int:
    return int(st.values.get('refused_requests', 0))


def walk_with_invalid_requests(h: Hostile, b: Bringup, proc, fqn: str, key: str,
                               in_state=lambda state: None) -> None:
    """
    Walk the node unconfigured → inactive → active → finalized with every invalid request.

    In each state: every invalid transition answered false, the node still in that state, alive,
    the refusals counted on /diagnostics with the reason; the other lifecycle services answered;
    then `in_state(state)` (the node's own services in that state) and the valid transition on.
    """
    h.watch(proc, lambda: b.log_text(key))
    refused = 0
    for state, valid in WALK:
        assert h.state(fqn) == state, b.log_text(key)[-3000:]
        for label, id_ in INVALID[state]:
            assert not h.change_state(fqn, label, id_), (state, label, id_)
            assert h.state(fqn) == state, (state, label, id_, b.log_text(key)[-3000:])
            assert proc.poll() is None, b.log_text(key)[-3000:]
        refused += len(INVALID[state])
        st = h.status(fqn.strip('/'), lambda st: _refused(st) >= refused)
        assert 'refused' in st.values['last_refused_request'], st.values
        assert st.values['lifecycle_state'] == state
        assert h.call(GetAvailableStates, f'{fqn}/get_available_states',
                      GetAvailableStates.Request()).available_states
        transitions = h.call(GetAvailableTransitions, f'{fqn}/get_available_transitions',
                             GetAvailableTransitions.Request()).available_transitions
        assert all(t.start_state.label == state for t in transitions), transitions
        in_state(state)
        if valid is not None:
            assert h.change_state(fqn, valid), (state, valid, b.log_text(key)[-3000:])
    assert proc.poll() is None
    log = b.log_text(key)
    assert 'refused: not a transition from state' in log and 'Traceback' not in log, log[-3000:]


def hostile_parameters(h: Hostile, fqn: str, double_param: str) -> None:
    """Set parameters the node refuses (undeclared, wrong type, read-only): each answered."""
    def param(name, type_, **value):
        return ParameterMsg(name=name, value=ParameterValue(type=type_, **value))
    req = SetParameters.Request(parameters=[
        param('no_such_parameter', ParameterType.PARAMETER_DOUBLE, double_value=1.0),
        param(double_param, ParameterType.PARAMETER_STRING, string_value='not a number'),
        param('diagnostics_period', ParameterType.PARAMETER_DOUBLE, double_value=-1.0)])
    results = h.call(SetParameters, f'{fqn}/set_parameters', req).results
    assert len(results) == 3 and not any(r.successful for r in results), results
    # an undeclared name: answered (rclpy answers no values at all then)
    h.call(GetParameters, f'{fqn}/get_parameters',
           GetParameters.Request(names=['no_such_parameter', 'diagnostics_period']))
    got = h.call(GetParameters, f'{fqn}/get_parameters',
                 GetParameters.Request(names=['diagnostics_period']))
    assert [v.double_value for v in got.values] == [0.2]


# ---------------------------------------------------------------------------------- the drivers
def test_coil_field_node_answers_every_request_in_every_state(ros_domain_id, hostile, tmp_path):
    fqn, key = '/hostile/coil_field_node', 'hostile/coil_field_node'
    with Bringup(ros_domain_id, tmp_path) as b:
        proc = b.start('coil_field_node', COIL, namespace='hostile',
                       params={'start_active': False, 'diagnostics_period': 0.2})

        def enable(state):
            for on in (True, False, True):
                r = hostile.call(SetBool, '/hostile/enable', SetBool.Request(data=on))
                assert r.message, r
                if on and state != 'active':
                    assert state in r.message, r.message     # currents stay zero: says why
            hostile_parameters(hostile, fqn, 'command_timeout')
        walk_with_invalid_requests(hostile, b, proc, fqn, key, enable)
        codes = b.stop()
    assert codes[key] == 0, b.log_text(key)


def test_k3d40_node_answers_every_request_in_every_state(ros_domain_id, hostile, tmp_path):
    emu = Gsv8Emulator(link=str(tmp_path / 'gsv8'), rate=100.0, checksum=True, channels=8)
    emu.start()
    fqn = '/fz/k3d40_node'
    try:
        with Bringup(ros_domain_id, tmp_path) as b:
            proc = b.start('k3d40_node', K3D40, namespace='fz', params={
                'port': emu.path, 'start_active': False, 'diagnostics_period': 0.2,
                'tare_seconds': 0.2})

            def tare(state):
                r = hostile.call(Trigger, '/fz/tare', Trigger.Request())
                assert r.message, r
                if state in ('unconfigured', 'finalized'):
                    assert not r.success and 'not tared' in r.message, r.message
                hostile_parameters(hostile, fqn, 'filter_cutoff_hz')
            walk_with_invalid_requests(hostile, b, proc, fqn, 'fz/k3d40_node', tare)
            codes = b.stop()
        assert codes['fz/k3d40_node'] == 0, b.log_text('fz/k3d40_node')
    finally:
        emu.close()


def test_stereo_tracker_node_answers_every_request_in_every_state(
        ros_domain_id, hostile, tmp_path):
    fqn = '/trk_hostile/stereo_tracker_node'
    with Bringup(ros_domain_id, tmp_path) as b:
        proc = b.start('stereo_tracker_node', TRACKER, namespace='trk_hostile',
                       params_file=TRACKER_CONFIG,
                       params={'tube_length': 0.075, 'diagnostics_period': 0.2,
                               'start_active': False})
        walk_with_invalid_requests(
            hostile, b, proc, fqn, 'trk_hostile/stereo_tracker_node',
            lambda state: hostile_parameters(hostile, fqn, 'sync_slop'))
        codes = b.stop()
    assert codes['trk_hostile/stereo_tracker_node'] == 0


def test_a_service_whose_handler_raises_is_answered_false_and_the_node_goes_on(ros_domain_id):
    """Every service a driver creates (its own and rclpy's parameter services) answers."""
    from prb_estimator.core.parameters.schema import START_ACTIVE, NodeSchema
    from prb_estimator.ros.managed_driver import ManagedDriver
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    try:
        node = ManagedDriver('hostile_in_process', NodeSchema('hostile_in_process',
                                                              [START_ACTIVE]),
                             context=ctx)

        def broken(request, response):
            raise RuntimeError('the handler failed')
        srv = node.create_service(Trigger, 'broken', broken)
        r = srv.callback(Trigger.Request(), Trigger.Response())
        assert not r.success and 'the handler failed' in r.message, r
        assert node.refusals.total == 1 and 'broken' in node.last_refusal
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


# ---------------------------------------------------------------------------------- the heartbeat
def test_a_far_future_heartbeat_is_refused_and_the_next_real_one_enables(
        ros_domain_id, hostile, tmp_path):
    h = hostile
    key = 'pedal/coil_field_node'
    with Bringup(ros_domain_id, tmp_path) as b:
        b.start('coil_field_node', COIL, namespace='pedal', params={
            'start_enabled': True, 'require_heartbeat': True, 'heartbeat_timeout': 1.0,
            'heartbeat_window': 2.0, 'command_timeout': 1.0, 'max_current_rate': 0.0,
            'diagnostics_period': 0.2})
        currents = []
        h.node.create_subscription(Float64MultiArray, '/pedal/coil_currents',
                                   lambda m: currents.append(array_to_np(m)), 100)
        pub_field = h.node.create_publisher(MagneticField, '/pedal/field_command', 10)
        pub_beat = h.node.create_publisher(Header, '/pedal/heartbeat', 10)
        h.before_spin = lambda: pub_field.publish(np_to_field(B_CMD, Time(), 'world'))
        assert h.spin_until(lambda: len(currents) > 5), b.log_text(key)

        def far_future():
            now = h.node.get_clock().now().nanoseconds
            return Header(stamp=Time(sec=now // 10**9 + 365 * 24 * 3600, nanosec=now % 10**9))
        # the attacker's heartbeat, a year ahead, sent until the node says it refused it
        last = [0.0]

        def send_future():
            pub_field.publish(np_to_field(B_CMD, Time(), 'world'))
            if time.monotonic() - last[0] > 0.5:
                pub_beat.publish(far_future())
                last[0] = time.monotonic()
        h.before_spin = send_future
        st = h.status(key, lambda st: int(
            st.values.get('rejected.heartbeat.outside_window', 0)) >= 1)
        assert 'heartbeat_window' in st.message and 'ahead of' in st.message, st.message
        assert st.values['heartbeats'] == '0', st.values
        assert not np.any(currents[-1])                     # still no current
        # the operator's real heartbeats: the currents come on
        k = len(currents)

        def send_real():
            pub_field.publish(np_to_field(B_CMD, Time(), 'world'))
            pub_beat.publish(Header(stamp=h.node.get_clock().now().to_msg()))
        h.before_spin = send_real
        assert h.spin_until(lambda: len(currents) > k and np.any(currents[-1])), \
            b.log_text(key)[-3000:]
        st = h.status(key, lambda st: int(st.values.get('heartbeats', 0)) >= 1)
        assert int(st.values.get('rejected.heartbeat.stale_stamp', 0)) == 0, st.values
        h.before_spin = None
        codes = b.stop()
    assert codes[key] == 0, b.log_text(key)
