"""A protocol-faithful e-puck emulator, and a thread that runs it on a pseudo-terminal.

:class:`EpuckEmulator` is the robot's firmware as ``shared/design/epuck.md`` describes it, without
I/O: ``feed(bytes) -> reply bytes`` and ``advance(dt)``. Both modes; speeds clamped (e-puck1 1000,
e-puck2 1100 steps/s) but echoed unclamped by ``E``; step rates quantised as the motor timers do;
int16 counters that wrap; ``S`` keeps the last ``D`` for a bare ``D``; e-puck1 ``R`` reboots with a
banner. :class:`PtyRobot` serves it on a real pty (raw mode) with latency, dropped bytes and link
death, and integrates the wheels into a pose, so that a whole system can run against it.
"""

from __future__ import annotations

import math
import os
import random
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from epuck_bridge import protocol as p
from epuck_bridge.kinematics import EpuckGeometry, odometry

BANNER = b'\x0c\x07\r\nSelector pos 3\r\nWELCOME to the SerCom protocol on e-Puck\r\n'


def _wrap16(value: int) -> int:
    return ((value + 0x8000) & 0xFFFF) - 0x8000


@dataclass
class EpuckEmulator:
    """The firmware's command handling and wheel motion (no I/O)."""

    generation: str = 'epuck1'
    commanded: list[int] = field(default_factory=lambda: [0, 0])  # as echoed by E
    running: bool = True  # False after S until the next D
    steps: list[float] = field(default_factory=lambda: [0.0, 0.0])
    travelled: list[float] = field(default_factory=lambda: [0.0, 0.0])  # steps, never reset (ground truth)
    leds: list[int] = field(default_factory=lambda: [0] * 10)
    _line: bytearray = field(default_factory=bytearray)
    _in_line: bool = False
    _binary: bytearray | None = None

    def __post_init__(self) -> None:
        if self.generation not in ('epuck1', 'epuck2'):
            raise ValueError(f"generation must be 'epuck1' or 'epuck2', got {self.generation!r}")

    @property
    def limit(self) -> int:
        return 1000 if self.generation == 'epuck1' else 1100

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
        self.commanded, self.running, self.steps, self.leds = [0, 0], True, [0.0, 0.0], [0] * 10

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
            need = 1 + p.PAYLOAD.get(code, 0)
            if i + need > len(chain):
                return b''
            i += need
        return b''

    def _run_binary(self, chain: bytes) -> bytes:
        out = bytearray()
        i = 0
        while i < len(chain):
            code = chain[i]
            payload = chain[i + 1:i + 1 + p.PAYLOAD.get(code, 0)]
            i += 1 + p.PAYLOAD.get(code, 0)
            if code == p.SET_SPEED:
                left, right = struct.unpack('<hh', payload)
                if self.generation == 'epuck2':  # binary values are not sign-extended (E reads 65236)
                    left, right = left & 0xFFFF, right & 0xFFFF
                self.commanded, self.running = [left, right], True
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
                out += struct.pack('<8H', *([0] * 8))
            # unknown codes are ignored, as the firmware does
        return bytes(out)

    # -- ASCII -------------------------------------------------------------------------------

    def _ascii(self, line: bytes) -> bytes:
        text = line.decode('latin-1')
        letter = text[0] if text[0] in 'bg' else text[0].upper()
        args = []
        for part in text.split(',')[1:]:
            try:
                args.append(int(part))
            except ValueError:
                args.append(0)
        if letter == 'D':
            if len(args) >= 2:
                self.commanded = [args[0], args[1]]
            self.running = True
            return b'd\r\n'
        if letter == 'E':
            return f'e,{self.commanded[0]},{self.commanded[1]}\r\n'.encode()
        if letter == 'Q':
            left, right = self.counters(binary=False)
            return f'q,{left},{right}\r\n'.encode()
        if letter == 'P':
            if len(args) >= 2:
                self.steps = [float(args[0]), float(args[1])]
            return b'p\r\n'
        if letter == 'S':
            self.running = False  # the last D is kept: a bare D restarts the wheels
            return b's\r\n'
        if letter == 'L':
            if len(args) >= 2:
                self._set_led(args[0] if args[0] <= 7 else 10, args[1])
            return b'l\r\n'
        if letter == 'N':
            return b'n,' + b','.join(b'0' for _ in range(8)) + b'\r\n'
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


class PtyRobot:
    """An emulated robot on a pseudo-terminal; ``device`` is the path a bridge opens.

    Args:
        generation: ``epuck1`` or ``epuck2``.
        latency: seconds before each reply is written.
        drop_probability: chance that a byte from the host is lost.
        pose: initial pose (x [m], y [m], heading [rad]) of the wheel odometry.
        seed: of the byte-dropping random generator.
        baud: if given, each reply also waits for the serial framing of its request and itself
            (10 bits per byte at this rate; the robot's UART runs at 115200).
    """

    def __init__(self, generation: str = 'epuck1', latency: float = 0.0, drop_probability: float = 0.0,
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0), geometry: EpuckGeometry | None = None,
                 seed: int = 0, baud: float | None = None) -> None:
        self.emulator = EpuckEmulator(generation)
        self.byte_time = 10.0 / baud if baud else 0.0
        self.latency = latency
        self.drop_probability = drop_probability
        self.geometry = geometry or EpuckGeometry(max_steps_per_second=self.emulator.limit)
        self._pose = np.array(pose, dtype=float)
        self._random = random.Random(seed)
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.device = os.ttyname(slave)
        self._slave = slave  # kept open so the pty survives the bridge closing and reopening it
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.alive = True
        self.received = bytearray()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def pose(self) -> np.ndarray:
        """Where the wheels have taken the robot (world frame)."""
        with self._lock:
            return self._pose.copy()

    def kill_link(self) -> None:
        """The radio link dies: nothing gets through any more, in either direction."""
        self.alive = False

    def revive_link(self) -> None:
        self.alive = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def _run(self) -> None:
        pending: list[tuple[float, bytes]] = []
        last = time.monotonic()
        while not self._stop.is_set():
            wait = 0.002 if not pending else max(0.0, min(0.002, pending[0][0] - time.monotonic()))
            ready, _, _ = select.select([self.master], [], [], wait)
            now = time.monotonic()
            with self._lock:
                before = list(self.emulator.travelled)
                self.emulator.advance(now - last)
                after = self.emulator.travelled
                self._pose = odometry(self._pose, after[0] - before[0], after[1] - before[1], self.geometry)
            last = now
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b''
                if self.alive and data:
                    kept = bytes(b for b in data if self._random.random() >= self.drop_probability)
                    self.received += kept
                    with self._lock:
                        reply = self.emulator.feed(kept)
                    if reply:
                        framing = (len(kept) + len(reply)) * self.byte_time
                        pending.append((now + self.latency + framing, reply))
            while pending and pending[0][0] <= now:
                _, reply = pending.pop(0)
                if self.alive:
                    try:
                        os.write(self.master, reply)
                    except OSError:
                        pass
