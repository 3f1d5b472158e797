"""Executors for our processes (the nodes, the demo's conductor): rclpy's, with the shutdown
they need."""
from __future__ import annotations

import time

from rclpy.executors import MultiThreadedExecutor


class JoiningMultiThreadedExecutor(MultiThreadedExecutor):
    """MultiThreadedExecutor whose shutdown waits for the callbacks still running in its thread
    pool. Jazzy's returns at once (its wait is skipped, and the pool is never joined; later rclpy
    waits, ``shutdown(wait_for_threads=True)``), so a node destroyed right after it can be torn
    down under a callback that is still using it, a crash at exit. (Private members of the pinned
    rclpy: its pool `_executor` and the Tasks it runs, `_futures`.)"""

    def _spin_once_impl(self, *args, **kwargs) -> None:
        try:
            super()._spin_once_impl(*args, **kwargs)
        except RuntimeError:
            if not self._is_shutdown:     # a spin thread's last callback, handed over after the pool
                raise                     # shut down, is dropped as any callback after the stop

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        super().shutdown(timeout_sec)
        end = None if timeout_sec is None or timeout_sec < 0 else time.monotonic() + timeout_sec
        running = [t for t in self._futures if not t.done()]     # the rclpy Tasks handed to the pool
        while running and (end is None or time.monotonic() < end):
            time.sleep(0.005)
            running = [t for t in running if not t.done()]
        self._executor.shutdown(wait=not running, cancel_futures=True)
        return not running
