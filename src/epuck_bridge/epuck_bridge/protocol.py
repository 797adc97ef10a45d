"""The e-puck advanced sercom protocol, ASCII and binary: encoding, strict reply parsing, recovery.

Pure (no I/O, no ROS). Facts from the GCtronic firmware sources (docs/epuck_bridge.md):

* ASCII: a command line ends in ``\\r``; a reply is a lower-case letter, comma-separated fields and
  ``\\r\\n``; an unknown command answers ``z,Command not found``.
* Binary: the negated command letter (bit 7 set), little-endian payloads read by length, commands
  chained until a ``0x00``; all replies of a chain come after the ``0x00``; setters reply nothing.
* A lost byte desynchronises every later binary parse; :func:`recovery_burst` converges from any
  state and sets the wheel rates on the way (forty ``0x00``, ``\\r``, ``D,l,r\\r``, ``E\\r``), and
  the ``e,l,r`` echo of those rates (:func:`find_speed_echo`) marks where the stream is again.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

INT16_MIN, INT16_MAX = -32768, 32767

# Binary command bytes: the negated ASCII letters.
SET_SPEED = 0xBC  # -'D': int16 left, int16 right [steps/s]; no reply
GET_SPEED = 0xBB  # -'E': reply int16 left, int16 right
GET_STEPS = 0xAF  # -'Q': reply int16 left, int16 right
SET_STEPS = 0xB0  # -'P': int16 left, int16 right; no reply
SET_LED = 0xB4  # -'L': uint8 led (0-7 ring, 8 body, 9 front), uint8 state (0 off, 1 on, 2 toggle)
GET_PROXIMITY = 0xB2  # -'N': reply 8 x uint16

PAYLOAD = {SET_SPEED: 4, GET_SPEED: 0, GET_STEPS: 0, SET_STEPS: 4, SET_LED: 2, GET_PROXIMITY: 0}
REPLY = {SET_SPEED: 0, GET_SPEED: 4, GET_STEPS: 4, SET_STEPS: 0, SET_LED: 0, GET_PROXIMITY: 16}

#: Ends any pending binary chain: the longest payload of a firmware command (e-puck1 RGB panel,
#: 35 bytes) filled with zeros, then the chain's terminator; zeros at the top level are ignored.
FLUSH = b'\x00' * 40


class ProtocolError(ValueError):
    """Bytes that are not what the protocol allows at this point."""


def _int16(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ProtocolError(f'{name} must be an integer, got {value!r}')
    if not INT16_MIN <= value <= INT16_MAX:
        raise ProtocolError(f'{name} {value} does not fit in int16')
    return value


# -- ASCII -------------------------------------------------------------------------------------

def ascii_command(letter: str, *args: int) -> bytes:
    """``letter,arg,arg\\r``; the arguments are integers."""
    if len(letter) != 1 or not letter.isalpha():
        raise ProtocolError(f'an ASCII command is one letter, got {letter!r}')
    fields = [letter] + [str(_int16('argument', a)) for a in args]
    return (','.join(fields) + '\r').encode('ascii')


def ascii_set_speed(left: int, right: int) -> bytes:
    return ascii_command('D', left, right)


def ascii_set_steps(left: int, right: int) -> bytes:
    return ascii_command('P', left, right)


def ascii_led(led: int, state: int) -> bytes:
    if not 0 <= led <= 9 or state not in (0, 1, 2):
        raise ProtocolError(f'LED {led} state {state}: led must be 0-9, state 0, 1 or 2')
    return ascii_command('L', led, state)


ASCII_STOP = b'S\r'
ASCII_GET_SPEED = b'E\r'
ASCII_GET_STEPS = b'Q\r'
ASCII_VERSION = b'V\r'
ASCII_PROXIMITY = b'N\r'

def setter_chain(left: int, right: int) -> bytes:
    """Binary "set the wheel rates" alone: no reply, so it may go out while a reply is awaited.

    Takes effect when the robot's parser is at the top level (after a complete chain or ASCII
    line). Two terminators, as :func:`command_chain`.
    """
    return bytes([SET_SPEED]) + struct.pack('<hh', _int16('left', left), _int16('right', right)) + b'\x00\x00'


#: :func:`setter_chain` of a stop.
STOP_CHAIN = b'\xbc\x00\x00\x00\x00\x00\x00'


def recovery_burst(left: int, right: int) -> bytes:
    """Bytes that set the wheel rates [steps/s] from *any* parser state, then ask for an echo.

    :data:`FLUSH` ends a pending binary chain (a lost payload byte leaves the robot waiting for
    more), the ``\\r`` ends a pending ASCII line (its C string ends at the first zero byte) or is
    skipped as a leading line ending, ``D,l,r`` sets the rates in ASCII, whose parsing does not
    depend on where the stream was, and ``E`` echoes them as ``e,l,r``. After it the parser is at
    the top level, so binary chains may follow at once. 57 bytes at most: less than the e-puck1's
    64-byte receive ring.
    """
    return FLUSH + b'\r' + ascii_set_speed(left, right) + ASCII_GET_SPEED


def find_speed_echo(stream: bytes, left: int, right: int) -> int | None:
    """Where the ``e,left,right\\r\\n`` echo of a :func:`recovery_burst` ends in ``stream``, or None.

    Tolerant of whatever precedes it (late binary replies, ``d``, ``z,...`` lines): only the exact
    echo of the rates just set counts, so an older echo of other rates is never taken for it.
    """
    marker = f'e,{left},{right}\r\n'.encode('ascii')
    at = stream.rfind(marker)
    return None if at < 0 else at + len(marker)


@dataclass(frozen=True)
class AsciiReply:
    """One reply line: its letter and integer fields (``text`` for non-numeric replies)."""

    letter: str
    values: tuple[int, ...] = ()
    text: str = ''


def parse_ascii_line(line: bytes, expect: str, fields: int | None = None) -> AsciiReply:
    """Parse one reply line (without or with its ``\\r\\n``) that must start with ``expect``.

    Raises:
        ProtocolError: on ``z,...`` (command not found), another letter, or a wrong field count.
    """
    text = line.rstrip(b'\r\n').decode('ascii', errors='replace')
    if not text:
        raise ProtocolError('empty reply line')
    letter, _, rest = text.partition(',')
    if letter == 'z':
        raise ProtocolError(f'the robot did not know the command: {rest or text!r}')
    if letter != expect:
        raise ProtocolError(f'expected a {expect!r} reply, got {text[:40]!r}')
    if fields is None:
        return AsciiReply(letter, text=rest)
    parts = [p for p in rest.split(',')] if rest else []
    if len(parts) != fields:
        raise ProtocolError(f'{expect!r} reply with {len(parts)} fields, expected {fields}: {text[:40]!r}')
    try:
        return AsciiReply(letter, tuple(int(p) for p in parts))
    except ValueError:
        raise ProtocolError(f'non-integer field in {text[:40]!r}') from None


# -- binary ------------------------------------------------------------------------------------

def binary_set_speed(left: int, right: int) -> bytes:
    return bytes([SET_SPEED]) + struct.pack('<hh', _int16('left', left), _int16('right', right))


def binary_set_steps(left: int, right: int) -> bytes:
    return bytes([SET_STEPS]) + struct.pack('<hh', _int16('left', left), _int16('right', right))


def binary_led(led: int, state: int) -> bytes:
    if not 0 <= led <= 9 or state not in (0, 1, 2):
        raise ProtocolError(f'LED {led} state {state}: led must be 0-9, state 0, 1 or 2')
    return bytes([SET_LED, led, state])


def binary_chain(*commands: bytes) -> bytes:
    """Commands followed by the ``0x00`` that makes the robot execute them and reply.

    A chain is never sent in part: callers write the returned bytes in one write.
    """
    for command in commands:
        if not command or command[0] not in PAYLOAD or len(command) != 1 + PAYLOAD[command[0]]:
            raise ProtocolError(f'not a binary command: {command!r}')
    return b''.join(commands) + b'\x00'


def command_chain(left: int, right: int, proximity: bool = False) -> bytes:
    """The bridge's chain of one cycle: read the step counters (and the proximity sensors), then
    set the wheel rates [steps/s], then two ``0x00``.

    The order and the second terminator limit what a byte lost on the way to the robot can do:
    the set-speed payload then takes a terminator as its last byte (not a command byte such as
    ``0xAF``, which as a high byte is a wheel rate of -20736, clamped to full reverse), the other
    terminator still ends the chain, and the wrong rate lasts until the next cycle instead of a
    reply timeout. At the top level a zero is ignored.
    """
    reads = [bytes([GET_STEPS])] + ([bytes([GET_PROXIMITY])] if proximity else [])
    return binary_chain(*reads, binary_set_speed(left, right)) + b'\x00'


def reply_length(chain: bytes) -> int:
    """How many reply bytes a chain made by :func:`binary_chain` produces."""
    total, i = 0, 0
    while i < len(chain) and chain[i] != 0:
        code = chain[i]
        if code not in PAYLOAD:
            raise ProtocolError(f'unknown binary command byte 0x{code:02X}')
        total += REPLY[code]
        i += 1 + PAYLOAD[code]
    return total


def parse_pair(data: bytes) -> tuple[int, int]:
    """Two little-endian int16 (speeds or steps)."""
    if len(data) != 4:
        raise ProtocolError(f'expected 4 bytes, got {len(data)}')
    left, right = struct.unpack('<hh', data)
    return left, right


def parse_proximity(data: bytes) -> tuple[int, ...]:
    """The 8 calibrated proximity readings (signed: the firmware subtracts ambient light and an offset)."""
    if len(data) != 16:
        raise ProtocolError(f'expected 16 bytes of proximity, got {len(data)}')
    return struct.unpack('<8h', data)


def unwrap_steps(previous: int, current: int) -> int:
    """The signed change of an int16 step counter that may have wrapped, in (-32768, 32768]."""
    delta = (current - previous) & 0xFFFF
    return delta - 0x10000 if delta >= 0x8000 else delta
