"""Talking to one e-puck: transports (rfcomm tty, RFCOMM socket, TCP) and a strict client.

The client keeps one request in flight, writes every binary chain in one write (never a partial
command) and reads replies by length with a timeout. After a reply that is late, short or garbage,
the state of the robot's parser is unknown: the next request first sends a recovery burst
(:func:`protocol.recovery_burst`) that sets the wheel rates of that request, or stops the wheels,
from any state, and goes on once the robot has echoed those rates. So a lost or late byte costs one
recovery, never the link, and the bytes after a failure always tell the wheels what to do.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections.abc import Callable
from typing import Protocol

from epuck_bridge import protocol as p


class LinkError(ConnectionError):
    """The link to the robot cannot be opened, or failed."""


class ReplyTimeoutError(LinkError):
    """The robot did not answer in time (off, out of range, deaf, or a lost byte); the link stays open."""


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...
    def read_some(self, max_size: int, timeout: float) -> bytes:
        """At least one and at most ``max_size`` bytes, waiting up to ``timeout`` [s]; b'' on timeout."""
        ...
    def discard_input(self) -> None: ...
    def close(self) -> None: ...


def read_exactly(transport: Transport, size: int, timeout: float,
                 clock: Callable[[], float] = time.monotonic) -> bytes:
    """Up to ``size`` bytes within ``timeout`` [s]; fewer on timeout."""
    deadline = clock() + timeout
    out = bytearray()
    while len(out) < size:
        left = deadline - clock()
        if left <= 0:
            break
        out += transport.read_some(size - len(out), left)
    return bytes(out)


class SerialTransport:
    """An rfcomm tty (``rfcomm bind /dev/rfcommN MAC 1``), or the emulator's pty, via pyserial.

    The baud rate is ignored on RFCOMM; 115200 matches the robot's UART.
    """

    def __init__(self, device: str, open_timeout: float = 5.0) -> None:
        import serial

        try:
            self._port = serial.Serial(device, 115200, timeout=0, write_timeout=open_timeout)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f'cannot open {device}: {exc}') from None
        self.device = device

    def write(self, data: bytes) -> None:
        # No flush (tcdrain): it has no timeout, and on an rfcomm tty whose radio link died it can
        # block until the kernel gives the link up; write() itself honours write_timeout.
        try:
            self._port.write(data)
        except Exception as exc:
            raise LinkError(f'{self.device}: write failed: {exc}') from None

    def read_some(self, max_size: int, timeout: float) -> bytes:
        try:
            fd = self._port.fd
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not ready:
                return b''
            data = os.read(fd, max_size)
        except (OSError, ValueError, TypeError) as exc:
            raise LinkError(f'{self.device}: read failed: {exc}') from None
        if not data:
            raise LinkError(f'{self.device}: the device hung up')
        return data

    def discard_input(self) -> None:
        try:
            self._port.reset_input_buffer()
        except Exception as exc:
            raise LinkError(f'{self.device}: {exc}') from None

    def close(self) -> None:
        try:
            self._port.close()
        except Exception:
            pass


class SocketTransport:
    """A stream socket: raw RFCOMM (``bt:MAC``, channel 1) or TCP (``tcp:host:port``, e-puck2 WiFi)."""

    def __init__(self, address: str, open_timeout: float = 5.0) -> None:
        kind, _, rest = address.partition(':')
        if kind == 'bt':
            if not hasattr(socket, 'AF_BLUETOOTH'):
                raise LinkError('this Python has no AF_BLUETOOTH (built without Bluetooth headers): pair the '
                                'robot and use `rfcomm bind /dev/rfcommN MAC 1`, then device /dev/rfcommN')
            self._sock = socket.socket(socket.AF_BLUETOOTH, socket.SOCK_STREAM, socket.BTPROTO_RFCOMM)
            target: tuple = (rest, 1)
        elif kind == 'tcp':
            host, _, port = rest.rpartition(':')
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            target = (host, int(port))
        else:
            raise LinkError(f'unknown address {address!r}: use a device path, bt:MAC or tcp:HOST:PORT')
        self._sock.settimeout(open_timeout)
        try:
            self._sock.connect(target)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f'cannot connect to {address}: {exc}') from None
        self.device = address

    def write(self, data: bytes) -> None:
        try:
            self._sock.sendall(data)
        except OSError as exc:
            raise LinkError(f'{self.device}: {exc}') from None

    def read_some(self, max_size: int, timeout: float) -> bytes:
        self._sock.settimeout(max(1e-6, timeout))
        try:
            chunk = self._sock.recv(max_size)
        except TimeoutError:
            return b''
        except OSError as exc:
            raise LinkError(f'{self.device}: {exc}') from None
        if not chunk:
            raise LinkError(f'{self.device}: connection closed')
        return chunk

    def discard_input(self) -> None:
        self._sock.setblocking(False)
        try:
            while self._sock.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass
        finally:
            self._sock.setblocking(True)

    def close(self) -> None:
        self._sock.close()


def open_transport(address: str, open_timeout: float = 5.0) -> Transport:
    """A device path (``/dev/rfcomm0``, a pty) or ``bt:MAC`` / ``tcp:HOST:PORT``."""
    if address.startswith(('bt:', 'tcp:')):
        return SocketTransport(address, open_timeout)
    return SerialTransport(address, open_timeout)


def _chain_speed(chain: bytes) -> tuple[int, int] | None:
    """The wheel rates a chain made by :func:`protocol.binary_chain` sets, if it sets any."""
    i, speed = 0, None
    while i < len(chain) and chain[i] != 0:
        if chain[i] == p.SET_SPEED:
            speed = p.parse_pair(chain[i + 1:i + 5])
        i += 1 + p.PAYLOAD.get(chain[i], 0)
    return speed


class EpuckClient:
    """Requests to one robot over a transport.

    Every request method raises :class:`ReplyTimeoutError` when the robot does not answer in time
    (the link stays open and ``synced`` turns False) and :class:`LinkError` when the transport fails.

    ``valid_until`` (a time on ``clock``): how long the wheel rates of the call may run. When the
    call is still waiting for the robot then, it writes new rates at once, in a setter chain (no
    reply): ``retarget(now) -> (rates, valid_until)`` if set (the bridge gives its newest command,
    or a stop), else a stop. So a command's expiry is never late by a slow reply, and a newer
    command is not held back by one.

    Args:
        transport: the open link.
        reply_timeout: how long [s] a reply may take.
        clock: seconds, monotonic; the transport's reads must pass time on the same clock.
    """

    #: After the recovery echo, input is read until it has been quiet this long [s].
    QUIET = 0.03

    def __init__(self, transport: Transport, reply_timeout: float = 0.2,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not reply_timeout > 0:
            raise ValueError(f'reply_timeout must be positive, got {reply_timeout}')
        self.transport = transport
        self.reply_timeout = reply_timeout
        self.clock = clock
        self.synced = False  # the robot's parser is at the top level and no reply is pending
        self.written: tuple[int, int] | None = None  # the wheel rates last written [steps/s]
        self.last_round_trip = math.nan
        self.retarget: Callable[[float], tuple[tuple[int, int], float]] | None = None
        self.recoveries = 0  # recovery bursts the robot echoed
        self.expiry_stops = 0  # stops written at valid_until while waiting
        self.retargets = 0  # other rates written at valid_until while waiting
        self.valid_until = math.inf  # how long the rates last written may run (on clock)

    # -- the wire ----------------------------------------------------------------------------

    def _write(self, data: bytes, speed: tuple[int, int] | None) -> None:
        self.transport.write(data)
        if speed is not None:
            self.written = speed

    def _read_some(self, max_size: int, deadline: float) -> bytes:
        """Bytes available by ``deadline``; at ``valid_until`` meanwhile, the new rates."""
        while True:
            now = self.clock()
            moving = self.written is not None and self.written != (0, 0)
            if moving and now >= self.valid_until:
                rates, self.valid_until = self.retarget(now) if self.retarget else ((0, 0), math.inf)
                self._write(p.setter_chain(*rates), rates)
                if rates == (0, 0):
                    self.expiry_stops += 1
                else:
                    self.retargets += 1
                continue
            until = min(deadline, self.valid_until) if moving else deadline
            if until - now <= 0:
                if now >= deadline:
                    return b''
                continue
            chunk = self.transport.read_some(max_size, until - now)
            if chunk or self.clock() >= deadline:
                return chunk

    def _read(self, size: int, deadline: float) -> bytes:
        out = bytearray()
        while len(out) < size:
            chunk = self._read_some(size - len(out), deadline)
            if not chunk:
                break
            out += chunk
        return bytes(out)

    def exchange(self, chain: bytes, valid_until: float = math.inf) -> bytes:
        """A chain made by :func:`protocol.binary_chain` and its reply bytes.

        When the stream is not in sync, a recovery burst goes first; it sets the wheel rates of the
        chain (or stops the wheels when the chain sets none).
        """
        speed = _chain_speed(chain)
        if not self.synced:
            self.resync(*(speed or (0, 0)), valid_until=valid_until)
        size = p.reply_length(chain)
        start = self.clock()
        self._write(chain, speed)
        self.valid_until = valid_until
        if not size:
            return b''
        data = self._read(size, start + self.reply_timeout)
        if len(data) != size:
            self.synced = False
            raise ReplyTimeoutError(f'expected {size} reply bytes within {self.reply_timeout:.2f} s, got {len(data)}')
        self.last_round_trip = self.clock() - start
        return data

    def resync(self, left: int = 0, right: int = 0, valid_until: float = math.inf) -> None:
        """Recovery from any state: write :func:`protocol.recovery_burst` with these wheel rates
        [steps/s] and wait for their echo; late replies and garbage before it are skipped.

        Raises:
            ReplyTimeoutError: no echo in time. The rates were written all the same (a robot that
                hears but does not answer obeys them) and are written once more, in binary, after.
        """
        self.synced = False
        burst = p.recovery_burst(left, right)
        start = self.clock()
        self._write(burst, (left, right))
        self.valid_until = valid_until
        deadline = start + self.reply_timeout
        stream = bytearray()
        while True:
            chunk = self._read_some(256, deadline)
            if not chunk:
                break
            stream += chunk
            if p.find_speed_echo(bytes(stream), left, right) is None:
                continue
            # Anything still on its way (late replies to earlier requests) is read and dropped.
            give_up = self.clock() + max(1.0, 4 * self.reply_timeout)
            while self._read_some(256, min(give_up, self.clock() + self.QUIET)):
                if self.clock() >= give_up:
                    raise ReplyTimeoutError('the robot keeps sending after the recovery echo')
            self.synced = True
            self.recoveries += 1
            self.last_round_trip = self.clock() - start
            return
        # The parser is at the top level if the burst got through: say it once more, in binary.
        final = self.written if self.written is not None else (left, right)
        self._write(p.setter_chain(*final), final)
        tail = bytes(stream[-24:])
        raise ReplyTimeoutError(
            f'no echo of the recovery within {self.reply_timeout:.2f} s (got {len(stream)} bytes'
            + (f', ending {tail!r}' if tail else '') + f'): robot off, deaf or link dead; wheel rates {final} written')

    # -- requests ------------------------------------------------------------------------------

    def set_speed(self, left: int, right: int) -> None:
        """Wheel rates [steps/s] (binary, no reply)."""
        self.exchange(p.setter_chain(left, right))

    def command(self, left: int, right: int, proximity: bool = False,
                valid_until: float = math.inf) -> tuple[tuple[int, int], tuple[int, ...] | None]:
        """One chain (:func:`protocol.command_chain`): read the int16 step counters and, if asked, the 8
        proximity readings, then set the wheel rates [steps/s]. Returns (counters, proximity or None)."""
        reply = self.exchange(p.command_chain(left, right, proximity), valid_until)
        return p.parse_pair(reply[:4]), (p.parse_proximity(reply[4:20]) if proximity else None)

    def set_speed_and_get_steps(self, left: int, right: int) -> tuple[int, int]:
        """One chain: the int16 step counters, read before the wheel rates are set."""
        return self.command(left, right)[0]

    def get_steps(self) -> tuple[int, int]:
        return p.parse_pair(self.exchange(p.binary_chain(bytes([p.GET_STEPS]))))

    def get_speed(self) -> tuple[int, int]:
        return p.parse_pair(self.exchange(p.binary_chain(bytes([p.GET_SPEED]))))

    def get_proximity(self) -> tuple[int, ...]:
        return p.parse_proximity(self.exchange(p.binary_chain(bytes([p.GET_PROXIMITY]))))

    def stop(self) -> None:
        self.set_speed(0, 0)

    def read_line(self, timeout: float | None = None) -> bytes:
        """One ASCII reply line, up to its ``\\r\\n``."""
        deadline = self.clock() + (self.reply_timeout if timeout is None else timeout)
        line = bytearray()
        while not line.endswith(b'\r\n'):
            left = deadline - self.clock()
            chunk = self.transport.read_some(1, left) if left > 0 else b''
            if not chunk:
                self.synced = False
                raise ReplyTimeoutError(f'no complete reply line (got {bytes(line)[:40]!r})')
            line += chunk
        return bytes(line)

    def ascii(self, command: bytes, expect: str, fields: int | None = None) -> p.AsciiReply:
        """An ASCII request and its strictly parsed reply (garbage: ProtocolError, stream out of sync)."""
        if not self.synced:
            self.resync()
        self.transport.write(command)
        try:
            return p.parse_ascii_line(self.read_line(), expect, fields)
        except p.ProtocolError:
            self.synced = False
            raise

    def version(self) -> str:
        reply = self.ascii(p.ASCII_VERSION, 'v')
        try:
            self.read_line(0.2)  # the 'HW version' line
        except ReplyTimeoutError:
            pass
        return reply.text
