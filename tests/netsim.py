"""A free-running run of :class:`iocs_agent.runtime.AgentCore` s over a modelled network, without ROS.

Events in simulated time: the simulator steps the robots every ``dt`` (each with the newest command
it has, zero after ``command_timeout``) and sends every pose; an agent observes its own pose,
publishes its state and sends a command at once; every message between two different hosts is lost
with probability ``loss`` and delayed ``delay`` ± ``jitter`` s, and not delivered at all while one of
the two hosts is cut off. Messages on one host take ``LOCAL_DELAY``. This is the agents' message logic
of a real run (the same AgentCore) on an idealised network and zero processing time: deterministic
and fast, for tests of what an agent does with late or missing data; the real thing is measured in
network namespaces (bench/network.py).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from iocs_agent.runtime import AgentCore, InputBounds, InputError, NeighbourPolicy
from iocs_agent.scenario import Scenario
from iocs_bringup.tracker import ConvergenceTracker
from iocs_sim.world import World

LOCAL_DELAY = 0.0003  # s
STALE_AFTER = 0.25  # s, the agent node's default
NS = 1_000_000_000


@dataclass
class Network:
    """Loss, delay and cuts between hosts (host 0 runs the simulator)."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    cuts: Sequence[tuple[int, float, float]] = ()  # (host, from [s], to [s])
    reliable_commands: bool = False  # commands as a reliable DDS topic: in order, a lost one resent
    seed: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def reliable_transit(self, a: int, b: int, t: float, period: float) -> float | None:
        """A reliable message: each loss costs the gap's discovery (the next message, ``period``) and a
        NACK and resend (two more crossings); None only while a cut lasts."""
        extra = 0.0
        while True:
            hop = self.transit(a, b, t + extra)
            if hop is not None:
                return extra + hop
            if a != b and any(h in (a, b) and start <= t + extra < end for h, start, end in self.cuts):
                return None
            extra += period + 2 * max(self.delay, LOCAL_DELAY)

    def transit(self, a: int, b: int, t: float) -> float | None:
        """Delivery delay [s] of a message sent at ``t`` from host ``a`` to ``b``, None when it is lost."""
        if a == b:
            return LOCAL_DELAY
        if any(h in (a, b) and start <= t < end for h, start, end in self.cuts):
            return None
        if self.rng.random() < self.loss:
            return None
        return max(LOCAL_DELAY, self.delay + self.rng.uniform(-self.jitter, self.jitter))


@dataclass
class Outcome:
    converged_tick: int | None
    ticks: int
    max_excursion: float
    stopped_ticks: int  # agent-ticks on which an agent stopped its robot


def free_running(scenario: Scenario, hosts: Sequence[int], network: Network, policy: NeighbourPolicy | None = None,
                 max_ticks: int = 1500, seed: int | None = None,
                 on_tick: Callable[[int, np.ndarray], None] | None = None) -> Outcome:
    """Run ``scenario`` free-running with agent i on host ``hosts[i]`` (the simulator is on host 0)."""
    sc = scenario
    n, dt = sc.num_agents, sc.control.dt
    dt_ns = int(round(dt * NS))
    world = World.of_scenario(sc)
    poses = sc.initial.draw(n, seed=seed, min_separation=2.0 * world.body_radius)
    formation = sc.formation
    arena = sc.arena
    bounds = InputBounds.around(arena.width, arena.height, 10 * max(arena.width, arena.height))
    cores = [AgentCore(i, formation.neighbours(i), sc.control, [(p.start_tick, p.desired[i]) for p in formation.phases],
                       0, lockstep=False, bounds=bounds, policy=policy) for i in range(n)]
    observers = {j: [i for i in range(n) if j in formation.neighbours(i)] for j in range(n)}
    tracker = ConvergenceTracker(formation, sc.control, sc.run.convergence_box, max_ticks, arena)
    commands = np.zeros((n, 2))
    command_time = np.zeros(n)
    last_command = np.zeros(n)
    queue: list[tuple[float, int, Callable[[], None]]] = []
    order = itertools.count()
    stopped = 0

    def send(a: int, b: int, t: float, deliver: Callable[[float], None]) -> None:
        hop = network.transit(a, b, t)
        if hop is not None:
            heapq.heappush(queue, (t + hop, next(order), lambda: deliver(t + hop)))

    def take(deliver: Callable[[], object]) -> None:
        try:
            deliver()
        except InputError:  # refused, as the node drops it (e.g. a robot far outside the arena)
            pass

    def on_command(i: int, v: float, w: float, t: float) -> None:
        commands[i] = (v, w)
        command_time[i] = t

    def on_own_pose(i: int, stamp: int, pose: np.ndarray, t: float) -> None:
        nonlocal stopped
        core = cores[i]
        out = core.on_pose(i, stamp, pose, now_ns=int(t * NS))
        if out is None:
            return
        for k in observers[i]:
            send(hosts[i], hosts[k], t, lambda tt, k=k, o=out: cores[k].on_state(
                i, o.tick, o.position_estimate, o.psi, now_ns=int(tt * NS), stamp_ns=o.stamp_ns))
        command, problem = core.free_running_command(int(t * NS), int(STALE_AFTER * NS))
        v, w = (0.0, 0.0) if problem else (command.linear, command.angular)
        stopped += bool(problem)
        if network.reliable_commands:
            hop = network.reliable_transit(hosts[i], 0, t, dt)
            if hop is not None:
                arrival = max(t + hop, last_command[i])  # in order: a command waits for the lost one before it
                last_command[i] = arrival
                heapq.heappush(queue, (arrival, next(order), lambda v=v, w=w, a=arrival: on_command(i, v, w, a)))
        else:
            send(hosts[i], 0, t, lambda tt, v=v, w=w: on_command(i, v, w, tt))

    def publish(tick: int, t: float) -> None:
        stamp = tick * dt_ns
        for i in range(n):
            tracker.on_pose(i, tick, poses[i])
            for k in [i, *observers[i]]:
                pose = poses[i].copy()
                if k == i:
                    send(0, hosts[k], t, lambda tt, k=k, p=pose: on_own_pose(k, stamp, p, tt))
                else:
                    send(0, hosts[k], t, lambda tt, k=k, i=i, p=pose: cores[k].on_pose(
                        i, stamp, p, now_ns=int(tt * NS)))

    publish(0, 0.0)
    for tick in range(1, max_ticks + 1):
        t = tick * dt
        while queue and queue[0][0] < t:
            take(heapq.heappop(queue)[2])
        timed_out = t - command_time > sc.run.command_timeout
        commands[timed_out] = 0.0
        poses = world.step(poses, commands[:, 0], commands[:, 1])
        if on_tick is not None:
            on_tick(tick, poses)
        publish(tick, t)
        if tracker.converged_tick is not None:
            break
    return Outcome(tracker.converged_tick, tick, tracker.max_excursion, stopped)
