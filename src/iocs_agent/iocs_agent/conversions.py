"""Messages <-> arrays: the one translation between ROS messages and the pure modules.

The per-tick messages (poses, agent states, commands, sensed robots) also come as CDR bytes
(:mod:`iocs_agent.wire`): the agents and the simulator publish and take those (``*_bytes``,
``*_fields``); the other nodes use the message objects. Both forms go through the same checks here
(the bytes are read a little more strictly: see :func:`pose_fields`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Twist
from numpy.typing import NDArray

from iocs_agent.formation import Formation, Phase
from iocs_agent.geometry import quaternion_to_yaw, yaw_to_quaternion
from iocs_agent.names import LOST_FRAME, WORLD_FRAME
from iocs_agent.runtime import CommandOut, StateOut
from iocs_agent.wire import (
    PoseArrayFields,
    PoseFields,
    StateFields,
    UnsupportedEncodingError,
    WireError,
    decode_agent_state,
    decode_pose_array,
    decode_pose_stamped,
    decode_twist,
    encode_agent_state,
    encode_pose_array,
    encode_pose_stamped,
    encode_twist,
)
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


def pose_to_bytes(pose: FloatArray, stamp_ns: int) -> bytes:
    """:func:`pose_to_msg` as the CDR bytes of the message (for ``Publisher.publish``)."""
    return encode_pose_stamped(stamp_ns, WORLD_FRAME, float(pose[0]), float(pose[1]), yaw_to_quaternion(float(pose[2])))


def lost_pose_msg(stamp_ns: int) -> PoseStamped:
    """The "not seen in the frame of this stamp" message of a pose topic: frame ``lost``, NaN position."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = LOST_FRAME
    msg.pose.position.x = msg.pose.position.y = float('nan')
    msg.pose.orientation.w = 1.0
    return msg


def _deserialize(data: bytes | bytearray | memoryview, msg_type: type) -> Any:
    """rclpy's deserialisation, for payloads :mod:`iocs_agent.wire` does not read (imported here: the
    offline tools import this module without rclpy)."""
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(bytes(data), msg_type)
    except Exception as exc:  # rclpy raises RuntimeError or its own error types
        raise ValueError(f'not a {msg_type.__name__}: {exc}') from None


def _checked_yaw(x: float, y: float, qx: float, qy: float, qz: float, qw: float, what: str) -> float:
    """The yaw [rad] of a pose's quaternion, once position and quaternion are finite and the quaternion
    is a rotation (unit length within 1 %); raises ValueError naming ``what`` otherwise."""
    parts = (x, y, qx, qy, qz, qw)
    if not all(math.isfinite(v) for v in parts):
        raise ValueError(f'{what} has non-finite parts: {parts}')
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if abs(norm - 1.0) > 0.01:
        raise ValueError(f'{what}: orientation is not a unit quaternion (norm {norm:.3g})')
    return quaternion_to_yaw(qx, qy, qz, qw)


def pose_fields(msg: PoseStamped | bytes) -> PoseFields:
    """The fields of a PoseStamped, given as the message or as its CDR bytes (raw subscription).

    Raises:
        ValueError: bytes that are not a PoseStamped. Bytes are checked more strictly than a message
            (:func:`iocs_agent.wire.decode_pose_stamped`: no NUL in the frame id, nanoseconds < 1e9).
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        try:
            return decode_pose_stamped(msg)
        except UnsupportedEncodingError:
            msg = _deserialize(msg, PoseStamped)
    q, p = msg.pose.orientation, msg.pose.position
    return PoseFields(stamp_to_ns(msg.header.stamp), msg.header.frame_id, p.x, p.y, q.x, q.y, q.z, q.w)


def is_lost(msg: PoseStamped | PoseFields) -> bool:
    """Whether a pose message says its robot was not seen (see :func:`lost_pose_msg`)."""
    return (msg.frame_id if isinstance(msg, PoseFields) else msg.header.frame_id) == LOST_FRAME


def msg_to_pose(msg: PoseStamped | PoseFields, frame: str | None = WORLD_FRAME) -> FloatArray:
    """(x, y, heading) of a PoseStamped (or its :func:`pose_fields`); the heading is in [-pi, pi].

    Raises:
        ValueError: the pose is not in ``frame`` (None: any), or its position or quaternion is not
            finite, or the quaternion is far from unit length (not a rotation).
    """
    f = msg if isinstance(msg, PoseFields) else pose_fields(msg)
    if frame is not None and f.frame_id != frame:
        raise ValueError(f'pose in frame {f.frame_id[:40]!r}, expected {frame!r}')
    return np.array([f.x, f.y, _checked_yaw(f.x, f.y, f.qx, f.qy, f.qz, f.qw, 'pose')])


#: Most things a PoseArray of sensed robots or obstacle points may hold (a 64-robot fleet, 8 IR points).
MAX_SENSED = 256


def points_to_msg(points: FloatArray, stamp_ns: int, frame: str) -> PoseArray:
    """Sensed things (M, 3) as ``(x [m], y [m], heading [rad])`` in ``frame`` (a body frame; the world frame
    for the simulator's true poses of a tick, ``/sim/poses``) as PoseArray."""
    msg = PoseArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame
    for x, y, heading in np.asarray(points, dtype=float).reshape(-1, 3):
        pose = Pose()
        pose.position.x, pose.position.y = float(x), float(y)
        qx, qy, qz, qw = yaw_to_quaternion(float(heading))
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
        msg.poses.append(pose)
    return msg


def points_to_bytes(points: FloatArray, stamp_ns: int, frame: str) -> bytes:
    """:func:`points_to_msg` as the CDR bytes of the message."""
    return encode_pose_array(stamp_ns, frame, [(float(x), float(y), yaw_to_quaternion(float(heading)))
                                               for x, y, heading in np.asarray(points, dtype=float).reshape(-1, 3)])


def points_fields(msg: PoseArray | bytes) -> PoseArrayFields:
    """The fields of a PoseArray of sensed things, given as the message or as its CDR bytes.

    Raises:
        ValueError: bytes that are not a PoseArray, or more than :data:`MAX_SENSED` entries (checked
            before the frame).
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        try:
            return decode_pose_array(msg, MAX_SENSED)
        except UnsupportedEncodingError:
            msg = _deserialize(msg, PoseArray)
        except WireError as exc:
            raise ValueError(f'sensed points: {exc}') from None
    if len(msg.poses) > MAX_SENSED:
        raise ValueError(f'{len(msg.poses)} sensed points, at most {MAX_SENSED}')
    rows = tuple((p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
                  p.orientation.w) for p in msg.poses)
    return PoseArrayFields(stamp_to_ns(msg.header.stamp), msg.header.frame_id, rows)


def msg_to_points(msg: PoseArray | PoseArrayFields | bytes, frame: str) -> FloatArray:
    """(M, 3) ``(x, y, heading)`` of a PoseArray of sensed things in ``frame`` (the message, its
    :func:`points_fields` or its CDR bytes).

    Raises:
        ValueError: another frame, more than :data:`MAX_SENSED` entries, or a non-finite or
            non-rotation entry.
    """
    f = msg if isinstance(msg, PoseArrayFields) else points_fields(msg)
    if f.frame_id != frame:
        raise ValueError(f'sensed points in frame {f.frame_id[:40]!r}, expected {frame!r}')
    out = np.empty((len(f.poses), 3))
    for k, (x, y, _z, qx, qy, qz, qw) in enumerate(f.poses):
        out[k] = (x, y, _checked_yaw(x, y, qx, qy, qz, qw, f'sensed point {k}'))
    return out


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


def state_to_bytes(agent_id: int, out: StateOut) -> bytes:
    """:func:`state_to_msg` as the CDR bytes of the message."""
    return encode_agent_state(
        out.stamp_ns, WORLD_FRAME, agent_id, out.tick,
        (float(out.position_estimate[0]), float(out.position_estimate[1])), float(out.psi),
        (float(out.intermediate_point[0]), float(out.intermediate_point[1])),
        (float(out.held_target[0]), float(out.held_target[1])))


def state_fields(msg: AgentState | bytes) -> StateFields:
    """The fields of an AgentState, given as the message or as its CDR bytes.

    Raises:
        ValueError: bytes that are not an AgentState.
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        try:
            return decode_agent_state(msg)
        except UnsupportedEncodingError:
            msg = _deserialize(msg, AgentState)
    p, r, s = msg.position_estimate, msg.intermediate_point, msg.held_target
    return StateFields(stamp_to_ns(msg.header.stamp), msg.header.frame_id, int(msg.agent_id), int(msg.tick),
                       (p.x, p.y), float(msg.psi), (r.x, r.y), (s.x, s.y))


def command_to_msg(command: CommandOut | None) -> Twist:
    """A Twist of a command; ``None`` gives the stop command."""
    msg = Twist()
    if command is not None:
        msg.linear.x = command.linear
        msg.angular.z = command.angular
    return msg


def command_to_bytes(command: CommandOut | None) -> bytes:
    """:func:`command_to_msg` as the CDR bytes of the message."""
    return encode_twist(0.0, 0.0) if command is None else encode_twist(float(command.linear), float(command.angular))


def command_fields(msg: Twist | bytes) -> tuple[float, float]:
    """(linear x [m/s], angular z [rad/s]) of a Twist, given as the message or as its CDR bytes.

    Raises:
        ValueError: bytes that are not a Twist.
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        try:
            twist = decode_twist(msg)
            return twist[0], twist[5]
        except UnsupportedEncodingError:
            msg = _deserialize(msg, Twist)
    return msg.linear.x, msg.angular.z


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
