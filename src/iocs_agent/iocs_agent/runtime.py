"""What one agent does with the messages it receives, without ROS.

:class:`AgentCore` owns the agent's control-law state and decides when a tick can be computed. The
node only turns messages into calls of ``on_pose``/``on_state`` and publishes what they return (the
law's steps and own-pose observations of several agents of one process may be taken together:
:func:`step_together`, :func:`observe_together`, :class:`StepBatch`, :class:`ObserveBatch`), so this
logic is tested without a running graph. Ticks are derived from stamps:
``tick = round((stamp - goal_stamp) / dt)``, identical in lock-step (sim time) and free-running (wall
time) runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from iocs_agent.geometry import wrap_angle
from iocs_agent.kinematics import integrate_unicycle
from iocs_agent.law import (
    ControllerState,
    ControlParams,
    initial_state,
    observe,
    published_psi,
    relative_measurements,
    step,
)
from iocs_agent.safety import Arena, EscapeState, SafetyKind, SafetyParams, safe_command

FloatArray = NDArray[np.float64]


def tick_of_stamp(stamp_ns: int, goal_stamp_ns: int, dt: float) -> int:
    """The tick a stamp [ns] belongs to: ``round((stamp - goal stamp) / dt)``; the one tick rule."""
    return int(round((stamp_ns - goal_stamp_ns) / (dt * 1e9)))


class InputError(ValueError):
    """A message the agent cannot use (unknown agent, NaN values, a tick out of order, an absurd value)."""


@dataclass(frozen=True)
class InputBounds:
    """What an agent accepts as input; anything else is refused with an :class:`InputError`.

    Attributes:
        region: ``(x_min, y_min, x_max, y_max)`` [m]: poses outside it are refused (None: any finite pose).
        max_clock_skew: free-running: stamps more than this [s] ahead of the agent's clock are refused.
        max_tick_lead: lock-step: neighbour messages more than this many ticks ahead of the agent's
            own newest tick are refused (the simulator cannot be further ahead).
    """

    region: tuple[float, float, float, float] | None = None
    max_clock_skew: float = 0.5
    max_tick_lead: int = 1

    @classmethod
    def around(cls, width: float, height: float, margin: float, **kw: float) -> InputBounds:
        """Bounds of an arena ``[0, width] x [0, height]`` [m] grown by ``margin`` [m] on every side."""
        return cls(region=(-margin, -margin, width + margin, height + margin), **kw)


HISTORY = 64  # free-running: poses and states kept per neighbour (about 1.3 s at 50 Hz), for consistent pairs


@dataclass(frozen=True)
class NeighbourPolicy:
    """What a free-running agent does with late or missing neighbour data (measurements: docs/network.md).

    Attributes:
        pairing: ``consistent``: a neighbour's state is used with that neighbour's pose of the same stamp
            (the newest stamp of which both arrived), as in a lock-step tick, so that its psi and
            heading (and its estimate and position) belong together however late they are;
            ``latest``: the newest pose and the newest state, whatever their ticks.
        max_age: a neighbour whose last state arrived longer ago than this [s] (and, with ``latest``,
            whose newest pose is older than this by stamp) stops the robot until it talks again; None:
            the caller's ``max_age_ns`` (the node's ``stale_after``). Arrival, not stamp, so that this
            process being late to take its messages (a loaded machine) is not taken for a silent neighbour.
        hold: ``consistent``: a pose and state of one stamp are used up to this old [s] by stamp, while
            newer ones of that neighbour are missing (lost, late); older stops the robot.
        predict_own: compensate the delay of the agent's own loop (pose source -> agent -> robot): the
            own pose of stamp s, received at t, is carried forward by the commands this agent already
            sent, over the simulator ticks in (s, t + (t - s)) (the command path taken as long as the
            pose path), so the law steers the pose the robot will have when the new command lands.
            Nothing changes when the pose arrives within a tick (agents on the pose source's machine).
        max_prediction: the prediction spans at most this much [s].
    """

    pairing: str = 'consistent'
    max_age: float | None = None
    hold: float = 1.0
    predict_own: bool = True
    max_prediction: float = 0.3

    def __post_init__(self) -> None:
        if self.pairing not in ('consistent', 'fresh', 'latest'):
            raise ValueError(f"pairing must be 'consistent', 'fresh' or 'latest', got {self.pairing!r}")
        if self.max_age is not None and not self.max_age > 0:
            raise ValueError(f'max_age must be positive, got {self.max_age!r}')


@dataclass(frozen=True)
class StateOut:
    """The agent's state of one tick, to publish to the neighbours (SI, see iocs_msgs/AgentState)."""

    tick: int
    stamp_ns: int
    position_estimate: FloatArray
    psi: float
    intermediate_point: FloatArray
    held_target: FloatArray


@dataclass(frozen=True)
class CommandOut:
    """The command of one tick [m/s], [rad/s]."""

    tick: int
    stamp_ns: int
    linear: float
    angular: float


@dataclass
class _Tick:
    """Inputs collected for one tick (lock-step)."""

    own_pose: FloatArray | None = None
    own_lost: bool = False
    stamp_ns: int = 0
    poses: dict[int, FloatArray] = field(default_factory=dict)
    lost: set[int] = field(default_factory=set)  # neighbours the camera did not see in this tick's frame
    states: dict[int, tuple[FloatArray, float]] = field(default_factory=dict)
    nearby: FloatArray | None = None  # robots sensed near the own robot, body frame (M, 3)


class AgentCore:
    """One agent's control loop, fed with poses and neighbour states.

    Args:
        agent_id: this agent (0 is the leader).
        neighbours: the agents it observes.
        params: control law parameters.
        desired: per phase ``(start_tick, desired position of this agent (2,) [m])``.
        goal_stamp_ns: stamp of tick 0 [ns].
        lockstep: lock-step run (ticks come one after another) or free-running (wall clock).
        bounds: what inputs are accepted.
        safety: the safety stage after the law (None or kind ``none``: the law's command as it is).
            With a stage, a command also needs the robots sensed near the own robot (``on_nearby``)
            of the same tick (lock-step) or not older than the other inputs (free-running).
        arena: the field whose edges the stage keeps the body inside (None: no walls).
        policy: free-running: what to do with late or missing neighbour data.
    """

    #: IR proximity points older than this [s] are not used (the bridge reads them at its command rate).
    PROXIMITY_MAX_AGE = 0.5

    def __init__(
        self,
        agent_id: int,
        neighbours: list[int],
        params: ControlParams,
        desired: list[tuple[int, FloatArray]],
        goal_stamp_ns: int,
        lockstep: bool = True,
        bounds: InputBounds | None = None,
        safety: SafetyParams | None = None,
        arena: Arena | None = None,
        policy: NeighbourPolicy | None = None,
    ) -> None:
        self.agent_id = agent_id
        self.neighbours = list(neighbours)
        self.params = params
        self.desired = sorted(desired, key=lambda p: p[0])
        self.goal_stamp_ns = goal_stamp_ns
        self.lockstep = lockstep
        self.bounds = bounds or InputBounds()
        self.state: ControllerState | None = None
        self.last_tick = -1  # last own tick taken (observed, or waiting to be: _unobserved)
        self.stepped_tick = -1  # last tick whose command was taken (stepped, or handed out to be stepped, or a stop)
        self._ticks: dict[int, _Tick] = {}
        self._latest_pose: dict[int, tuple[int, FloatArray]] = {}
        self._latest_state: dict[int, tuple[int, FloatArray, float, int]] = {}  # tick, p_hat, psi, received [ns]
        self.safety = safety if safety is not None and safety.kind is not SafetyKind.NONE else None
        self.arena = arena
        self._latest_nearby: tuple[int, FloatArray] | None = None  # stamp [ns], (M, 3)
        self._latest_proximity: tuple[int, FloatArray] | None = None  # arrival [ns], (M, 3)
        self.braked = 0  # ticks in which the safety stage found no safe command and stopped the robot
        self.escapes = 0  # escapes begun by the safety stage's liveness rule
        self._escape = EscapeState.start()
        self.policy = policy or NeighbourPolicy()
        self._history = {j: PairHistory() for j in self.neighbours}  # free-running: poses and states by stamp
        self._sent: list[tuple[int, float, float]] = []  # free-running: (sent [ns], v, omega) of own commands
        self._own_used: FloatArray | None = None  # the own pose the last observe used (predicted or not)
        self._unobserved = False  # an own pose was taken (own_pose_inputs) and is not observed yet

    # -- inputs ------------------------------------------------------------------------------

    def tick_of(self, stamp_ns: int) -> int:
        """The tick a stamp belongs to."""
        return tick_of_stamp(stamp_ns, self.goal_stamp_ns, self.params.dt)

    def desired_at(self, tick: int) -> FloatArray:
        """Own desired position [m] at ``tick``."""
        current = self.desired[0][1]
        for start, point in self.desired:
            if tick >= start:
                current = point
        return np.asarray(current, dtype=float)

    def _check_agent(self, agent: int) -> None:
        if agent != self.agent_id and agent not in self.neighbours:
            raise InputError(f'agent {self.agent_id} got a message of agent {agent}, which it does not observe')

    @staticmethod
    def _check_finite(values: FloatArray, what: str) -> None:
        if not np.isfinite(values).all():  # the method: np.all's Python wrapper costs more than the check
            raise InputError(f'{what} is not finite: {values.tolist()}')

    def _check_range(self, points: FloatArray, what: str) -> None:
        """Sensed things (M, 3) in the body frame may not be farther than the plausible region's diagonal."""
        region = self.bounds.region
        if region is None or not len(points):
            return
        reach = float(np.hypot(region[2] - region[0], region[3] - region[1]))
        farthest = float(np.max(np.hypot(points[:, 0], points[:, 1])))
        if farthest > reach:
            raise InputError(f'{what}: one is {farthest:.3g} m away, farther than the plausible region '
                             f'reaches ({reach:.3g} m)')

    def _check_position(self, xy: FloatArray, what: str) -> None:
        region = self.bounds.region
        if region is not None and not (region[0] <= xy[0] <= region[2] and region[1] <= xy[1] <= region[3]):
            raise InputError(f'{what} ({xy[0]:.3g}, {xy[1]:.3g}) m is outside the plausible region '
                             f'[{region[0]:.3g}, {region[2]:.3g}] x [{region[1]:.3g}, {region[3]:.3g}] m')

    def _check_tick(self, tick: int, stamp_ns: int | None, now_ns: int | None, what: str) -> None:
        """Refuse a message that cannot be of this run's present: far ahead of the clock or the ticks."""
        if self.lockstep:
            lead = tick - max(self.last_tick, 0)
            if lead > self.bounds.max_tick_lead:
                raise InputError(f'{what} is of tick {tick}, {lead} ticks ahead of this agent (tick '
                                 f'{self.last_tick}): refused')
        elif stamp_ns is not None and now_ns is not None:
            ahead = (stamp_ns - now_ns) / 1e9
            if ahead > self.bounds.max_clock_skew:
                raise InputError(f'{what} is stamped {ahead:.3g} s in the future: refused')

    def latest_pose_stamp(self, agent: int) -> int | None:
        """Stamp [ns] of the newest pose received of ``agent``, if any."""
        latest = self._latest_pose.get(agent)
        return None if latest is None else latest[0]

    def on_pose(self, agent: int, stamp_ns: int, pose: FloatArray, now_ns: int | None = None) -> StateOut | None:
        """A pose (x, y, heading) of this agent or a neighbour; returns the state to publish, if any.

        In lock-step the own pose of tick k is observed at once (odometry, psi), and the resulting
        state is returned for publishing; neighbour poses are kept for their tick. ``now_ns`` is the
        agent's clock (free-running), against which stamps from the future are refused.
        """
        tick, pose = self._checked_pose(agent, stamp_ns, pose, now_ns)
        if agent != self.agent_id:
            self._latest_pose[agent] = (stamp_ns, pose)
            if not self.lockstep:
                self._history[agent].add_pose(stamp_ns, pose)
            if tick > self.stepped_tick:
                self._slot(tick).poses[agent] = pose
            return None
        inputs = self._own_pose_inputs(tick, stamp_ns, pose, now_ns)
        return None if inputs is None else observe_together([inputs])[0]

    def own_pose_inputs(self, stamp_ns: int, pose: FloatArray, now_ns: int | None = None) -> ObserveInputs | None:
        """:meth:`on_pose` of the own pose up to the observation, which is left to the caller (alone or with
        other agents', :func:`observe_together`); None for a repeat. Until it is observed the agent takes
        no other own pose and has no command to compute."""
        tick, pose = self._checked_pose(self.agent_id, stamp_ns, pose, now_ns)
        return self._own_pose_inputs(tick, stamp_ns, pose, now_ns)

    def _checked_pose(self, agent: int, stamp_ns: int, pose: FloatArray, now_ns: int | None) -> tuple[int, FloatArray]:
        self._check_agent(agent)
        pose = np.asarray(pose, dtype=float)
        self._check_finite(pose, f'pose of agent {agent}')
        self._check_position(pose, f'pose of agent {agent}')
        tick = self.tick_of(stamp_ns)
        self._check_tick(tick, stamp_ns, now_ns, f'pose of agent {agent}')
        return tick, pose

    def _own_pose_inputs(self, tick: int, stamp_ns: int, pose: FloatArray, now_ns: int | None) -> ObserveInputs | None:
        if tick <= self.last_tick:
            return None  # a repeat (e.g. a late-joining transient-local copy)
        if self._unobserved:
            raise RuntimeError(f'agent {self.agent_id}: own pose of tick {tick} taken before tick {self.last_tick} '
                               'was observed')
        if self.lockstep and tick != self.last_tick + 1:
            raise InputError(f'own pose of tick {tick} after tick {self.last_tick}: lock-step ticks come one by one')
        self._latest_pose[self.agent_id] = (stamp_ns, pose)
        slot = self._slot(tick)
        slot.own_pose, slot.stamp_ns = pose, stamp_ns
        self.last_tick = tick  # taken: the observation belongs to whoever computes it now
        self._unobserved = True
        return ObserveInputs(self, tick, stamp_ns, pose, now_ns)

    def _observation(self, inputs: ObserveInputs) -> tuple[FloatArray, bool]:
        """The pose the law observes, and whether it was predicted (free-running, ``predict_own``)."""
        if self.lockstep or not self.policy.predict_own or inputs.now_ns is None or self.state is None:
            return inputs.pose, False
        return self.predict_own_pose(inputs.stamp_ns, inputs.pose, inputs.now_ns), True

    def _observed(self, inputs: ObserveInputs, state: ControllerState, used: FloatArray, predicted: bool) -> StateOut:
        """Keep the state after observing ``used`` (the pose of ``inputs``, or its prediction); the state to publish."""
        self.state = state
        self._own_used = used
        self._unobserved = False
        out = self._state_out(inputs.tick, inputs.stamp_ns)
        if not predicted or not self.params.iocs:
            return out
        # Neighbours pair this state with the pose of its stamp: psi as of that pose.
        return dataclasses.replace(out, psi=float(wrap_angle(out.psi - (used[2] - inputs.pose[2]))))

    def predict_own_pose(self, stamp_ns: int, pose: FloatArray, now_ns: int) -> FloatArray:
        """The own pose when a command sent at ``now_ns`` reaches the robot (see ``NeighbourPolicy.predict_own``)."""
        dt_ns = int(round(self.params.dt * 1e9))
        latency = min(max(now_ns - stamp_ns, 0), int(self.policy.max_prediction * 1e9) // 2)
        arrival = now_ns + latency
        out = np.asarray(pose, dtype=float)
        step_ns = stamp_ns + dt_ns
        while step_ns < arrival:
            v, omega = self._command_at(step_ns - latency)
            out = integrate_unicycle(out, v, omega, self.params.dt)
            step_ns += dt_ns
        return out

    def _command_at(self, t_ns: int) -> tuple[float, float]:
        """The newest own command sent at or before ``t_ns`` (zero before the first)."""
        for sent, v, omega in reversed(self._sent):
            if sent <= t_ns:
                return v, omega
        return 0.0, 0.0

    def _record_command(self, now_ns: int, v: float, omega: float) -> None:
        self._sent.append((now_ns, v, omega))
        horizon = now_ns - 2 * int(self.policy.max_prediction * 1e9)
        while len(self._sent) > 1 and self._sent[1][0] < horizon:
            self._sent.pop(0)

    def on_lost(self, agent: int, stamp_ns: int) -> StateOut | None:
        """Lock-step through a camera: the frame of this stamp does not show ``agent``.

        The tick can still be completed: a robot that is not seen, or that does not see a neighbour,
        commands a stop for this tick (it never drives blind). For the own robot the state of the
        last observed tick is returned to publish again with this tick (None before the first pose).
        """
        self._check_agent(agent)
        tick = self.tick_of(stamp_ns)
        self._check_tick(tick, stamp_ns, None, f'lost report of agent {agent}')
        if agent != self.agent_id:
            if tick > self.stepped_tick:
                self._slot(tick).lost.add(agent)
            return None
        if tick <= self.last_tick:
            return None
        if tick != self.last_tick + 1:
            raise InputError(f'own lost report of tick {tick} after tick {self.last_tick}: ticks come one by one')
        slot = self._slot(tick)
        slot.own_lost, slot.stamp_ns = True, stamp_ns
        self.last_tick = tick
        return None if self.state is None else self._state_out(tick, stamp_ns)

    def on_nearby(self, stamp_ns: int, sensed: FloatArray, now_ns: int | None = None) -> None:
        """The robots that the pose source senses near the own robot at ``stamp_ns``: (M, 3) of
        ``(x [m], y [m], relative heading [rad])`` in the own body frame (see :mod:`iocs_agent.sensing`)."""
        sensed = np.asarray(sensed, dtype=float).reshape(-1, 3)
        self._check_finite(sensed, 'nearby robots')
        self._check_range(sensed, 'nearby robots')
        tick = self.tick_of(stamp_ns)
        self._check_tick(tick, stamp_ns, now_ns, 'nearby robots')
        if self._latest_nearby is None or stamp_ns >= self._latest_nearby[0]:
            self._latest_nearby = (stamp_ns, sensed)
        if self.lockstep and tick > self.stepped_tick:
            self._slot(tick).nearby = sensed

    def on_proximity(self, points: FloatArray, now_ns: int) -> None:
        """Obstacle points of the robot's own IR sensors (M, 3) in its body frame, read at ``now_ns``."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        self._check_finite(points, 'proximity points')
        self._check_range(points, 'proximity points')
        self._latest_proximity = (now_ns, points)

    def on_state(self, agent: int, tick: int, position_estimate: FloatArray, psi: float,
                 now_ns: int | None = None, stamp_ns: int | None = None) -> None:
        """A neighbour's published state of ``tick``; ``now_ns`` is when it arrived (free-running),
        ``stamp_ns`` its stamp."""
        self._check_agent(agent)
        if agent == self.agent_id:
            raise InputError(f'agent {self.agent_id} got a state published as its own')
        position_estimate = np.asarray(position_estimate, dtype=float)
        if not (np.isfinite(position_estimate).all() and math.isfinite(psi)):
            raise InputError(f'state of agent {agent} is not finite: {[*position_estimate.tolist(), float(psi)]}')
        self._check_position(position_estimate, f'position estimate of agent {agent}')
        self._check_tick(tick, stamp_ns, now_ns, f'state of agent {agent}')
        self._latest_state[agent] = (tick, position_estimate, float(psi), -1 if now_ns is None else now_ns)
        if not self.lockstep:
            stamp = self.goal_stamp_ns + int(round(tick * self.params.dt * 1e9)) if stamp_ns is None else stamp_ns
            self._history[agent].add_state(stamp, (position_estimate, float(psi)))
        if tick > self.stepped_tick:
            self._slot(tick).states[agent] = (position_estimate, float(psi))

    def _slot(self, tick: int) -> _Tick:
        return self._ticks.setdefault(tick, _Tick())

    def _state_out(self, tick: int, stamp_ns: int) -> StateOut:
        s = self.state
        assert s is not None
        return StateOut(
            tick=tick,
            stamp_ns=stamp_ns,
            position_estimate=s.position_estimate.copy(),
            psi=float(published_psi(self.params, s)),
            intermediate_point=s.intermediate_point.copy(),
            held_target=s.held_target.copy(),
        )

    # -- lock-step ---------------------------------------------------------------------------

    def lockstep_command(self) -> CommandOut | None:
        """The command of the last observed tick once every input of that tick is in, else None."""
        ready = self.lockstep_inputs()
        return ready if not isinstance(ready, StepInputs) else step_together([ready])[0]

    def lockstep_inputs(self) -> StepInputs | CommandOut | None:
        """What the last observed tick's command needs, once every input of that tick is in (None before).

        A stop (a robot lost or not seeing a neighbour) is returned as the command itself; otherwise the
        law's step is still to be taken, alone or with other agents' (:func:`step_together`).
        """
        tick = self.last_tick
        if tick < 0 or tick <= self.stepped_tick or self._unobserved:
            return None
        slot = self._ticks.get(tick)
        if slot is None or (slot.own_pose is None and not slot.own_lost):
            return None
        if any(j not in slot.poses and j not in slot.lost for j in self.neighbours):
            return None
        if slot.own_lost or slot.lost:
            self._forget_escape()
            self.stepped_tick = tick
            for old in [k for k in self._ticks if k <= tick]:
                del self._ticks[old]
            return CommandOut(tick=tick, stamp_ns=slot.stamp_ns, linear=0.0, angular=0.0)
        if any(j not in slot.states for j in self.neighbours):
            return None
        if self.safety is not None and slot.nearby is None:
            return None
        poses = np.array([slot.poses[j] for j in self.neighbours]).reshape(-1, 3)
        estimates = np.array([slot.states[j][0] for j in self.neighbours]).reshape(-1, 2)
        psi = np.array([slot.states[j][1] for j in self.neighbours])
        for old in [k for k in self._ticks if k <= tick]:
            del self._ticks[old]
        self.stepped_tick = tick  # taken: the step belongs to whoever computes it now
        return StepInputs(self, tick, slot.stamp_ns, slot.own_pose, poses, estimates, psi, slot.nearby, None)

    def _finish(self, inputs: StepInputs, state: ControllerState, v: float, omega: float,
                sent_ns: int | None = None) -> CommandOut:
        """Keep the law's new state; the command after the safety stage (free-running: recorded as sent
        at ``sent_ns``, else at the inputs' time). ``stepped_tick`` was set when the inputs were taken."""
        self.state = state
        if self.safety is not None:
            v, omega = self._safe(inputs.own, v, omega, inputs.nearby, inputs.now_ns)
        if not self.lockstep and inputs.now_ns is not None:
            self._record_command(inputs.now_ns if sent_ns is None else sent_ns, v, omega)
        return CommandOut(tick=inputs.tick, stamp_ns=inputs.stamp_ns, linear=float(v), angular=float(omega))

    def _safe(self, own: FloatArray, v: float, omega: float, nearby: FloatArray | None,
              now_ns: int | None) -> tuple[float, float]:
        """The safety stage on the sensed robots (shared conditions) and fresh IR points (our own)."""
        assert self.safety is not None
        robots = np.zeros((0, 3)) if nearby is None else nearby
        points = np.zeros((0, 3))
        if self._latest_proximity is not None and now_ns is not None:
            read, sensed = self._latest_proximity
            if now_ns - read <= self.PROXIMITY_MAX_AGE * 1e9:
                points = sensed
        obstacles = np.concatenate((robots, points))
        shared = np.arange(len(obstacles)) < len(robots)
        v_safe, omega_safe, info = safe_command(self.safety, self.params.wheel_limits, own, v, omega, obstacles,
                                                np.ones(len(obstacles), dtype=bool), shared, self.arena,
                                                self._escape, self.params.dt)
        self.braked += int(info.braked)
        assert info.escape is not None
        self.escapes += int(info.escape.begun(self._escape))
        self._escape = info.escape
        return float(v_safe), float(omega_safe)

    def _forget_escape(self) -> None:
        """A step without the stage (the robot stopped on lost or stale inputs)."""
        self._escape = self._escape.forgotten()

    # -- free-running ------------------------------------------------------------------------

    def free_running_command(self, now_ns: int, max_age_ns: int) -> tuple[CommandOut | None, str]:
        """The command for the newest own pose, on the newest neighbour inputs (free-running).

        Call it after ``on_pose`` returned a state for the own pose. Returns ``(command, problem)``:
        ``problem`` is empty when a command was computed, otherwise it says which input is missing
        or older than ``max_age_ns``, and the caller must stop the robot.
        """
        ready, problem = self.free_running_inputs(now_ns, max_age_ns)
        return (None, problem) if ready is None else (step_together([ready])[0], '')

    def free_running_inputs(self, now_ns: int, max_age_ns: int) -> tuple[StepInputs | None, str]:
        """:meth:`free_running_command` up to the law's step, which is left to the caller (alone or with
        other agents', :func:`step_together`); a stop is recorded here."""
        own = self._latest_pose.get(self.agent_id)
        if own is None or self.last_tick <= self.stepped_tick or self._unobserved:
            return None, 'no new own pose'
        ready, problem = self._free_running_inputs(now_ns, max_age_ns, own[0])
        if ready is None:
            self._forget_escape()
            self._record_command(now_ns, 0.0, 0.0)
        self.stepped_tick = self.last_tick
        return ready, problem

    def _free_running_inputs(self, now_ns: int, max_age_ns: int, stamp_ns: int) -> tuple[StepInputs | None, str]:
        assert self._own_used is not None
        pose = self._own_used
        if self.policy.max_age is not None:
            max_age_ns = int(self.policy.max_age * 1e9)
        self._ticks.clear()
        nearby = None
        if self.safety is not None:  # the stage never runs blind: stale sensing stops the robot
            if self._latest_nearby is None or now_ns - self._latest_nearby[0] > max_age_ns:
                return None, 'missing or stale: nearby robots (safety sensing)'
            nearby = self._latest_nearby[1]
        if self.policy.pairing in ('consistent', 'fresh'):
            return self._consistent_inputs(now_ns, max_age_ns, stamp_ns, pose, nearby)
        missing = []
        for j in self.neighbours:
            p = self._latest_pose.get(j)
            s = self._latest_state.get(j)
            if p is None or now_ns - p[0] > max_age_ns:
                missing.append(f'pose of agent {j}')
            if s is None or now_ns - s[3] > max_age_ns:
                missing.append(f'state of agent {j}')
        if missing:
            return None, 'missing or stale: ' + ', '.join(missing)
        poses = np.array([self._latest_pose[j][1] for j in self.neighbours]).reshape(-1, 3)
        estimates = np.array([self._latest_state[j][1] for j in self.neighbours]).reshape(-1, 2)
        psi = np.array([self._latest_state[j][2] for j in self.neighbours])
        return StepInputs(self, self.last_tick, stamp_ns, pose, poses, estimates, psi, nearby, now_ns), ''

    def consistent_pair(self, agent: int) -> tuple[int, FloatArray, FloatArray, float] | None:
        """The newest ``(stamp [ns], pose, position estimate, psi)`` of a neighbour whose pose and state of
        that stamp both arrived (free-running), or None."""
        history = self._history[agent]
        stamp = history.paired
        if stamp is None:
            return None
        estimate, psi = history.states[stamp]
        return stamp, history.poses[stamp], estimate, psi

    def _consistent_inputs(self, now_ns: int, max_age_ns: int, stamp_ns: int, pose: FloatArray,
                           nearby: FloatArray | None) -> tuple[StepInputs | None, str]:
        pairs, missing = [], []
        for j in self.neighbours:
            pair = self.consistent_pair(j)
            if pair is None:
                lacking = [f'{what} of agent {j}' for what, history in (('pose', self._history[j].poses),
                                                                           ('state', self._history[j].states))
                           if not history]
                missing.append(' and '.join(lacking) or f'pose and state of agent {j} of one tick')
            elif now_ns - self._latest_state[j][3] > max_age_ns:
                missing.append(f'state of agent {j} (none for {(now_ns - self._latest_state[j][3]) / 1e9:.2f} s)')
            elif now_ns - pair[0] > self.policy.hold * 1e9:
                missing.append(f'state of agent {j} (the newest with its pose is {(now_ns - pair[0]) / 1e9:.2f} s old)')
            elif self.policy.pairing == 'fresh':
                latest_stamp, latest = self._latest_pose[j]
                if latest_stamp > pair[0]:
                    pair = (latest_stamp, latest, pair[2], float(wrap_angle(pair[3] + latest[2] - pair[1][2])))
            pairs.append(pair)
        if missing:
            return None, 'missing or stale: ' + ', '.join(missing)
        poses = np.array([p[1] for p in pairs]).reshape(-1, 3)
        estimates = np.array([p[2] for p in pairs]).reshape(-1, 2)
        psi = np.array([p[3] for p in pairs])
        return StepInputs(self, self.last_tick, stamp_ns, pose, poses, estimates, psi, nearby, now_ns), ''


@dataclass(frozen=True)
class ObserveInputs:
    """One agent's own pose of one tick, to observe (world frame, SI), for :func:`observe_together`."""

    core: AgentCore
    tick: int
    stamp_ns: int
    pose: FloatArray  # (3,) as measured
    now_ns: int | None  # when it arrived (free-running), for the own-pose prediction


@dataclass(frozen=True)
class StepInputs:
    """One agent's inputs of the law's step of one tick (world frame, SI), for :func:`step_together`."""

    core: AgentCore
    tick: int
    stamp_ns: int
    own: FloatArray  # (3,)
    poses: FloatArray  # neighbours (K, 3)
    estimates: FloatArray  # neighbours' p_hat (K, 2)
    psi: FloatArray  # neighbours' psi (K,)
    nearby: FloatArray | None
    now_ns: int | None


_STATE_FIELDS = [f.name for f in dataclasses.fields(ControllerState)]


def _stacked(cores: list[AgentCore]) -> ControllerState:
    """The control-law states of several agents stacked along a leading axis (for one call of the law)."""
    return ControllerState(**{name: np.array([getattr(c.state, name) for c in cores]) for name in _STATE_FIELDS})


def _rows(state: ControllerState, n: int) -> list[ControllerState]:
    """The ``n`` agents' states of a stacked one, each its own copy."""
    columns = [getattr(state, name) for name in _STATE_FIELDS]
    return [ControllerState(*(c[b].copy() for c in columns)) for b in range(n)]


def step_together(steps: list[StepInputs], sent_ns: int | None = None) -> list[CommandOut]:
    """The law's steps of several agents of one tick, in one call of :func:`iocs_agent.law.step` per
    group of agents with the same number of neighbours and the same control parameters.

    The law broadcasts over leading axes (as in the batch simulator): a group's states are stacked and
    the new ones handed back. Every row is the computation of a call for that agent alone, reductions
    over its neighbours included (no padding: numpy sums 8 or more values pairwise, so padded rows
    would round differently). numpy's cost per call, not per element, is what a tick of a small agent
    costs: 32 agents in one call cost about what one does.

    Args:
        steps: what :meth:`AgentCore.lockstep_inputs` or :meth:`AgentCore.free_running_inputs` gave.
        sent_ns: free-running: when the commands go out [ns] (kept for the own-pose prediction);
            None: each step's ``now_ns``.
    """
    groups: dict[tuple[int, ControlParams], list[int]] = {}
    for index, inputs in enumerate(steps):
        groups.setdefault((len(inputs.psi), inputs.core.params), []).append(index)
    out: list[CommandOut | None] = [None] * len(steps)
    for (degree, params), indices in groups.items():
        group = [steps[i] for i in indices]
        if len(group) == 1:  # the shapes of one agent: nothing stacked
            g = group[0]
            assert g.core.state is not None
            z, eta = relative_measurements(g.own, g.poses)
            new, v, omega = step(params, g.core.state, z, eta, g.estimates, g.psi, np.ones(degree, dtype=bool),
                                 g.core.desired_at(g.tick))
            out[indices[0]] = g.core._finish(g, new, float(v), float(omega), sent_ns)
            continue
        state = _stacked([g.core for g in group])
        z, eta = relative_measurements(np.array([g.own for g in group]),
                                       np.array([g.poses for g in group]).reshape(len(group), degree, 3))
        estimates = np.array([g.estimates for g in group]).reshape(len(group), degree, 2)
        psi = np.array([g.psi for g in group]).reshape(len(group), degree)
        desired = np.array([g.core.desired_at(g.tick) for g in group])
        new, v, omega = step(params, state, z, eta, estimates, psi, np.ones(psi.shape, dtype=bool), desired)
        v_list, omega_list = v.tolist(), omega.tolist()
        for b, (i, g, row) in enumerate(zip(indices, group, _rows(new, len(group)), strict=True)):
            out[i] = g.core._finish(g, row, v_list[b], omega_list[b], sent_ns)
    return [c for c in out if c is not None]


def observe_together(items: list[ObserveInputs]) -> list[StateOut]:
    """The observations of the own poses of several agents (odometry, psi; :func:`iocs_agent.law.observe`,
    or :func:`iocs_agent.law.initial_state` at an agent's first pose), in one call per group of agents
    with the same control parameters; returns each one's state to publish, in order.

    Row for row the computation of a call for that agent alone (the law has no reduction here).

    Args:
        items: what :meth:`AgentCore.own_pose_inputs` gave. Free-running, the own pose is predicted from its
            arrival (``now_ns``), as when it is observed at once: a wait for the other agents' poses is
            processing, not the command's path (taken as long as the pose's, ``NeighbourPolicy.predict_own``).
    """
    groups: dict[tuple[ControlParams, bool], list[int]] = {}
    used: list[tuple[FloatArray, bool]] = []
    for index, inputs in enumerate(items):
        used.append(inputs.core._observation(inputs))
        groups.setdefault((inputs.core.params, inputs.core.state is None), []).append(index)
    out: list[StateOut | None] = [None] * len(items)
    for (params, first), indices in groups.items():
        cores = [items[i].core for i in indices]
        if len(indices) == 1:  # the shapes of one agent: nothing stacked
            core, pose = cores[0], used[indices[0]][0]
            assert first or core.state is not None
            state = initial_state(params, pose, core.agent_id == 0) if first else observe(params, core.state, pose)
            out[indices[0]] = core._observed(items[indices[0]], state, *used[indices[0]])
            continue
        poses = np.array([used[i][0] for i in indices])
        if first:
            states = initial_state(params, poses, np.array([c.agent_id == 0 for c in cores]))
        else:
            states = observe(params, _stacked(cores), poses)
        for i, core, row in zip(indices, cores, _rows(states, len(cores)), strict=True):
            out[i] = core._observed(items[i], row, *used[i])
    return cast(list[StateOut], out)


class TickBatch:
    """What the agents of one process compute together once every member has offered its item of the tick:
    members are keys (the agent nodes), items have a ``tick``; a subclass computes them (:meth:`_compute`).
    A member without an item of a tick (a stop, a lost pose) is skipped for that tick (:meth:`skip`).
    "Commanded" below: offered or skipped."""

    def __init__(self) -> None:
        self.members: list[Any] = []
        self._offered: dict[Any, Any] = {}
        self._done: dict[Any, int] = {}  # member -> the last tick it commanded (or stopped) in
        self._newest = -1  # the newest tick offered
        # (tick, the last tick before it anyone commanded in, members already found not waited for): the
        # check of one offer goes on from where the last one stopped (32 offers a tick, not 32 x 32 checks)
        self._scan: tuple[int, int, int] | None = None

    def join(self, member: Any) -> None:
        self.members.append(member)
        self._scan = None

    def leave(self, member: Any) -> list[tuple[Any, Any]]:
        """A member that commands no more (stopped for good); returns what its leaving completes."""
        if member in self.members:
            self.members.remove(member)
        self._offered.pop(member, None)
        self._done.pop(member, None)
        self._newest = max((item.tick for item in self._offered.values()), default=-1)
        self._scan = None
        return self._complete()

    def has_offered(self, member: Any) -> bool:
        return member in self._offered

    @property
    def waiting(self) -> bool:
        """Some members offered and wait for the others."""
        return bool(self._offered)

    def offer(self, member: Any, item: Any) -> list[tuple[Any, Any]]:
        """A member's item of its tick; returns every member's result once all offered.

        A member offering a newer tick while the others still wait first gets the waiting ones computed
        (a member is never held back by more than one tick of the others)."""
        out: list[tuple[Any, Any]] = []
        if member in self._offered:
            out = self.flush()
        self._offered[member] = item
        self._newest = max(self._newest, item.tick)
        return out + self._complete()

    def skip(self, member: Any, tick: int) -> list[tuple[Any, Any]]:
        """``member`` has no item of ``tick`` (e.g. it stopped the robot); returns what that completes."""
        out = self.flush() if member in self._offered else []
        self._done[member] = max(self._done.get(member, -1), tick)
        self._scan = None
        return out + self._complete()

    def _complete(self) -> list[tuple[Any, Any]]:
        """Every member offered; or it commanded in this tick already (its item was computed without it), or
        missed the last tick in which any member commanded (free-running: a robot without poses does not
        hold the others back more than one tick; lock-step: no member misses a tick).

        The last tick in which any member commanded, not the tick before: a process late for every pose
        of a tick (a loaded machine) skips that tick for all its members, and its next tick must still be
        one step of all of them. (Waiting only for the members of the tick before took the steps one by
        one from then on, at several times the CPU: the process fell further behind.)"""
        if not self._offered:
            return []
        tick = self._newest
        if self._scan is not None and self._scan[0] == tick:
            _, last, start = self._scan
        else:
            last, start = max((d for d in self._done.values() if d < tick), default=-1), 0
        for index in range(start, len(self.members)):
            m = self.members[index]
            if m not in self._offered and last <= self._done.get(m, -1) < tick:
                self._scan = (tick, last, index)
                return []
        return self.flush()

    def flush(self) -> list[tuple[Any, Any]]:
        """Compute what was offered now, whether or not every member has."""
        offered, self._offered = self._offered, {}
        self._newest, self._scan = -1, None
        for m, item in offered.items():
            self._done[m] = item.tick
        return self._compute(offered)

    def _compute(self, offered: dict[Any, Any]) -> list[tuple[Any, Any]]:
        """``(member, result)`` of every offered item, in the order offered."""
        raise NotImplementedError


class StepBatch(TickBatch):
    """The law steps of the agents of one process, taken together (:func:`step_together`); items are what
    :meth:`AgentCore.lockstep_inputs` or :meth:`AgentCore.free_running_inputs` returned (a stop without the
    law is handed back as it is)."""

    def __init__(self, clock: Callable[[], int] | None = None) -> None:
        super().__init__()
        self.clock = clock  # [ns]: when a flush sends its commands (free-running prediction), None: the inputs' time

    def _compute(self, offered: dict[Any, Any]) -> list[tuple[Any, Any]]:
        pending = [(m, i) for m, i in offered.items() if isinstance(i, StepInputs)]
        sent = None if self.clock is None else self.clock()
        commands = dict(zip([m for m, _ in pending], step_together([i for _, i in pending], sent), strict=True))
        return [(m, commands[m] if isinstance(i, StepInputs) else i) for m, i in offered.items()]


class ObserveBatch(TickBatch):
    """The observations of the own poses of the agents of one process, taken together
    (:func:`observe_together`); items are what :meth:`AgentCore.own_pose_inputs` returned, results the
    states to publish."""

    def _compute(self, offered: dict[Any, Any]) -> list[tuple[Any, Any]]:
        return list(zip(offered, observe_together(list(offered.values())), strict=True))


class PairHistory:
    """A free-running neighbour's poses and states by stamp [ns], the newest :data:`HISTORY` of each, and
    the newest stamp of which both arrived (``paired``, kept as they come: no search per tick)."""

    def __init__(self) -> None:
        self.poses: dict[int, FloatArray] = {}
        self.states: dict[int, tuple[FloatArray, float]] = {}
        self.paired: int | None = None

    def add_pose(self, stamp_ns: int, pose: FloatArray) -> None:
        self._add(self.poses, self.states, stamp_ns, pose)

    def add_state(self, stamp_ns: int, state: tuple[FloatArray, float]) -> None:
        self._add(self.states, self.poses, stamp_ns, state)

    def _add(self, mine: dict[int, Any], other: dict[int, Any], stamp_ns: int, value: Any) -> None:
        # Kept in stamp order (messages of one topic come in order; a rare late one re-sorts), so that the
        # oldest is the first, not the minimum of 64 at every message.
        late = bool(mine) and stamp_ns < next(reversed(mine))
        mine[stamp_ns] = value
        if late:
            ordered = sorted(mine.items())
            mine.clear()
            mine.update(ordered)
        if stamp_ns in other and (self.paired is None or stamp_ns > self.paired):
            self.paired = stamp_ns
        if len(mine) > HISTORY:
            oldest = next(iter(mine))
            del mine[oldest]
            if oldest == self.paired:
                self.paired = max(mine.keys() & other.keys(), default=None)
