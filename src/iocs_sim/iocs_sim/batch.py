"""Vectorised batch simulation: many rounds of a formation at once, on the agents' own control law.

No ROS. Each tick does for all rounds and agents what every agent node does for itself: measure its
neighbours (:func:`iocs_agent.law.relative_measurements`), exchange estimates and psi, call
:func:`iocs_agent.law.observe` and :func:`iocs_agent.law.step`, and the robots move in the same
:class:`iocs_sim.world.World` as the simulator node's. Arrays are ``(rounds, N, ...)``.

Rounds can be grouped in consecutive blocks (``group_size``), e.g. the eight lambdas of one initial
condition: a block leaves the simulation once all its rounds have converged, and with
``compare_to_first`` each round's angular velocity and heading are compared, tick by tick, with the
first round of its block until it converges (the lambda sweep's CMAE).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from iocs_agent.formation import Formation, in_box, position_errors
from iocs_agent.geometry import wrap_angle
from iocs_agent.law import (
    ControllerState,
    ControlParams,
    controlled_point,
    initial_state,
    observe,
    published_psi,
    relative_measurements,
    step,
)
from iocs_agent.safety import EscapeState, SafetyKind, SafetyParams, safe_command
from iocs_agent.sensing import nearby_robots
from iocs_sim import liveness
from iocs_sim.world import World, outside_distance

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class BatchResult:
    """Outcome of a batch run (SI units; ticks of ``params.dt``).

    Attributes:
        converged_tick: first tick, counted from the last phase's start (>= 1), at which every
            controlled point is in its box; -1 if never (rounds,).
        phase_ticks: the same for every phase, counted from that phase's start (rounds, phases).
        ticks: ticks simulated per round (its block left, or the end) (rounds,).
        final_poses: poses at the last simulated tick (rounds, N, 3), headings unwrapped.
        converged_poses: poses at the convergence tick, NaN if never (rounds, N, 3).
        turning: sum of |omega| dt until convergence (or the end) (rounds, N) [rad].
        excursion: largest distance of any robot centre outside the arena (rounds,) [m] (0 without arena).
        omega_difference: with ``compare_to_first``, sum of |omega - omega_first| dt until
            convergence (rounds, N) [rad]; else None.
        heading_difference: the same for |wrap(theta - theta_first)| dt (rounds, N) [rad s].
        poses: every pose (ticks + 1, rounds, N, 3) if recorded, else None.
        commands: every command (ticks, rounds, N, 2) as (v, omega) if recorded, else None.
        min_gap: smallest gap between two bodies (``World.body_radius``) over every simulated tick
            (rounds,) [m]; bodies that touch show 0 (the world pushes them apart), inf for one robot.
        body_excursion: largest distance any body stuck out of the arena over every tick (rounds,)
            [m] (0 without arena): every body stayed inside at every tick where it is 0.
        stalled: with ``liveness``: the run was stalled at its last simulated tick (rounds,), else None.
        first_stall: with ``liveness``: first tick at which the run was stalled, -1 if never (rounds,).
        braked: with ``safety``: robot-ticks in which the safety stage had to brake (rounds,).
        escapes: with ``safety``: escapes begun by the stage's liveness rule, all robots (rounds,).
    """

    converged_tick: IntArray
    phase_ticks: IntArray
    ticks: IntArray
    final_poses: FloatArray
    converged_poses: FloatArray
    turning: FloatArray
    excursion: FloatArray
    omega_difference: FloatArray | None = None
    heading_difference: FloatArray | None = None
    poses: FloatArray | None = None
    commands: FloatArray | None = None
    min_gap: FloatArray | None = None
    body_excursion: FloatArray | None = None
    stalled: NDArray[np.bool_] | None = None
    first_stall: IntArray | None = None
    braked: IntArray | None = None
    escapes: IntArray | None = None

    @property
    def deadlocked(self) -> NDArray[np.bool_] | None:
        """Runs that never converged and were stalled at the end (with ``liveness``)."""
        return None if self.stalled is None else self.stalled & (self.converged_tick < 0)


def body_gaps(positions: ArrayLike, body_radius: float) -> FloatArray:
    """Smallest gap [m] between two bodies of radius ``body_radius`` (...) of positions (..., N, 2); inf for N < 2."""
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[-2]
    if n < 2:
        return np.full(positions.shape[:-2], np.inf)
    first, second = np.triu_indices(n, 1)
    offset = positions[..., first, :] - positions[..., second, :]
    return np.hypot(offset[..., 0], offset[..., 1]).min(axis=-1) - 2.0 * body_radius


def _take_state(state: ControllerState, keep: IntArray) -> ControllerState:
    return ControllerState(**{f.name: getattr(state, f.name)[keep] for f in dataclasses.fields(state)})


def simulate(
    params: ControlParams,
    formation: Formation,
    initial_poses: ArrayLike,
    max_ticks: int,
    convergence_box: float,
    *,
    world: World | None = None,
    update_step: ArrayLike | None = None,
    group_size: int = 1,
    compare_to_first: bool = False,
    stop_when_converged: bool = True,
    record: bool = False,
    on_tick: Callable[[int, int], None] | None = None,
    safety: SafetyParams | None = None,
    liveness_params: liveness.LivenessParams | None = None,
) -> BatchResult:
    """Simulate rounds of one formation in lock-step.

    Args:
        params: control law parameters shared by every agent.
        formation: graph and goal phases.
        initial_poses: (rounds, N, 3) or (N, 3) initial poses [m, rad].
        max_ticks: ticks to simulate after the last phase starts.
        convergence_box: half width of the per-axis convergence box [m].
        world: how the robots move (saturation, bodies, walls) and the arena whose excursions are
            measured; default: point robots without limits or arena (the paper's). Use
            ``World.of_scenario(scenario)`` for what the simulator node does.
        update_step: per-round lambda (rounds,) [m], overriding ``params.update_step``.
        group_size: rounds leave in consecutive blocks of this size, once all have converged.
        compare_to_first: accumulate the differences to the first round of each block.
        stop_when_converged: let converged blocks leave (else every round runs to the end).
        record: keep every pose and command (every round runs to the end).
        on_tick: called with ``(tick, active rounds)`` after each tick (progress reporting).
        safety: the safety stage every agent applies after its control law (None: none), with the
            robots it senses from :func:`iocs_agent.sensing.nearby_robots` on the true poses (what
            the simulator node publishes) and the walls of ``world.arena``.
        liveness_params: watch every round for stalls (:mod:`iocs_sim.liveness`).
    """
    poses = np.array(initial_poses, dtype=float)
    if poses.ndim == 2:
        poses = poses[None]
    rounds, n = poses.shape[:2]
    if poses.shape[2:] != (3,):
        raise ValueError(f'initial_poses must be (rounds, N, 3), got {poses.shape}')
    if n != formation.num_agents:
        raise ValueError(f'initial_poses has {n} agents, the formation {formation.num_agents}')
    if not np.all(np.isfinite(poses)):
        raise ValueError('initial_poses must be finite')
    if group_size < 1 or rounds % group_size:
        raise ValueError(f'group_size {group_size} must divide the number of rounds {rounds}')
    world = World(dt=params.dt) if world is None else world
    if world.dt != params.dt:
        raise ValueError(f'the world ticks every {world.dt} s, the control law every {params.dt} s')
    lam = None
    if update_step is not None:
        lam = np.broadcast_to(np.asarray(update_step, dtype=float), (rounds,)).copy()
        params = dataclasses.replace(params, update_step=lam[:, None])
    retire = stop_when_converged and not record

    index, mask = formation.neighbour_table()
    last_start = formation.phases[-1].start_tick
    total = last_start + max_ticks
    dt = params.dt
    n_phases = len(formation.phases)
    phase_of_tick = [formation.phase_at(t) for t in range(total + 1)]
    desired = [np.asarray(p.desired, dtype=float) for p in formation.phases]

    converged = np.full(rounds, -1, dtype=np.int64)
    phase_ticks = np.full((rounds, n_phases), -1, dtype=np.int64)
    ticks = np.zeros(rounds, dtype=np.int64)
    final_poses = poses.copy()
    converged_poses = np.full(poses.shape, np.nan)
    turning = np.zeros((rounds, n))
    excursion = np.zeros(rounds)
    omega_diff = np.zeros((rounds, n)) if compare_to_first else None
    heading_diff = np.zeros((rounds, n)) if compare_to_first else None
    history = [poses.copy()] if record else None
    commands = [] if record else None
    radius = world.body_radius
    min_gap = body_gaps(poses[..., :2], radius)
    body_excursion = np.zeros(rounds)
    if world.arena is not None:
        body_excursion = outside_distance(poses[..., :2], world.arena, margin=radius).max(axis=-1)
    use_safety = safety is not None and safety.kind is not SafetyKind.NONE
    braked = np.zeros(rounds, dtype=np.int64) if use_safety else None
    escapes = np.zeros(rounds, dtype=np.int64) if use_safety else None
    escape = EscapeState.start((rounds, n)) if use_safety else None
    stalled = np.zeros(rounds, dtype=bool) if liveness_params else None
    first_stall = np.full(rounds, -1, dtype=np.int64) if liveness_params else None
    watch = None
    if liveness_params:
        watch = liveness.start(controlled_point(params, poses), position_errors(controlled_point(params, poses),
                                                                                  desired[0]))

    active = np.arange(rounds)
    leader = np.zeros((rounds, n), dtype=bool)
    leader[:, 0] = True
    state = initial_state(params, poses, leader)
    mask_b = np.broadcast_to(mask, (rounds,) + mask.shape)
    for tick in range(total):
        if tick > 0:
            state = observe(params, state, poses)
        z, eta = relative_measurements(poses, np.take(poses, index, axis=1))
        estimates = np.take(state.position_estimate, index, axis=1)
        psi = np.take(published_psi(params, state), index, axis=1)
        state, v, omega = step(params, state, z, eta, estimates, psi, mask_b, desired[phase_of_tick[tick]])
        if use_safety:
            nearby, near = nearby_robots(poses, safety.sensing_radius)
            v, omega, info = safe_command(safety, params.wheel_limits, poses, v, omega, nearby, near, True,
                                          world.arena, escape, dt)
            braked[active] += info.braked.sum(axis=-1)
            escapes[active] += (info.escape.begun(escape) & (converged[active] < 0)[:, None]).sum(axis=-1)
            escape = info.escape
        v, omega = world.saturate(v, omega)  # what the wheels really turn is what counts below
        running = (converged[active] < 0)[:, None]
        turning[active] += np.where(running, np.abs(omega) * dt, 0.0)
        if compare_to_first:
            blocks = omega.reshape(-1, group_size, n)
            omega_diff[active] += np.where(running, np.abs(blocks - blocks[:, :1]).reshape(-1, n) * dt, 0.0)
            theta = poses[..., 2].reshape(-1, group_size, n)
            heading_diff[active] += np.where(
                running, np.abs(wrap_angle(theta - theta[:, :1])).reshape(-1, n) * dt, 0.0)
        poses = world.move(poses, v, omega)
        if record:
            history.append(poses.copy())
            commands.append(np.stack((v, omega), axis=-1))
        done = tick + 1
        ticks[active] = done
        excursion[active] = np.maximum(excursion[active], world.excursion(poses))
        min_gap[active] = np.minimum(min_gap[active], body_gaps(poses[..., :2], radius))
        if world.arena is not None:
            body_excursion[active] = np.maximum(
                body_excursion[active], outside_distance(poses[..., :2], world.arena, margin=radius).max(axis=-1))
        phase = phase_of_tick[done]
        start = formation.phases[phase].start_tick
        if watch is not None:
            points = controlled_point(params, poses)
            errors = position_errors(points, desired[phase])
            if done == start and phase > 0:
                watch = liveness.start(points, errors, done * dt)
            watch, now = liveness.update(liveness_params, watch, points, errors, done * dt)
            now &= converged[active] < 0
            stalled[active] = now
            first_stall[active] = np.where(now & (first_stall[active] < 0), done, first_stall[active])
        if done > start:
            hit = in_box(controlled_point(params, poses), desired[phase], convergence_box)
            first = hit & (phase_ticks[active, phase] < 0)
            phase_ticks[active[first], phase] = done - start
            if phase == n_phases - 1:
                newly = active[first]
                converged[newly] = done - start
                converged_poses[newly] = poses[first]
        if on_tick is not None:
            on_tick(done, len(active))
        if retire:
            finished = (converged[active] >= 0).reshape(-1, group_size).all(axis=1)
            if finished.all():
                break
            if finished.mean() > 0.1 or (finished.any() and len(active) <= 64 * group_size):
                leave = np.repeat(finished, group_size)
                final_poses[active[leave]] = poses[leave]
                keep = np.flatnonzero(~leave)
                active = active[keep]
                poses = poses[keep]
                state = _take_state(state, keep)
                mask_b = mask_b[keep]
                if watch is not None:
                    watch = watch.take(keep)
                if escape is not None:
                    escape = escape.take(keep)
                if lam is not None:
                    params = dataclasses.replace(params, update_step=lam[active][:, None])
    final_poses[active] = poses
    return BatchResult(
        converged_tick=converged,
        phase_ticks=phase_ticks,
        ticks=ticks,
        final_poses=final_poses,
        converged_poses=converged_poses,
        turning=turning,
        excursion=excursion,
        omega_difference=omega_diff,
        heading_difference=heading_diff,
        poses=np.stack(history) if record else None,
        commands=np.stack(commands) if record else None,
        min_gap=min_gap,
        body_excursion=body_excursion,
        stalled=stalled,
        first_stall=first_stall,
        braked=braked,
        escapes=escapes,
    )
