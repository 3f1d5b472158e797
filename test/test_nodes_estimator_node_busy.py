"""
estimator_node answers while it works: services and SIGINT with its executor saturated.

The fused estimator in its own process is fed fields at 1 kHz (the fastest the contract names),
with a tracked shape of max_shape_points points, on the pure path (PRB_ESTIMATOR_KERNELS=pure:
about 3 ms an estimate, more than the stream leaves it, so a field is always waiting when an
estimate ends; the compiled kernels answer most of a 1 kHz stream and would not saturate it).
While it estimates without pause, a get_parameters and a set_parameters call are answered, and
SIGINT ends the process (exit 0) within a bound set by one estimate's solver_time_budget, not by
the stream.
"""
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from graph import wait_for_kernels_warm
from msg_adapters import geometry as geo, magnetic as mag, serialized, time as tm
from prb_estimator.cli import api
from prb_estimator.core.estimation import plausibility as lim
from prb_estimator.core.vision import curves
from prb_estimator.ros.bringup import Bringup, call_service

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = 'busy_test'
FIELD_RATE = 1000.0             # Hz, the fastest field the contract names
DEADLINE = 60.0                 # s for an event: generous on a loaded machine
# s from a request to its answer while the node estimates without pause: a request waits for at
# most the estimate under way (solver_time_budget) and the executor's turn; measured below 0.2 s
# beside a CPU-bound process
ANSWER_BOUND = 4 * lim.SOLVER_TIME_BUDGET
# s from SIGINT to the process's exit: the estimate under way, then the node's shutdown (its
# executor, its context; measured about 0.5 s beside a CPU-bound process)
EXIT_BOUND = 2 * lim.SOLVER_TIME_BUDGET + 3.0


@pytest.fixture
def estimator(ros_domain_id, tmp_path):
    params = {**api.scenario_node_values(SCENARIO), 'diagnostics_period': 0.5, 'mode': 'fused',
              'tracked_shape_timeout': 5.0}
    with Bringup(ros_domain_id, tmp_path) as b:
        b.start('estimator_node', 'prb_estimator.ros.nodes.estimator_node', namespace=NS,
                params=params, env={'PRB_ESTIMATOR_KERNELS': 'pure'})
        yield b


class Stream:
    """The test node publishing fields back to back (and the shape at 30 Hz) while it spins."""

    def __init__(self, node):
        self.node, self.sent, self.estimates = node, 0, []
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        node.create_subscription(WrenchStamped, f'/{NS}/prb/contact_1/wrench',
                                 lambda m: self.estimates.append(time.monotonic()), 100)
        self.pub_field = node.create_publisher(MagneticField, f'/{NS}/field', 10)
        self.pub_grad = node.create_publisher(Float64MultiArray, f'/{NS}/field_gradient', 10)
        self.pub_con = node.create_publisher(PoseArray, f'/{NS}/constraints', LATCHED)
        self.pub_shape = node.create_publisher(PathMsg, f'/{NS}/tracker/shape', 10)
        est, kw = api.scenario_estimator(SCENARIO)
        shape = curves.resample_polyline(est.estimate(**kw).shape_points, lim.MAX_SHAPE_POINTS)
        # its bytes, refilled with each new stamp (building 2000 poses takes longer than a frame)
        self.shape = serialized.path_template('prb_base', len(shape))
        self.shape_values = np.hstack([shape, np.tile([0.0, 0.0, 0.0, 1.0], (len(shape), 1))])
        self.grad = mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
        self._shape_at = 0.0

    def inputs(self) -> None:
        now = time.monotonic()
        if now - self._shape_at > 1 / 30:
            self._shape_at = now
            self.pub_shape.publish(self.shape.fill(tm.ns_to_stamp(time.time_ns()),
                                                   self.shape_values.ravel()))
            self.pub_grad.publish(self.grad)
        self.pub_field.publish(mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(time.time_ns()),
                                               'world'))
        self.sent += 1

    def until(self, condition, timeout: float = DEADLINE) -> bool:
        """Publish fields at FIELD_RATE and spin until condition() holds."""
        now = time.monotonic()
        end, due = now + timeout, now
        while now < end:
            if condition():
                return True
            if now >= due:
                self.inputs()
                due = max(due + 1.0 / FIELD_RATE, now - 0.01)
            self.executor.spin_once(timeout_sec=max(0.0, min(due - time.monotonic(), 0.001)))
            now = time.monotonic()
        return bool(condition())

    def answer_time(self, client, request):
        """Send a request while streaming; return (seconds to its answer, the answer)."""
        t0 = time.monotonic()
        fut = client.call_async(request)
        assert self.until(fut.done, DEADLINE), f'{client.srv_name} unanswered'
        return time.monotonic() - t0, fut.result()


def test_services_and_sigint_are_answered_while_the_node_estimates_without_pause(estimator,
                                                                                 rclpy_node):
    node = rclpy_node
    wait_for_kernels_warm(node, NS)         # (a cold warm-up would eat the deadlines below)
    s = Stream(node)
    P = np.array([c['position'] for c in SCENARIO['contacts']])
    s.pub_con.publish(geo.np_to_pose_array(P, np.stack([np.eye(3)] * 2), tm.ns_to_stamp(0),
                                           'prb_base'))
    assert s.until(lambda: s.pub_field.get_subscription_count() > 0, DEADLINE)
    get = node.create_client(GetParameters, f'/{NS}/estimator_node/get_parameters')
    put = node.create_client(SetParameters, f'/{NS}/estimator_node/set_parameters')
    assert get.wait_for_service(timeout_sec=DEADLINE) and put.wait_for_service(DEADLINE)
    # first answers before the stream, resent if lost (the response path matched: see
    # bringup.call_service)
    request = GetParameters.Request(names=['mode'])
    for client, req in ((get, request), (put, SetParameters.Request())):
        call_service(client, req, DEADLINE, wait=lambda fut, sec: s.until(fut.done, sec))
    t_idle, _ = s.answer_time(get, request)
    assert s.until(lambda: len(s.estimates) >= 20), estimator.log_text(f'{NS}/estimator_node')

    # saturated: over a stretch, at least two fields sent for each one estimated, so one is
    # always waiting when an estimate ends (measured 2.7–3.0 on a quiet machine)
    n0, e0 = s.sent, len(s.estimates)
    assert s.until(lambda: len(s.estimates) >= e0 + 30)
    sent, done = s.sent - n0, len(s.estimates) - e0
    assert sent > 2 * done, (sent, done)

    waits = []
    for _ in range(3):
        t, res = s.answer_time(get, request)
        assert res.values[0].string_value == 'fused'
        waits.append(t)
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=5.0)
    t, res = s.answer_time(put, SetParameters.Request(
        parameters=[Parameter(name='marker_rate', value=value)]))
    assert res.results[0].successful, res.results[0].reason
    waits.append(t)
    assert max(waits) < ANSWER_BOUND, (waits, t_idle)

    # SIGINT while it estimates: the process ends, exit 0, within the bound
    proc = estimator.procs[f'{NS}/estimator_node']
    e1 = len(s.estimates)
    assert s.until(lambda: len(s.estimates) > e1 + 5)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    assert s.until(lambda: proc.poll() is not None, DEADLINE)
    t_exit = time.monotonic() - t0
    assert proc.returncode == 0, estimator.log_text(f'{NS}/estimator_node')[-3000:]
    assert t_exit < EXIT_BOUND, t_exit
    print(f'answers while saturated {np.round(waits, 3).tolist()} s (idle {t_idle:.3f} s), '
          f'{sent} fields for {done} estimates, exit {t_exit:.2f} s after SIGINT')
