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


def test_the_cycle_chain_reads_first_and_sets_the_speed_last():
    chain = p.command_chain(300, -300, proximity=True)
    assert chain == bytes.fromhex('AFB2BC2C01D4FE0000')
    assert p.reply_length(chain) == 20


def test_a_byte_lost_in_the_speed_payload_cannot_reach_full_speed_nor_hang_the_chain():
    # The payload takes the first terminator as its high byte: at most 255 steps/s on that wheel,
    # and the second terminator still ends the chain, so the reply comes.
    chain = p.command_chain(300, -300)
    robot = EpuckEmulator('epuck1')
    reply = robot.feed(chain[:-3] + chain[-2:])  # the right wheel's high byte lost
    assert len(reply) == 4
    assert robot.commanded == [300, 0x00D4]
    # The old order (set speed, then get steps) took 0xAF as the high byte: -20736, full reverse.
    old = p.binary_chain(p.binary_set_speed(300, -300), bytes([p.GET_STEPS]))
    robot = EpuckEmulator('epuck1')
    assert robot.feed(old[:4] + old[5:]) == b''  # and no reply: the terminator was payload
    assert robot.wheel_rates()[1] == -1000.0


@given(st.binary(max_size=64), st.integers(-1100, 1100), st.integers(-1100, 1100),
       st.sampled_from(['epuck1', 'epuck2']))
def test_the_recovery_burst_converges_from_any_state_and_sets_the_rates(garbage, left, right, generation):
    robot = EpuckEmulator(generation)
    robot.feed(garbage)
    burst = p.recovery_burst(left, right)
    assert len(burst) < 64  # the e-puck1's receive ring
    reply = robot.feed(burst)
    assert p.find_speed_echo(reply, left, right) == len(reply)  # the echo is the last thing
    assert robot.commanded == [left, right]
    # After it the robot answers a binary request exactly (no CR/LF trap).
    assert len(robot.feed(p.command_chain(left, right))) == 4


def test_speed_echo_is_found_behind_leftover_binary_bytes_and_only_for_these_rates():
    # What a late binary reply leaves in front of the echo (issue 11).
    stream = b'\x00\x00\x00\x00d\r\ne,100,100\r\n'
    assert p.find_speed_echo(stream, 100, 100) == len(stream)
    assert p.find_speed_echo(stream, 0, 0) is None
    assert p.find_speed_echo(b'e,100,100\r', 100, 100) is None  # not complete yet


def test_proximity_readings_are_signed():
    data = b''.join(v.to_bytes(2, 'little', signed=True) for v in (-3, 0, 158, 4095, 1, 2, 3, 4))
    assert p.parse_proximity(data) == (-3, 0, 158, 4095, 1, 2, 3, 4)
