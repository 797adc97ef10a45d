"""Messages <-> arrays: the one translation between ROS messages and the pure modules."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped, Twist
from numpy.typing import NDArray

from iocs_agent.formation import Formation, Phase
from iocs_agent.geometry import quaternion_to_yaw, yaw_to_quaternion
from iocs_agent.names import LOST_FRAME, WORLD_FRAME
from iocs_agent.runtime import CommandOut, StateOut
from iocs_msgs.msg import AgentState, FormationGoal, FormationPhase

FloatArray = NDArray[np.float64]


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def pose_to_msg(pose: FloatArray, stamp_ns: int) -> PoseStamped:
    """A pose (x [m], y [m], heading [rad]) in the world frame as PoseStamped."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.pose.position.x = float(pose[0])
    msg.pose.position.y = float(pose[1])
    qx, qy, qz, qw = yaw_to_quaternion(float(pose[2]))
    msg.pose.orientation.x, msg.pose.orientation.y = qx, qy
    msg.pose.orientation.z, msg.pose.orientation.w = qz, qw
    return msg


def lost_pose_msg(stamp_ns: int) -> PoseStamped:
    """The "not seen in the frame of this stamp" message of a pose topic: frame ``lost``, NaN position."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = LOST_FRAME
    msg.pose.position.x = msg.pose.position.y = float('nan')
    msg.pose.orientation.w = 1.0
    return msg


def is_lost(msg: PoseStamped) -> bool:
    """Whether a pose message says its robot was not seen (see :func:`lost_pose_msg`)."""
    return msg.header.frame_id == LOST_FRAME


def msg_to_pose(msg: PoseStamped, frame: str | None = WORLD_FRAME) -> FloatArray:
    """(x, y, heading) of a PoseStamped; the heading is in [-pi, pi].

    Raises:
        ValueError: the pose is not in ``frame`` (None: any), or its position or quaternion is not
            finite, or the quaternion is far from unit length (not a rotation).
    """
    if frame is not None and msg.header.frame_id != frame:
        raise ValueError(f'pose in frame {msg.header.frame_id[:40]!r}, expected {frame!r}')
    q = msg.pose.orientation
    parts = (msg.pose.position.x, msg.pose.position.y, q.x, q.y, q.z, q.w)
    if not all(np.isfinite(parts)):
        raise ValueError(f'pose has non-finite parts: {parts}')
    norm = float(np.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w))
    if abs(norm - 1.0) > 0.01:
        raise ValueError(f'pose orientation is not a unit quaternion (norm {norm:.3g})')
    return np.array([msg.pose.position.x, msg.pose.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def _point(xy: FloatArray) -> Point:
    return Point(x=float(xy[0]), y=float(xy[1]), z=0.0)


def state_to_msg(agent_id: int, out: StateOut) -> AgentState:
    msg = AgentState()
    msg.header.stamp = ns_to_stamp(out.stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.agent_id = agent_id
    msg.tick = out.tick
    msg.position_estimate = _point(out.position_estimate)
    msg.psi = out.psi
    msg.intermediate_point = _point(out.intermediate_point)
    msg.held_target = _point(out.held_target)
    return msg


def command_to_msg(command: CommandOut | None) -> Twist:
    """A Twist of a command; ``None`` gives the stop command."""
    msg = Twist()
    if command is not None:
        msg.linear.x = command.linear
        msg.angular.z = command.angular
    return msg


def formation_to_msg(formation: Formation, dt: float, stamp_ns: int) -> FormationGoal:
    msg = FormationGoal()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = WORLD_FRAME
    msg.dt = float(dt)
    msg.num_agents = formation.num_agents
    msg.edge_observer = [i for i, _ in formation.edges]
    msg.edge_observed = [j for _, j in formation.edges]
    msg.desired_heading = float(formation.desired_heading)
    for phase in formation.phases:
        msg.phases.append(FormationPhase(start_tick=phase.start_tick, desired=[_point(p) for p in phase.desired]))
    return msg


def msg_to_formation(msg: FormationGoal) -> Formation:
    """The Formation of a goal message. Raises ValueError if it is inconsistent."""
    if len(msg.edge_observer) != len(msg.edge_observed):
        raise ValueError('edge_observer and edge_observed differ in length')
    phases = tuple(
        Phase(int(p.start_tick), np.array([[q.x, q.y] for q in p.desired], dtype=float).reshape(-1, 2))
        for p in msg.phases
    )
    return Formation(
        num_agents=int(msg.num_agents),
        edges=tuple(zip(msg.edge_observer, msg.edge_observed, strict=True)),
        phases=phases,
        desired_heading=float(msg.desired_heading),
    )
