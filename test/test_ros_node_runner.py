"""
Check run_node's exit: shutdown waits for the callbacks still running.

run_node's exit: the multi-threaded executor's shutdown waits for the callbacks still running in
its thread pool (rclpy Jazzy's returns at once, and destroying a node under a running callback can
crash the process).
"""
import threading
import time

import pytest
import rclpy
from rclpy.context import Context
from std_srvs.srv import Trigger

from prb_estimator.ros.executors import JoiningMultiThreadedExecutor, make_executor

pytestmark = pytest.mark.graph


def _slow_service_graph(seconds):
    """
    Return a server whose callback takes `seconds`, called once.

    Returns (ctx, executor, started, done).
    """
    ctx = Context()
    rclpy.init(context=ctx)
    server = rclpy.create_node('slow_server', context=ctx)
    client_node = rclpy.create_node('slow_client', context=ctx)
    started, done = threading.Event(), threading.Event()

    def slow(_req, res):
        started.set()
        time.sleep(seconds)
        done.set()
        res.success = True
        return res

    server.create_service(Trigger, 'slow', slow)
    cli = client_node.create_client(Trigger, 'slow')
    ex = JoiningMultiThreadedExecutor(2, context=ctx)
    ex.add_node(server)
    ex.add_node(client_node)
    assert cli.wait_for_service(timeout_sec=10.0)
    cli.call_async(Trigger.Request())
    end = time.monotonic() + 10.0
    while not started.is_set() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert started.is_set()
    return ctx, ex, done, (server, client_node)


def test_shutdown_returns_only_after_the_running_callback_finished():
    ctx, ex, done, nodes = _slow_service_graph(0.4)
    try:
        assert not done.is_set()
        assert ex.shutdown(timeout_sec=5.0) is True
        assert done.is_set()                       # rclpy Jazzy's own shutdown returns before this
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_shutdown_says_false_when_a_callback_outlasts_the_wait():
    ctx, ex, done, nodes = _slow_service_graph(1.5)
    try:
        t0 = time.monotonic()
        assert ex.shutdown(timeout_sec=0.2) is False
        assert time.monotonic() - t0 < 1.0 and not done.is_set()
        assert done.wait(5.0)
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_the_multi_executor_option_is_the_joining_one():
    rclpy.init()
    try:
        assert isinstance(make_executor('multi'), JoiningMultiThreadedExecutor)
    finally:
        rclpy.try_shutdown()


_HANGS_AT_EXIT = '''
import sys, time
from rclpy.node import Node
from prb_estimator.ros import node_runner

class HangsAtExit(Node):
    def __init__(self):
        super().__init__('hangs_at_exit')
        print('ready', flush=True)

    def before_exit(self):
        time.sleep(node_runner.EXIT_STACKS_AFTER + 0.6)      # stuck past the watchdog, then gone

raise SystemExit(node_runner.run_node(HangsAtExit, args=['hangs_at_exit']))
'''


def test_a_node_slow_to_exit_writes_every_stack_to_its_log():
    """
    `run_node` arms faulthandler at the stop.

    A process still alive EXIT_STACKS_AFTER s later writes each thread's stack to stderr (the
    node's log), naming where it hangs; it still exits 0.
    """
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, 'PYTHONPATH': str(root), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    p = subprocess.Popen(
        [sys.executable, '-c', _HANGS_AT_EXIT],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert p.stdout.readline().strip() == 'ready'       # the node is built and spinning
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert 'most recent call first' in err and 'before_exit' in err, err
