"""The emulator behaves as epuck.md says the firmware does."""

import pytest

from epuck_bridge import protocol as p
from epuck_bridge.emulator import BANNER, EpuckEmulator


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
