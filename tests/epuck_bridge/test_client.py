"""The client against the emulator on a real pseudo-terminal."""

import os
import time

import pytest

from epuck_bridge import protocol as p
from epuck_bridge.client import EpuckClient, LinkError, ReplyTimeoutError, SocketTransport, open_transport
from epuck_bridge.emulator import PtyRobot


@pytest.fixture
def robot():
    r = PtyRobot('epuck1')
    yield r
    r.close()


def test_a_speed_command_is_the_exact_bytes_and_turns_the_wheels(robot):
    client = EpuckClient(open_transport(robot.device))
    client.set_speed_and_get_steps(776, -206)
    time.sleep(0.05)
    assert bytes(robot.received).endswith(bytes.fromhex('BC0803') + (-206).to_bytes(2, 'little', signed=True)
                                          + b'\xaf\x00')
    assert robot.emulator.commanded == [776, -206]
    time.sleep(0.5)
    left, right = client.get_steps()
    assert left == pytest.approx(0.55 * 10000 / int(10000 / 776), abs=25)  # quantised rate, time since the command
    assert right < 0


def test_garbage_from_the_robot_is_a_clear_error_and_the_stream_recovers(robot):
    client = EpuckClient(open_transport(robot.device))
    os.write(robot.master, b'\xff\x13garbage\r\n')  # noise on the line before the reply
    with pytest.raises(p.ProtocolError):
        client.ascii(b'E\r', 'e', 2)
    assert client.get_speed() == (0, 0)  # resynchronised


def test_a_silent_robot_times_out_without_hanging(robot):
    client = EpuckClient(open_transport(robot.device), reply_timeout=0.1)
    robot.kill_link()
    start = time.monotonic()
    with pytest.raises(ReplyTimeoutError, match='link dead'):
        client.get_steps()
    assert time.monotonic() - start < 2.0


def test_lost_bytes_are_recovered_by_resync():
    robot = PtyRobot('epuck1', drop_probability=0.3, seed=4)
    try:
        client = EpuckClient(open_transport(robot.device), reply_timeout=0.05)
        outcomes = []
        for _ in range(30):
            try:
                outcomes.append(client.get_steps())
            except (ReplyTimeoutError, p.ProtocolError):
                outcomes.append(None)
        assert any(o == (0, 0) for o in outcomes) and None in outcomes
    finally:
        robot.close()


def test_missing_devices_and_bluetooth_give_clear_errors():
    with pytest.raises(LinkError, match='cannot open'):
        open_transport('/dev/rfcomm_does_not_exist')
    if not hasattr(__import__('socket'), 'AF_BLUETOOTH'):
        with pytest.raises(LinkError, match='AF_BLUETOOTH'):
            SocketTransport('bt:00:11:22:33:44:55')
