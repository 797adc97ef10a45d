"""Emulated e-pucks for a whole run: one :class:`PtyRobot` per agent, and the camera that sees them.

The agents and the bridges are the same processes as with real robots; this node stands in for the
robots and the top-view camera: each robot is an emulator on its own pseudo-terminal, linked as
``<devices_dir>/agent_<i>`` for its bridge, and every dt, once the referee's goal has arrived, it
publishes each robot's pose, which its emulated wheels produced, as ``/agent_<i>/pose``.

Parameters: ``scenario_file`` (str), ``devices_dir`` (str: where the links to the ptys are made),
``generation`` (``epuck1``/``epuck2``), ``latency`` (s, per reply, default 0.002),
``drop_probability`` (0), ``seed`` (int, -1: the scenario's initial-pose seed), ``pose_prefix``
('' or ``/sim/truth``: publish the true poses there, for a rendered camera and the vision node).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from epuck_bridge.emulator import PtyRobot
from epuck_bridge.kinematics import EpuckGeometry
from epuck_bridge.proximity import readings_from_discs
from iocs_agent import names, qos
from iocs_agent.conversions import pose_to_msg
from iocs_agent.scenario import load_scenario
from iocs_agent.spin import NODE_DEFAULTS, run_node
from iocs_msgs.msg import FormationGoal


def device_link(devices_dir: str | Path, agent: int) -> Path:
    """Where the emulated robot of ``agent`` can be opened (a link to its pty)."""
    return Path(devices_dir) / f'agent_{agent}'


class EmulatedRobotsNode(Node):
    """Emulated e-pucks on ptys and the camera that publishes their poses."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(names.EMULATED_ROBOTS_NODE, **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('scenario_file', '', d(description='scenario YAML'))
        self.declare_parameter('devices_dir', '', d(description='where the links agent_<i> to the ptys are made'))
        self.declare_parameter('generation', 'epuck1', d(description='epuck1 or epuck2'))
        self.declare_parameter('latency', 0.002, d(description='reply latency [s]'))
        self.declare_parameter('drop_probability', 0.0, d(description='chance that a byte from the host is lost'))
        self.declare_parameter('seed', -1, d(description="initial-pose seed; -1 keeps the scenario's"))
        self.declare_parameter('pose_prefix', '', d(description='/sim/truth: publish the true poses there (camera '
                                                                'loop)'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ValueError('parameter scenario_file is not set')
        self.scenario = sc = load_scenario(path)
        generation = str(self.get_parameter('generation').value)
        geometry = EpuckGeometry.of(generation, axle_length=sc.robot.axle_length)
        seed = int(self.get_parameter('seed').value)
        poses = sc.initial.draw(sc.num_agents, seed=None if seed < 0 else seed, min_separation=2.0 * sc.body_radius)
        self.robots = [PtyRobot(generation, float(self.get_parameter('latency').value),
                                float(self.get_parameter('drop_probability').value), tuple(pose), geometry, seed=i)
                       for i, pose in enumerate(poses)]
        radius = sc.body_radius
        for i, robot in enumerate(self.robots):  # its IR sensors see the other robots' bodies
            others = [r for k, r in enumerate(self.robots) if k != i]
            robot.set_proximity(lambda robot=robot, others=others: readings_from_discs(
                robot.pose(), np.array([[*o.pose()[:2], radius] for o in others]).reshape(-1, 3)))
        devices_dir = str(self.get_parameter('devices_dir').value)
        if devices_dir:
            Path(devices_dir).mkdir(parents=True, exist_ok=True)
            for i, robot in enumerate(self.robots):
                link = device_link(devices_dir, i)
                partial = link.with_name(link.name + '.partial')
                partial.unlink(missing_ok=True)
                os.symlink(robot.device, partial)
                os.replace(partial, link)  # appears whole: a bridge waiting for it opens it at once
        pub_qos = qos.publisher_qos('free')
        prefix = str(self.get_parameter('pose_prefix').value)
        self.pose_pubs = [self.create_publisher(PoseStamped, prefix + names.pose_topic(i), pub_qos)
                          for i in range(sc.num_agents)]
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS)
        self.started = False
        self.get_logger().info(f'{len(self.robots)} emulated {generation} robots: '
                               + ', '.join(r.device for r in self.robots))

    def _on_goal(self, _msg: FormationGoal) -> None:
        if self.started:
            return
        self.started = True
        self._camera()
        self.create_timer(self.scenario.control.dt, self._camera)

    def _camera(self) -> None:
        stamp = self.get_clock().now().nanoseconds
        for pub, robot in zip(self.pose_pubs, self.robots, strict=True):
            pub.publish(pose_to_msg(robot.pose(), stamp))

    def shutdown(self) -> None:
        for robot in self.robots:
            robot.close()


def main(args: list[str] | None = None) -> int:
    """``python -m epuck_bridge.emulated --ros-args -p scenario_file:=FILE -p devices_dir:=DIR``."""
    return run_node(EmulatedRobotsNode, 'iocs-emulated-robots', args)


if __name__ == '__main__':
    sys.exit(main())
