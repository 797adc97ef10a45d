"""Publishing what each robot senses of the robots near it: the pose sources' ``/agent_<i>/nearby``.

Thin ROS edge over :func:`iocs_agent.sensing.nearby_robots`, shared by every node that knows all
poses (simulator, vision node, emulated fleet), so that they publish exactly what the batch simulator
computes. Published only when the scenario's safety stage is on, before the poses of the same stamp
(a free-running agent computes its command when its own pose arrives, on the newest sensing).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray
from numpy.typing import ArrayLike

from iocs_agent import names, qos
from iocs_agent.conversions import points_to_msg
from iocs_agent.safety import SafetyKind
from iocs_agent.scenario import Scenario
from iocs_agent.sensing import nearby_robots, other_robots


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
            msg = points_to_msg(nearby[i][near[i]], stamp_ns, names.body_frame(int(i)))
            self.publishers[i].publish(msg)
