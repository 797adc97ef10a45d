"""Messages and their CDR bytes go through the same checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message

from iocs_agent import conversions as cv
from iocs_agent.runtime import CommandOut, StateOut


def test_a_pose_as_message_and_as_bytes_reads_the_same():
    pose = np.array([1.25, -0.5, 2.9])
    msg, data = cv.pose_to_msg(pose, 7 * 10**9 + 3), cv.pose_to_bytes(pose, 7 * 10**9 + 3)
    assert cv.pose_fields(msg) == cv.pose_fields(serialize_message(msg)) == cv.pose_fields(data)
    assert np.array_equal(cv.msg_to_pose(msg), cv.msg_to_pose(cv.pose_fields(data)))
    assert cv.msg_to_pose(msg)[2] == pytest.approx(2.9)


def test_a_lost_pose_is_lost_in_either_form():
    msg = cv.lost_pose_msg(5)
    assert cv.is_lost(msg) and cv.is_lost(cv.pose_fields(serialize_message(msg)))
    assert not cv.is_lost(cv.pose_fields(cv.pose_to_bytes(np.zeros(3), 5)))


@pytest.mark.parametrize('change, match', [
    ({'frame_id': 'map'}, 'frame'),
    ({'x': math.nan}, 'non-finite'),
    ({'qw': math.inf}, 'non-finite'),
    ({'qw': 2.0}, 'unit quaternion'),
])
def test_bad_poses_are_refused_from_bytes(change, match):
    good = cv.pose_fields(cv.pose_to_bytes(np.array([1.0, 2.0, 0.3]), 5))
    with pytest.raises(ValueError, match=match):
        cv.msg_to_pose(good._replace(**change))


def test_a_payload_the_codec_does_not_read_is_deserialised_by_rclpy_or_refused():
    """Encapsulation 0x0003 (parameter-list CDR): the codec declines, rclpy's deserialisation reads it."""
    def foreign(data: bytes) -> bytes:
        out = bytearray(data)
        out[1] = 0x03
        return bytes(out)

    pose = cv.pose_to_msg(np.array([1.0, 2.0, 0.3]), 5)
    assert cv.pose_fields(foreign(serialize_message(pose))) == cv.pose_fields(pose)
    out = StateOut(tick=4, stamp_ns=9, position_estimate=np.array([0.1, 0.2]), psi=-0.7,
                   intermediate_point=np.zeros(2), held_target=np.zeros(2))
    assert cv.state_fields(foreign(cv.state_to_bytes(2, out))) == cv.state_fields(cv.state_to_msg(2, out))
    command = CommandOut(tick=4, stamp_ns=0, linear=0.05, angular=-1.5)
    assert cv.command_fields(foreign(cv.command_to_bytes(command))) == (0.05, -1.5)
    points = cv.points_to_msg(np.array([[0.1, 0.2, 0.3]]), 5, 'f')
    assert cv.points_fields(foreign(serialize_message(points))) == cv.points_fields(points)
    garbage = b'\x00\x07\x00\x00' + bytes(range(80))  # long enough, but its string length is absurd
    for fields in (cv.pose_fields, cv.state_fields, cv.points_fields):
        with pytest.raises(ValueError, match='not a'):
            fields(garbage)


def test_state_and_command_bytes_match_the_messages():
    out = StateOut(tick=4, stamp_ns=9 * 10**9, position_estimate=np.array([0.1, 0.2]), psi=-0.7,
                   intermediate_point=np.array([0.03, 0.0]), held_target=np.array([0.3, -0.1]))
    assert cv.state_fields(cv.state_to_bytes(2, out)) == cv.state_fields(cv.state_to_msg(2, out)) \
        == cv.state_fields(serialize_message(cv.state_to_msg(2, out)))
    command = CommandOut(tick=4, stamp_ns=0, linear=0.05, angular=-1.5)
    assert cv.command_fields(cv.command_to_bytes(command)) == cv.command_fields(cv.command_to_msg(command)) \
        == (0.05, -1.5)
    assert cv.command_fields(cv.command_to_bytes(None)) == cv.command_fields(cv.command_to_msg(None)) == (0.0, 0.0)


def test_pose_fields_of_a_message_object():
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    msg.pose.orientation.w = 1.0
    assert cv.msg_to_pose(msg).tolist() == [0.0, 0.0, 0.0]


def test_sensed_points_as_message_and_as_bytes_read_the_same():
    points = np.array([[0.1, -0.2, 0.5], [0.3, 0.0, -3.0]])
    msg, data = cv.points_to_msg(points, 11, 'agent_2/base_link'), cv.points_to_bytes(points, 11, 'agent_2/base_link')
    assert cv.points_fields(msg) == cv.points_fields(data) == cv.points_fields(serialize_message(msg))
    assert np.array_equal(cv.msg_to_points(data, 'agent_2/base_link'), cv.msg_to_points(msg, 'agent_2/base_link'))
    assert cv.msg_to_points(cv.points_to_bytes(np.zeros((0, 3)), 11, 'f'), 'f').shape == (0, 3)
    with pytest.raises(ValueError, match='frame'):
        cv.msg_to_points(data, 'agent_3/base_link')
    with pytest.raises(ValueError, match='at most'):
        cv.points_fields(cv.points_to_bytes(np.zeros((cv.MAX_SENSED + 1, 3)), 11, 'f'))
    bad = cv.points_fields(data)._replace(poses=((0.1, 0.2, 0.0, 0.0, 0.0, 0.0, 3.0),))
    with pytest.raises(ValueError, match='unit quaternion'):
        cv.msg_to_points(bad, 'agent_2/base_link')
