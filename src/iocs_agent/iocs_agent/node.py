"""The agent node: one agent's HSCL + IOCS + NCS on its own and its neighbours' topics.

Thin: messages go to :class:`iocs_agent.runtime.AgentCore` and what it returns is published. The
class does not own the rclpy context, so several agents can share one process and executor.

Parameters:
    agent_id (int): this agent; 0 is the leader. Required.
    scenario_file (str): the scenario YAML (gains, graph, control variant, run mode). Required.
    stale_after (float, s, default 0.25): free-running: inputs older than this stop the robot.
    neighbour_pairing (str, default consistent): free-running: ``consistent`` uses a neighbour's state
        with its pose of the same stamp; ``latest`` the newest of each (see runtime.NeighbourPolicy).
    predict_own (bool, default true): free-running: carry the own pose forward over the loop's delay.
    pose_publishers (str, default ''): comma-separated full names of the nodes allowed to publish the
        pose topics (the run's pose source, e.g. ``/iocs_sim``); '' accepts any (your own camera).
    check_publishers (bool, default true): once a second, compare the publishers of every input
        topic with the expected ones (neighbour j's state: ``/agent_<j>/iocs_agent``; the goal: the
        referee; poses: ``pose_publishers``); a stranger stops the robot for good and is logged.

Subscribes to ``/agent_<i>/pose`` of itself and of every agent it observes, their ``state``, and
``/formation_goal``; with the scenario's safety stage on (``control.safety: barrier``) also to its
own ``/agent_<i>/nearby`` (robots within the sensing radius, from the pose source: the body frame
``agent_<i>/base_link``) and ``/agent_<i>/proximity`` (the bridge's IR points), never to another
agent's sensing. Publishes ``state`` and ``cmd_vel`` in its namespace ``/agent_<i>``. Agents packed
in one process (:mod:`iocs_agent.pack`) share a subscription of a topic that several of them observe,
held by one of those, and take a packed neighbour's states in the process, not over DDS
(:class:`PackedAgents`).
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from iocs_agent import names, qos
from iocs_agent.conversions import (
    command_to_bytes,
    is_lost,
    msg_to_formation,
    msg_to_points,
    msg_to_pose,
    points_fields,
    pose_fields,
    stamp_to_ns,
    state_fields,
    state_to_bytes,
)
from iocs_agent.graph import PublisherWatch
from iocs_agent.runtime import (
    AgentCore,
    CommandOut,
    InputBounds,
    InputError,
    NeighbourPolicy,
    ObserveBatch,
    ObserveInputs,
    StateOut,
    StepBatch,
    StepInputs,
)
from iocs_agent.safety import SafetyKind
from iocs_agent.scenario import Scenario, ScenarioError, load_scenario
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, clock_ns, run_node
from iocs_msgs.msg import AgentState, FormationGoal

_MAX_EARLY_MESSAGES = 10_000
# Free-running: neighbour messages queued per topic (0.1 s at 50 Hz; a late process lags by at most that).
NEIGHBOUR_DEPTH = 5
# Poses farther outside the arena than this many arena sizes are refused as absurd: the paper's faithful
# eq. 21 sends point robots without wheel limits up to 267 m out (paper_dynamic, 100 starts in the batch
# simulator; 10 arena sizes stopped `iocs run paper_dynamic` at tick 71), a broken or hostile source 1e6 m.
PLAUSIBLE_MARGIN = 1000.0


def desired_differs(a: list[tuple[int, Any]], b: list[tuple[int, Any]]) -> bool:
    """Whether two per-phase desired positions of one agent differ."""
    return len(a) != len(b) or any(s != t or not np.allclose(p, q) for (s, p), (t, q) in zip(a, b, strict=True))


class PackedAgents:
    """What the agent nodes of one process share: common topics, the publisher check, the law's steps
    and the observations of their own poses.

    - A topic that several of them observe with the same QoS (a neighbour's pose or state, or the own
      pose of one that another observes: lock-step, or free-running when the pack knows its ``members``;
      not a member's state topic when it knows them, see the last point) is subscribed once, by the first
      of them, and every message is handed to each (the owner of a
      pose last): every node still subscribes only to its own and its neighbours' topics, all of them
      through one queue of that QoS's depth, and the process takes one copy, not one per agent.
    - The publishers of every input topic are checked in one round a second, one graph query per topic
      (a check per agent cost 32 agents a fifth of their process's main thread).
    - The law's steps of the members are taken together once all have their inputs of the tick
      (:func:`iocs_agent.runtime.step_together`, :class:`iocs_agent.runtime.StepBatch`; the simulator
      or camera sends every pose of a tick at once): 32 agents cost about what one does. The others
      wait for a member at most :attr:`PARTIAL_AFTER` (lock-step: its inputs come late from another
      process) or half a tick (free-running: its pose is late), and not at all for one whose pose was
      lost or that missed the last tick the others commanded in; a member late after that is stepped
      alone. A tick that the whole process missed (late for every pose of it) does not split the next.
    - The members' own poses of a tick are observed together too
      (:func:`iocs_agent.runtime.observe_together`, :class:`iocs_agent.runtime.ObserveBatch`, the same
      rule and wait); then every member's state is handed at once to the members that observe it
      (:meth:`hand_over_state`), the steps are offered (lock-step: once a member has every input of the
      tick), and the states are published. An observation was a third of a member's Python; with the
      change below, free-running N = 64 in two packs of 32 went from 0.61-0.65 to 0.37-0.45 core per
      pack, and from 65-74 % to 93-99.9 % of agent-ticks; lock-step N = 64 from 22-24 to 26-28 ticks/s
      (bench/scale.py, alternated; README.md). A lost own pose is not waited for.
    - Free-running, a packed neighbour's pose topic is subscribed with its owner's QoS (``members``: one
      subscription where there were two of different depths).
    - A member's state topic is not subscribed by a pack that knows its ``members``: the members observing
      it get every state in the process (:meth:`hand_over_state`), before it is published.

    A node made without one gets its own (a pack of one: the same code).
    """

    #: s a lock-step member that has its inputs waits for the others at most, before the steps are taken.
    PARTIAL_AFTER = 0.2

    def __init__(self, members: Iterable[int] = ()) -> None:
        self.members = frozenset(members)  # the agent ids of the pack, if known before its nodes are made
        # Not subscribed over DDS: every state a member publishes is handed over first (hand_over_state).
        self._member_states = frozenset(names.state_topic(m) for m in self.members)
        self._handlers: dict[tuple[str, tuple[Any, ...]], list[Callable[[bytes], None]]] = {}
        self._by_topic: dict[str, list[tuple[str, tuple[Any, ...]]]] = {}
        self._owned: set[tuple[str, tuple[Any, ...]]] = set()  # pose topics with their owner's handler (last)
        self._subscribed: set[tuple[str, tuple[Any, ...]]] = set()  # the topics subscribed over DDS
        # The states handed over in-process whose DDS copies have not come back yet: as many as the topic's
        # queue holds (a late process takes a copy after the next ones were handed over), and a few more.
        self._handed: dict[tuple[str, tuple[Any, ...]], deque[bytes]] = {}
        self._watch: PublisherWatch | None = None
        self._expected: list[tuple[dict[str, set[str]], Callable[[str], None]]] = []
        self.steps = StepBatch()
        self.observations = ObserveBatch()  # free-running: the members' own poses
        self._partial: Any = None  # the timer that ends a member's wait for the others (cancelled while none waits)
        self._watched: list[AgentNode] = []
        self._joined: set[int] = set()  # the agent ids of the nodes made so far
        self._members_checked = not self.members

    def subscribe(self, node: Node, msg_type: type, topic: str, handler: Callable[[bytes], None],
                  qos_profile: Any, owner: bool = False) -> None:
        """Hand ``topic``'s raw messages to ``handler``; subscribe on ``node`` unless a node of this process
        has already, or ``topic`` is a member's state topic.

        ``owner``: the handler of the agent whose own pose the topic is; it runs after the others', so that a
        packed observer has stored the pose before the owner's completes the tick's observation (and its
        step, which pairs the owner's state with that pose).
        A member's state topic (the pack knows its ``members``): every state a member publishes is first
        handed over in the process (:meth:`hand_over_state`), so the topic is not subscribed over DDS: its
        copies came back only to be dropped (free-running N = 64 in two packs of 32: 32 copies a tick in
        each pack)."""
        key = (topic, (qos_profile.history, qos_profile.depth, qos_profile.reliability, qos_profile.durability))
        handlers = self._handlers.get(key)
        if owner:
            self._owned.add(key)
        if handlers is not None:
            handlers.insert(len(handlers) - (key in self._owned and not owner), handler)
        else:
            handlers = self._handlers[key] = [handler]
            self._by_topic.setdefault(topic, []).append(key)
        if topic in self._member_states or key in self._subscribed:
            return
        self._subscribed.add(key)

        def hand_out(data: bytes) -> None:
            handed = self._handed.get(key)
            if handed and data in handed:  # the DDS copy of a state a member handed over itself
                handed.remove(data)
                return
            for each in handlers:
                each(data)

        node.create_subscription(msg_type, topic, hand_out, qos_profile,
                                 event_callbacks=qos.no_sub_events(), raw=True)

    def hand_over_state(self, node: AgentNode, data: bytes) -> None:
        """Hand ``node``'s state, before it is published, at once to the members that observe it, as if it
        had come from DDS (where the pack does not know its members, the copy that does come back is
        dropped). A member's step can then use its packed neighbours' states of this tick, as it could when
        each own pose was a callback of its own (the state of a member handled earlier in the burst often
        came back before the next one)."""
        for key in self._by_topic.get(names.state_topic(node.agent_id), ()):
            if key in self._subscribed:
                self._handed.setdefault(key, deque(maxlen=key[1][1] + 2)).append(data)  # key[1][1]: the QoS depth
            for each in self._handlers[key]:
                each(data)

    @property
    def subscriptions(self) -> int:
        """Topics subscribed over DDS (with distinct QoS)."""
        return len(self._subscribed)

    def expect_publishers(self, node: Node, expected: dict[str, set[str]], on_stranger: Callable[[str], None]) -> None:
        """Once a second, compare each topic's publishers with the allowed full node names of ``expected``;
        call ``on_stranger(why)`` while one is not allowed."""
        if self._watch is None:
            self._watch = PublisherWatch(node)
            node.create_timer(1.0, self.check_publishers)
        self._expected.append((expected, on_stranger))

    def check_publishers(self) -> None:
        """One round of the publisher check of every agent that asked for it."""
        assert self._watch is not None
        with self._watch.round():
            for expected, on_stranger in self._expected:
                for topic, allowed in expected.items():
                    strangers = self._watch.strangers(topic, allowed)
                    if strangers:
                        on_stranger(f'unexpected publisher {strangers[0]} on {topic}')
                        break

    def watch_own_poses(self, node: AgentNode, period: float) -> None:
        """Free-running: run ``node``'s :meth:`AgentNode.watchdog` every ``period`` [s], on one timer for the
        process (a timer per agent cost 64 timer callbacks a tick at N = 64). The members of a pack run one
        scenario: the first member's period is the pack's."""
        if not self._watched:
            node.create_timer(period, self._watchdogs)
        self._watched.append(node)

    def _watchdogs(self) -> None:
        for node in self._watched:
            node.watchdog()

    def admit(self, agent_id: int) -> None:
        """A node of ``agent_id`` is being made in this process; call it before anything else of the pack.

        Raises:
            ValueError: the pack knows its ``members`` and ``agent_id`` is not one of them (its states
                would reach the packed observers twice), or a node of it was admitted already.
        """
        if self.members and agent_id not in self.members:
            raise ValueError(f'agent {agent_id} is not one of the members of its pack '
                             f'({", ".join(map(str, sorted(self.members)))})')
        if agent_id in self._joined:
            raise ValueError(f'agent {agent_id} has a node in this pack already')
        self._joined.add(agent_id)

    def join_steps(self, node: AgentNode, wait: float, observe: bool = False) -> None:
        """An agent whose law steps (and with ``observe`` its own poses' observations) are taken with the
        others'; they wait for it at most ``wait`` [s] (one timer for both batches: a batch that begins to
        wait while the other does waits less)."""
        if self._partial is None:
            self._partial = node.create_timer(wait, self._flush_partial)
            self._partial.cancel()
            self.steps.clock = clock_ns(node)  # commands are sent when taken (free-running own-pose prediction)
        self.steps.join(node)
        if observe:
            self.observations.join(node)

    def _flush_partial(self) -> None:
        self._deliver_states(self.observations.flush())
        self._deliver(self.steps.flush())

    def offer_observation(self, node: AgentNode, item: ObserveInputs) -> None:
        """A member's own pose of its tick; observed with the others' once all offered (then each member's
        :meth:`AgentNode.step_observed`)."""
        self._deliver_states(self.observations.offer(node, item))
        self._arm()

    def skip_step(self, node: AgentNode, tick: int) -> None:
        """A member that stopped its robot instead of stepping in ``tick``."""
        self._deliver(self.steps.skip(node, tick))

    def skip_observation(self, node: AgentNode, tick: int) -> None:
        """A member without an own pose of ``tick`` (lost)."""
        self._deliver_states(self.observations.skip(node, tick))

    def leave_steps(self, node: AgentNode) -> None:
        """A member that commands no more."""
        self._deliver_states(self.observations.leave(node))
        self._deliver(self.steps.leave(node))

    def offer_step(self, node: AgentNode, item: StepInputs | CommandOut) -> None:
        """A member's inputs (or stop) of its tick; every member's command is published once all offered."""
        self._deliver(self.steps.offer(node, item))
        self._arm()

    def begin_tick(self, node: AgentNode) -> None:
        """``node``'s next own pose is about to be taken: what of it still waits for the others (its last
        observation, then its last step) is computed now, so that the last tick's step is in the state
        before the next observation."""
        if self.observations.has_offered(node):
            self._deliver_states(self.observations.flush())
        if self.steps.has_offered(node):
            self._deliver(self.steps.flush())

    def _arm(self) -> None:
        if (self.steps.waiting or self.observations.waiting) and self._partial.is_canceled():
            self._partial.reset()

    def _deliver_states(self, states: list[tuple[AgentNode, StateOut]]) -> None:
        """Observed members: every state handed over first (each step then has its packed neighbours' of the
        tick), then the steps, then the states published (the commands do not wait for 32 publications)."""
        if not self._members_checked and states:
            self._check_members(states[0][0])
        handed: list[tuple[AgentNode, bytes]] = []
        for node, state in states:
            if not node.intruder:  # a guard: an intruder has left the batches
                data = state_to_bytes(node.agent_id, state)
                self.hand_over_state(node, data)
                handed.append((node, data))
        for node, _ in states:
            node.step_observed()
        for node, data in handed:
            node.state_pub.publish(data)
        self._disarm()

    def _check_members(self, node: AgentNode) -> None:
        """At the first observation: a member without a node in the process is said once (its state topic
        is not subscribed, so the members observing it never get its states)."""
        self._members_checked = True
        missing = sorted(self.members - self._joined)
        if missing:
            node.get_logger().error(f'pack members without a node in this process: {", ".join(map(str, missing))}; '
                                    'the agents observing them get none of their states')

    def _deliver(self, commands: list[tuple[AgentNode, CommandOut]]) -> None:
        self._disarm()
        for node, command in commands:
            node.command_ready(command)

    def _disarm(self) -> None:
        if not (self.steps.waiting or self.observations.waiting) and not self._partial.is_canceled():
            self._partial.cancel()


class AgentNode(Node):
    """One agent. ``agent_id`` and ``scenario_file`` may be given here or as ROS parameters.

    ``pack``: the :class:`PackedAgents` of the agents of this process (None: the node's own).
    """

    def __init__(self, agent_id: int | None = None, scenario_file: str | None = None,
                 pack: PackedAgents | None = None, **node_kwargs: Any) -> None:
        overrides = list(node_kwargs.pop('parameter_overrides', []))
        if agent_id is not None:
            overrides.append(Parameter('agent_id', value=int(agent_id)))
            node_kwargs.setdefault('namespace', names.agent_namespace(agent_id))
        if scenario_file is not None:
            overrides.append(Parameter('scenario_file', value=str(scenario_file)))
        super().__init__('iocs_agent', parameter_overrides=overrides, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('agent_id', -1, ParameterDescriptor(description='this agent (0 is the leader)'))
        self.declare_parameter('scenario_file', '', ParameterDescriptor(description='scenario YAML'))
        self.declare_parameter('stale_after', 0.25, ParameterDescriptor(
            description='free-running: inputs older than this [s] stop the robot'))
        self.declare_parameter('neighbour_pairing', 'consistent', ParameterDescriptor(
            description="free-running: 'consistent' (a neighbour's state with its pose of the same stamp) or 'latest'"))
        self.declare_parameter('predict_own', True, ParameterDescriptor(
            description="free-running: carry the own pose forward over the loop's measured delay"))
        self.declare_parameter('pose_publishers', '', ParameterDescriptor(
            description="comma-separated full names of the pose topics' only publishers ('': any)"))
        self.declare_parameter('check_publishers', True, ParameterDescriptor(
            description='stop the robot when a node that is not part of the run publishes an input'))
        self._now_ns = clock_ns(self)
        self.agent_id = int(self.get_parameter('agent_id').value)
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ScenarioError('parameter scenario_file is not set')
        self.scenario: Scenario = load_scenario(path)
        if not 0 <= self.agent_id < self.scenario.num_agents:
            raise ScenarioError(
                f'{path}: agents: agent_id {self.agent_id} is not one of the scenario\'s '
                f'{self.scenario.num_agents} agents')
        self.mode = self.scenario.run.mode
        self.neighbours = self.scenario.formation.neighbours(self.agent_id)
        self.stale_after_ns = int(float(self.get_parameter('stale_after').value) * 1e9)
        self.policy = NeighbourPolicy(str(self.get_parameter('neighbour_pairing').value),
                                      predict_own=bool(self.get_parameter('predict_own').value))
        self.core: AgentCore | None = None
        self._early: list[Callable[[], None]] = []
        self._pending: CommandOut | None = None
        self._stopped = True
        self._escapes_reported = 0
        self.intruder = ''  # why the robot was stopped for good ('' while every publisher is expected)
        self.expected_publishers = self._expected_publishers(str(self.get_parameter('pose_publishers').value))

        pub_events, sub_events = qos.no_pub_events(), qos.no_sub_events()
        self.state_pub = self.create_publisher(AgentState, 'state', qos.publisher_qos(self.mode),
                                               event_callbacks=pub_events)
        self.cmd_pub = self.create_publisher(Twist, 'cmd_vel', qos.command_qos(self.mode),
                                             event_callbacks=pub_events)
        sub_qos = qos.subscriber_qos(self.mode)
        # Free-running: every neighbour message that came is kept (not only the newest), so that a pose and
        # a state of one stamp can be paired even when this process was late to take them (runtime.NeighbourPolicy).
        neighbour_qos = qos.subscriber_qos(self.mode)
        if self.mode != 'lockstep' and self.policy.pairing != 'latest':
            neighbour_qos.depth = NEIGHBOUR_DEPTH
        # Poses and states arrive as their CDR bytes (raw), read by iocs_agent.wire: rclpy's message objects
        # cost more per message than the control law.
        self._pack = pack if pack is not None else PackedAgents()
        self._pack.admit(self.agent_id)  # before anything of it: a refused node leaves the pack as it was
        # A packed neighbour's pose is taken with its owner's QoS: one subscription for both, and this agent gets
        # exactly the poses the neighbour observed (whose states it pairs them with).
        for agent in [self.agent_id, *self.neighbours]:
            self._pack.subscribe(self, PoseStamped, names.pose_topic(agent), lambda msg, a=agent: self._on_pose(a, msg),
                                 sub_qos if agent == self.agent_id or agent in self._pack.members else neighbour_qos,
                                 owner=agent == self.agent_id)
        for agent in self.neighbours:
            self._pack.subscribe(self, AgentState, names.state_topic(agent),
                                 lambda msg, a=agent: self._on_state(a, msg), neighbour_qos)
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS,
                                 event_callbacks=sub_events)
        self.safety = self.scenario.safety if self.scenario.safety.kind is not SafetyKind.NONE else None
        if self.safety is not None:  # the own robot's sensing: never another agent's topics
            self.create_subscription(PoseArray, names.nearby_topic(self.agent_id), self._on_nearby, sub_qos,
                                     event_callbacks=sub_events, raw=True)
            self.create_subscription(PoseArray, names.proximity_topic(self.agent_id), self._on_proximity,
                                     qos.subscriber_qos('free'), event_callbacks=sub_events, raw=True)
        if bool(self.get_parameter('check_publishers').value):
            self._pack.expect_publishers(self, self.expected_publishers, self._on_stranger)
        if self.mode == 'lockstep':
            self._retry = self.create_timer(0.01, self._flush_command)
            self._retry.cancel()
            self._pack.join_steps(self, PackedAgents.PARTIAL_AFTER, observe=True)
        else:
            self._pack.watch_own_poses(self, self.scenario.control.dt)
            self._pack.join_steps(self, 0.5 * self.scenario.control.dt, observe=True)
        self.get_logger().info(
            f'agent {self.agent_id} ({self.mode}) observes {self.neighbours or "nobody (leader)"}')

    # -- who may publish ---------------------------------------------------------------------

    def _expected_publishers(self, pose_publishers: str) -> dict[str, set[str]]:
        expected = {names.GOAL_TOPIC: {names.full_node_name(names.REFEREE_NODE)}}
        for j in self.neighbours:
            expected[names.state_topic(j)] = {names.full_node_name(names.AGENT_NODE, names.agent_namespace(j))}
        allowed = {p.strip() for p in pose_publishers.split(',') if p.strip()}
        if allowed:
            for j in [self.agent_id, *self.neighbours]:
                expected[names.pose_topic(j)] = allowed
            expected[names.nearby_topic(self.agent_id)] = allowed  # who publishes poses publishes sensing
        expected[names.proximity_topic(self.agent_id)] = {
            names.full_node_name(names.BRIDGE_NODE, names.agent_namespace(self.agent_id))}
        return expected

    def _on_stranger(self, why: str) -> None:
        if not self.intruder:
            self.intruder = why
            self.get_logger().error(f'{self.intruder}: stopping the robot for the rest of the run')
        self._stop_for_good()

    def _stop_for_good(self) -> None:
        self._pack.leave_steps(self)
        self._pending = None
        self._stopped = True
        self.cmd_pub.publish(command_to_bytes(None))

    # -- callbacks ---------------------------------------------------------------------------

    def _on_goal(self, msg: FormationGoal) -> None:
        try:
            formation = msg_to_formation(msg)
        except ValueError as exc:
            self.get_logger().error(f'ignoring an invalid formation goal: {exc}')
            return
        if formation.num_agents != self.scenario.num_agents or formation.neighbours(self.agent_id) != self.neighbours:
            self.get_logger().error('ignoring a formation goal whose agents or graph differ from the scenario')
            return
        desired = [(p.start_tick, p.desired[self.agent_id]) for p in formation.phases]
        if self.core is None:
            arena = self.scenario.arena
            bounds = InputBounds.around(arena.width, arena.height, PLAUSIBLE_MARGIN * max(arena.width, arena.height))
            self.core = AgentCore(self.agent_id, self.neighbours, self.scenario.control, desired,
                                  stamp_to_ns(msg.header.stamp), lockstep=self.mode == 'lockstep', bounds=bounds,
                                  safety=self.safety, arena=arena, policy=self.policy)
            early, self._early = self._early, []
            for replay in early:
                replay()
        elif stamp_to_ns(msg.header.stamp) != self.core.goal_stamp_ns or desired_differs(desired, self.core.desired):
            self.get_logger().error('ignoring a second formation goal that differs from the first',
                                    throttle_duration_sec=5.0)

    def _defer(self, replay: Callable[[], None]) -> None:
        if len(self._early) < _MAX_EARLY_MESSAGES:
            self._early.append(replay)

    def _on_pose(self, agent: int, data: bytes) -> None:
        if self.intruder:
            return
        if self.core is None:
            self._defer(lambda: self._on_pose(agent, data))
            return
        if agent == self.agent_id:
            self._pack.begin_tick(self)
        now = self._now_ns()
        own = agent == self.agent_id
        lockstep = self.mode == 'lockstep'
        inputs: ObserveInputs | None = None
        out: StateOut | None = None
        try:
            msg = pose_fields(data)
            if is_lost(msg):
                if own:  # the other members' observations of the tick do not wait for this one
                    tick = self.core.tick_of(msg.stamp_ns)
                    self._pack.skip_observation(self, tick)
                    if not lockstep:  # free-running: a robot without poses stops by staleness
                        self._pack.skip_step(self, tick)
                if not lockstep:
                    return
                out = self.core.on_lost(agent, msg.stamp_ns)
            elif own:  # observed with the other members' own poses of the tick (PackedAgents)
                inputs = self.core.own_pose_inputs(msg.stamp_ns, msg_to_pose(msg), now_ns=now)
            else:
                out = self.core.on_pose(agent, msg.stamp_ns, msg_to_pose(msg), now_ns=now)
        except (InputError, ValueError) as exc:
            self.get_logger().error(f'dropped a pose of agent {agent}: {exc}', throttle_duration_sec=5.0)
            return
        if inputs is not None:
            self._pack.offer_observation(self, inputs)
            return
        if own and not lockstep:
            return
        if out is not None:
            data = state_to_bytes(self.agent_id, out)
            self._pack.hand_over_state(self, data)
            self.state_pub.publish(data)
        if lockstep:
            self._try_lockstep()

    def step_observed(self) -> None:
        """The own pose of this tick is observed (with the other members', its state handed over): offer
        the step of the tick. Lock-step: once every input of the tick is in. Free-running: now, or stop on
        missing inputs (their age taken now, not at the pose's arrival)."""
        if self.intruder:
            return
        assert self.core is not None
        if self.mode == 'lockstep':
            self._try_lockstep()
            return
        ready, problem = self.core.free_running_inputs(self._now_ns(), self.stale_after_ns)
        if ready is None:
            self._report_escapes()
            self._stop(problem)
            self._pack.skip_step(self, self.core.stepped_tick)
        else:
            self._pack.offer_step(self, ready)

    def _on_nearby(self, data: bytes) -> None:
        if self.intruder:
            return
        if self.core is None:
            self._defer(lambda: self._on_nearby(data))
            return
        try:
            msg = points_fields(data)
            self.core.on_nearby(msg.stamp_ns, msg_to_points(msg, names.body_frame(self.agent_id)),
                                now_ns=self._now_ns())
        except (InputError, ValueError) as exc:
            self.get_logger().error(f'dropped a nearby-robots message: {exc}', throttle_duration_sec=5.0)
            return
        if self.mode == 'lockstep':
            self._try_lockstep()

    def _on_proximity(self, data: bytes) -> None:
        if self.intruder or self.core is None:
            return
        try:
            self.core.on_proximity(msg_to_points(data, names.body_frame(self.agent_id)),
                                   self._now_ns())
        except (InputError, ValueError) as exc:
            self.get_logger().error(f'dropped a proximity message: {exc}', throttle_duration_sec=5.0)

    def _on_state(self, agent: int, data: bytes) -> None:
        if self.intruder:
            return
        if self.core is None:
            self._defer(lambda: self._on_state(agent, data))
            return
        try:
            msg = state_fields(data)
        except ValueError as exc:
            self.get_logger().error(f'dropped a state: {exc}', throttle_duration_sec=5.0)
            return
        try:
            if msg.frame_id != names.WORLD_FRAME or msg.agent_id != agent:
                raise InputError(f'state of agent {msg.agent_id} in frame {msg.frame_id[:40]!r} on the topic '
                                 f'of agent {agent}')
            self.core.on_state(agent, msg.tick, msg.position_estimate, msg.psi,
                               now_ns=self._now_ns(), stamp_ns=msg.stamp_ns)
        except InputError as exc:
            self.get_logger().error(f'dropped a state: {exc}', throttle_duration_sec=5.0)
            return
        if self.mode == 'lockstep':
            self._try_lockstep()

    # -- lock-step ---------------------------------------------------------------------------

    def _try_lockstep(self) -> None:
        assert self.core is not None
        ready = self.core.lockstep_inputs()
        if ready is not None:
            self._pack.offer_step(self, ready)

    def command_ready(self, command: CommandOut) -> None:
        """This tick's command, computed (with the other agents' of the process); publish it."""
        if self.intruder:
            return
        self._report_escapes()
        if self.mode != 'lockstep':
            self._stopped = False
            self.cmd_pub.publish(command_to_bytes(command))
            return
        self._pending = command
        self._flush_command()

    def _report_escapes(self) -> None:
        assert self.core is not None
        if self.core.escapes > self._escapes_reported and self.core.safety is not None:
            self._escapes_reported = self.core.escapes
            self.get_logger().info(
                f'safety: held still against the command for {self.core.safety.escape_after:g} s; escaping along '
                f'the nearest constraint for {self.core.safety.escape_for:g} s (escape {self.core.escapes})',
                throttle_duration_sec=10.0)

    def _flush_command(self) -> None:
        """Publish the pending command once the simulator's subscription has matched."""
        if self._pending is None:
            self._retry.cancel()
            return
        if self.cmd_pub.get_subscription_count() == 0:
            self._retry.reset()
            return
        self.cmd_pub.publish(command_to_bytes(self._pending))
        self._pending = None
        self._retry.cancel()

    # -- free-running ------------------------------------------------------------------------

    def watchdog(self) -> None:
        """Stop the robot when the own pose stops arriving (free-running: the pack calls it every tick)."""
        if self.core is None or self._stopped:
            return
        latest = self.core.latest_pose_stamp(self.agent_id)
        if latest is None or self._now_ns() - latest > self.stale_after_ns:
            self._stop('own pose stopped arriving')

    def _stop(self, why: str) -> None:
        if not self._stopped:
            self.get_logger().warning(f'stopping the robot: {why}', throttle_duration_sec=2.0)
        self._stopped = True
        self.cmd_pub.publish(command_to_bytes(None))

    def shutdown(self) -> None:
        """Send a stop command (free-running) before the node goes away."""
        if self.mode == 'free' and rclpy.ok(context=self.context):
            self.cmd_pub.publish(command_to_bytes(None))


def main(args: list[str] | None = None) -> int:
    """``iocs-agent --ros-args -p agent_id:=N -p scenario_file:=FILE``: one agent in one process."""
    return run_node(AgentNode, 'iocs-agent', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
