"""The per-tick messages as the bytes DDS carries (CDR), packed and unpacked with ``struct``.

Poses, agent states and velocity commands go through a run many times a tick; rclpy turns each one
into a tree of Python objects (a ``PoseStamped`` is six) on every take, and back on every publish:
about 25 us per message, more than the control law of a tick. The nodes that carry them every tick
(agents, simulator) publish the bytes built here and subscribe raw, reading them back here.

Layout: an encapsulation header (``00 01`` little-endian or ``00 00`` big-endian plain CDR, two
option bytes), then the fields, each aligned to its own size from the end of the header (ROS 2
Jazzy's Fast DDS writes this, XCDR version 1). A payload in any other encoding (e.g. XCDR2 from
another DDS) raises :class:`UnsupportedEncodingError`; :mod:`iocs_agent.conversions` then falls back to
rclpy's own deserialisation, so nothing is lost, only slower. Malformed bytes raise
:class:`WireError`. Pure: no rclpy here.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

#: Little-endian plain CDR, no options: what this module writes.
_HEADER_LE = b'\x00\x01\x00\x00'
_ORDER = {b'\x00\x01': '<', b'\x00\x00': '>'}
_NS = 1_000_000_000


class WireError(ValueError):
    """Bytes that are not a message of the expected type."""


class UnsupportedEncodingError(WireError):
    """A payload in an encoding this module does not read (use rclpy's deserialisation)."""


class PoseFields(NamedTuple):
    """What a ``geometry_msgs/PoseStamped`` holds (position z is not kept)."""

    stamp_ns: int
    frame_id: str
    x: float
    y: float
    qx: float
    qy: float
    qz: float
    qw: float


class StateFields(NamedTuple):
    """What an ``iocs_msgs/AgentState`` holds, positions (x, y) [m] (their z is not kept)."""

    stamp_ns: int
    frame_id: str
    agent_id: int
    tick: int
    position_estimate: tuple[float, float]
    psi: float
    intermediate_point: tuple[float, float]
    held_target: tuple[float, float]


def _pad(offset: int, size: int) -> int:
    return -offset % size


def _header(stamp_ns: int, frame_id: str) -> bytes:
    """``std_msgs/Header`` from offset 0: stamp (int32 s, uint32 ns) and the frame string (with its NUL)."""
    frame = frame_id.encode() + b'\x00'
    return struct.pack('<iII', stamp_ns // _NS, stamp_ns % _NS, len(frame)) + frame


def _byte_order(data: bytes, least: int, what: str) -> str:
    """The ``struct`` byte order of a payload of at least ``least`` bytes in plain CDR."""
    if len(data) < least:
        raise WireError(f'{what}: {len(data)} bytes, too short for a message')
    order = _ORDER.get(bytes(data[:2]))
    if order is None:
        raise UnsupportedEncodingError(f'{what}: encapsulation {bytes(data[:2]).hex()} is not plain CDR')
    return order


def _read_header(data: bytes, what: str) -> tuple[str, int, str, int]:
    """Byte order, stamp [ns], frame id, and the offset after the ``std_msgs/Header``, counted from the
    end of the 4-byte encapsulation header (CDR aligns from there; add 4 to index ``data``)."""
    order = _byte_order(data, 16, what)
    sec, nanosec, length = struct.unpack_from(order + 'iII', data, 4)
    end = 16 + length
    if length == 0 or end > len(data) or data[end - 1] != 0:
        raise WireError(f'{what}: a frame id of {length} bytes does not fit in {len(data)}')
    if nanosec >= _NS:
        raise WireError(f'{what}: stamp nanoseconds {nanosec} >= 1e9')
    raw = bytes(data[16:end - 1])
    if b'\x00' in raw:
        raise WireError(f'{what}: the frame id holds a NUL before its end')
    try:
        frame_id = raw.decode()
    except UnicodeDecodeError:
        raise WireError(f'{what}: the frame id is not UTF-8') from None
    return order, sec * _NS + nanosec, frame_id, end - 4


def encode_pose_stamped(stamp_ns: int, frame_id: str, x: float, y: float,
                        quaternion: tuple[float, float, float, float]) -> bytes:
    """A ``geometry_msgs/PoseStamped`` at (x, y, 0) [m] with ``quaternion`` (x, y, z, w)."""
    head = _header(stamp_ns, frame_id)
    return (_HEADER_LE + head + bytes(_pad(len(head), 8))
            + struct.pack('<7d', x, y, 0.0, *quaternion))


def decode_pose_stamped(data: bytes) -> PoseFields:
    """The fields of a ``geometry_msgs/PoseStamped``.

    Raises:
        UnsupportedEncodingError: not plain CDR (use rclpy's deserialisation).
        WireError: too short; a frame id that does not fit, is not UTF-8 or holds a NUL; stamp
            nanoseconds >= 1e9. (rclpy would accept the last two: the bytes path is stricter.)
    """
    order, stamp_ns, frame_id, offset = _read_header(data, 'PoseStamped')
    offset += _pad(offset, 8)
    if 4 + offset + 56 > len(data):
        raise WireError(f'PoseStamped: {len(data)} bytes, too short for its pose')
    x, y, _z, qx, qy, qz, qw = struct.unpack_from(order + '7d', data, 4 + offset)
    return PoseFields(stamp_ns, frame_id, x, y, qx, qy, qz, qw)


def encode_agent_state(stamp_ns: int, frame_id: str, agent_id: int, tick: int,
                       position_estimate: tuple[float, float], psi: float,
                       intermediate_point: tuple[float, float], held_target: tuple[float, float]) -> bytes:
    """An ``iocs_msgs/AgentState`` (points at z = 0)."""
    head = _header(stamp_ns, frame_id)
    head += bytes(_pad(len(head), 4)) + struct.pack('<II', agent_id, tick)
    return (_HEADER_LE + head + bytes(_pad(len(head), 8))
            + struct.pack('<10d', position_estimate[0], position_estimate[1], 0.0, psi,
                          intermediate_point[0], intermediate_point[1], 0.0, held_target[0], held_target[1], 0.0))


def decode_agent_state(data: bytes) -> StateFields:
    """The fields of an ``iocs_msgs/AgentState``; raises as :func:`decode_pose_stamped`."""
    order, stamp_ns, frame_id, offset = _read_header(data, 'AgentState')
    offset += _pad(offset, 4)
    if 4 + offset + 8 > len(data):
        raise WireError(f'AgentState: {len(data)} bytes, too short for its ids')
    agent_id, tick = struct.unpack_from(order + 'II', data, 4 + offset)
    offset += 8
    offset += _pad(offset, 8)
    if 4 + offset + 80 > len(data):
        raise WireError(f'AgentState: {len(data)} bytes, too short for its values')
    v = struct.unpack_from(order + '10d', data, 4 + offset)
    return StateFields(stamp_ns, frame_id, agent_id, tick, (v[0], v[1]), v[3], (v[4], v[5]), (v[7], v[8]))


class PoseArrayFields(NamedTuple):
    """What a ``geometry_msgs/PoseArray`` holds: one row (x, y, z, qx, qy, qz, qw) per pose."""

    stamp_ns: int
    frame_id: str
    poses: tuple[tuple[float, float, float, float, float, float, float], ...]


def encode_pose_array(stamp_ns: int, frame_id: str,
                      poses: Sequence[tuple[float, float, tuple[float, float, float, float]]]) -> bytes:
    """A ``geometry_msgs/PoseArray`` of ``(x, y, quaternion)`` [m] at z = 0."""
    head = _header(stamp_ns, frame_id)
    head += bytes(_pad(len(head), 4)) + struct.pack('<I', len(poses))
    body = b''.join(struct.pack('<7d', x, y, 0.0, *q) for x, y, q in poses)
    return _HEADER_LE + head + bytes(_pad(len(head), 8) if poses else 0) + body


def decode_pose_array(data: bytes, max_poses: int) -> PoseArrayFields:
    """The fields of a ``geometry_msgs/PoseArray`` of at most ``max_poses`` poses.

    Raises:
        UnsupportedEncodingError: not plain CDR.
        WireError: too short, a frame id that does not fit, or more than ``max_poses`` poses.
    """
    order, stamp_ns, frame_id, offset = _read_header(data, 'PoseArray')
    offset += _pad(offset, 4)
    if 4 + offset + 4 > len(data):
        raise WireError(f'PoseArray: {len(data)} bytes, too short for its length')
    (count,) = struct.unpack_from(order + 'I', data, 4 + offset)
    if count > max_poses:
        raise WireError(f'PoseArray: {count} poses, at most {max_poses}')
    offset += 4
    offset += _pad(offset, 8) if count else 0
    if 4 + offset + 56 * count > len(data):
        raise WireError(f'PoseArray: {len(data)} bytes, too short for {count} poses')
    rows = struct.unpack_from(order + '7d' * count, data, 4 + offset)
    return PoseArrayFields(stamp_ns, frame_id, tuple(tuple(rows[7 * k:7 * k + 7]) for k in range(count)))  # type: ignore[misc]


_TWIST = struct.Struct('<6d')


def encode_twist(linear_x: float, angular_z: float) -> bytes:
    """A ``geometry_msgs/Twist`` with only linear x [m/s] and angular z [rad/s] set."""
    return _HEADER_LE + _TWIST.pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)


def decode_twist(data: bytes) -> tuple[float, float, float, float, float, float]:
    """A ``geometry_msgs/Twist``: (linear x, y, z, angular x, y, z); raises as :func:`decode_pose_stamped`."""
    return struct.unpack_from(_byte_order(data, 52, 'Twist') + '6d', data, 4)
