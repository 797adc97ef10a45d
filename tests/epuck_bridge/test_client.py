"""The client against the emulator: on a real pseudo-terminal, and through a faulty simulated radio."""

import os
import time

import pytest

from epuck_bridge import protocol as p
from epuck_bridge.client import EpuckClient, LinkError, ReplyTimeoutError, SocketTransport, open_transport
from epuck_bridge.emulator import PtyRobot, Radio, SimClock, SimLink


@pytest.fixture
def robot():
    r = PtyRobot('epuck1')
    yield r
    r.close()


def sim_client(generation='epuck1', reply_timeout=0.2, **radio):
    clock = SimClock()
    link = SimLink.to(generation, clock, Radio(**radio))
    return EpuckClient(link, reply_timeout, clock=clock), link, clock


def test_a_speed_command_is_the_exact_bytes_and_turns_the_wheels(robot):
    client = EpuckClient(open_transport(robot.device))
    before = time.monotonic()
    client.set_speed_and_get_steps(776, -206)
    time.sleep(0.05)
    right = (-206).to_bytes(2, 'little', signed=True)
    assert bytes(robot.received).endswith(bytes.fromhex('AFBC0803') + right + b'\x00\x00')
    assert robot.emulator.commanded == [776, -206]
    time.sleep(0.5)
    left, right = client.get_steps()
    rate = 10000 / int(10000 / 776)  # quantised by the step timer
    assert rate * 0.55 <= left <= rate * (time.monotonic() - before) + 2  # for the time since the command
    assert right < 0


def test_the_first_request_recovers_from_whatever_a_dead_bridge_left(robot):
    raw = open_transport(robot.device)
    raw.write(bytes([p.SET_SPEED, 0x2C]))  # a chain cut in the middle of its payload
    raw.close()
    client = EpuckClient(open_transport(robot.device))
    assert client.get_speed() == (0, 0)  # the recovery went first: the robot parsed it, and stopped
    assert client.recoveries == 1 and client.synced


def test_garbage_from_the_robot_is_a_clear_error_and_the_stream_recovers(robot):
    client = EpuckClient(open_transport(robot.device))
    client.resync()
    os.write(robot.master, b'\xff\x13garbage\r\n')  # noise on the line before the reply
    with pytest.raises(p.ProtocolError):
        client.ascii(b'E\r', 'e', 2)
    assert not client.synced
    assert client.get_speed() == (0, 0)  # resynchronised first
    assert client.recoveries == 2


def test_a_silent_robot_times_out_without_hanging(robot):
    client = EpuckClient(open_transport(robot.device), reply_timeout=0.1)
    robot.kill_link()
    start = time.monotonic()
    with pytest.raises(ReplyTimeoutError, match='link dead'):
        client.get_steps()
    assert time.monotonic() - start < 2.0


def test_lost_reply_bytes_cost_a_recovery_not_the_link():
    robot = PtyRobot('epuck1', reply_drop_probability=0.05, seed=4)
    try:
        client = EpuckClient(open_transport(robot.device), reply_timeout=0.05)
        outcomes = []
        for _ in range(40):
            try:
                outcomes.append(client.get_steps())
            except ReplyTimeoutError:
                outcomes.append(None)
        assert (0, 0) in outcomes and None in outcomes
        assert client.recoveries >= 2
    finally:
        robot.close()


@pytest.mark.parametrize('generation', ['epuck1', 'epuck2'])
def test_a_late_reply_is_skipped_by_the_recovery_and_the_exchange_after_it_works(generation):
    # Issue 11, fault 1: the reply of a late exchange arrives in front of the echo.
    client, link, clock = sim_client(generation)
    client.resync()
    link.robot.radio.latency = 0.25  # later than reply_timeout
    with pytest.raises(ReplyTimeoutError):
        client.set_speed_and_get_steps(300, 300)
    link.robot.radio.latency = 0.005
    start = len(link.robot.received)
    steps = client.set_speed_and_get_steps(300, 300)
    assert steps == pytest.approx(link.robot.emulator.counters(binary=True), abs=3)  # its own reply...
    assert steps[0] > 60  # ...not the late one, from before the wheels turned
    assert bytes(link.robot.received[start:]).startswith(p.recovery_burst(300, 300))
    assert client.recoveries == 2 and not link.closed


@pytest.mark.parametrize('generation', ['epuck1', 'epuck2'])
def test_a_robot_that_hears_but_does_not_answer_gets_the_stop_anyway(generation):
    # Issue 11, fault 3.
    client, link, clock = sim_client(generation, latency=0.005)
    client.set_speed_and_get_steps(500, -500)
    link.robot.radio.mute = True
    with pytest.raises(ReplyTimeoutError):
        client.set_speed_and_get_steps(0, 0)  # times out: the stream is out of step
    with pytest.raises(ReplyTimeoutError, match=r'wheel rates \(0, 0\) written'):
        client.get_steps()  # the recovery goes first, with a stop, and again after it
    assert link.robot.emulator.wheel_rates() == (0.0, 0.0)
    assert [rates for _, rates in link.robot.speed_log[-3:]] == [(0, 0)] * 3


@pytest.mark.parametrize('generation', ['epuck1', 'epuck2'])
def test_a_command_expiring_while_waiting_for_a_reply_is_stopped_on_time(generation):
    client, link, clock = sim_client(generation, latency=0.005)
    client.resync()
    link.robot.radio.mute = True
    start = clock()
    with pytest.raises(ReplyTimeoutError):
        client.command(600, 600, valid_until=start + 0.1)
    assert clock() == pytest.approx(start + 0.2)  # waited the whole reply timeout...
    assert link.robot.wheel_log[-1] == (pytest.approx(start + 0.1), (0.0, 0.0))  # ...but stopped at 0.1
    assert client.expiry_stops == 1 and client.written == (0, 0)


def test_missing_devices_and_bluetooth_give_clear_errors():
    with pytest.raises(LinkError, match='cannot open'):
        open_transport('/dev/rfcomm_does_not_exist')
    if not hasattr(__import__('socket'), 'AF_BLUETOOTH'):
        with pytest.raises(LinkError, match='AF_BLUETOOTH'):
            SocketTransport('bt:00:11:22:33:44:55')
