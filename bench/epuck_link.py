#!/usr/bin/env python3
"""Command round trip and the highest sustainable command rate against the e-puck emulator, with
and without the proximity sensors in the chain.

The emulator runs on a pseudo-terminal with the robot's serial framing (115200 baud, 10 bits per
byte) and a configurable reply latency; the client sends what the bridge sends every cycle (read
the step counters, optionally the 8 proximity sensors, set the speed, in one binary chain: 8 or 9
bytes out, 4 or 20 back) with one request in flight.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from epuck_bridge.client import EpuckClient, open_transport
from epuck_bridge.emulator import PtyRobot


def measure(latency: float, seconds: float) -> dict[bool, np.ndarray]:
    """Round trips [ms] without and with the proximity sensors, alternating exchange by exchange
    (so that the load of a shared machine weighs on both alike)."""
    robot = PtyRobot('epuck1', latency=latency, baud=115200)
    try:
        client = EpuckClient(open_transport(robot.device), reply_timeout=1.0)
        client.resync()
        trips: dict[bool, list[float]] = {False: [], True: []}
        k = 0
        start = time.monotonic()
        while time.monotonic() < start + seconds:
            proximity = bool(k % 2)
            client.command(100 + k % 50, -100, proximity)
            trips[proximity].append(client.last_round_trip)
            k += 1
        return {key: np.array(value) * 1e3 for key, value in trips.items()}
    finally:
        robot.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--seconds', type=float, default=8.0)
    parser.add_argument('--latency', type=float, nargs='+', default=[0.0, 0.005, 0.02],
                        help='reply latencies of the emulated radio link [s]')
    args = parser.parse_args()
    print('e-puck link, binary chain [get steps (+ proximity)] + set speed, 115200-baud framing; exchanges with '
          'and without proximity alternate; figures from a shared, loaded machine')
    print('  latency  proximity   round trip p50 / p95 / max [ms]   sustainable rate [commands/s]')
    for latency in args.latency:
        trips = measure(latency, args.seconds)
        rates = {}
        for proximity, ms in trips.items():
            rates[proximity] = 1e3 / ms.mean()
            print(f'  {latency * 1e3:5.1f} ms  {"yes" if proximity else "no ":>9}   {np.percentile(ms, 50):6.2f} / '
                  f'{np.percentile(ms, 95):6.2f} / {ms.max():6.2f}            {rates[proximity]:7.0f}')
        print(f'           proximity in every chain costs {100 * (1 - rates[True] / rates[False]):4.1f} % of the rate')


if __name__ == '__main__':
    main()
