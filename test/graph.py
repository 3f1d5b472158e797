"""Helpers for graph tests: spin a test node until something arrives."""
import time

import rclpy


def spin_until(node, condition, timeout: float = 10.0, step: float = 0.02) -> bool:
    """Spin `node` (its own context) until condition() is true or the timeout passes."""
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            executor.spin_once(timeout_sec=step)
        return bool(condition())
    finally:
        executor.remove_node(node)


def spin_for(node, seconds: float) -> None:
    spin_until(node, lambda: False, timeout=seconds)


def wait_for_subscribers(node, publisher, count: int = 1, timeout: float = 10.0) -> bool:
    return spin_until(node, lambda: publisher.get_subscription_count() >= count, timeout)


def publish_until(node, publish, condition, timeout: float = 15.0, period: float = 0.5) -> bool:
    """
    Publish now and again every `period` s until condition() holds.

    publish() now and again every `period` s until condition() holds (the event that says the
    message arrived, e.g. an estimate with its stamp or a diagnostics counter), for inputs sent
    best effort that a fresh subscription may miss.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        publish()
        if spin_until(node, condition, min(period, max(0.0, deadline - time.monotonic()))):
            return True
    return bool(condition())


def diag_value(statuses, key: str, default=None):
    """
    Return the value of `key` in the newest of `statuses` that has it.

    The statuses are diagnostic_msgs DiagnosticStatus messages.
    """
    for s in reversed(statuses):
        for kv in s.values:
            if kv.key == key:
                return kv.value
    return default


def wait_for_stamp_span(node, messages, start: int, seconds: float, timeout=None) -> bool:
    """
    Spin until messages[start:] span `seconds` s of their own header stamps.

    A rate or a hold is judged over the stamps the publisher gave, not over a wall-clock window
    of this process, which a loaded machine delays; the deadline (default: ten times the span
    plus 10 s) covers late delivery.
    """
    def spanned():
        got = messages[start:]
        return len(got) >= 2 and (stamp_ns(got[-1]) - stamp_ns(got[0])) >= seconds * 1e9

    return spin_until(node, spanned, 10.0 + 10.0 * seconds if timeout is None else timeout)


def stamp_ns(msg) -> int:
    """Return the header stamp of `msg` in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def processes_naming(text: str) -> list[str]:
    """Return the command lines of running processes that contain `text` (a run's folder)."""
    from pathlib import Path
    found = []
    for proc in Path('/proc').iterdir():
        try:
            cmd = (proc / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if text in cmd:
            found.append(cmd)
    return found


def wait_for_kernels_warm(node, namespace: str = '', timeout: float = 180.0) -> str:
    """
    Spin until estimator_node in `namespace` says on /diagnostics that its kernels are warm.

    Until then the node answers every field with a `kernels_warming` rejection; a test that
    counts estimates or rejections, or needs its first field estimated, waits for this first.
    Return the node's `kernels_warm_s` (seconds). A failed warm-up fails the test with the node's
    summary. The timeout covers a compilation from a cold cache on a loaded machine.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    ns = namespace.strip('/')
    name = f'{ns}/estimator_node: estimator' if ns else 'estimator_node: estimator'
    seen = []
    sub = node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda a: seen.extend(s for s in a.status if s.name == name), 50)

    def state():
        return diag_value(seen, 'kernels_warm_s', 'warming')
    try:
        done = spin_until(node, lambda: state() != 'warming', timeout)
    finally:
        node.destroy_subscription(sub)
    assert done, f'{name}: kernels not warm after {timeout:g} s ' + (
        f'({seen[-1].message})' if seen else '(no diagnostics)')
    assert state() != 'failed', f'{name}: {seen[-1].message}'
    return state()
