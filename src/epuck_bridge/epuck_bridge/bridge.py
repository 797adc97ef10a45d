"""One robot's command loop, without ROS: watchdog, saturation, odometry, reconnect with backoff.

:class:`BridgeCore` is driven by a worker thread of the node (:mod:`epuck_bridge.node`): each
``cycle`` sends the newest command (zero once commands are older than the watchdog), reads the
step counters in the same chain, and integrates them into odometry. Link failures close the link
and retry with exponential backoff; while it is down the cycle reports why.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from epuck_bridge.client import EpuckClient, LinkError
from epuck_bridge.kinematics import EpuckGeometry, odometry, steps_to_twist, twist_to_steps
from epuck_bridge.protocol import unwrap_steps


@dataclass
class CycleResult:
    """What one cycle did."""

    link_up: bool
    sent: tuple[int, int] | None = None  # wheel rates sent [steps/s]
    pose: np.ndarray | None = None  # odometry (x, y, heading) in the odom frame
    twist: tuple[float, float] | None = None  # measured (v, omega) over the last cycle
    round_trip: float = math.nan  # s
    error: str = ''
    stale: bool = False  # the watchdog zeroed the command


class BridgeCore:
    """The command loop of one robot.

    Args:
        connect: opens the link and returns a client (raises LinkError).
        geometry: wheels and speed limit.
        watchdog: commands older than this [s] are replaced by a stop.
        backoff: first and largest delay [s] between reconnection attempts.
    """

    def __init__(self, connect: Callable[[], EpuckClient], geometry: EpuckGeometry, watchdog: float = 0.25,
                 backoff: tuple[float, float] = (0.25, 4.0), clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 < watchdog <= 0.3:
            raise ValueError(f'watchdog must be in (0, 0.3] s so that a robot stops in time, got {watchdog}')
        self.connect = connect
        self.geometry = geometry
        self.watchdog = watchdog
        self.backoff = backoff
        self.clock = clock
        self.client: EpuckClient | None = None
        self.command = (0.0, 0.0)
        self.command_time = -math.inf
        self.pose = np.zeros(3)
        self._counters: tuple[int, int] | None = None
        self._last_cycle = math.nan
        self._retry_at = -math.inf
        self._delay = backoff[0]
        self.errors = 0
        self.last_error = ''

    def set_command(self, v: float, omega: float) -> None:
        """A new twist [m/s, rad/s]; non-finite values are refused."""
        if not (math.isfinite(v) and math.isfinite(omega)):
            raise ValueError(f'non-finite command v={v} omega={omega}')
        self.command = (float(v), float(omega))
        self.command_time = self.clock()

    def cycle(self) -> CycleResult:
        now = self.clock()
        if self.client is None:
            if now < self._retry_at:
                return CycleResult(False, error=self.last_error or 'not connected')
            try:
                self.client = self.connect()
                self.client.resync()
                self._counters = None
                self._delay = self.backoff[0]
            except LinkError as exc:
                self._fail(now, f'connect: {exc}')
                return CycleResult(False, error=self.last_error)
        stale = now - self.command_time > self.watchdog
        v, omega = (0.0, 0.0) if stale else self.command
        left, right = twist_to_steps(v, omega, self.geometry)
        try:
            counters = self.client.set_speed_and_get_steps(left, right)
        except LinkError as exc:
            self._fail(now, str(exc))
            return CycleResult(False, error=self.last_error, stale=stale)
        twist = None
        if self._counters is not None:
            dl = unwrap_steps(self._counters[0], counters[0])
            dr = unwrap_steps(self._counters[1], counters[1])
            self.pose = odometry(self.pose, dl, dr, self.geometry)
            elapsed = now - self._last_cycle
            if elapsed > 0:
                twist = steps_to_twist(dl / elapsed, dr / elapsed, self.geometry)
        self._counters = counters
        self._last_cycle = now
        return CycleResult(True, (left, right), self.pose.copy(), twist, self.client.last_round_trip, stale=stale)

    def _fail(self, now: float, why: str) -> None:
        self.errors += 1
        self.last_error = why
        if self.client is not None:
            try:
                self.client.transport.close()
            except Exception:
                pass
        self.client = None
        self._retry_at = now + self._delay
        self._delay = min(self._delay * 2, self.backoff[1])

    def stop(self) -> None:
        """Stop the wheels (best effort) and close the link."""
        if self.client is not None:
            try:
                self.client.stop()
            except LinkError:
                pass
            self.client.transport.close()
            self.client = None
