"""Emulated robots for a whole run: one :class:`PtyRobot` per agent, and a camera that sees them.

With ``emulate:=false`` (real robots) it only publishes the goal and the scenario and serves
``/sim/start``; the poses then come from the camera (the vision node, or your own).

The agents and the bridges are the same processes as with real robots; this node stands in for the
robots and the top-view camera: each robot is an emulator on its own pseudo-terminal (whose path it
writes to ``devices_file`` for the bridges), and every dt it publishes each robot's pose, which its
emulated wheels produced, as ``/agent_<i>/pose``. Like the simulator it publishes the latched goal
and scenario when ``/sim/start`` is called.

Parameters: ``scenario_file`` (str), ``devices_file`` (str, YAML written here), ``generation``
(``epuck1``/``epuck2``), ``latency`` (s, per reply, default 0.002), ``drop_probability`` (0).
"""

from __future__ import annotations

import os
import sys
from typing import Any

import yaml
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from epuck_bridge.emulator import PtyRobot
from epuck_bridge.kinematics import EpuckGeometry
from iocs_agent import names, qos
from iocs_agent.conversions import formation_to_msg, pose_to_msg
from iocs_agent.scenario import load_scenario, resolved_yaml
from iocs_agent.spin import NODE_DEFAULTS, run_node
from iocs_msgs.msg import FormationGoal

NODE_NAME = names.FLEET_NODE


class FleetNode(Node):
    """Emulated e-pucks on ptys and the camera that publishes their poses."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('scenario_file', '', d(description='scenario YAML'))
        self.declare_parameter('devices_file', '', d(description='where to write the pty path of every robot'))
        self.declare_parameter('generation', 'epuck1', d(description='epuck1 or epuck2'))
        self.declare_parameter('latency', 0.002, d(description='reply latency [s]'))
        self.declare_parameter('drop_probability', 0.0, d(description='chance that a byte from the host is lost'))
        self.declare_parameter('emulate', True, d(description='false: real robots, poses from an external camera'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ValueError('parameter scenario_file is not set')
        self.scenario = sc = load_scenario(path)
        generation = str(self.get_parameter('generation').value)
        geometry = EpuckGeometry(axle_length=sc.robot.axle_length,
                                 max_steps_per_second=1000 if generation == 'epuck1' else 1100)
        poses = sc.initial.draw(sc.num_agents)
        emulate = bool(self.get_parameter('emulate').value)
        self.robots = [] if not emulate else [PtyRobot(generation, float(self.get_parameter('latency').value),
                                float(self.get_parameter('drop_probability').value), tuple(pose), geometry, seed=i)
                       for i, pose in enumerate(poses)]
        devices_file = str(self.get_parameter('devices_file').value)
        if devices_file and emulate:
            # Written whole, then renamed: the orchestrator waits for this file and reads it at once.
            partial = f'{devices_file}.partial'
            with open(partial, 'w') as f:
                yaml.safe_dump({f'agent_{i}': r.device for i, r in enumerate(self.robots)}, f)
            os.replace(partial, devices_file)
        pub_qos = qos.publisher_qos('free')
        self.pose_pubs = [self.create_publisher(PoseStamped, names.pose_topic(i), pub_qos)
                          for i in range(sc.num_agents)] if emulate else []
        self.goal_pub = self.create_publisher(FormationGoal, names.GOAL_TOPIC, qos.GOAL_QOS)
        self.scenario_pub = self.create_publisher(String, names.SCENARIO_TOPIC, qos.GOAL_QOS)
        self.scenario_pub.publish(String(data=resolved_yaml(sc)))
        self.create_service(Trigger, names.START_SERVICE, self._on_start)
        self.started = False
        if emulate:
            self.get_logger().info(f'{len(self.robots)} emulated {generation} robots: '
                                   + ', '.join(r.device for r in self.robots))
        else:
            self.get_logger().info('real robots: publishing the goal only; poses come from the camera')

    def _on_start(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.started:
            response.success, response.message = False, 'already running'
            return response
        self.started = True
        self.t0 = self.get_clock().now().nanoseconds
        self.goal_pub.publish(formation_to_msg(self.scenario.formation, self.scenario.control.dt, self.t0))
        if self.robots:
            self._camera()
            self.create_timer(self.scenario.control.dt, self._camera)
        response.success, response.message = True, 'running'
        return response

    def _camera(self) -> None:
        stamp = self.get_clock().now().nanoseconds
        for pub, robot in zip(self.pose_pubs, self.robots, strict=True):
            pub.publish(pose_to_msg(robot.pose(), stamp))

    def shutdown(self) -> None:
        for robot in self.robots:
            robot.close()


def main(args: list[str] | None = None) -> int:
    """``python -m epuck_bridge.fleet --ros-args -p scenario_file:=FILE -p devices_file:=FILE``."""
    return run_node(FleetNode, 'iocs-fleet', args)


if __name__ == '__main__':
    sys.exit(main())
