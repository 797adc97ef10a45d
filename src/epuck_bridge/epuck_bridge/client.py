"""Talking to one e-puck: transports (rfcomm tty, RFCOMM socket, TCP) and a strict client.

The client keeps one request in flight, writes every binary chain in one write (never a partial
command), reads replies by length with a timeout, and resynchronises after garbage, a lost byte or
a timeout (``protocol.RESYNC``), so that one bad reply never poisons the ones after it.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Protocol

from epuck_bridge import protocol as p


class LinkError(ConnectionError):
    """The link to the robot cannot be opened, or failed."""


class ReplyTimeoutError(LinkError):
    """The robot did not answer in time (off, out of range, or a lost byte)."""


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...
    def read(self, size: int, timeout: float) -> bytes: ...
    def discard_input(self) -> None: ...
    def close(self) -> None: ...


def read_exactly(read_once: Callable[[int, float], bytes], size: int, timeout: float) -> bytes:
    """Up to ``size`` bytes within ``timeout`` [s] from ``read_once(wanted, seconds_left)``; fewer on timeout."""
    deadline = time.monotonic() + timeout
    out = bytearray()
    while len(out) < size:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        out += read_once(size - len(out), left)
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
        try:
            self._port.write(data)
            self._port.flush()
        except Exception as exc:
            raise LinkError(f'{self.device}: write failed: {exc}') from None

    def read(self, size: int, timeout: float) -> bytes:
        def once(wanted: int, left: float) -> bytes:
            self._port.timeout = left
            try:
                return self._port.read(wanted)
            except Exception as exc:
                raise LinkError(f'{self.device}: read failed: {exc}') from None
        return read_exactly(once, size, timeout)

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

    def read(self, size: int, timeout: float) -> bytes:
        def once(wanted: int, left: float) -> bytes:
            self._sock.settimeout(left)
            try:
                chunk = self._sock.recv(wanted)
            except TimeoutError:
                return b''
            except OSError as exc:
                raise LinkError(f'{self.device}: {exc}') from None
            if not chunk:
                raise LinkError(f'{self.device}: connection closed')
            return chunk
        return read_exactly(once, size, timeout)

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


class EpuckClient:
    """Requests to one robot over a transport; every method raises :class:`LinkError` on failure."""

    def __init__(self, transport: Transport, reply_timeout: float = 0.2) -> None:
        self.transport = transport
        self.reply_timeout = reply_timeout
        self.last_round_trip = float('nan')

    def _exchange(self, chain: bytes) -> bytes:
        size = p.reply_length(chain)
        start = time.monotonic()
        self.transport.write(chain)
        if not size:
            return b''
        data = self.transport.read(size, self.reply_timeout)
        if len(data) != size:
            problem = f'expected {size} reply bytes within {self.reply_timeout:.2f} s, got {len(data)}'
            try:
                self.resync()
            except ReplyTimeoutError:
                raise ReplyTimeoutError(
                    f'{problem}, and no answer to the resynchronisation: robot off or link dead') from None
            raise ReplyTimeoutError(f'{problem} (resynchronised)')
        self.last_round_trip = time.monotonic() - start
        return data

    def set_speed(self, left: int, right: int) -> None:
        """Wheel rates [steps/s] (binary, no reply)."""
        self._exchange(p.binary_chain(p.binary_set_speed(left, right)))

    def set_speed_and_get_steps(self, left: int, right: int) -> tuple[int, int]:
        """One chain: set the wheel rates, then read the int16 step counters."""
        return p.parse_pair(self._exchange(p.binary_chain(p.binary_set_speed(left, right),
                                                          bytes([p.GET_STEPS]))))

    def get_steps(self) -> tuple[int, int]:
        return p.parse_pair(self._exchange(p.binary_chain(bytes([p.GET_STEPS]))))

    def get_speed(self) -> tuple[int, int]:
        return p.parse_pair(self._exchange(p.binary_chain(bytes([p.GET_SPEED]))))

    def stop(self) -> None:
        self.set_speed(0, 0)

    def read_line(self, timeout: float | None = None) -> bytes:
        """One ASCII reply line, up to its ``\\r\\n``."""
        deadline = time.monotonic() + (self.reply_timeout if timeout is None else timeout)
        line = bytearray()
        while not line.endswith(b'\r\n'):
            left = deadline - time.monotonic()
            chunk = self.transport.read(1, left) if left > 0 else b''
            if not chunk:
                raise ReplyTimeoutError(f'no complete reply line (got {bytes(line)[:40]!r})')
            line += chunk
        return bytes(line)

    def ascii(self, command: bytes, expect: str, fields: int | None = None) -> p.AsciiReply:
        """An ASCII request and its strictly parsed reply; resyncs on garbage."""
        self.transport.write(command)
        try:
            return p.parse_ascii_line(self.read_line(), expect, fields)
        except p.ProtocolError:
            self.resync()
            raise

    def version(self) -> str:
        reply = self.ascii(p.ASCII_VERSION, 'v')
        try:
            self.read_line(0.2)  # the 'HW version' line
        except ReplyTimeoutError:
            pass
        return reply.text

    def resync(self) -> None:
        """Bring robot and stream back to a known state (epuck.md): 0x00s, CR, then E."""
        self.transport.write(p.RESYNC)
        deadline = time.monotonic() + max(0.5, 3 * self.reply_timeout)
        while time.monotonic() < deadline:
            try:
                line = self.read_line(deadline - time.monotonic())
            except ReplyTimeoutError:
                break
            if line.startswith(b'e,'):
                # The request that failed may still be answered (another e,... line among them):
                # read until the robot has been quiet for a moment, so no stale reply is left.
                quiet = max(0.05, self.reply_timeout / 2)
                while True:
                    try:
                        self.read_line(quiet)
                    except ReplyTimeoutError:
                        break
                self.transport.discard_input()
                return
        self.transport.discard_input()
        raise ReplyTimeoutError('the robot did not answer the resynchronisation')
