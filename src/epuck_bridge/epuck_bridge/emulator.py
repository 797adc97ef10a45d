"""A protocol-faithful e-puck emulator, the radio link with its faults, and two ways to serve them.

:class:`EpuckEmulator` is the robot's firmware as docs/epuck_bridge.md describes it, without I/O:
``feed(bytes) -> reply bytes`` and ``advance(dt)``. Both modes; speeds clamped (e-puck1 1000,
e-puck2 1100 steps/s) but echoed unclamped by ``E``; step rates quantised as the motor timers do;
int16 counters that wrap; ASCII arguments parsed as the firmware's ``sscanf`` does (a ``D`` whose
numbers do not parse keeps the old speeds); ``S`` keeps the last ``D`` for a bare ``D``; e-puck1
``R`` reboots with a banner; proximity readings set from outside (:meth:`EpuckEmulator.proximity`).

:class:`Radio` is the link between host and robot with its faults, seeded so that runs repeat:
reply latency with jitter and spikes, bytes lost either way, a robot that hears but does not answer
(mute), a dead link. Replies never overtake each other (the link is a byte stream).

:class:`PtyRobot` serves a robot on a real pseudo-terminal and integrates its wheels into a pose;
:class:`SimLink` is a transport for the client on a :class:`SimClock`, so that the whole bridge runs
against the robot in simulated time, in lock-step, for tests and benchmarks. Both log every change
of the wheel rates and every speed command with its time.
"""

from __future__ import annotations

import heapq
import math
import os
import random
import re
import select
import struct
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from epuck_bridge import protocol as p
from epuck_bridge.client import LinkError
from epuck_bridge.kinematics import GENERATIONS, EpuckGeometry, max_steps_per_second, odometry

BANNER = b'\x0c\x07\r\nSelector pos 3\r\nWELCOME to the SerCom protocol on e-Puck\r\n'

# Binary commands of the firmware that the bridge never sends, with their payload lengths: a lost
# byte can make the robot read one of them and then wait for its payload (epuck.md).
_OTHER_PAYLOAD = {'epuck1': {0x89: 35, 0xA9: 3}, 'epuck2': {0xF7: 19, 0xA9: 3}}
_INT = re.compile(r'\s*([-+]?\d+)')

ProximitySource = Callable[[], Sequence[int]]


def _wrap16(value: int) -> int:
    return ((value + 0x8000) & 0xFFFF) - 0x8000


def _scan_ints(text: str, count: int) -> list[int]:
    """The integers that ``sscanf(text, "X,%d,%d...")`` assigns: it stops at the first mismatch."""
    values, rest = [], text[1:]
    for _ in range(count):
        if not rest.startswith(','):
            break
        match = _INT.match(rest, 1)
        if not match:
            break
        values.append(int(match.group(1)))
        rest = rest[match.end():]
    return values


@dataclass
class EpuckEmulator:
    """The firmware's command handling and wheel motion (no I/O)."""

    generation: str = 'epuck1'
    commanded: list[int] = field(default_factory=lambda: [0, 0])  # as echoed by E
    running: bool = True  # False after S until the next D
    steps: list[float] = field(default_factory=lambda: [0.0, 0.0])
    travelled: list[float] = field(default_factory=lambda: [0.0, 0.0])  # steps, never reset (ground truth)
    leds: list[int] = field(default_factory=lambda: [0] * 10)
    proximity: list[int] = field(default_factory=lambda: [0] * 8)  # calibrated readings of ps0..ps7
    speed_commands: int = 0  # how many speed commands (binary or ASCII D) were executed
    _line: bytearray = field(default_factory=bytearray)
    _in_line: bool = False
    _binary: bytearray | None = None

    def __post_init__(self) -> None:
        if self.generation not in GENERATIONS:
            raise ValueError(f"generation must be 'epuck1' or 'epuck2', got {self.generation!r}")

    @property
    def limit(self) -> int:
        return max_steps_per_second(self.generation)

    def wheel_rates(self) -> tuple[float, float]:
        """Actual step rates [steps/s]: clamped and quantised by the motor timers."""
        if not self.running:
            return 0.0, 0.0
        # e-puck2 stores binary speeds unsigned; the motors see them as int16.
        return tuple(self._quantise(max(-self.limit, min(self.limit, _wrap16(c)))) for c in self.commanded)

    def _quantise(self, rate: int) -> float:
        if rate == 0:
            return 0.0
        base = 10000 if self.generation == 'epuck1' else 50000
        return math.copysign(base / int(base / abs(rate)), rate)

    def advance(self, dt: float) -> None:
        """Let the wheels turn for ``dt`` seconds."""
        for i, rate in enumerate(self.wheel_rates()):
            self.steps[i] += rate * dt
            self.travelled[i] += rate * dt

    def counters(self, binary: bool) -> tuple[int, int]:
        raw = [math.floor(s) if s >= 0 else -math.floor(-s) for s in self.steps]
        if binary or self.generation == 'epuck1':
            return _wrap16(raw[0]), _wrap16(raw[1])
        return raw[0], raw[1]

    def reset(self) -> None:
        """Power-on state: wheels stopped, counters zero, parser at the top level."""
        self.commanded, self.running, self.steps, self.leds = [0, 0], True, [0.0, 0.0], [0] * 10
        self._line, self._in_line, self._binary = bytearray(), False, None

    def _set_speed(self, left: int, right: int) -> None:
        self.commanded, self.running = [left, right], True
        self.speed_commands += 1

    # -- input -------------------------------------------------------------------------------

    def feed(self, data: bytes) -> bytes:
        """Bytes from the host; returns the robot's replies."""
        out = bytearray()
        for byte in data:
            if self._binary is not None:
                out += self._binary_byte(byte)
            elif self._in_line:
                if byte in (0x0D, 0x0A):
                    if self._line:
                        out += self._ascii(bytes(self._line))
                        self._line.clear()
                        self._in_line = False
                    # leading CR/LF of a line are skipped
                else:
                    self._line.append(byte)
            elif byte & 0x80:
                self._binary = bytearray([byte])
            elif byte in (0x0D, 0x0A):
                self._in_line = True  # the next byte starts an ASCII line, whatever it is
            elif byte == 0:
                pass
            else:
                self._in_line = True
                self._line.append(byte)
        return bytes(out)

    # -- binary ------------------------------------------------------------------------------

    def _payload(self, code: int) -> int:
        return p.PAYLOAD.get(code, _OTHER_PAYLOAD[self.generation].get(code, 0))

    def _binary_byte(self, byte: int) -> bytes:
        chain = self._binary
        assert chain is not None
        chain.append(byte)
        # Walk the chain: complete commands, then a 0x00 where a command byte is expected.
        i = 0
        while i < len(chain):
            code = chain[i]
            if code == 0:
                del chain[i:]
                replies = self._run_binary(bytes(chain))
                self._binary = None
                return replies
            need = 1 + self._payload(code)
            if i + need > len(chain):
                return b''
            i += need
        return b''

    def _run_binary(self, chain: bytes) -> bytes:
        out = bytearray()
        i = 0
        while i < len(chain):
            code = chain[i]
            payload = chain[i + 1:i + 1 + self._payload(code)]
            i += 1 + self._payload(code)
            if code == p.SET_SPEED:
                left, right = struct.unpack('<hh', payload)
                if self.generation == 'epuck2':  # binary values are not sign-extended (E reads 65236)
                    left, right = left & 0xFFFF, right & 0xFFFF
                self._set_speed(left, right)
            elif code == p.GET_SPEED:
                out += struct.pack('<hh', *(_wrap16(c) for c in self.commanded))
            elif code == p.GET_STEPS:
                out += struct.pack('<hh', *self.counters(binary=True))
            elif code == p.SET_STEPS:
                self.steps = [float(v) for v in struct.unpack('<hh', payload)]
            elif code == p.SET_LED:
                led, state = payload
                self._set_led(led, state)
            elif code == p.GET_PROXIMITY:
                out += struct.pack('<8h', *(_wrap16(int(v)) for v in self.proximity))
            # other codes do nothing here (the firmware's sensors and extensions are not emulated)
        return bytes(out)

    # -- ASCII -------------------------------------------------------------------------------

    def _ascii(self, line: bytes) -> bytes:
        # The firmware handles the line as a C string: it ends at the first zero byte.
        text = line.split(b'\x00', 1)[0].decode('latin-1')
        if not text:
            return b'z,Command not found\r\n'
        letter = text[0] if text[0] in 'bg' else text[0].upper()
        if letter == 'D':
            values = _scan_ints(text, 2)
            self._set_speed(*(values + self.commanded[len(values):]))
            return b'd\r\n'
        if letter == 'E':
            return f'e,{self.commanded[0]},{self.commanded[1]}\r\n'.encode()
        if letter == 'Q':
            left, right = self.counters(binary=False)
            return f'q,{left},{right}\r\n'.encode()
        if letter == 'P':
            values = _scan_ints(text, 2)
            self.steps = [float(v) for v in values] + self.steps[len(values):]
            return b'p\r\n'
        if letter == 'S':
            self.running = False  # the last D is kept: a bare D restarts the wheels
            return b's\r\n'
        if letter == 'L':
            values = _scan_ints(text, 2)
            if len(values) == 2:
                self._set_led(values[0] if values[0] <= 7 else 10, values[1])
            return b'l\r\n'
        if letter == 'N':
            return b'n,' + ','.join(str(int(v)) for v in self.proximity).encode() + b'\r\n'
        if letter == 'V':
            return f'v,Version 1.5.x ({self.generation} emulator)\r\nHW version: emulated\r\n'.encode()
        if letter == 'R':
            if self.generation == 'epuck2':
                return b''
            self.reset()
            return b'r\r\n' + BANNER
        return b'z,Command not found\r\n'

    def _set_led(self, led: int, state: int) -> None:
        targets = range(8) if led > 9 else [led]
        for k in targets:
            self.leds[k] = 1 - self.leds[k] if state == 2 else int(bool(state))


class Radio:
    """The link between host and robot, with its faults (seeded: the same seed, the same faults).

    Args:
        latency: every reply waits this long [s].
        jitter: plus a uniform random time in [-jitter, +jitter] s (the total is never negative).
        spike_probability: chance that a reply is late by a further uniform time in ``spike`` [s].
        drop_probability: chance that a byte from the host is lost.
        reply_drop_probability: chance that a byte of a reply is lost.
        byte_time: serial framing [s per byte] of request and reply (10 / baud), or 0.
        seed: of the random generator.

    State: ``alive`` (False: nothing gets through, either way) and ``mute`` (the robot hears and
    obeys, but its replies are lost).
    """

    def __init__(self, latency: float = 0.0, jitter: float = 0.0, spike_probability: float = 0.0,
                 spike: tuple[float, float] = (0.08, 0.23), drop_probability: float = 0.0,
                 reply_drop_probability: float = 0.0, byte_time: float = 0.0, seed: int = 0) -> None:
        for name, value in (('latency', latency), ('jitter', jitter), ('byte_time', byte_time)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be a non-negative number of seconds, got {value!r}')
        for name, value in (('spike_probability', spike_probability), ('drop_probability', drop_probability),
                            ('reply_drop_probability', reply_drop_probability)):
            if not 0 <= value <= 1:
                raise ValueError(f'{name} must be in [0, 1], got {value!r}')
        if not 0 <= spike[0] <= spike[1]:
            raise ValueError(f'spike must be (shortest, longest) seconds, got {spike!r}')
        self.latency, self.jitter = latency, jitter
        self.spike_probability, self.spike = spike_probability, spike
        self.drop_probability, self.reply_drop_probability = drop_probability, reply_drop_probability
        self.byte_time = byte_time
        self.alive = True
        self.mute = False
        self._random = random.Random(seed)
        self._last_delivery = -math.inf

    def uplink(self, data: bytes) -> bytes:
        """What reaches the robot of bytes the host wrote."""
        if not self.alive:
            return b''
        if not self.drop_probability:
            return data
        return bytes(b for b in data if self._random.random() >= self.drop_probability)

    def downlink(self, request_size: int, reply: bytes, now: float) -> tuple[float, bytes] | None:
        """When and what reaches the host of a reply sent at ``now`` (None: nothing)."""
        if not self.alive or self.mute:
            return None
        if self.reply_drop_probability:
            reply = bytes(b for b in reply if self._random.random() >= self.reply_drop_probability)
        if not reply:
            return None
        delay = self.latency + (self._random.uniform(-self.jitter, self.jitter) if self.jitter else 0.0)
        if self.spike_probability and self._random.random() < self.spike_probability:
            delay += self._random.uniform(*self.spike)
        at = max(now + max(0.0, delay) + (request_size + len(reply)) * self.byte_time, self._last_delivery)
        self._last_delivery = at
        return at, reply


class LinkedRobot:
    """An emulated robot behind a :class:`Radio`: what the pty and the simulated link both serve.

    Logs, with times on the caller's clock: ``wheel_log`` (every change of the wheel rates, and
    the rates at the start) and ``speed_log`` (every speed command executed, as commanded).
    """

    def __init__(self, emulator: EpuckEmulator, radio: Radio, now: float) -> None:
        self.emulator = emulator
        self.radio = radio
        self.received = bytearray()
        self.wheel_log: list[tuple[float, tuple[float, float]]] = [(now, emulator.wheel_rates())]
        self.speed_log: list[tuple[float, tuple[int, int]]] = []
        self.held = False  # replies wait (not lost) until released
        self.moved_at = now  # the wheels have turned up to this time
        self._pending: deque[tuple[float, bytes]] = deque()
        self._proximity_source: ProximitySource | None = None

    def advance_to(self, now: float) -> tuple[float, float]:
        """Turn the wheels up to ``now``; returns how far each turned [steps]."""
        before = list(self.emulator.travelled)
        self.emulator.advance(max(0.0, now - self.moved_at))
        self.moved_at = max(self.moved_at, now)
        after = self.emulator.travelled
        return after[0] - before[0], after[1] - before[1]

    def set_proximity(self, values: Sequence[int] | ProximitySource) -> None:
        """What the 8 proximity sensors read: fixed values, or a callable asked at every request."""
        if callable(values):
            self._proximity_source = values
            return
        readings = [int(v) for v in values]
        if len(readings) != 8:
            raise ValueError(f'expected 8 proximity readings, got {len(readings)}')
        self._proximity_source = None
        self.emulator.proximity = readings

    def wants_proximity(self, data: bytes) -> bool:
        return self._proximity_source is not None and (p.GET_PROXIMITY in data or b'N' in data or b'n' in data)

    def proximity_now(self) -> list[int]:
        """The source's readings (call it without holding a lock the source may need)."""
        assert self._proximity_source is not None
        readings = [int(v) for v in self._proximity_source()]
        if len(readings) != 8:
            raise ValueError(f'the proximity source gave {len(readings)} readings, expected 8')
        return readings

    def receive(self, data: bytes, now: float) -> None:
        """Bytes the host wrote, at ``now``; the wheels must have been advanced to ``now``."""
        kept = self.radio.uplink(data)
        self.received += kept
        commands = self.emulator.speed_commands
        reply = self.emulator.feed(kept)
        if self.emulator.speed_commands != commands:
            self.speed_log.append((now, (self.emulator.commanded[0], self.emulator.commanded[1])))
        self.note_wheels(now)
        if reply:
            delivery = self.radio.downlink(len(kept), reply, now)
            if delivery is not None:
                self._pending.append(delivery)

    def note_wheels(self, now: float) -> None:
        rates = self.emulator.wheel_rates()
        if rates != self.wheel_log[-1][1]:
            self.wheel_log.append((now, rates))

    def reboot(self, now: float) -> bytes:
        """Power cycle: the robot forgets its speeds; e-puck1 greets with its banner."""
        self.advance_to(now)
        self.emulator.reset()
        self._pending.clear()
        self.note_wheels(now)
        return BANNER if self.emulator.generation == 'epuck1' else b''

    def next_delivery(self) -> float:
        return self._pending[0][0] if self._pending and not self.held else math.inf

    def pending_replies(self) -> int:
        return len(self._pending)

    def due(self, now: float) -> bytes:
        """Reply bytes that reach the host by ``now`` (those of a link that died meanwhile are lost)."""
        out = bytearray()
        while self._pending and not self.held and self._pending[0][0] <= now:
            _, reply = self._pending.popleft()
            if self.radio.alive and not self.radio.mute:
                out += reply
        return bytes(out)


class PtyRobot:
    """An emulated robot on a pseudo-terminal; ``device`` is the path a bridge opens.

    Args:
        generation: ``epuck1`` or ``epuck2``.
        latency: seconds before each reply is written.
        drop_probability: chance that a byte from the host is lost.
        pose: initial pose (x [m], y [m], heading [rad]) of the wheel odometry.
        geometry: wheels of the pose integration (default: the generation's).
        seed: of the radio's random generator.
        baud: if given, each reply also waits for the serial framing of its request and itself
            (10 bits per byte at this rate; the robot's UART runs at 115200).
        jitter, spike_probability, spike, reply_drop_probability: more faults (:class:`Radio`).
    """

    def __init__(self, generation: str = 'epuck1', latency: float = 0.0, drop_probability: float = 0.0,
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0), geometry: EpuckGeometry | None = None,
                 seed: int = 0, baud: float | None = None, *, jitter: float = 0.0, spike_probability: float = 0.0,
                 spike: tuple[float, float] = (0.08, 0.23), reply_drop_probability: float = 0.0) -> None:
        self.emulator = EpuckEmulator(generation)
        self.radio = Radio(latency, jitter, spike_probability, spike, drop_probability, reply_drop_probability,
                           10.0 / baud if baud else 0.0, seed)
        self.geometry = geometry or EpuckGeometry.of(generation)
        self._pose = np.array(pose, dtype=float)
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.device = os.ttyname(slave)
        self._slave = slave  # kept open so the pty survives the bridge closing and reopening it
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.robot = LinkedRobot(self.emulator, self.radio, time.monotonic())
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # Logs and faults, on time.monotonic().

    @property
    def received(self) -> bytearray:
        return self.robot.received

    @property
    def wheel_log(self) -> list[tuple[float, tuple[float, float]]]:
        return self.robot.wheel_log

    @property
    def speed_log(self) -> list[tuple[float, tuple[int, int]]]:
        return self.robot.speed_log

    @property
    def alive(self) -> bool:
        return self.radio.alive

    def pose(self) -> np.ndarray:
        """Where the wheels have taken the robot (world frame)."""
        with self._lock:
            return self._pose.copy()

    def wheel_rates(self) -> tuple[float, float]:
        with self._lock:
            return self.emulator.wheel_rates()

    def kill_link(self) -> None:
        """The radio link dies: nothing gets through any more, in either direction."""
        self.radio.alive = False

    def revive_link(self) -> None:
        self.radio.alive = True

    def set_mute(self, mute: bool) -> None:
        """A robot that hears (and obeys) but whose replies are lost."""
        self.radio.mute = mute

    def hold_replies(self) -> None:
        """Replies wait (none is lost) until :meth:`release_replies`."""
        with self._lock:
            self.robot.held = True

    def release_replies(self) -> None:
        with self._lock:
            self.robot.held = False

    def pending_replies(self) -> int:
        with self._lock:
            return self.robot.pending_replies()

    def set_proximity(self, values: Sequence[int] | ProximitySource) -> None:
        """What the proximity sensors read: 8 calibrated readings, or a callable giving them
        (e.g. ``lambda: proximity.readings_from_discs(robot.pose(), others)``), asked at each request
        outside the robot's lock."""
        with self._lock:
            self.robot.set_proximity(values)

    def reboot(self) -> None:
        """The robot power-cycles (its pty stays): speeds forgotten, e-puck1 writes its banner."""
        with self._lock:
            banner = self.robot.reboot(time.monotonic())
        if banner:
            try:
                os.write(self.master, banner)
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                wait = max(0.0, min(0.002, self.robot.next_delivery() - time.monotonic()))
            ready, _, _ = select.select([self.master], [], [], wait)
            now = time.monotonic()
            with self._lock:
                left, right = self.robot.advance_to(now)
                self._pose = odometry(self._pose, left, right, self.geometry)
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b''
                if data:
                    readings = self.robot.proximity_now() if self.robot.wants_proximity(data) else None
                    with self._lock:
                        if readings is not None:
                            self.emulator.proximity = readings
                        self.robot.receive(data, now)
            with self._lock:
                reply = self.robot.due(time.monotonic())
            if reply:
                try:
                    os.write(self.master, reply)
                except OSError:
                    pass


class SimClock:
    """Simulated seconds with scheduled events: the bridge and the robot in lock-step, no waiting."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._count = 0

    def __call__(self) -> float:
        return self.now

    def at(self, when: float, action: Callable[[], None]) -> None:
        """Run ``action`` when the clock reaches ``when``."""
        heapq.heappush(self._events, (when, self._count, action))
        self._count += 1

    def advance(self, until: float, wake: Callable[[], bool] | None = None) -> None:
        """Run the events up to ``until`` in order; stop early after one that makes ``wake()`` true."""
        while self._events and self._events[0][0] <= until:
            when, _, action = heapq.heappop(self._events)
            self.now = max(self.now, when)
            action()
            if wake is not None and wake():
                return
        self.now = max(self.now, until)


class SimLink:
    """A client transport to an emulated robot through a :class:`Radio`, on a :class:`SimClock`.

    Reads pass simulated time (running the clock's events meanwhile) instead of waiting.
    """

    def __init__(self, robot: LinkedRobot, clock: SimClock) -> None:
        self.robot = robot
        self.clock = clock
        self.closed = False
        self._inbox = bytearray()

    @classmethod
    def to(cls, generation: str, clock: SimClock, radio: Radio | None = None) -> SimLink:
        """A link to a new robot of this generation."""
        return cls(LinkedRobot(EpuckEmulator(generation), radio or Radio(), clock()), clock)

    def catch_up(self) -> None:
        """Turn the wheels up to the clock's time."""
        self.robot.advance_to(self.clock())

    def reboot(self) -> None:
        self.catch_up()
        self._inbox += self.robot.reboot(self.clock())

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkError('simulated link: closed')
        self.catch_up()
        if self.robot.wants_proximity(data):
            self.robot.emulator.proximity = self.robot.proximity_now()
        self.robot.receive(data, self.clock())

    def read_some(self, max_size: int, timeout: float) -> bytes:
        if self.closed:
            raise LinkError('simulated link: closed')
        deadline = self.clock() + max(0.0, timeout)
        while True:
            self._inbox += self.robot.due(self.clock())
            if self._inbox:
                out = bytes(self._inbox[:max_size])
                del self._inbox[:max_size]
                return out
            if self.clock() >= deadline:
                return b''
            self.clock.advance(min(self.robot.next_delivery(), deadline))
            self.catch_up()

    def discard_input(self) -> None:
        self._inbox += self.robot.due(self.clock())
        self._inbox.clear()

    def close(self) -> None:
        self.closed = True


# -- fault runs: the bridge against the emulator, in simulated time -----------------------------

#: The commands of a fault run: (duration [s], v [m/s], omega [rad/s]) phases, published at
#: :data:`PUBLISH_RATE`, then none; each command turns both wheels one step per second faster than
#: the one before, so that the wire shows which command it carries.
PHASES = ((1.0, 0.06, 0.8), (1.0, -0.05, -0.6))
PUBLISH_RATE = 50.0  # Hz, as the agents publish
RUN_END = 3.5  # s

FaultAction = Callable[[LinkedRobot, 'SimLink | None'], None]


def _reboot(robot: LinkedRobot, link: SimLink | None) -> None:
    if link is not None:
        link.reboot()


_ACTIONS: dict[str, Callable[..., None]] = {
    'kill': lambda robot, _link: setattr(robot.radio, 'alive', False),
    'revive': lambda robot, _link: setattr(robot.radio, 'alive', True),
    'mute': lambda robot, _link: setattr(robot.radio, 'mute', True),
    'unmute': lambda robot, _link: setattr(robot.radio, 'mute', False),
    'reboot': _reboot,
}


@dataclass(frozen=True)
class Fault:
    """One entry of the fault model (docs/epuck_bridge.md): radio settings and timed events.

    ``events`` are (time [s] from the first command, action) with action in kill, revive, mute,
    unmute, reboot.
    """

    name: str
    description: str
    radio: dict[str, float] = field(default_factory=dict)
    events: tuple[tuple[float, str], ...] = ()

    def __post_init__(self) -> None:
        unknown = [a for _, a in self.events if a not in _ACTIONS]
        if unknown:
            raise ValueError(f'fault {self.name}: unknown actions {unknown} (known: {", ".join(_ACTIONS)})')


FAULTS: dict[str, Fault] = {f.name: f for f in (
    Fault('clean', 'a clean link'),
    Fault('latency', 'every reply 30 +- 30 ms late', {'latency': 0.03, 'jitter': 0.03}),
    Fault('late_replies', '15 % of the replies 80-230 ms late', {'latency': 0.005, 'spike_probability': 0.15}),
    Fault('reply_loss', '2 % of the reply bytes lost', {'latency': 0.005, 'reply_drop_probability': 0.02}),
    Fault('mute', 'from 0.5 s on, the robot hears but does not answer', {'latency': 0.005}, ((0.5, 'mute'),)),
    Fault('silence', 'a 1 s silence both ways while commands flow (0.3-1.3 s)', {'latency': 0.005},
          ((0.3, 'kill'), (1.3, 'revive'))),
    Fault('silence_across_stop', 'a 1 s silence both ways across the last command (1.7-2.7 s)',
          {'latency': 0.005}, ((1.7, 'kill'), (2.7, 'revive'))),
    Fault('reboot', 'the robot reboots at 1.2 s', {'latency': 0.005}, ((1.2, 'reboot'),)),
)}


def command_schedule(geometry: EpuckGeometry, phases: Sequence[tuple[float, float, float]] = PHASES,
                     rate: float = PUBLISH_RATE) -> list[tuple[float, float, float]]:
    """(time [s], v [m/s], omega [rad/s]) of every command of a fault run (see :data:`PHASES`)."""
    out, start = [], 0.0
    for duration, v, omega in phases:
        for k in range(int(round(duration * rate))):
            out.append((start + k / rate, v + k / geometry.steps_per_metre, omega))
        start += duration
    return out


@dataclass
class FaultRun:
    """What the robot did during a run, and the figures of docs/epuck_bridge.md (times in s).

    Attributes:
        publishes: (time, wheel rates [steps/s]) of every command, when it was published.
        wheel_log: (time, actual wheel rates) at every change.
        speed_log: (time, commanded rates) of every speed command the robot executed.
        watchdog: of the bridge.
        link_back: when the link last came back from a silence (0 if never silent).
        connects: how many times the bridge opened the link.
    """

    publishes: list[tuple[float, tuple[int, int]]]
    wheel_log: list[tuple[float, tuple[float, float]]]
    speed_log: list[tuple[float, tuple[int, int]]]
    watchdog: float
    link_back: float = 0.0
    connects: int = 1

    @property
    def last_publish(self) -> float:
        return self.publishes[-1][0]

    def stopped_at(self) -> float:
        """When the wheels stopped for good (inf if they still turn at the end)."""
        if self.wheel_log[-1][1] != (0.0, 0.0):
            return math.inf
        return self.wheel_log[-1][0]

    def stop_delay(self) -> float:
        """From the last command (or the link's return, if later) to the wheels stopping for good."""
        return max(0.0, self.stopped_at() - max(self.last_publish, self.link_back))

    def _latest(self, t: float) -> tuple[float, tuple[int, int]] | None:
        """The newest command published by ``t``."""
        best = None
        for entry in self.publishes:
            if entry[0] > t:
                break
            best = entry
        return best

    def stale_speeds(self, margin: float = 0.0) -> list[tuple[float, tuple[int, int]]]:
        """Speed commands other than a stop that no command younger than the watchdog asked for
        (an old command replayed, or garbage)."""
        out = []
        for t, commanded in self.speed_log:
            rates = (_wrap16(commanded[0]), _wrap16(commanded[1]))
            if rates == (0, 0):
                continue
            if not any(rates == r and t - self.watchdog - margin <= tp <= t for tp, r in self.publishes):
                out.append((t, rates))
        return out

    def restarts(self, margin: float = 0.0) -> int:
        """Times the wheels went from stopped to turning with no command younger than the watchdog."""
        count = 0
        for (_, before), (t, after) in zip(self.wheel_log, self.wheel_log[1:], strict=False):
            if before == (0.0, 0.0) and after != (0.0, 0.0):
                latest = self._latest(t)
                if latest is None or latest[1] == (0, 0) or t - latest[0] > self.watchdog + margin:
                    count += 1
        return count

    def spurious_stops(self, margin: float = 0.01, delivery: float = 0.0) -> int:
        """Stops sent while the newest command published ``delivery`` [s] earlier (the time it takes
        to reach the bridge) asked to move and was younger than the watchdog (less ``margin``)."""
        count = 0
        for t, commanded in self.speed_log:
            if tuple(commanded) != (0, 0):
                continue
            latest = self._latest(t - delivery)
            if latest is not None and latest[1] != (0, 0) and t - latest[0] < self.watchdog - margin:
                count += 1
        return count

    def follow_lags(self, start: float = 0.0, end: float = math.inf) -> list[float]:
        """For every command published in [start, end): how long until the robot executed it or a
        newer one (inf if it never did)."""
        wire = [(t, (_wrap16(c[0]), _wrap16(c[1]))) for t, c in self.speed_log]
        lags = []
        for k, (tp, _) in enumerate(self.publishes):
            if not start <= tp < end:
                continue
            newer = {r for _, r in self.publishes[k:]}
            lags.append(next((t - tp for t, r in wire if t >= tp and r in newer), math.inf))
        return lags

    def wire_latencies(self) -> list[float]:
        """For every command that reached the robot: from its publication to its first execution."""
        first: dict[tuple[int, int], float] = {}
        for t, commanded in self.speed_log:
            first.setdefault((_wrap16(commanded[0]), _wrap16(commanded[1])), t)
        return [first[r] - t for t, r in self.publishes if r in first and first[r] >= t]


def run_fault(fault: Fault | str, generation: str = 'epuck1', seed: int = 0, *, command_rate: float = 20.0,
              watchdog: float = 0.25, reply_timeout: float = 0.2, proximity_every: int = 0,
              baud: float = 115200.0) -> FaultRun:
    """The bridge (:class:`~epuck_bridge.bridge.BridgeCore` and its loop) against an emulated robot
    with this fault, in simulated time: :func:`command_schedule` published, then silence until
    :data:`RUN_END`. Deterministic for a seed."""
    from epuck_bridge.bridge import BridgeCore, run_loop
    from epuck_bridge.client import EpuckClient
    from epuck_bridge.kinematics import twist_to_steps

    spec = FAULTS[fault] if isinstance(fault, str) else fault
    clock = SimClock()
    geometry = EpuckGeometry.of(generation)
    radio = Radio(**{'byte_time': 10.0 / baud, **spec.radio}, seed=seed)
    robot = LinkedRobot(EpuckEmulator(generation), radio, clock())
    links: list[SimLink] = []

    def connect() -> EpuckClient:
        links.append(SimLink(robot, clock))
        return EpuckClient(links[-1], reply_timeout, clock=clock)

    core = BridgeCore(connect, geometry, watchdog, period=1.0 / command_rate, clock=clock,
                      proximity_every=proximity_every)
    publishes: list[tuple[float, tuple[int, int]]] = []
    for t, v, omega in command_schedule(geometry):
        def publish(t: float = t, v: float = v, omega: float = omega) -> None:
            core.set_command(v, omega, stamp=t)
            publishes.append((t, twist_to_steps(v, omega, geometry)))
        clock.at(t, publish)
    link_back = 0.0
    for t, action in spec.events:
        clock.at(t, lambda action=action: _ACTIONS[action](robot, links[-1] if links else None))
        if action == 'revive':
            link_back = max(link_back, t)

    def wait(seconds: float) -> None:  # as the node's worker: woken by every command
        clock.advance(clock() + seconds, wake=lambda: True)

    clock.advance(clock())  # what happens at time 0 comes before the first cycle
    run_loop(core, wait, lambda: clock() < RUN_END, lambda _result: None)
    robot.advance_to(clock())
    return FaultRun(publishes, robot.wheel_log, robot.speed_log, watchdog, link_back, len(links))
