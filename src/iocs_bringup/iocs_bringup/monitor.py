"""The orchestrator's monitor: feeds a :class:`~iocs_bringup.tracker.ConvergenceTracker` from the
pose topics of a running system."""

from __future__ import annotations

import time
from typing import Any

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from iocs_agent import names, qos
from iocs_agent.conversions import msg_to_formation, msg_to_pose, stamp_to_ns
from iocs_agent.runtime import tick_of_stamp
from iocs_bringup.tracker import ConvergenceTracker
from iocs_msgs.msg import FormationGoal


class MonitorNode(Node):
    """Feeds a :class:`ConvergenceTracker` from every agent's pose topic."""

    def __init__(self, tracker: ConvergenceTracker, mode: str, **node_kwargs: Any) -> None:
        super().__init__('iocs_monitor', **node_kwargs)
        self.tracker = tracker
        self.goal_stamp_ns: int | None = None
        self.last_pose_time: dict[int, float] = {}  # agent -> time.monotonic() of its last pose
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS,
                                 event_callbacks=qos.no_sub_events())
        pose_qos = qos.subscriber_qos(mode) if mode == 'lockstep' else qos.publisher_qos(mode)
        pose_qos.depth = 1000
        for i in range(tracker.formation.num_agents):
            self.create_subscription(PoseStamped, names.pose_topic(i), lambda m, i=i: self._on_pose(i, m), pose_qos,
                                     event_callbacks=qos.no_sub_events())

    def _on_goal(self, msg: FormationGoal) -> None:
        try:
            msg_to_formation(msg)
        except ValueError as exc:
            self.get_logger().error(f'invalid formation goal: {exc}')
            return
        self.goal_stamp_ns = stamp_to_ns(msg.header.stamp)

    def silent_agents(self, now: float, since: float, after: float = 1.0) -> list[int]:
        """Agents without a pose for ``after`` s at ``now`` (``time.monotonic()``), counting from ``since``."""
        return [i for i in range(self.tracker.formation.num_agents)
                if now - max(self.last_pose_time.get(i, since), since) > after]

    def _on_pose(self, agent: int, msg: PoseStamped) -> None:
        self.last_pose_time[agent] = time.monotonic()
        if self.goal_stamp_ns is None:
            return
        tick = tick_of_stamp(stamp_to_ns(msg.header.stamp), self.goal_stamp_ns, self.tracker.control.dt)
        self.tracker.on_pose(agent, tick, msg_to_pose(msg))
