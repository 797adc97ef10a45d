"""The orchestrator's monitor: feeds a :class:`~iocs_bringup.tracker.ConvergenceTracker` from a running
system, and watches what the agents receive.

Convergence is judged on the rig's *truth* topics (the simulator's or emulator's true poses where
they exist, else the pose source's), never on whatever else appears on the agents' pose topics; the
agents' own pose topics are watched too, so that a robot the camera lost is named. Where the simulator
sends every true pose of a tick in one message (the rig's ``truth_array``), that message is taken
instead of one per robot: at 64 robots and 50 Hz, 50 messages a second instead of 3200.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node

from iocs_agent import names, qos
from iocs_agent.conversions import (
    is_lost,
    msg_to_formation,
    msg_to_points,
    msg_to_pose,
    points_fields,
    pose_fields,
    stamp_to_ns,
)
from iocs_agent.runtime import tick_of_stamp
from iocs_bringup.tracker import ConvergenceTracker, FloatArray
from iocs_msgs.msg import FormationGoal

LATE_TICKS = 1000  # poses this many ticks after the last are still taken (free-running skips ticks near the end)


class MonitorNode(Node):
    """Feeds a tracker from the truth topics (one per agent, or ``truth_array``: one PoseArray of every
    agent's true pose a tick) and notes when each agent's input poses arrive."""

    def __init__(self, tracker: ConvergenceTracker, mode: str, truth_topics: Sequence[str] | None = None,
                 truth_array: str = '', **node_kwargs: Any) -> None:
        super().__init__(names.MONITOR_NODE, **node_kwargs)
        n = tracker.formation.num_agents
        self.tracker = tracker
        self.goal_stamp_ns: int | None = None
        self.last_pose_time: dict[int, float] = {}  # agent -> time.monotonic() of its last input pose
        self.last_truth_time: float | None = None
        self.received = 0  # true poses (or lost reports) taken so far
        self.handled = 0  # callbacks run so far (any topic, whatever they took)
        self.newest_ticks: dict[int, int] = {}  # agent -> the latest tick of its true poses taken
        self.first_input_time: float | None = None  # when the pose source was first heard
        truth = list(truth_topics) if truth_topics is not None else [names.pose_topic(i) for i in range(n)]
        if len(truth) != n:
            raise ValueError(f'{len(truth)} truth topics for {n} agents')
        events = qos.no_sub_events()
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS, event_callbacks=events)
        pose_qos = qos.subscriber_qos(mode) if mode == 'lockstep' else qos.publisher_qos(mode)
        pose_qos.depth = 1000
        # Raw: every pose of every agent comes here; rclpy's message objects cost this process more than
        # the tracker (bench/scale.py: the orchestrator took a third of a core at N = 64, free-running).
        if truth_array:
            self.create_subscription(PoseArray, truth_array, self._on_truth_array, pose_qos, event_callbacks=events,
                                     raw=True)
        for i, topic in enumerate(truth if not truth_array else ()):
            self.create_subscription(PoseStamped, topic, lambda data, i=i: self._on_truth(i, data), pose_qos,
                                     event_callbacks=events, raw=True)
        for i in range(n):
            if names.pose_topic(i) != truth[i]:
                self.create_subscription(PoseStamped, names.pose_topic(i),
                                         lambda data, i=i: self._on_raw_input(i, data), qos.subscriber_qos('free'),
                                         event_callbacks=events, raw=True)
        self._inputs_are_truth = all(names.pose_topic(i) == truth[i] for i in range(n))

    def _on_goal(self, msg: FormationGoal) -> None:
        self.handled += 1
        try:
            msg_to_formation(msg)
        except ValueError as exc:
            self.get_logger().error(f'invalid formation goal: {exc}')
            return
        if self.goal_stamp_ns is None:
            self.goal_stamp_ns = stamp_to_ns(msg.header.stamp)

    def silent_agents(self, now: float, since: float, after: float = 1.0) -> list[int]:
        """Agents whose input pose has not arrived for ``after`` s at ``now`` (``time.monotonic()``),
        counting from ``since``."""
        return [i for i in range(self.tracker.formation.num_agents)
                if now - max(self.last_pose_time.get(i, since), since) > after]

    def _on_raw_input(self, agent: int, data: bytes) -> None:
        self.handled += 1
        try:
            lost = is_lost(pose_fields(data))
        except ValueError:
            return  # not a pose: nothing arrived for this agent
        if not lost:
            self._on_input(agent)

    def _on_input(self, agent: int) -> None:
        now = time.monotonic()
        self.last_pose_time[agent] = now
        if self.first_input_time is None:
            self.first_input_time = now

    def _on_truth(self, agent: int, data: bytes) -> None:
        self.handled += 1
        try:
            msg = pose_fields(data)
        except ValueError as exc:
            self.get_logger().error(f'agent {agent}: ignoring a pose: {exc}', throttle_duration_sec=5.0)
            return
        self._heard_truth(1)
        if is_lost(msg):  # the camera did not see the robot (a vision rig's truth is its pose topics)
            return
        if self._inputs_are_truth:
            self._on_input(agent)
        if self.goal_stamp_ns is None:
            return
        try:
            pose = msg_to_pose(msg)
        except ValueError as exc:
            self.get_logger().error(f'agent {agent}: ignoring a pose: {exc}', throttle_duration_sec=5.0)
            return
        tick = self._run_tick(msg.stamp_ns, f'agent {agent}: ignoring a pose')
        if tick is not None:
            self._track(agent, tick, pose)

    def _on_truth_array(self, data: bytes) -> None:
        """Every agent's true pose of one tick (agent order, world frame), as the CDR bytes of a PoseArray."""
        self.handled += 1
        n = self.tracker.formation.num_agents
        try:
            fields = points_fields(data)
            poses = msg_to_points(fields, names.WORLD_FRAME)
        except ValueError as exc:
            self.get_logger().error(f'ignoring true poses: {exc}', throttle_duration_sec=5.0)
            return
        if len(poses) != n:
            self.get_logger().error(f'ignoring true poses of {len(poses)} agents (the run has {n})',
                                    throttle_duration_sec=5.0)
            return
        self._heard_truth(n)
        if self._inputs_are_truth:
            for agent in range(n):
                self._on_input(agent)
        tick = None if self.goal_stamp_ns is None else self._run_tick(fields.stamp_ns, 'ignoring true poses')
        if tick is not None:
            for agent in range(n):
                self._track(agent, tick, poses[agent])

    def _heard_truth(self, poses: int) -> None:
        """``poses`` true poses (or lost reports) taken now."""
        self.last_truth_time = time.monotonic()
        self.received += poses

    def _run_tick(self, stamp_ns: int, ignoring: str) -> int | None:
        """The tick of a true pose stamped ``stamp_ns`` once the goal is known, or None before the start
        or outside the run (said, starting with ``ignoring``)."""
        assert self.goal_stamp_ns is not None
        tick = tick_of_stamp(stamp_ns, self.goal_stamp_ns, self.tracker.control.dt)
        if tick < 0:  # taken before the start: a camera that runs before the run does
            return None
        if tick > self.tracker.last_start + self.tracker.max_ticks + LATE_TICKS:
            self.get_logger().error(f'{ignoring} of tick {tick}, outside the run', throttle_duration_sec=5.0)
            return None
        return tick

    def _track(self, agent: int, tick: int, pose: FloatArray) -> None:
        """Feed the tracker one true pose (world frame, SI) of ``tick``."""
        self.newest_ticks[agent] = max(self.newest_ticks.get(agent, tick), tick)
        self.tracker.on_pose(agent, tick, pose)
