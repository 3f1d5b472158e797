"""
QoS overrides and incompatible-QoS reports for every publisher and subscription of a node.

:func:`watch_qos` (first thing in a node's constructor) makes them accept the standard
``qos_overrides.<topic>.<publisher|subscription>.<policy>`` parameters and report an
incompatible QoS pairing in the log and on /diagnostics.
"""
from __future__ import annotations

import copy
import threading

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSPolicyKind, QoSProfile, qos_policy_name_from_kind
from rclpy.qos_overriding_options import QoSOverridingOptions

from prb_estimator.core.diagnostics import Status

QOS_POLICIES = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY,
                QoSPolicyKind.DURABILITY)
_REMEDY = {  # (entity, policy, its value) -> what the other side must do
    ('subscription', 'durability', 'transient_local'):
        'publish it with durability transient_local (latched)',
    ('subscription', 'reliability', 'reliable'): 'publish it reliable',
    ('publisher', 'durability', 'volatile'): 'subscribe with durability volatile',
    ('publisher', 'reliability', 'best_effort'): 'subscribe best effort',
}


class QosWatch:
    """
    QoS overrides and incompatible-QoS reports for the entities a node creates.

    Every publisher and subscription the node creates after :func:`watch_qos` accepts the
    standard ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` parameters (rclpy's
    QoSOverridingOptions: history, depth, reliability, durability; read-only, from a params file
    or -p), and reports an incompatible QoS pairing (rclpy's incompatible-QoS events) in the log
    and on /diagnostics as ERROR, naming the topic, the policy and the fix.
    """

    def __init__(self, node: Node):
        self.node = node
        # (topic, policy) -> (count, text)
        self.problems: dict[tuple[str, str], tuple[int, str]] = {}
        self._lock = threading.Lock()
        create_publisher, create_subscription = node.create_publisher, node.create_subscription

        def publisher(msg_type, topic, qos, **kw):
            holder = []
            kw.setdefault('qos_overriding_options', QoSOverridingOptions(QOS_POLICIES))
            kw.setdefault('event_callbacks', PublisherEventCallbacks(
                incompatible_qos=lambda ev: self._incompatible('publisher', holder[0], ev)))
            holder.append(create_publisher(msg_type, topic, self._own(qos), **kw))
            return holder[0]

        def subscription(msg_type, topic, callback, qos, **kw):
            holder = []
            kw.setdefault('qos_overriding_options', QoSOverridingOptions(QOS_POLICIES))
            kw.setdefault('event_callbacks', SubscriptionEventCallbacks(
                incompatible_qos=lambda ev: self._incompatible('subscription', holder[0], ev)))
            holder.append(create_subscription(msg_type, topic, callback, self._own(qos), **kw))
            return holder[0]

        node.create_publisher, node.create_subscription = publisher, subscription

    @staticmethod
    def _own(qos):
        # the overrides are applied to the profile in place: never to a shared module constant
        return copy.copy(qos) if isinstance(qos, QoSProfile) else qos

    def _incompatible(self, kind: str, entity, event) -> None:
        policy = qos_policy_name_from_kind(event.last_policy_kind).lower()
        topic = entity.topic_name
        value = getattr(entity.qos_profile, policy, None)
        value = getattr(value, 'name', str(value)).lower()
        other = 'a publisher offers' if kind == 'subscription' else 'a subscriber requests'
        remedy = _REMEDY.get((kind, policy, value),
                             f'give the other side a {policy} compatible with {value}')
        text = (f'{topic}: {other} QoS incompatible with this {kind} ({policy}: this {kind} has '
                f'{value}); no messages pass between them. Fix: {remedy}, or set '
                f'qos_overrides.{topic}.{kind}.{policy} on this node')
        with self._lock:
            self.problems[(topic, policy)] = (int(event.total_count), text)
        self.node.get_logger().error(text)

    def merge_into(self, st: Status) -> None:
        """Add every incompatibility to a node status: ERROR with the text, and a count each."""
        with self._lock:
            problems = dict(self.problems)
        for (topic, policy), (count, text) in sorted(problems.items()):
            st.add(f'incompatible QoS: {policy} on {topic}', count)
            st.merge_summary(2, text)


def watch_qos(node: Node) -> QosWatch:
    """
    Install a :class:`QosWatch` on `node` (first thing in its constructor).

    The node's DiagnosticsPublisher merges what it finds into the node's statuses.
    """
    node.qos_watch = QosWatch(node)
    return node.qos_watch
