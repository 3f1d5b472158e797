"""
Check that the conductors' service calls survive a lost answer.

The conductors' service calls survive a lost answer (Fast DDS drops a response whose client
the server has not matched yet): a lifecycle
transition is judged by the node's state, an idempotent call is sent again. Fakes, no DDS.
"""
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from prb_estimator.ros.bringup import LifecycleClient, call_service


class Future:
    def __init__(self, result=None, answered=True):
        self._result, self._answered = result, answered

    def done(self):
        return self._answered

    def result(self):
        return self._result


class FakeLifecycle(LifecycleClient):
    """
    A managed node whose answers are scripted.

    `changes` (per change_state call: True/False for the answer's success, None for a lost answer),
    `states` (per get_state call: a label or None for a lost answer).
    """

    def __init__(self, changes, states):
        self.fqn = '/fixture_1/k3d40_node'
        self.changes, self.states = list(changes), list(states)
        self.sent, self.asked, self.forgotten = 0, 0, 0

    def change_state(self, transition):
        self.sent += 1
        ok = self.changes.pop(0) if self.changes else None
        return Future(SimpleNamespace(success=ok), answered=ok is not None)

    def get_state(self):
        self.asked += 1
        label = self.states.pop(0) if self.states else None
        return Future(
            SimpleNamespace(current_state=SimpleNamespace(label=label)), answered=label is not None
        )

    def forget(self, fut):
        self.forgotten += 1


def test_a_transition_whose_answer_is_lost_is_judged_by_the_state():
    c = FakeLifecycle([None], ['inactive'])
    c.transition('configure', timeout=5, attempt=0.05)
    assert (c.sent, c.asked, c.forgotten) == (1, 1, 1)


def test_a_lost_request_is_sent_again():
    c = FakeLifecycle([None, True], ['unconfigured'])
    c.transition('configure', timeout=5, attempt=0.05)
    assert (c.sent, c.asked) == (2, 1)


def test_a_transition_still_running_is_asked_about_again():
    c = FakeLifecycle([None], [None, 'activating', 'active'])
    c.transition('activate', timeout=5, attempt=0.05)
    assert (c.sent, c.asked) == (1, 3)


def test_a_repeat_refused_because_the_first_went_through_counts_as_made():
    c = FakeLifecycle([None, False], ['inactive', 'active'])
    c.transition('activate', timeout=5, attempt=0.05)
    assert c.sent == 2


def test_a_refused_repeat_waits_for_a_state_answered_late():
    # the first answer lost, the repeat refused (the node had made it), then the node too busy
    # to answer its state at once, and still activating: the transition was made
    c = FakeLifecycle([None, False], ['inactive', None, None, 'activating', 'active'])
    c.transition('activate', timeout=5, attempt=0.05)
    assert (c.sent, c.asked) == (2, 5)


def test_a_refused_transition_raises_naming_the_node():
    c = FakeLifecycle([False], ['unconfigured'])
    with pytest.raises(RuntimeError, match=r'/fixture_1/k3d40_node: configure failed'):
        c.transition('configure', timeout=5, attempt=0.05)


def test_a_node_in_an_unexpected_state_raises():
    c = FakeLifecycle([None], ['finalized'])
    with pytest.raises(RuntimeError, match='the node is finalized'):
        c.transition('configure', timeout=5, attempt=0.05)


def test_silence_raises_after_the_timeout():
    c = FakeLifecycle([], [])
    t = time.monotonic()
    with pytest.raises(RuntimeError, match='configure got no answer within 0.3 s'):
        c.transition('configure', timeout=0.3, attempt=0.05)
    assert 0.3 <= time.monotonic() - t < 2.0


class FakeClient:
    srv_name = '/fixture_1/tare'

    def __init__(self, answers, available=True):
        self.answers, self.available = list(answers), available
        self.calls, self.removed = 0, 0

    def wait_for_service(self, timeout_sec):
        return self.available

    def call_async(self, request):
        self.calls += 1
        r = self.answers.pop(0) if self.answers else None
        return Future(r, answered=r is not None)

    def remove_pending_request(self, fut):
        self.removed += 1


def test_an_idempotent_call_is_sent_again_when_its_answer_is_lost():
    c = FakeClient([None, 'tared'])
    assert call_service(c, object(), timeout=5, attempt=0.05) == 'tared'
    assert (c.calls, c.removed) == (2, 1)


def test_a_caller_that_spins_its_own_node_waits_with_its_spin():
    c, waited = FakeClient([None, 'tared']), []

    # as a test's probe would: spin until answered or the attempt ends
    def spin(fut, seconds):
        waited.append(seconds)
        return fut.done()
    assert call_service(c, object(), timeout=5, attempt=0.05, wait=spin) == 'tared'
    assert c.calls == 2 and waited[0] == pytest.approx(0.05) and len(waited) == 2


def test_an_unanswered_or_missing_service_raises():
    with pytest.raises(RuntimeError, match='/fixture_1/tare did not answer within 0.2 s'):
        call_service(FakeClient([]), object(), timeout=0.2, attempt=0.05)
    with pytest.raises(RuntimeError, match='/fixture_1/tare is not available'):
        call_service(FakeClient(['x'], available=False), object(), timeout=0.2, attempt=0.05)


def test_shutdown_whose_request_is_lost_is_sent_again_from_any_primary_state():
    c = FakeLifecycle([None, True], ['active'])
    c.transition('shutdown', timeout=5, attempt=0.05)
    assert (c.sent, c.asked) == (2, 1)


@pytest.mark.graph
def test_a_node_started_from_another_checkout_runs_that_checkout_s_module(tmp_path):
    # bench_estimator_latency --baseline-root: the same module name, found in source_root first
    from prb_estimator.ros.bringup import Bringup
    other = tmp_path / 'checkout'
    nodes = other / 'prb_estimator' / 'ros' / 'nodes'
    nodes.mkdir(parents=True)
    for pkg in (nodes.parent.parent, nodes.parent, nodes):
        (pkg / '__init__.py').write_text('')
    (nodes / 'estimator_node.py').write_text(
        'import msg_adapters, prb_estimator\n'
        'print("from", prb_estimator.__file__, msg_adapters.__file__)\n')
    with Bringup(0, log_dir=tmp_path / 'logs') as b:
        b.start(
            'estimator_node', 'prb_estimator.ros.nodes.estimator_node', source_root=other
        ).wait(timeout=30)
        line = b.log_text('estimator_node')
    here = str(Path(__file__).resolve().parent.parent)
    # the checkout's own package; what it lacks (msg_adapters here) still comes from this one
    assert (
        f'from {other.resolve()}/prb_estimator/__init__.py {here}/msg_adapters/__init__.py' in line
    ), line
