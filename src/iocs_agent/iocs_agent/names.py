"""Names of the system's topics, services, frames and nodes, and their parsers (no ROS import).

Per agent i, in namespace ``/agent_<i>``: ``pose`` (geometry_msgs/PoseStamped, world frame, from
the sim, the vision node or the emulated robots), ``state`` (iocs_msgs/AgentState, to the
neighbours), ``cmd_vel`` (geometry_msgs/Twist, to the robot), ``odom`` (nav_msgs/Odometry, from
its bridge), ``nearby`` (geometry_msgs/PoseArray in the body frame: the robots within sensing range,
from the pose source) and ``proximity`` (geometry_msgs/PoseArray in the body frame: obstacle points of
the robot's IR sensors, from its bridge). Global: ``/formation_goal`` (iocs_msgs/FormationGoal, latched), ``/clock`` in
lock-step runs, ``/iocs/scenario`` (std_msgs/String, latched: the resolved scenario, so that a bag
is self-contained), and the referee's ``/sim/start`` service (std_srvs/Trigger).

Offline tools (bag reading, analysis) use these names too, so this module must not import rclpy;
the QoS profiles live in :mod:`iocs_agent.qos`.
"""

from __future__ import annotations

import re

GOAL_TOPIC = '/formation_goal'
SCENARIO_TOPIC = '/iocs/scenario'
CLOCK_TOPIC = '/clock'
START_SERVICE = '/iocs/start'
WORLD_FRAME = 'world'
# frame_id of a pose message that says "this robot is not in this frame" (lock-step through a camera)
LOST_FRAME = 'lost'
TRUTH_PREFIX = '/sim/truth'  # the simulator's true poses when a rendered camera + vision node publish the poses
# Every robot's true pose of one tick in one PoseArray (world frame, agent order), from the simulator:
# the orchestrator's monitor takes one message a tick instead of one per robot.
TRUTH_ARRAY_TOPIC = '/sim/poses'
VISION_DIAGNOSTICS = '/vision/diagnostics'
DIAGNOSTICS = '/diagnostics'
CAMERA_IMAGE = '/camera/image_raw'
MARKERS_TOPIC = '/iocs/markers'

# Node names (the orchestrator waits for these, the recorder and monitor are found by them).
AGENT_NODE = 'iocs_agent'
SIM_NODE = 'iocs_sim'
REFEREE_NODE = 'iocs_referee'
RECORDER_NODE = 'iocs_recorder'
MONITOR_NODE = 'iocs_monitor'
VISION_NODE = 'iocs_vision'
CAMERA_NODE = 'iocs_camera'
EMULATED_ROBOTS_NODE = 'iocs_emulated_robots'
BRIDGE_NODE = 'epuck_bridge'
VIEW_NODE = 'iocs_view'
SENSING_NODE = 'iocs_sensing'  # nearby robots from poses, for a pose source that publishes only poses

_AGENT_TOPIC = re.compile(r'^/agent_(0|[1-9][0-9]*)/([A-Za-z_][A-Za-z0-9_]*)$')


def full_node_name(name: str, namespace: str = '/') -> str:
    """``/agent_0/iocs_agent`` from ``('iocs_agent', '/agent_0')``; ``/iocs_sim`` from ``('iocs_sim', '/')``."""
    return f'{namespace.rstrip("/")}/{name}'


def agent_namespace(agent_id: int) -> str:
    return f'/agent_{agent_id}'


def agent_topic(agent_id: int, name: str) -> str:
    """``/agent_<i>/<name>``."""
    return f'{agent_namespace(agent_id)}/{name}'


def pose_topic(agent_id: int) -> str:
    return agent_topic(agent_id, 'pose')


def state_topic(agent_id: int) -> str:
    return agent_topic(agent_id, 'state')


def cmd_topic(agent_id: int) -> str:
    return agent_topic(agent_id, 'cmd_vel')


def odom_topic(agent_id: int) -> str:
    return agent_topic(agent_id, 'odom')


def nearby_topic(agent_id: int) -> str:
    """Robots near agent i as its range sensing would see them (geometry_msgs/PoseArray, i's body frame)."""
    return agent_topic(agent_id, 'nearby')


def proximity_topic(agent_id: int) -> str:
    """Obstacle points seen by the robot's own IR proximity sensors (geometry_msgs/PoseArray, body frame)."""
    return agent_topic(agent_id, 'proximity')


def body_frame(agent_id: int) -> str:
    """The body frame of agent i (x forward, y left, at the robot centre): ``agent_<i>/base_link``."""
    return f'agent_{agent_id}/base_link'


def truth_topic(agent_id: int) -> str:
    """The simulator's true pose of an agent (runs through the rendered camera)."""
    return f'{TRUTH_PREFIX}{pose_topic(agent_id)}'


def parse_agent_topic(topic: str) -> tuple[int, str] | None:
    """``('/agent_3/pose')`` -> ``(3, 'pose')``; None for any other topic."""
    match = _AGENT_TOPIC.match(topic)
    return (int(match.group(1)), match.group(2)) if match else None


def parse_truth_topic(topic: str) -> int | None:
    """The agent of ``/sim/truth/agent_<i>/pose``; None for any other topic."""
    if not topic.startswith(TRUTH_PREFIX + '/'):
        return None
    parsed = parse_agent_topic(topic[len(TRUTH_PREFIX):])
    return parsed[0] if parsed and parsed[1] == 'pose' else None
