"""QoS profiles of the system's topics, and the event-handler settings of per-tick endpoints.

Topic names are in :mod:`iocs_agent.names` (no rclpy); this module is for the nodes.
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Lock-step needs every message of every tick; history deep enough for a recorder that lags.
_LOCKSTEP_DEPTH = 200


def publisher_qos(mode: str) -> QoSProfile:
    """QoS of pose and state publishers: latched and reliable in lock-step, reliable in free-running."""
    if mode == 'lockstep':
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=_LOCKSTEP_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)


def subscriber_qos(mode: str) -> QoSProfile:
    """QoS of an agent's pose and state subscriptions.

    Lock-step: reliable and transient local (a late subscriber still gets tick 0). Free-running:
    best effort, newest only, so that it also matches a best-effort camera publisher.
    """
    if mode == 'lockstep':
        return publisher_qos(mode)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


def command_qos(mode: str) -> QoSProfile:
    """QoS of ``cmd_vel``. Free-running (robots): reliable, volatile, so that a stale command never
    reaches a late robot. Lock-step (the simulator): reliable and transient local like every other
    lock-step topic: the simulator starts once *it* sees every agent's publisher, which the agent's
    writer may not yet know of; a volatile command of tick 0 was then lost and the run waited for ever."""
    if mode == 'lockstep':
        return publisher_qos(mode)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)


GOAL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def no_sub_events() -> SubscriptionEventCallbacks:
    """No QoS event handlers on a per-tick subscription.

    rclpy adds two event waitables (incompatible QoS, incompatible type) to every subscription and
    publisher by default, and the executor re-adds them to its wait set for every message: that
    was most of an agent's CPU per tick. Every QoS in a run is chosen here, so they never fire.
    """
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def no_pub_events() -> PublisherEventCallbacks:
    """No QoS event handlers on a per-tick publisher (see :func:`no_sub_events`)."""
    return PublisherEventCallbacks(use_default_callbacks=False)
