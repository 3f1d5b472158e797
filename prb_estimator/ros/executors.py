"""
Executors for our processes (the nodes, the demo's conductor), chosen by name.

rclpy's executors, with the shutdown they need.
"""
from __future__ import annotations

import time

from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

from prb_estimator.core.parameters.schema import ParameterError

EXECUTORS = ('single', 'events', 'multi')
# estimator_node's choice (bench/bench_estimator_latency.py --executors compares them): the
# EventsExecutor costs the least CPU per field
ESTIMATOR_EXECUTOR = 'events'


class JoiningMultiThreadedExecutor(MultiThreadedExecutor):
    """
    MultiThreadedExecutor whose shutdown waits for the callbacks still running in its pool.

    Jazzy's returns at once (its wait is skipped, and the pool is never joined; later rclpy
    waits, ``shutdown(wait_for_threads=True)``), so a node destroyed right after it can be torn
    down under a callback that is still using it, a crash at exit. (Private members of the
    pinned rclpy: its pool `_executor` and the Tasks it runs, `_futures`.)
    """

    def _spin_once_impl(self, *args, **kwargs) -> None:
        try:
            super()._spin_once_impl(*args, **kwargs)
        except RuntimeError:
            # a spin thread's last callback, handed over after the pool shut down, is dropped
            # as any callback after the stop
            if not self._is_shutdown:
                raise

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        super().shutdown(timeout_sec)
        end = None if timeout_sec is None or timeout_sec < 0 else time.monotonic() + timeout_sec
        # the rclpy Tasks handed to the pool
        running = [t for t in self._futures if not t.done()]
        while running and (end is None or time.monotonic() < end):
            time.sleep(0.005)
            running = [t for t in running if not t.done()]
        self._executor.shutdown(wait=not running, cancel_futures=True)
        return not running


def make_executor(name: str):
    """
    Build the executor named `name`; call after rclpy.init.

    'single': rclpy's SingleThreadedExecutor; 'events': rclpy.experimental.EventsExecutor
    (C++); 'multi': MultiThreadedExecutor with two threads.
    """
    if name == 'single':
        return SingleThreadedExecutor()
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if name == 'multi':
        return JoiningMultiThreadedExecutor(2)
    raise ParameterError(f'--executor must be one of {", ".join(EXECUTORS)}, got {name!r}')
