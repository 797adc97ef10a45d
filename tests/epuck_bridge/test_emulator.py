"""The emulator behaves as the firmware does (docs/epuck_bridge.md), and its faults are what they say."""

import time

import pytest

from epuck_bridge import protocol as p
from epuck_bridge.client import EpuckClient, open_transport, read_exactly
from epuck_bridge.emulator import BANNER, EpuckEmulator, PtyRobot, Radio, SimClock, SimLink


def test_speeds_clamp_but_echo_unclamped():
    robot = EpuckEmulator('epuck1')
    robot.feed(b'D,1500,-2000\r')
    assert robot.feed(b'E\r') == b'e,1500,-2000\r\n'
    assert robot.wheel_rates() == (1000.0, -1000.0)
    assert EpuckEmulator('epuck2').limit == 1100


@pytest.mark.parametrize(('generation', 'asked', 'actual'), [('epuck1', 600, 625.0), ('epuck1', 900, 909.0909),
                                                          ('epuck2', 1100, 1111.111)])
def test_step_rates_are_quantised(generation, asked, actual):
    robot = EpuckEmulator(generation)
    robot.feed(p.binary_chain(p.binary_set_speed(asked, asked)))
    assert robot.wheel_rates()[0] == pytest.approx(actual, rel=1e-4)


def test_counters_wrap_at_int16():
    robot = EpuckEmulator('epuck1')
    robot.feed(p.binary_chain(p.binary_set_steps(32700, -32700), p.binary_set_speed(1000, -1000)))
    robot.advance(0.1)  # 100 steps
    assert p.parse_pair(robot.feed(p.binary_chain(bytes([p.GET_STEPS])))) == (-32736, 32736)


def test_stop_keeps_the_last_speed_for_a_bare_d():
    robot = EpuckEmulator('epuck1')
    robot.feed(b'D,300,300\r')
    assert robot.feed(b'S\r') == b's\r\n' and robot.wheel_rates() == (0.0, 0.0)
    assert robot.feed(b'E\r') == b'e,300,300\r\n'
    robot.feed(b'D\r')
    assert robot.wheel_rates()[0] > 0


def test_binary_after_a_line_ending_is_swallowed_as_ascii():
    robot = EpuckEmulator('epuck1')
    assert robot.feed(b'E\r\n' + p.binary_chain(bytes([p.GET_SPEED]))) == b'e,0,0\r\n'  # BB 00 hangs...
    assert robot.feed(b'\r') == b'z,Command not found\r\n'  # ...until the next line ending


def test_replies_of_a_chain_come_after_the_terminator():
    robot = EpuckEmulator('epuck1')
    assert robot.feed(bytes([p.GET_SPEED, p.GET_STEPS])) == b''
    assert len(robot.feed(b'\x00')) == 8


def test_unknown_command_and_reset():
    robot = EpuckEmulator('epuck1')
    assert robot.feed(b'Y\r') == b'z,Command not found\r\n'
    robot.feed(b'D,100,100\r')
    assert robot.feed(b'R\r') == b'r\r\n' + BANNER
    assert robot.feed(b'E\r') == b'e,0,0\r\n'
    assert EpuckEmulator('epuck2').feed(b'R\r') == b''


def test_epuck2_binary_speeds_are_not_sign_extended():
    robot = EpuckEmulator('epuck2')
    robot.feed(p.binary_chain(p.binary_set_speed(-300, 0)))
    assert robot.feed(b'E\r') == b'e,65236,0\r\n'
    assert robot.wheel_rates()[0] < 0  # the motors still run backwards


def test_ascii_arguments_are_scanned_as_the_firmware_does():
    robot = EpuckEmulator('epuck1')
    robot.feed(b'D,300,-200\r')
    robot.feed(b'D,0\r')  # sscanf assigns the left speed only: the right one is kept
    assert robot.commanded == [0, -200]
    robot.feed(b'D0,0\r')  # nothing parses: both kept
    assert robot.commanded == [0, -200]
    robot.feed(b'D,50,60\x00\x00junk\r')  # the line is a C string: it ends at the first zero byte
    assert robot.commanded == [50, 60]
    assert robot.feed(b'\r\x00E\r') == b'z,Command not found\r\n'  # a line that starts with a zero


def test_a_lost_byte_can_leave_the_robot_waiting_for_a_long_payload():
    robot = EpuckEmulator('epuck1')
    assert robot.feed(bytes([0x89]) + b'\x00' * 30) == b''  # e-puck1 RGB panel: 35 payload bytes
    assert robot.feed(b'E\r') == b''  # still payload
    assert robot.feed(p.FLUSH + b'E\r') == b'e,0,0\r\n'


@pytest.mark.parametrize('generation', ['epuck1', 'epuck2'])
def test_proximity_readings_in_both_modes(generation):
    robot = EpuckEmulator(generation)
    robot.proximity = [0, 10, 158, 4095, -5, 0, 0, 700]
    assert p.parse_proximity(robot.feed(p.binary_chain(bytes([p.GET_PROXIMITY])))) == (0, 10, 158, 4095, -5, 0, 0, 700)
    assert robot.feed(b'N\r') == b'n,0,10,158,4095,-5,0,0,700\r\n'


def test_radio_faults_are_seeded_and_replies_keep_their_order():
    def deliveries(seed):
        radio = Radio(latency=0.01, jitter=0.01, spike_probability=0.3, reply_drop_probability=0.1, seed=seed)
        return [radio.downlink(7, b'abcd', t * 0.001) for t in range(200)]
    first = deliveries(3)
    assert first == deliveries(3) and first != deliveries(4)
    times = [d[0] for d in first if d is not None]
    assert times == sorted(times)  # a byte stream: no reply overtakes another
    assert any(d is not None and len(d[1]) < 4 for d in first)  # bytes lost
    assert max(b - a for a, b in zip(times, times[1:], strict=False)) >= 0.08  # a spike held the queue


def test_a_mute_robot_obeys_but_does_not_answer():
    clock = SimClock()
    link = SimLink.to('epuck2', clock, Radio(latency=0.005))
    link.robot.radio.mute = True
    link.write(p.command_chain(500, 500))
    assert link.read_some(16, 1.0) == b''
    assert link.robot.emulator.wheel_rates()[0] > 0
    assert link.robot.speed_log == [(0.0, (500, 500))]


def test_the_simulated_link_passes_time_and_logs_the_wheels():
    clock = SimClock()
    link = SimLink.to('epuck1', clock, Radio(latency=0.02))
    link.write(p.command_chain(1000, -1000))
    assert len(link.read_some(4, 1.0)) == 4 and clock() == pytest.approx(0.02)
    clock.advance(0.5)
    link.write(p.command_chain(0, 0))
    left, right = p.parse_pair(link.read_some(4, 1.0))
    assert (left, right) == (500, -500)  # 1000 steps/s for 0.5 s
    assert [rates for _, rates in link.robot.wheel_log] == [(0.0, 0.0), (1000.0, -1000.0), (0.0, 0.0)]


def test_a_reboot_forgets_the_speeds_and_greets():
    clock = SimClock()
    link = SimLink.to('epuck1', clock)
    link.write(p.command_chain(400, 400))
    link.read_some(4, 1.0)
    link.reboot()
    assert link.robot.emulator.wheel_rates() == (0.0, 0.0)
    assert link.read_some(256, 1.0) == BANNER


def test_pty_robot_holds_replies_and_serves_proximity_from_a_callable():
    robot = PtyRobot('epuck1')
    try:
        robot.set_proximity(lambda: [1, 2, 3, 4, 5, 6, 7, 8])
        client = EpuckClient(open_transport(robot.device), reply_timeout=5.0)
        assert client.get_proximity() == (1, 2, 3, 4, 5, 6, 7, 8)
        robot.hold_replies()
        client.transport.write(p.binary_chain(bytes([p.GET_STEPS])))
        while robot.pending_replies() == 0:
            time.sleep(0.01)
        assert client.transport.read_some(4, 0.1) == b''  # held, not lost
        robot.release_replies()
        assert len(read_exactly(client.transport, 4, 5.0)) == 4
    finally:
        robot.close()
