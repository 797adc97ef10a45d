"""One robot's command loop, without ROS: watchdog, recovery, odometry, proximity, reconnect.

:class:`BridgeCore` holds the logic; :func:`run_loop` drives it (the node runs it on a worker
thread; tests and benchmarks run it on a simulated clock). What it guarantees (docs/epuck_bridge.md):

* A command's age counts from its stamp, given when it was received (:meth:`BridgeCore.set_command`
  never waits for the link). A command older than the watchdog is never sent; when the wheels run
  on a command, new rates go out when it expires (the newest command if it is fresh, else a stop),
  also in the middle of waiting for a reply.
* After a failed or late exchange, the next bytes are a recovery burst that sets the current
  target: the newest command if it is fresh, else a stop. A robot that hears but does not answer
  obeys it; a recovery that succeeds keeps the link open. Only a failing transport (a write or
  read error, a device that hung up) closes the link, reopened with backoff.
* Step counters that jump more than the wheels can turn (a misread reply, a rebooted robot) are
  not integrated; they put the stream back through a recovery.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from epuck_bridge.client import EpuckClient, LinkError, ReplyTimeoutError
from epuck_bridge.kinematics import EpuckGeometry, odometry, steps_to_twist, twist_to_steps
from epuck_bridge.protocol import unwrap_steps

# Step counters may run faster than the clamp by the quantisation of the step timer (e-puck2: 1111
# for 1100) and are read at times that differ from ours by the link's jitter.
_COUNTER_RATE_MARGIN = 1.12
_COUNTER_TIME_MARGIN = 0.1  # s
_COUNTER_STEP_MARGIN = 10


@dataclass
class CycleResult:
    """What one cycle did."""

    link_up: bool  # the robot answered this cycle
    sent: tuple[int, int] | None = None  # the wheel rates last written [steps/s]
    pose: np.ndarray | None = None  # odometry (x, y, heading) in the odom frame, when counters were read
    twist: tuple[float, float] | None = None  # measured (v, omega) over the last cycle
    round_trip: float = math.nan  # s
    error: str = ''
    stale: bool = False  # the watchdog zeroed the command
    connected: bool = False  # the transport is open (the robot may still not answer)
    recovered: bool = False  # a recovery burst went first and the robot echoed it
    proximity: tuple[int, ...] | None = None  # the 8 calibrated proximity readings, when read


class BridgeCore:
    """The command loop of one robot.

    Args:
        connect: opens the link and returns a client (raises LinkError).
        geometry: wheels and speed limit.
        watchdog: commands older than this [s] are replaced by a stop (at most 0.3).
        period: shortest time between two cycles [s] (1 / command_rate); without a new command the
            counters are read every second period.
        backoff: first and largest delay [s] between reconnection attempts.
        clock: seconds, monotonic; command stamps are on this clock.
        proximity_every: read the proximity sensors in every k-th exchange (0: never).
    """

    def __init__(self, connect: Callable[[], EpuckClient], geometry: EpuckGeometry, watchdog: float = 0.25,
                 period: float = 0.05, backoff: tuple[float, float] = (0.25, 4.0),
                 clock: Callable[[], float] = time.monotonic, proximity_every: int = 0) -> None:
        if not 0 < watchdog <= 0.3:
            raise ValueError(f'watchdog must be in (0, 0.3] s so that a robot stops in time, got {watchdog}')
        if not period > 0:
            raise ValueError(f'period must be positive, got {period}')
        if isinstance(proximity_every, bool) or not isinstance(proximity_every, int) or proximity_every < 0:
            raise ValueError(f'proximity_every must be a whole number >= 0, got {proximity_every!r}')
        self.connect = connect
        self.geometry = geometry
        self.watchdog = watchdog
        self.period = period
        self.backoff = backoff
        self.clock = clock
        self.proximity_every = proximity_every
        self.client: EpuckClient | None = None
        self._command_lock = threading.Lock()  # held only to swap the tuple, never across I/O
        self._command: tuple[float, float, float] = (0.0, 0.0, -math.inf)  # v, omega, stamp
        self._used_stamp = -math.inf  # stamp of the command of the last cycle
        self.pose = np.zeros(3)
        self._counters: tuple[int, int] | None = None
        self._read_at = math.nan
        self._counters_asked_at = math.nan  # when the request of the last counters was about to be sent
        self._last_start = -math.inf
        self._retry_at = -math.inf
        self._delay = backoff[0]
        self._exchanges = 0
        self.connects = 0  # times the link was opened
        self.errors = 0
        self.last_error = ''

    # -- commands (any thread) ---------------------------------------------------------------

    def set_command(self, v: float, omega: float, stamp: float | None = None) -> None:
        """A new twist [m/s, rad/s], received at ``stamp`` (on :attr:`clock`; default now).

        Never waits for the link. Non-finite values are refused; a command older than the newest
        one is ignored.
        """
        if not (math.isfinite(v) and math.isfinite(omega)):
            raise ValueError(f'non-finite command v={v} omega={omega}')
        when = self.clock() if stamp is None else float(stamp)
        with self._command_lock:
            if when >= self._command[2]:
                self._command = (float(v), float(omega), when)

    def latest_command(self) -> tuple[float, float, float]:
        """(v [m/s], omega [rad/s], stamp [s]) of the newest command."""
        with self._command_lock:
            return self._command

    def target(self, now: float) -> tuple[tuple[int, int], float]:
        """The wheel rates [steps/s] to send at ``now`` and until when they hold (inf for a stop)."""
        v, omega, stamp = self.latest_command()
        expires = stamp + self.watchdog
        if now >= expires:
            return (0, 0), math.inf
        rates = twist_to_steps(v, omega, self.geometry)
        return rates, (math.inf if rates == (0, 0) else expires)

    # -- the loop (worker thread) --------------------------------------------------------------

    def next_cycle_at(self) -> float:
        """When the next cycle is due (on :attr:`clock`)."""
        if self.client is None:
            return max(self._retry_at, self._last_start + self.period)
        client = self.client
        fresh = self.latest_command()[2] > self._used_stamp or not client.synced
        due = self._last_start + (self.period if fresh else 2 * self.period)
        moving = client.written is not None and client.written != (0, 0)
        return min(due, client.valid_until) if moving else due

    def cycle(self) -> CycleResult:
        now = self.clock()
        self._last_start = now
        if self.client is None:
            if now < self._retry_at:
                return CycleResult(False, error=self.last_error or 'not connected')
            try:
                self.client = self.connect()
                self.client.retarget = self.target
                self.connects += 1
                self._delay = self.backoff[0]
            except LinkError as exc:
                self._close(now, f'connect: {exc}')
                return CycleResult(False, error=self.last_error)
        client = self.client
        self._used_stamp = self.latest_command()[2]
        (left, right), expires = self.target(now)
        recovering = not client.synced
        want_proximity = self.proximity_every > 0 and self._exchanges % self.proximity_every == 0
        try:
            if recovering:
                client.resync(left, right, valid_until=expires)
                # The recovery took a while: the target may have changed meanwhile.
                self._used_stamp = self.latest_command()[2]
                (left, right), expires = self.target(self.clock())
            counters, proximity = client.command(left, right, want_proximity, valid_until=expires)
        except ReplyTimeoutError as exc:
            return self._failed(client, str(exc))
        except LinkError as exc:
            sent = client.written
            self._close(now, str(exc))
            return CycleResult(False, sent, error=self.last_error, stale=self._stale(now))
        read_at = self.clock()
        twist = None
        if self._counters is not None:
            dl = unwrap_steps(self._counters[0], counters[0])
            dr = unwrap_steps(self._counters[1], counters[1])
            elapsed = read_at - self._read_at
            # The robot took the two samples after the last request was sent and before this reply was
            # read: that window bounds how far the wheels can have turned, however late either reply was.
            window = read_at - self._counters_asked_at
            bound = (self.geometry.max_steps_per_second * _COUNTER_RATE_MARGIN * (window + _COUNTER_TIME_MARGIN)
                     + _COUNTER_STEP_MARGIN)
            if max(abs(dl), abs(dr)) > bound:
                # A misread reply or a robot that rebooted: odometry starts again from the next reading.
                client.synced = False
                self._counters = None
                return self._failed(client, f'step counters jumped by ({dl}, {dr}) in {elapsed:.2f} s')
            self.pose = odometry(self.pose, dl, dr, self.geometry)
            if elapsed > 0:
                twist = steps_to_twist(dl / elapsed, dr / elapsed, self.geometry)
        self._counters = counters
        self._read_at = read_at
        self._counters_asked_at = now
        self._exchanges += 1
        return CycleResult(True, client.written, self.pose.copy(), twist, client.last_round_trip,
                           stale=self._stale(now), connected=True, recovered=recovering, proximity=proximity)

    def _stale(self, now: float) -> bool:
        return now >= self.latest_command()[2] + self.watchdog

    def _failed(self, client: EpuckClient, why: str) -> CycleResult:
        """The robot did not answer (or answered nonsense); the link stays open."""
        self.errors += 1
        self.last_error = why
        return CycleResult(False, client.written, error=why, stale=self._stale(self.clock()), connected=True)

    def _close(self, now: float, why: str) -> None:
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


def run_loop(core: BridgeCore, wait: Callable[[float], None], running: Callable[[], bool],
             on_result: Callable[[CycleResult], None]) -> None:
    """Cycle ``core`` whenever a cycle is due, until ``running()`` is false.

    ``wait(seconds)`` sleeps until then or until something may have changed (a new command); the
    node passes an event's wait, a simulation advances its clock.
    """
    while running():
        due = core.next_cycle_at() - core.clock()
        if due > 0:
            wait(due)
            continue
        on_result(core.cycle())
