"""The CDR codec of the per-tick messages agrees with rclpy's serialisation, both ways."""

from __future__ import annotations

import math
import struct

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Twist, Vector3
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from iocs_agent import wire
from iocs_msgs.msg import AgentState

FAST = settings(derandomize=True, max_examples=150, deadline=None)
stamps = st.integers(min_value=0, max_value=(2**31 - 1) * 10**9 + 999_999_999)
frames = st.text(alphabet=st.characters(codec='utf-8', exclude_characters='\x00'), max_size=12)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
values = st.floats(width=64)  # NaN and infinities too: the codec carries them, the checks refuse them
ids = st.integers(min_value=0, max_value=2**32 - 1)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _header(stamp_ns: int, frame: str) -> Header:
    return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)


@FAST
@given(stamps, frames, values, values, st.tuples(values, values, values, values))
def test_pose_stamped_both_ways(stamp_ns, frame, x, y, q):
    ours = wire.encode_pose_stamped(stamp_ns, frame, x, y, q)
    back = deserialize_message(ours, PoseStamped)
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == \
        (stamp_ns // 10**9, stamp_ns % 10**9, frame)
    o = back.pose.orientation
    assert all(_same(a, b) for a, b in zip((back.pose.position.x, back.pose.position.y, o.x, o.y, o.z, o.w),
                                           (x, y, *q), strict=True))
    assert back.pose.position.z == 0.0
    theirs = serialize_message(PoseStamped(header=_header(stamp_ns, frame), pose=Pose(
        position=Point(x=x, y=y, z=5.0), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))))
    f = wire.decode_pose_stamped(theirs)
    assert (f.stamp_ns, f.frame_id) == (stamp_ns, frame)
    assert all(_same(a, b) for a, b in zip(f[2:], (x, y, *q), strict=True))
    assert len(ours) == len(theirs)


points = st.tuples(finite, finite)


@FAST
@given(stamps, frames, ids, ids, points, values, points, points)
def test_agent_state_both_ways(stamp_ns, frame, agent_id, tick, p, psi, r, s):
    ours = wire.encode_agent_state(stamp_ns, frame, agent_id, tick, p, psi, r, s)
    back = deserialize_message(ours, AgentState)
    assert (back.header.frame_id, back.agent_id, back.tick) == (frame, agent_id, tick)
    assert back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == stamp_ns
    assert (back.position_estimate.x, back.position_estimate.y) == p and _same(back.psi, psi)
    assert (back.intermediate_point.x, back.intermediate_point.y, back.held_target.x, back.held_target.y) == (*r, *s)
    theirs = serialize_message(AgentState(
        header=_header(stamp_ns, frame), agent_id=agent_id, tick=tick, position_estimate=Point(x=p[0], y=p[1]),
        psi=psi, intermediate_point=Point(x=r[0], y=r[1]), held_target=Point(x=s[0], y=s[1])))
    f = wire.decode_agent_state(theirs)
    assert (f.stamp_ns, f.frame_id, f.agent_id, f.tick, f.position_estimate, f.intermediate_point, f.held_target) == \
        (stamp_ns, frame, agent_id, tick, p, r, s)
    assert _same(f.psi, psi)
    assert len(ours) == len(theirs)


@FAST
@given(values, values, st.tuples(finite, finite, finite, finite, finite, finite))
def test_twist_both_ways(v, omega, six):
    back = deserialize_message(wire.encode_twist(v, omega), Twist)
    assert _same(back.linear.x, v) and _same(back.angular.z, omega)
    assert (back.linear.y, back.linear.z, back.angular.x, back.angular.y) == (0.0, 0.0, 0.0, 0.0)
    theirs = serialize_message(Twist(linear=Vector3(x=six[0], y=six[1], z=six[2]),
                                     angular=Vector3(x=six[3], y=six[4], z=six[5])))
    assert wire.decode_twist(theirs) == six


@FAST
@given(stamps, frames, st.lists(st.tuples(finite, finite, st.tuples(finite, finite, finite, finite)), max_size=6))
def test_pose_array_both_ways(stamp_ns, frame, poses):
    ours = wire.encode_pose_array(stamp_ns, frame, poses)
    back = deserialize_message(ours, PoseArray)
    assert back.header.frame_id == frame and back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == stamp_ns
    assert [(p.position.x, p.position.y, p.position.z, (p.orientation.x, p.orientation.y, p.orientation.z,
             p.orientation.w)) for p in back.poses] == [(x, y, 0.0, q) for x, y, q in poses]
    msg = PoseArray(header=_header(stamp_ns, frame), poses=[
        Pose(position=Point(x=x, y=y, z=1.0), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
        for x, y, q in poses])
    theirs = serialize_message(msg)
    assert wire.decode_pose_array(theirs, 6) == wire.PoseArrayFields(stamp_ns, frame, tuple(
        (x, y, 1.0, *q) for x, y, q in poses))
    assert len(ours) == len(theirs)
    if poses:
        with pytest.raises(wire.WireError, match='at most'):
            wire.decode_pose_array(theirs, len(poses) - 1)


def test_big_endian_payloads_are_read():
    """Plain CDR in big-endian order (another DDS may send it): header 00 00, the same alignment."""
    frame = b'world\x00'
    head = struct.pack('>iII', 12, 34, len(frame)) + frame
    pose = b'\x00\x00\x00\x00' + head + bytes(-len(head) % 8) + struct.pack('>7d', 1.5, -2.5, 0.0, 0.0, 0.0, 0.6, 0.8)
    assert wire.decode_pose_stamped(pose) == wire.PoseFields(12 * 10**9 + 34, 'world', 1.5, -2.5, 0.0, 0.0, 0.6, 0.8)
    twist = b'\x00\x00\x00\x00' + struct.pack('>6d', 1, 2, 3, 4, 5, 6)
    assert wire.decode_twist(twist) == (1, 2, 3, 4, 5, 6)


@pytest.mark.parametrize('decode, good', [
    (wire.decode_pose_stamped, wire.encode_pose_stamped(5, 'world', 1.0, 2.0, (0.0, 0.0, 0.0, 1.0))),
    (wire.decode_agent_state, wire.encode_agent_state(5, 'world', 1, 2, (1.0, 2.0), 0.5, (0.0, 0.0), (0.0, 0.0))),
    (wire.decode_twist, wire.encode_twist(0.1, 0.2)),
    (lambda data: wire.decode_pose_array(data, 4),
     wire.encode_pose_array(5, 'f', [(1.0, 2.0, (0.0, 0.0, 0.0, 1.0)), (3.0, 4.0, (0.0, 0.0, 0.0, 1.0))])),
])
def test_every_truncation_and_foreign_encoding_is_a_wire_error(decode, good):
    decode(good)
    for n in range(len(good)):
        with pytest.raises(wire.WireError):
            decode(good[:n])
    with pytest.raises(wire.UnsupportedEncodingError):
        decode(b'\x00\x07' + good[2:])  # XCDR2 little-endian: not read here


def test_a_frame_id_that_does_not_fit_or_decode_is_refused():
    good = bytearray(wire.encode_pose_stamped(5, 'world', 1.0, 2.0, (0.0, 0.0, 0.0, 1.0)))
    for length in (0, 7, 2**32 - 1):
        bad = bytearray(good)
        bad[12:16] = struct.pack('<I', length)
        with pytest.raises(wire.WireError, match='frame id'):
            wire.decode_pose_stamped(bytes(bad))
    unterminated = bytearray(good)
    unterminated[21] = ord('x')  # the NUL after 'world'
    with pytest.raises(wire.WireError, match='frame id'):
        wire.decode_pose_stamped(bytes(unterminated))
    latin1 = bytearray(good)
    latin1[16] = 0xE9
    with pytest.raises(wire.WireError, match='UTF-8'):
        wire.decode_pose_stamped(bytes(latin1))
    nanos = bytearray(good)
    nanos[8:12] = struct.pack('<I', 10**9)
    with pytest.raises(wire.WireError, match='nanoseconds'):
        wire.decode_pose_stamped(bytes(nanos))
