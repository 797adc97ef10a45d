#!/usr/bin/env python3
"""Command round trip and the highest sustainable command rate against the e-puck emulator.

The emulator runs on a pseudo-terminal with the robot's serial framing (115200 baud, 10 bits per
byte) and a configurable reply latency; the client sends what the bridge sends every cycle (set
speed + get steps in one binary chain, 7 bytes out, 4 back) with one request in flight.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from epuck_bridge.client import EpuckClient, open_transport
from epuck_bridge.emulator import PtyRobot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--latency', type=float, nargs='+', default=[0.0, 0.005, 0.02],
                        help='reply latencies of the emulated radio link [s]')
    args = parser.parse_args()
    print('e-puck link, binary set-speed + get-steps chain, 115200-baud framing')
    print('  latency   round trip p50 / p95 / max [ms]   sustained rate [commands/s]')
    for latency in args.latency:
        robot = PtyRobot('epuck1', latency=latency, baud=115200)
        try:
            client = EpuckClient(open_transport(robot.device), reply_timeout=1.0)
            client.resync()
            trips = []
            end = time.monotonic() + args.seconds
            k = 0
            start = time.monotonic()
            while time.monotonic() < end:
                client.set_speed_and_get_steps(100 + k % 50, -100)
                trips.append(client.last_round_trip)
                k += 1
            rate = k / (time.monotonic() - start)
            ms = np.array(trips) * 1e3
            print(f'  {latency * 1e3:5.1f} ms  {np.percentile(ms, 50):6.2f} / {np.percentile(ms, 95):6.2f} / '
                  f'{ms.max():6.2f}            {rate:7.0f}')
        finally:
            robot.close()


if __name__ == '__main__':
    main()
