"""When a formation is reached, and how far each agent is from its goal (pure, no ROS).

:class:`ConvergenceTracker` is fed with poses by tick, by the orchestrator's monitor during a run and
by ``iocs analyze`` from a bag, so both report the same tick. Convergence is the first tick, counted
from the start of the last goal phase, at which every agent's controlled point is within the
per-axis box of its desired position (docs/method.md). The same ticks feed the deadlock detector of
:mod:`iocs_sim.liveness` (no progress and no motion for a window, not converged).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iocs_agent.formation import Formation, in_box, position_errors
from iocs_agent.geometry import wrap_angle
from iocs_agent.law import ControlParams, controlled_point
from iocs_agent.scenario import Arena
from iocs_sim import liveness
from iocs_sim.world import outside_distance

FloatArray = NDArray[np.float64]

REORDER_WINDOW = 25  # ticks: how long an incomplete tick is waited for once a newer one is complete


@dataclass
class Snapshot:
    """Errors of every agent at one tick (SI)."""

    tick: int
    position_error: FloatArray  # (N,) m, controlled point to desired
    heading_error: FloatArray  # (N,) rad, wrap(heading - desired heading)
    poses: FloatArray  # (N, 3)

    def as_dict(self) -> dict[str, Any]:
        return {
            'tick': self.tick,
            'position_error_m': self.position_error.tolist(),
            'heading_error_rad': self.heading_error.tolist(),
            'poses': self.poses.tolist(),
        }


@dataclass
class ConvergenceTracker:
    """Collects complete ticks of poses and decides convergence and the end of a run."""

    formation: Formation
    control: ControlParams
    box: float
    max_ticks: int
    arena: Arena | None = None
    converged_tick: int | None = None  # relative to the last phase's start
    converged: Snapshot | None = None
    last: Snapshot | None = None
    phase_ticks: dict[int, int] = field(default_factory=dict)  # phase index -> first in-box tick (relative)
    max_excursion: float = 0.0  # m outside the arena, largest seen
    complete_ticks: int = 0
    liveness: liveness.LivenessParams | None = field(default_factory=liveness.LivenessParams)
    stalled_since: int | None = None  # tick at which the current stall was detected (None: moving)
    stalls: list[int] = field(default_factory=list)  # every tick a stall was detected, in order
    _watch: liveness.LivenessState | None = None
    _watch_phase: int = -1
    _pending: dict[int, dict[int, FloatArray]] = field(default_factory=dict)
    _next_tick: int = 0
    _newest_complete: int = -1

    @property
    def last_start(self) -> int:
        return self.formation.phases[-1].start_tick

    @property
    def out_of_ticks(self) -> bool:
        """The last tick allowed has been seen."""
        return self.last is not None and self.last.tick >= self.last_start + self.max_ticks

    @property
    def done(self) -> bool:
        """Converged, or out of ticks."""
        return self.converged_tick is not None or self.out_of_ticks

    def on_pose(self, agent: int, tick: int, pose: FloatArray) -> Snapshot | None:
        """Add a pose; returns the newest snapshot evaluated because of it, if any.

        Ticks are evaluated in order, each once complete, even when messages of different agents
        arrive out of order. A tick still incomplete ``REORDER_WINDOW`` ticks after a newer one
        completed (free-running: a pose was lost) is skipped.
        """
        n = self.formation.num_agents
        if not 0 <= agent < n or tick < self._next_tick:
            return None
        self._pending.setdefault(tick, {})[agent] = np.asarray(pose, dtype=float)
        if len(self._pending[tick]) == n:
            self._newest_complete = max(self._newest_complete, tick)
        snap = None
        while self._next_tick <= self._newest_complete:
            slot = self._pending.get(self._next_tick)
            if slot is not None and len(slot) == n:
                snap = self._evaluate(self._next_tick, np.array([slot[i] for i in range(n)]))
            elif slot is not None and self._newest_complete - self._next_tick < REORDER_WINDOW:
                break  # part of this tick is in: wait for the rest
            self._pending.pop(self._next_tick, None)
            self._next_tick += 1
        return snap

    @property
    def deadlocked(self) -> bool:
        """Stalled now (see :mod:`iocs_sim.liveness`) and not converged."""
        return self.stalled_since is not None and self.converged_tick is None

    def _watch_liveness(self, tick: int, phase: int, points: FloatArray, errors: FloatArray) -> None:
        if self.liveness is None:
            return
        now = tick * self.control.dt
        if self._watch is None or phase != self._watch_phase:
            self._watch, self._watch_phase = liveness.start(points, errors, now), phase
            return
        self._watch, stalled = liveness.update(self.liveness, self._watch, points, errors, now)
        if bool(stalled) and self.converged_tick is None:
            if self.stalled_since is None:
                self.stalled_since = tick
                self.stalls.append(tick)
        else:
            self.stalled_since = None

    def _evaluate(self, tick: int, poses: FloatArray) -> Snapshot:
        desired = self.formation.desired_at(tick)
        points = controlled_point(self.control, poses)
        snap = Snapshot(
            tick=tick,
            position_error=position_errors(points, desired),
            heading_error=wrap_angle(poses[:, 2] - self.formation.desired_heading),
            poses=poses,
        )
        self.complete_ticks += 1
        if self.last is None or tick > self.last.tick:
            self.last = snap
        if self.arena is not None:
            self.max_excursion = max(self.max_excursion, float(np.max(outside_distance(poses[:, :2], self.arena))))
        phase = self.formation.phase_at(tick)
        start = self.formation.phases[phase].start_tick
        self._watch_liveness(tick, phase, points, snap.position_error)
        if tick > start and phase not in self.phase_ticks and bool(in_box(points, desired, self.box)):
            self.phase_ticks[phase] = tick - start
            if phase == len(self.formation.phases) - 1:
                self.converged_tick = tick - start
                self.converged = snap
        return snap
