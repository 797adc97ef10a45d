"""Delays packets of an iptables NFQUEUE by a fixed time (plus jitter): netem's delay without netem.

The kernel of these machines has no netem, but has NFQUEUE: an iptables rule such as
``-A OUTPUT -o veth0 -p udp -j NFQUEUE --queue-num 0`` hands every matching packet to the program
bound to queue 0, which answers with a verdict per packet id. This program holds each packet's
ACCEPT verdict until its delay has passed (a heap by release time, so jitter may reorder packets,
as on a real network). It speaks nfnetlink_queue directly (``AF_NETLINK``, ``NETLINK_NETFILTER``),
so it needs nothing beyond the standard library; it needs CAP_NET_ADMIN in the network namespace it
runs in (``ip netns exec NS python nfqueue_delay.py --queue 0 --delay 0.05``).

It prints ``ready`` once bound, then runs until SIGINT/SIGTERM. Packets it has not released when it
ends are dropped by the kernel.
"""

from __future__ import annotations

import argparse
import heapq
import random
import select
import signal
import socket
import struct
import sys
import time

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_CFG_QUEUE_MAXLEN = 1, 2, 3
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1
NFQA_PACKET_HDR = 1
NFQA_VERDICT_HDR = 2
NF_ACCEPT = 1
_NLA_TYPE_MASK = 0x3FFF


def _attr(kind: int, data: bytes) -> bytes:
    length = 4 + len(data)
    return struct.pack('=HH', length, kind) + data + b'\0' * ((4 - length % 4) % 4)


def _message(kind: int, flags: int, seq: int, queue: int, attrs: bytes, family: int = socket.AF_UNSPEC) -> bytes:
    payload = struct.pack('=BBH', family, 0, socket.htons(queue)) + attrs
    return struct.pack('=IHHII', 16 + len(payload), (NFNL_SUBSYS_QUEUE << 8) | kind, flags, seq, 0) + payload


def packet_ids(buffer: bytes) -> list[int]:
    """Ids of the queued packets in one netlink read (nlmsghdr + nfgenmsg + attributes)."""
    out, offset = [], 0
    while offset + 16 <= len(buffer):
        length, kind = struct.unpack_from('=IH', buffer, offset)
        if length < 16:
            break
        if kind == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            at = offset + 20
            end = offset + length
            while at + 4 <= end:
                alen, atype = struct.unpack_from('=HH', buffer, at)
                if alen < 4:
                    break
                if atype & _NLA_TYPE_MASK == NFQA_PACKET_HDR:
                    out.append(struct.unpack_from('!I', buffer, at + 4)[0])
                at += (alen + 3) & ~3
        elif kind == NLMSG_ERROR:
            error = struct.unpack_from('=i', buffer, offset + 16)[0]
            if error != 0:
                raise OSError(-error, f'nfnetlink_queue: {error}')
        offset += (length + 3) & ~3
    return out


class Delayer:
    """Binds NFQUEUE ``queue`` and releases each packet ``delay`` ± ``jitter`` seconds after it came."""

    def __init__(self, queue: int, delay: float, jitter: float = 0.0, seed: int = 0) -> None:
        self.queue, self.delay, self.jitter = queue, delay, jitter
        self.random = random.Random(seed)
        self.sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((0, 0))
        self.seq = 0
        self.pending: list[tuple[float, int]] = []
        self.released = 0
        self._config(_attr(NFQA_CFG_CMD, struct.pack('!BxH', NFQNL_CFG_CMD_BIND, socket.AF_INET)))
        self._config(_attr(NFQA_CFG_PARAMS, struct.pack('!IB', 0, NFQNL_COPY_META)))
        self._config(_attr(NFQA_CFG_QUEUE_MAXLEN, struct.pack('!I', 8192)))

    def _config(self, attrs: bytes) -> None:
        self.seq += 1
        self.sock.send(_message(NFQNL_MSG_CONFIG, NLM_F_REQUEST | NLM_F_ACK, self.seq, self.queue, attrs))
        packet_ids(self.sock.recv(65536))  # the ack; raises on an error

    def _accept(self, packet_id: int) -> None:
        self.seq += 1
        self.sock.send(_message(NFQNL_MSG_VERDICT, NLM_F_REQUEST, self.seq, self.queue,
                                _attr(NFQA_VERDICT_HDR, struct.pack('!II', NF_ACCEPT, packet_id))))
        self.released += 1

    def run(self, stop: list[bool]) -> None:
        while not stop[0]:
            now = time.monotonic()
            while self.pending and self.pending[0][0] <= now:
                self._accept(heapq.heappop(self.pending)[1])
            timeout = max(0.0, self.pending[0][0] - now) if self.pending else 0.2
            try:
                readable, _, _ = select.select([self.sock], [], [], timeout)
            except InterruptedError:
                continue
            if not readable:
                continue
            try:
                data = self.sock.recv(1 << 20)
            except OSError:  # ENOBUFS: the kernel dropped queue messages; carry on
                continue
            arrival = time.monotonic()
            for packet_id in packet_ids(data):
                hold = max(0.0, self.delay + self.random.uniform(-self.jitter, self.jitter))
                heapq.heappush(self.pending, (arrival + hold, packet_id))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--queue', type=int, default=0)
    parser.add_argument('--delay', type=float, required=True, help='s')
    parser.add_argument('--jitter', type=float, default=0.0, help='s, uniform +-')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    stop = [False]

    def handler(_signum: int, _frame: object) -> None:
        stop[0] = True
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    delayer = Delayer(args.queue, args.delay, args.jitter, args.seed)
    print('ready', flush=True)
    delayer.run(stop)
    print(f'released {delayer.released} packets', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
