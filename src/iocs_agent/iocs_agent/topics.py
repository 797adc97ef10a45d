"""Topic names and QoS profiles shared by every node of the system (the only ROS-facing constants).

Per agent i, in namespace ``/agent_<i>``: ``pose`` (geometry_msgs/PoseStamped, world frame, from
the sim or the camera), ``state`` (iocs_msgs/AgentState, to the neighbours), ``cmd_vel``
(geometry_msgs/Twist, to the robot). Global: ``/formation_goal`` (iocs_msgs/FormationGoal, latched),
``/clock`` in lock-step runs, ``/iocs/scenario`` (std_msgs/String, latched: the resolved scenario,
so that a bag is self-contained), and the sim's ``/sim/start`` service (std_srvs/Trigger).
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

GOAL_TOPIC = '/formation_goal'
SCENARIO_TOPIC = '/iocs/scenario'  # std_msgs/String, latched: the run's resolved scenario YAML
CLOCK_TOPIC = '/clock'
START_SERVICE = '/sim/start'
WORLD_FRAME = 'world'
TRUTH_PREFIX = '/sim/truth'  # the simulator's true poses when a rendered camera + vision node publish the poses
VISION_DIAGNOSTICS = '/vision/diagnostics'

# Lock-step needs every message of every tick; history deep enough for a recorder that lags.
_LOCKSTEP_DEPTH = 200


def agent_namespace(agent_id: int) -> str:
    return f'/agent_{agent_id}'


def pose_topic(agent_id: int) -> str:
    return f'{agent_namespace(agent_id)}/pose'


def state_topic(agent_id: int) -> str:
    return f'{agent_namespace(agent_id)}/state'


def truth_topic(agent_id: int) -> str:
    """The simulator's true pose of an agent (runs through the rendered camera)."""
    return f'{TRUTH_PREFIX}{pose_topic(agent_id)}'


def cmd_topic(agent_id: int) -> str:
    return f'{agent_namespace(agent_id)}/cmd_vel'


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
    """QoS of ``cmd_vel``: reliable, volatile (a stale command must never reach a late robot)."""
    depth = _LOCKSTEP_DEPTH if mode == 'lockstep' else 5
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE)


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
