"""
estimator_node estimates only once its compiled kernels are warm (prb_estimator.core.compiled).

At start the node compiles its kernels, or loads them from numba's cache, on a thread of its own.
Until they are warm it answers each field with a `kernels_warming` rejection, recorded on
`prb/estimate_inputs` as not estimated, and its diagnostics say WARN 'warming up the compiled
kernels' (keys `kernels`, `kernels_warm_s`); then it estimates, starting with the first field
after. A warm-up that fails leaves it refusing every field (`kernels_failed`, ERROR).

The node in its own process compiles from a numba cache (NUMBA_CACHE_DIR) of its own that holds
only the fused kernels (the largest, some 45 s of a core to compile): the others compile, so the
warm-up takes seconds (about 16 s of a core), long enough to send it a field, a service call and
SIGINT during it. The
warming and failing states themselves are also driven by hand in a node in this process.
"""
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, WrenchStamped
from rcl_interfaces.srv import GetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import MagneticField
from std_msgs.msg import Float64MultiArray

from graph import diag_value, publish_until, spin_until, wait_for_subscribers
from msg_adapters import estimate_inputs as record, geometry as geo, magnetic as mag, time as tm
from prb_estimator.cli import api
from prb_estimator.core import compiled
from prb_estimator.core.diagnostics import ERROR, OK, WARN, Status
from prb_estimator.ros.bringup import Bringup, call_service

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = json.loads((ROOT / 'config/example_scenario.json').read_text())
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = 'warm_test'
DEADLINE = 180.0        # s for the warm-up from an empty cache: generous on a loaded machine
# s from SIGINT to the exit: the runner's stop (its executor, SHUTDOWN_WAIT, the context), well
# before Bringup.stop's SIGTERM (5 s)
EXIT_BOUND = 5.0
WARMING_TEXT = 'warming up the compiled kernels'


def node_params() -> dict:
    # the stamps are fixed values far behind the node's clock: no stamp window
    return {**api.scenario_node_values(SCENARIO), 'diagnostics_period': 0.2, 'max_stamp_age': 0.0}


def start_cold(b: Bringup, tmp: Path):
    """Start estimator_node with a numba cache of its own: all but the fused kernels compile."""
    cache = tmp / 'numba_cache'
    if compiled.active():
        from numba.core.caching import _CacheLocator

        from prb_estimator.core.kernels import fused
        src = Path(fused.__file__)
        into = cache / _CacheLocator.get_suitable_cache_subpath(str(src))
        into.mkdir(parents=True)
        # `make test` compiled them into the checkout's own cache
        files = list((src.parent / '__pycache__').glob(f'{src.stem}.*.nb[ic]'))
        assert files, 'no compiled fused kernels in the checkout (make kernels)'
        for f in files:
            shutil.copy2(f, into / f.name)
    b.env['NUMBA_CACHE_DIR'] = str(cache)
    return b.start('estimator_node', 'prb_estimator.ros.nodes.estimator_node', namespace=NS,
                   params=node_params())


class Watch:
    """The test node: the estimator's statuses, records and contact wrenches, its inputs."""

    def __init__(self, node):
        self.node, self.statuses, self.records, self.wrenches = node, [], [], []
        name = f'{NS}/estimator_node: estimator'
        node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda a: self.statuses.extend(s for s in a.status if s.name == name), 50)
        node.create_subscription(Float64MultiArray, f'/{NS}/{record.TOPIC}',
                                 lambda m: self.records.append(record.from_msg(m)), 50)
        node.create_subscription(WrenchStamped, f'/{NS}/prb/contact_1/wrench',
                                 self.wrenches.append, 50)
        self.pub_field = node.create_publisher(MagneticField, f'/{NS}/field', 10)
        self.pub_grad = node.create_publisher(Float64MultiArray, f'/{NS}/field_gradient', 10)
        self.pub_con = node.create_publisher(PoseArray, f'/{NS}/constraints', LATCHED)

    def value(self, key, default=None):
        return diag_value(self.statuses, key, default)

    def status_after(self, start: int, pred, timeout: float = DEADLINE):
        """Return the first status from statuses[start:] that satisfies pred (None: none)."""
        found = []
        spin_until(self.node, lambda: found or found.extend(
            s for s in self.statuses[start:] if pred(s)), timeout)
        return found[0] if found else None

    def send_inputs(self) -> None:
        """Constraints and gradient, each until the node's diagnostics count it as accepted."""
        P = np.array([c['position'] for c in SCENARIO['contacts']])
        con = geo.np_to_pose_array(P, np.stack([np.eye(3)] * len(P)), tm.ns_to_stamp(0),
                                   'prb_base')
        grad = mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3)))
        assert wait_for_subscribers(self.node, self.pub_grad, timeout=DEADLINE)
        for key, pub, msg in (('constraints', self.pub_con, con),
                              ('field_gradient', self.pub_grad, grad)):
            assert publish_until(self.node, lambda: pub.publish(msg),
                                 lambda: int(self.value(f'accepted.{key}', 0)) >= 1, DEADLINE), key

    def take(self, stamp: int):
        """Publish the field stamped `stamp` (again if lost) until the node records it."""
        msg = mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(stamp), 'world')

        def recorded():
            return next((r for r in self.records if r.field_stamp_ns == stamp), None)
        assert publish_until(self.node, lambda: self.pub_field.publish(msg),
                             lambda: recorded() is not None, DEADLINE), stamp
        return recorded()


def test_the_node_warms_up_then_estimates_from_the_first_field_after(
        ros_domain_id, rclpy_node, tmp_path):
    with Bringup(ros_domain_id, tmp_path / 'logs') as b:
        start_cold(b, tmp_path)
        w = Watch(rclpy_node)

        def log() -> str:
            return b.log_text(f'{NS}/estimator_node')[-3000:]
        first = w.status_after(0, lambda s: True)
        assert first is not None, log()
        values = {kv.key: kv.value for kv in first.values}
        if not compiled.active():       # (PRB_ESTIMATOR_KERNELS=pure, or no numba): no warm-up
            assert values['kernels'] == compiled.describe() and values['kernels'].startswith(
                'pure'), values
            assert values['kernels_warm_s'] == '0.000', values
        else:
            assert values['kernels'] == 'compiled (numba)', values
            assert values['kernels_warm_s'] == 'warming', values
            assert first.level[0] == WARN and WARMING_TEXT in first.message, first.message
            # a field during the warm-up: not estimated, recorded as such, counted by its reason
            assert w.take(1).outcome == record.NOT_ESTIMATED
            # the executor serves requests during the warm-up
            cli = rclpy_node.create_client(GetParameters,
                                           f'/{NS}/estimator_node/get_parameters')
            assert spin_until(rclpy_node, cli.service_is_ready, DEADLINE)
            res = call_service(cli, GetParameters.Request(names=['mode']), DEADLINE,
                               wait=lambda fut, sec: spin_until(rclpy_node, fut.done, sec))
            assert res.values[0].string_value == 'constraints'
            n = len(w.statuses)
            st = w.status_after(n, lambda s: True)
            assert diag_value([st], 'kernels_warm_s') == 'warming', \
                'the warm-up took less time than a field and a service call: nothing was shown'
            assert int(diag_value([st], 'rejected.kernels_warming')) >= 1
            assert not w.wrenches
        w.send_inputs()
        warm = w.status_after(0, lambda s: diag_value([s], 'kernels_warm_s') != 'warming')
        assert warm is not None, log()
        assert float(diag_value([warm], 'kernels_warm_s')) >= 0.0
        # the first field after the node said it is warm is estimated
        rec = w.take(2)
        assert rec.outcome == record.PUBLISHED, (rec, log())
        assert spin_until(rclpy_node, lambda: any(
            tm.stamp_to_ns(m.header.stamp) == 2 for m in w.wrenches), DEADLINE)
        # and the summary is that of an estimating node (fields keep coming: none is stale)
        n, stamp = len(w.statuses), [2]

        def ok() -> bool:
            stamp[0] += 1
            w.pub_field.publish(mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(stamp[0]),
                                                'world'))
            spin_until(rclpy_node, lambda: False, 0.05)
            return any(s.level[0] == OK for s in w.statuses[n:])
        assert spin_until(rclpy_node, ok, 30), [s.message for s in w.statuses[-3:]]
        assert next(s for s in w.statuses[n:] if s.level[0] == OK).message == 'estimating'
        if compiled.active():
            assert 'kernels: compiled (numba), warm in' in log(), log()
        assert not b.dead()


def test_sigint_during_the_warm_up_ends_the_node_cleanly(ros_domain_id, rclpy_node, tmp_path):
    if not compiled.active():
        pytest.skip(f'kernels {compiled.describe()}: no warm-up to interrupt')
    with Bringup(ros_domain_id, tmp_path / 'logs') as b:
        proc = start_cold(b, tmp_path)
        w = Watch(rclpy_node)
        st = w.status_after(0, lambda s: True)
        assert st is not None and diag_value([st], 'kernels_warm_s') == 'warming', \
            b.log_text(f'{NS}/estimator_node')
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        assert spin_until(rclpy_node, lambda: proc.poll() is not None, 30)
        took = time.monotonic() - t0
        text = b.log_text(f'{NS}/estimator_node')
    assert proc.returncode == 0, text[-3000:]
    assert took < EXIT_BOUND, (took, text[-3000:])
    assert 'warm in' not in text, 'the warm-up ended before the stop: nothing was interrupted'
    assert 'Traceback' not in text and 'Fatal Python error' not in text, text[-3000:]
    print(f'exit {took:.2f} s after SIGINT during the warm-up')


# ------------------------------------------------------------- the states driven in this process
@pytest.fixture
def in_process(tmp_path, monkeypatch):
    """
    Yield a factory: estimator_node in this process, on the pure path, with a stand-in warm-up.

    `make(warm_up)`: the node calls `warm_up()` on its warm-up thread; its records are collected
    (node.records) instead of published.
    """
    import rclpy
    from prb_estimator.ros.nodes.estimator_node import EstimatorNode
    f = tmp_path / 'params.yaml'
    # (a first estimate may take longer than the default field_timeout: no stale field here)
    f.write_text(yaml.safe_dump({'/**': {'ros__parameters': {**node_params(),
                                                             'field_timeout': 60.0}}}))
    rclpy.init(args=['--ros-args', '--params-file', str(f)])
    made = []

    def make(warm_up):
        monkeypatch.setattr(compiled, 'warm_up', warm_up)
        monkeypatch.setattr(compiled, 'is_warm', lambda: False)
        with compiled.forced(False):
            node = EstimatorNode()
        made.append(node)
        node.records = []
        node.pub_inputs = type('Collect', (), {'publish': lambda _, data: node.records.append(
            record.from_cdr(data))})()
        P = np.array([c['position'] for c in SCENARIO['contacts']])        # as their callbacks
        node.on_constraints(geo.np_to_pose_array(P, np.stack([np.eye(3)] * len(P)),
                                                 tm.ns_to_stamp(5), 'prb_base'))
        node._feeder('field_gradient')(
            mag.np_to_gradient(np.reshape(SCENARIO['field_gradient'], (3, 3))))
        return node
    try:
        yield make
    finally:
        for node in made:
            node.destroy_node()
        rclpy.shutdown()


def field_bytes(stamp: int) -> bytes:
    return serialize_message(mag.np_to_field(SCENARIO['field'], tm.ns_to_stamp(stamp), 'world'))


def hand_field(node, stamp: int):
    """Give the node one field and run its estimate (as its wake timer does); return the record."""
    node.on_field(field_bytes(stamp))
    node.estimate_newest_field()
    return node.records[-1]


def diagnose(node) -> Status:
    st = Status('estimator')
    node.diagnose(st)
    return st


def test_fields_before_the_warm_up_ends_are_refused_and_recorded(in_process):
    release = threading.Event()

    def warm_up():
        assert release.wait(30)
        return 1.25
    node = in_process(warm_up)
    st = diagnose(node)
    assert st.level == WARN and st.message.startswith(WARMING_TEXT), st.message
    assert st.values['kernels'] == 'pure (forced)' and st.values['kernels_warm_s'] == 'warming'
    rec = hand_field(node, 10)
    assert rec.outcome == record.NOT_ESTIMATED and rec.index == 0 and rec.field_stamp_ns == 10
    assert rec.constraints_stamp_ns == 5                 # the inputs in use are recorded
    assert node.rejections.count('kernels_warming') == 1 and node.session.counters.estimates == 0
    st = diagnose(node)
    assert st.values['rejected.kernels_warming'] == '1'
    assert (st.level, st.message) == (WARN, WARMING_TEXT)        # not held as a rejection too
    release.set()
    node._warm_thread.join(30)
    st = diagnose(node)
    assert st.values['kernels_warm_s'] == '1.250'
    rec = hand_field(node, 11)                           # the first field after: estimated
    assert rec.outcome == record.PUBLISHED and rec.index == 1
    assert node.session.counters.estimates == 1
    st = diagnose(node)
    # the warming rejection, just before, does not hold the summary up
    assert (st.level, st.message) == (OK, 'estimating'), st.message


def test_a_failed_warm_up_is_an_error_and_no_field_is_estimated(in_process):
    def warm_up():
        raise RuntimeError('LLVM ERROR: out of registers\n  a second line the summary leaves out')
    node = in_process(warm_up)
    node._warm_thread.join(30)
    st = diagnose(node)
    assert st.level == ERROR and st.values['kernels_warm_s'] == 'failed'
    assert 'failed to warm up (RuntimeError: LLVM ERROR: out of registers;' in st.message
    assert 'second line' not in st.message and 'PRB_ESTIMATOR_KERNELS=pure' in st.message
    for k in range(3):
        assert hand_field(node, 20 + k).outcome == record.NOT_ESTIMATED
    assert node.rejections.count('kernels_failed') == 3 and node.session.counters.estimates == 0
    st = diagnose(node)
    assert st.level == ERROR and st.message.count('failed to warm up') == 1, st.message
