"""Counts RTPS (DDS) packets seen on a network interface, with a raw AF_PACKET socket (needs root)."""

from __future__ import annotations

import socket
import struct
import threading

ETH_P_ALL = 0x0003


class RtpsSniffer:
    """Counts UDP datagrams whose payload starts with the RTPS magic, on one interface (in the network
    namespace of the thread that makes it); with ``ports``, only IPv4 datagrams from or to those ports."""

    def __init__(self, interface: str, ports: range | None = None) -> None:
        self.interface, self.ports = interface, ports
        self.rtps = 0
        self.frames = 0
        self._sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(ETH_P_ALL))
        self._sock.bind((interface, 0))
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> RtpsSniffer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self._sock.recv(65535)
            except TimeoutError:
                continue
            self.frames += 1
            if is_rtps(frame) and (self.ports is None or _on_ports(frame, self.ports)):
                self.rtps += 1


def _on_ports(frame: bytes, ports: range) -> bool:
    """Whether an IPv4 UDP frame comes from or goes to one of ``ports``."""
    if struct.unpack('!H', frame[12:14])[0] != 0x0800:
        return False
    ihl = (frame[14] & 0x0F) * 4
    src, dst = struct.unpack('!HH', frame[14 + ihl:14 + ihl + 4])
    return src in ports or dst in ports


def is_rtps(frame: bytes) -> bool:
    """Whether an Ethernet frame carries UDP (IPv4 or IPv6) with an RTPS payload."""
    if len(frame) < 14:
        return False
    ethertype = struct.unpack('!H', frame[12:14])[0]
    if ethertype == 0x0800:
        ihl = (frame[14] & 0x0F) * 4
        if frame[23] != 17:
            return False
        payload = frame[14 + ihl + 8:]
    elif ethertype == 0x86DD:
        if frame[20] != 17:
            return False
        payload = frame[14 + 40 + 8:]
    else:
        return False
    return payload[:4] == b'RTPS'


def external_interfaces() -> list[str]:
    """Interfaces other than loopback that are up."""
    import os
    out = []
    for name in os.listdir('/sys/class/net'):
        if name == 'lo':
            continue
        try:
            with open(f'/sys/class/net/{name}/operstate') as f:
                state = f.read().strip()
        except OSError:
            continue
        if state in ('up', 'unknown'):
            out.append(name)
    return out
