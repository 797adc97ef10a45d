"""The referee node: the one node that says what the run is and when it starts, for every backend.

It publishes the resolved scenario on ``/iocs/scenario`` (latched) as soon as it is up, and the
formation goal on ``/formation_goal`` (latched) when ``/iocs/start`` is called (or at once with
``autostart``). The goal's stamp is tick 0: sim time 0 in lock-step runs, the wall clock at the
start otherwise. Pose sources (simulator, emulated robots) and agents start on the goal. A second
start request is answered "already started" with success, so that a caller may retry safely.

Parameters:
    scenario_file (str): the scenario YAML. Required.
    autostart (bool, default false): publish the goal at once.
"""

from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from iocs_agent import names, qos
from iocs_agent.conversions import formation_to_msg
from iocs_agent.scenario import ScenarioError, load_scenario, resolved_yaml
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, run_node
from iocs_msgs.msg import FormationGoal


class RefereeNode(Node):
    """Publishes the scenario at once and the goal at the start."""

    def __init__(self, scenario_file: str | None = None, autostart: bool | None = None, **node_kwargs: Any) -> None:
        overrides = list(node_kwargs.pop('parameter_overrides', []))
        if scenario_file is not None:
            overrides.append(Parameter('scenario_file', value=str(scenario_file)))
        if autostart is not None:
            overrides.append(Parameter('autostart', value=bool(autostart)))
        super().__init__(names.REFEREE_NODE, parameter_overrides=overrides, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('scenario_file', '', ParameterDescriptor(description='scenario YAML'))
        self.declare_parameter('autostart', False, ParameterDescriptor(description='publish the goal at once'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ScenarioError('parameter scenario_file is not set')
        self.scenario = load_scenario(path)
        self.goal_stamp_ns: int | None = None
        self.goal_pub = self.create_publisher(FormationGoal, names.GOAL_TOPIC, qos.GOAL_QOS)
        self.scenario_pub = self.create_publisher(String, names.SCENARIO_TOPIC, qos.GOAL_QOS)
        self.scenario_pub.publish(String(data=resolved_yaml(self.scenario)))
        self.create_service(Trigger, names.START_SERVICE, self._on_start)
        if bool(self.get_parameter('autostart').value):
            self.start()

    @property
    def started(self) -> bool:
        return self.goal_stamp_ns is not None

    def start(self) -> int:
        """Publish the goal (once); returns the stamp of tick 0 [ns]."""
        if self.goal_stamp_ns is None:
            sc = self.scenario
            self.goal_stamp_ns = 0 if sc.run.mode == 'lockstep' else self.get_clock().now().nanoseconds
            self.goal_pub.publish(formation_to_msg(sc.formation, sc.control.dt, self.goal_stamp_ns))
            self.get_logger().info(f'{sc.name}: started ({sc.num_agents} agents, {sc.run.mode})')
        return self.goal_stamp_ns

    def _on_start(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        already = self.started
        self.start()
        response.success = True
        response.message = 'already started' if already else 'started'
        return response


def main(args: list[str] | None = None) -> int:
    """``python -m iocs_bringup.referee --ros-args -p scenario_file:=FILE``."""
    return run_node(RefereeNode, 'iocs-referee', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
