"""A node's /diagnostics publisher, a small diagnostic_updater stand-in."""
from __future__ import annotations

from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from msg_adapters.diagnostics import array_msg
from prb_estimator.core.diagnostics import Status


class DiagnosticsPublisher:
    """
    Periodically run registered tasks and publish one DiagnosticArray on /diagnostics.

    An incompatible QoS pairing the node's :class:`~prb_estimator.ros.qos_watch.QosWatch` saw
    makes each status ERROR.
    """

    def __init__(self, node: Node, hardware_id: str, period: float = 1.0):
        self.node = node
        self.hardware_id = hardware_id
        self._tasks: list[tuple[str, Callable[[Status], None]]] = []
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._timer = node.create_timer(period, self.force_update)

    def add(self, name: str, fn: Callable[[Status], None]) -> None:
        """Register a task: `fn` fills in the status named `name` at each update."""
        self._tasks.append((name, fn))

    def force_update(self) -> None:
        """Run every task now and publish their statuses."""
        statuses = []
        watch = getattr(self.node, 'qos_watch', None)
        prefix = self.node.get_fully_qualified_name().lstrip('/')
        for name, fn in self._tasks:
            st = Status(name=f'{prefix}: {name}', hardware_id=self.hardware_id)
            try:
                fn(st)
            except Exception as exc:
                st.summary(2, f'diagnostic task failed: {exc}')
            if watch is not None:
                watch.merge_into(st)
            statuses.append(st)
        if statuses:
            self._pub.publish(array_msg(statuses, self.node.get_clock().now().to_msg()))
