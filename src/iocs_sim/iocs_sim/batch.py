"""Vectorised batch simulation: many rounds of a formation at once, on the agents' own control law.

No ROS. Each tick does for all rounds and agents what every agent node does for itself: measure its
neighbours (:func:`iocs_agent.law.relative_measurements`), exchange estimates and psi, call
:func:`iocs_agent.law.observe` and :func:`iocs_agent.law.step`, and the robots move by
:func:`iocs_agent.kinematics.integrate_unicycle`. Arrays are ``(rounds, N, ...)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from iocs_agent.formation import Formation, in_box
from iocs_agent.kinematics import WheelLimits, integrate_unicycle, saturate_twist
from iocs_agent.law import (
    ControlParams,
    controlled_point,
    initial_state,
    observe,
    published_psi,
    relative_measurements,
    step,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BatchResult:
    """Outcome of a batch run.

    Attributes:
        converged_tick: per round, the first tick (counted from the last phase's start, >= 1) at which
            every controlled point is in its box; -1 if never (rounds,).
        final_poses: poses after the last simulated tick (rounds, N, 3).
        ticks: number of ticks simulated.
        poses: every pose (ticks + 1, rounds, N, 3) if recorded, else ``None``.
        commands: every command (ticks, rounds, N, 2) as ``(v, omega)`` if recorded, else ``None``.
    """

    converged_tick: NDArray[np.int64]
    final_poses: FloatArray
    ticks: int
    poses: FloatArray | None = None
    commands: FloatArray | None = None


def simulate(
    params: ControlParams,
    formation: Formation,
    initial_poses: FloatArray,
    max_ticks: int,
    convergence_box: float,
    *,
    robot_limits: WheelLimits | None = None,
    stop_when_converged: bool = True,
    record: bool = False,
    on_tick: Callable[[int], None] | None = None,
) -> BatchResult:
    """Simulate rounds of one formation in lock-step.

    Args:
        params: control law parameters shared by every agent.
        formation: graph and goal phases.
        initial_poses: (rounds, N, 3) or (N, 3) initial poses [m, rad].
        max_ticks: ticks to simulate after the last phase starts.
        convergence_box: half width of the per-axis convergence box [m].
        robot_limits: wheel saturation applied by the simulated robots, if any.
        stop_when_converged: end early once every round has converged.
        record: keep every pose and command.
        on_tick: called with the tick number after each tick (progress reporting).
    """
    poses = np.asarray(initial_poses, dtype=float)
    if poses.ndim == 2:
        poses = poses[None]
    rounds, n = poses.shape[:2]
    if n != formation.num_agents:
        raise ValueError(f'initial_poses has {n} agents, the formation {formation.num_agents}')
    if not np.all(np.isfinite(poses)):
        raise ValueError('initial_poses must be finite')
    index, mask = formation.neighbour_table()
    leader = np.zeros((rounds, n), dtype=bool)
    leader[:, 0] = True
    mask_b = np.broadcast_to(mask, (rounds,) + mask.shape)
    last_start = formation.phases[-1].start_tick
    total = last_start + max_ticks
    converged = np.full(rounds, -1, dtype=np.int64)
    history = [poses.copy()] if record else None
    commands = [] if record else None

    state = initial_state(params, poses, leader)
    tick = 0
    for tick in range(total):
        if tick > 0:
            state = observe(params, state, poses)
        z, eta = relative_measurements(poses, poses[:, index])
        estimates = state.position_estimate[:, index]
        psi = published_psi(params, state)[:, index]
        desired = formation.desired_at(tick)
        state, v, omega = step(params, state, z, eta, estimates, psi, mask_b, desired)
        if robot_limits is not None:
            v, omega = saturate_twist(v, omega, robot_limits)
        poses = integrate_unicycle(poses, v, omega, params.dt)
        if record:
            history.append(poses.copy())
            commands.append(np.stack((v, omega), axis=-1))
        done = tick + 1
        if done > last_start:
            hit = in_box(controlled_point(params, poses), formation.desired_at(done), convergence_box)
            newly = hit & (converged < 0)
            converged[newly] = done - last_start
        if on_tick is not None:
            on_tick(done)
        if stop_when_converged and np.all(converged >= 0):
            break
    return BatchResult(
        converged_tick=converged,
        final_poses=poses,
        ticks=tick + 1,
        poses=np.stack(history) if record else None,
        commands=np.stack(commands) if record else None,
    )
