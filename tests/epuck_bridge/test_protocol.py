import pytest
from hypothesis import given
from hypothesis import strategies as st

from epuck_bridge import protocol as p
from epuck_bridge.emulator import EpuckEmulator

int16 = st.integers(min_value=-32768, max_value=32767)


def test_binary_set_speed_bytes_of_the_firmware_example():
    # epuck.md: BC 2C 01 D4 FE AF 00 = speeds +300/-300, then get steps.
    chain = p.binary_chain(p.binary_set_speed(300, -300), bytes([p.GET_STEPS]))
    assert chain == bytes.fromhex('BC2C01D4FEAF00')
    assert p.reply_length(chain) == 4


def test_ascii_commands():
    assert p.ascii_set_speed(500, -20) == b'D,500,-20\r'
    assert p.ascii_led(9, 2) == b'L,9,2\r'
    with pytest.raises(p.ProtocolError, match='int16'):
        p.ascii_set_speed(40000, 0)
    with pytest.raises(p.ProtocolError, match='LED'):
        p.binary_led(10, 1)


def test_strict_ascii_reply_parsing():
    assert p.parse_ascii_line(b'e,12,-4\r\n', 'e', 2).values == (12, -4)
    with pytest.raises(p.ProtocolError, match='did not know'):
        p.parse_ascii_line(b'z,Command not found\r\n', 'e', 2)
    with pytest.raises(p.ProtocolError, match="expected a 'q'"):
        p.parse_ascii_line(b'e,1,2\r\n', 'q', 2)
    with pytest.raises(p.ProtocolError, match='fields'):
        p.parse_ascii_line(b'q,1\r\n', 'q', 2)
    with pytest.raises(p.ProtocolError, match='non-integer'):
        p.parse_ascii_line(b'q,1,x\r\n', 'q', 2)


def test_a_chain_must_be_whole_commands():
    with pytest.raises(p.ProtocolError):
        p.binary_chain(p.binary_set_speed(1, 2)[:3])


@given(int16, int16)
def test_binary_speed_round_trip_through_the_emulator(left, right):
    robot = EpuckEmulator('epuck1')
    assert robot.feed(p.binary_chain(p.binary_set_speed(left, right))) == b''
    echoed = robot.feed(p.binary_chain(bytes([p.GET_SPEED])))
    assert p.parse_pair(echoed) == (left, right)


@given(int16, int16)
def test_ascii_speed_round_trip_through_the_emulator(left, right):
    robot = EpuckEmulator('epuck2')
    assert robot.feed(p.ascii_set_speed(left, right)) == b'd\r\n'
    assert p.parse_ascii_line(robot.feed(p.ASCII_GET_SPEED), 'e', 2).values == (left, right)


@given(int16, int16)
def test_step_counters_round_trip(left, right):
    robot = EpuckEmulator('epuck1')
    robot.feed(p.binary_chain(p.binary_set_steps(left, right)))
    assert p.parse_pair(robot.feed(p.binary_chain(bytes([p.GET_STEPS])))) == (left, right)


@given(int16, int16)
def test_unwrap_steps_inverts_int16_wrap(start, delta):
    current = ((start + delta + 0x8000) & 0xFFFF) - 0x8000
    if -32768 < delta <= 32767:
        assert p.unwrap_steps(start, current) == delta


@given(st.binary(max_size=64))
def test_resync_converges_from_any_garbage(garbage):
    robot = EpuckEmulator('epuck1')
    robot.feed(garbage)
    reply = robot.feed(p.RESYNC)
    assert reply.endswith(b'e,') is False and b'e,' in reply
    # After the resync the robot answers a fresh binary request exactly.
    assert len(robot.feed(p.binary_chain(bytes([p.GET_STEPS])))) == 4
