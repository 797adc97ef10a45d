"""The simulated world: how every robot moves in one tick, and where the arena is (pure numpy).

One :class:`World` is used by the simulator node (one run, poses ``(N, 3)``) and by the batch
simulator (many rounds, ``(rounds, N, 3)``), so that both move robots the same way: the robots'
own wheel saturation, exact unicycle arcs, bodies that cannot pass through each other, and
optionally walls at the arena's edges. Poses are world frame ``(x [m], y [m], heading [rad])``,
headings unwrapped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from iocs_agent.kinematics import WheelLimits, integrate_unicycle, saturate_twist, separate_bodies
from iocs_agent.scenario import Arena, Scenario

FloatArray = NDArray[np.float64]


def outside_distance(points: ArrayLike, arena: Arena, margin: float = 0.0) -> FloatArray:
    """Distance [m] of points (..., 2) outside the arena shrunk by ``margin`` [m] on every side (0 inside).

    With ``margin`` = a body radius it is how far a robot's body sticks out of the arena.
    """
    points = np.asarray(points, dtype=float)
    dx = np.maximum(np.maximum(margin - points[..., 0], points[..., 0] - (arena.width - margin)), 0.0)
    dy = np.maximum(np.maximum(margin - points[..., 1], points[..., 1] - (arena.height - margin)), 0.0)
    return np.hypot(dx, dy)


@dataclass(frozen=True)
class World:
    """How simulated robots move.

    Attributes:
        dt: tick [s].
        limits: the robots saturate their wheels at these limits (keeping the turn radius); None: no limit.
        body_radius: > 0 makes the robots discs of this radius [m] that push each other apart.
        arena: the field; with ``walls`` the robots' bodies are kept inside it.
        walls: clamp every robot so that its body stays inside ``arena``.
    """

    dt: float
    limits: WheelLimits | None = None
    body_radius: float = 0.0
    arena: Arena | None = None
    walls: bool = False

    def __post_init__(self) -> None:
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f'dt must be a positive finite number, got {self.dt!r}')
        if not np.isfinite(self.body_radius) or self.body_radius < 0:
            raise ValueError(f'body_radius must be a non-negative finite number, got {self.body_radius!r}')
        if self.walls and self.arena is None:
            raise ValueError('walls need an arena')

    @classmethod
    def of_scenario(cls, scenario: Scenario) -> World:
        """The world a scenario's ``run`` settings ask the simulator for."""
        run = scenario.run
        return cls(
            dt=scenario.control.dt,
            limits=scenario.robot if run.sim_saturation else None,
            body_radius=scenario.body_radius if run.sim_collisions else 0.0,
            arena=scenario.arena,
            walls=scenario.arena.enforce_bounds,
        )

    def step(self, poses: ArrayLike, v: ArrayLike, omega: ArrayLike) -> FloatArray:
        """Poses (..., N, 3) after every robot drove its command (..., N) [m/s], [rad/s] for one tick."""
        return self.move(poses, *self.saturate(v, omega))

    def saturate(self, v: ArrayLike, omega: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The twist the robots' wheels really turn for a command [m/s], [rad/s]."""
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if self.limits is None:
            return v, omega
        return saturate_twist(v, omega, self.limits)

    def move(self, poses: ArrayLike, v: ArrayLike, omega: ArrayLike) -> FloatArray:
        """:meth:`step` for a twist that is already what the wheels turn (see :meth:`saturate`)."""
        out = integrate_unicycle(poses, v, omega, self.dt)
        if self.body_radius > 0:
            out[..., :2] = separate_bodies(out[..., :2], self.body_radius)
        if self.walls:
            assert self.arena is not None
            r = min(self.body_radius, 0.5 * self.arena.width, 0.5 * self.arena.height)
            out[..., 0] = np.clip(out[..., 0], r, self.arena.width - r)
            out[..., 1] = np.clip(out[..., 1], r, self.arena.height - r)
        return out

    def excursion(self, poses: ArrayLike) -> FloatArray:
        """Largest distance [m] of any robot centre outside the arena (...) of poses (..., N, 3); 0 without arena."""
        poses = np.asarray(poses, dtype=float)
        if self.arena is None:
            return np.zeros(poses.shape[:-2])
        return outside_distance(poses[..., :2], self.arena).max(axis=-1)
