"""Publishing what each robot senses of the robots near it: the pose sources' ``/agent_<i>/nearby``.

Thin ROS edge over :func:`iocs_agent.sensing.nearby_robots`, shared by every node that knows all
poses (simulator, vision node, emulated fleet), so that they publish exactly what the batch simulator
computes. Published only when the scenario's safety stage is on, before the poses of the same stamp
(a free-running agent computes its command when its own pose arrives, on the newest sensing).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from numpy.typing import ArrayLike
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from iocs_agent import names, qos
from iocs_agent.conversions import msg_to_pose, points_to_bytes, stamp_to_ns
from iocs_agent.safety import SafetyKind
from iocs_agent.scenario import Scenario, load_scenario
from iocs_agent.sensing import nearby_robots, nearby_robots_of, other_robots
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, run_node


class NearbyPublishers:
    """One ``PoseArray`` publisher per agent, or none when the scenario has no safety stage.

    Args:
        node: the pose source's node.
        scenario: its scenario (number of agents, ``safety.sensing_radius``, run mode for the QoS).
        enabled: False for a node whose poses are not the agents' inputs (the simulator behind a camera).
    """

    def __init__(self, node: Any, scenario: Scenario, enabled: bool = True) -> None:
        self.radius = scenario.safety.sensing_radius
        self.others = other_robots(scenario.num_agents)
        on = enabled and scenario.safety.kind is not SafetyKind.NONE
        profile = qos.publisher_qos(scenario.run.mode)
        self.publishers = [node.create_publisher(PoseArray, names.nearby_topic(i), profile)
                           for i in range(scenario.num_agents)] if on else []

    @property
    def enabled(self) -> bool:
        return bool(self.publishers)

    def publish(self, poses: ArrayLike, stamp_ns: int, seen: ArrayLike | None = None) -> None:
        """Publish every seen robot's nearby robots at ``stamp_ns``.

        Args:
            poses: every robot's pose (N, 3) in the world frame [m, m, rad]; rows of unseen robots
                are ignored.
            seen: which robots have a pose in this frame (N,), None: all. An unseen robot senses
                nothing and is sensed by nobody (a camera that lost it cannot place it).
        """
        if not self.publishers:
            return
        poses = np.asarray(poses, dtype=float)
        n = len(poses)
        seen_mask = np.ones(n, dtype=bool) if seen is None else np.asarray(seen, dtype=bool)
        filled = np.where(seen_mask[:, None], poses, 0.0)
        nearby, near = nearby_robots(filled, self.radius)
        near &= seen_mask[self.others]
        for i in np.flatnonzero(seen_mask):
            self.publishers[i].publish(points_to_bytes(nearby[i][near[i]], stamp_ns, names.body_frame(int(i))))


class NearbyNode(Node):
    """For a pose source of your own that publishes only poses (``--camera-file external``): hears every
    ``/agent_<i>/pose`` and publishes every seen robot's ``/agent_<i>/nearby`` from the newest poses.

    Parameters: ``scenario_file`` (str, required), ``max_age`` (s, default 0.1): a robot's sensing is
    published when its own pose arrives, from the other robots' newest poses no older than
    ``max_age`` before it (older ones are not sensed).
    """

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(names.SENSING_NODE, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('scenario_file', '', ParameterDescriptor(description='scenario YAML'))
        self.declare_parameter('max_age', 0.1, ParameterDescriptor(
            description='other robots\' poses older than this [s] are not sensed'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ValueError('parameter scenario_file is not set')
        sc = load_scenario(path)
        self.n = sc.num_agents
        self.max_age_ns = int(float(self.get_parameter('max_age').value) * 1e9)
        self.out = NearbyPublishers(self, sc)
        self.poses = np.zeros((self.n, 3))
        self.stamps = np.full(self.n, -(2 ** 62), dtype=np.int64)
        for i in range(self.n):
            self.create_subscription(PoseStamped, names.pose_topic(i), lambda m, i=i: self._on_pose(i, m),
                                     qos.subscriber_qos(sc.run.mode))

    def _on_pose(self, agent: int, msg: PoseStamped) -> None:
        try:
            pose = msg_to_pose(msg)
        except ValueError as exc:
            self.get_logger().error(f'dropped a pose of agent {agent}: {exc}', throttle_duration_sec=5.0)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        self.poses[agent], self.stamps[agent] = pose, stamp
        if not self.out.enabled:
            return
        seen = self.stamps >= stamp - self.max_age_ns
        nearby, near = nearby_robots_of(np.where(seen[:, None], self.poses, 0.0), agent, self.out.radius)
        mask = near & seen[self.out.others[agent]]
        self.out.publishers[agent].publish(points_to_bytes(nearby[mask], stamp, names.body_frame(agent)))


def main(args: list[str] | None = None) -> int:
    """``python -m iocs_agent.nearby --ros-args -p scenario_file:=FILE``."""
    return run_node(NearbyNode, 'iocs-nearby', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
