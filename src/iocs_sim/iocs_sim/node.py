"""The simulator node: unicycle robots and an ideal top-view camera, standing in for the hardware.

Publishes every agent's ``/agent_<i>/pose`` (world frame, as the camera would), with the scenario's
safety stage its ``/agent_<i>/nearby`` (:mod:`iocs_agent.nearby`), and after them all the true poses of
the tick in one ``/sim/poses`` (a PoseArray in agent order, for the orchestrator's monitor); subscribes to every
``/agent_<i>/cmd_vel``. Starts when the referee's ``/formation_goal`` arrives (its stamp is tick 0)
and once every agent's command publisher has matched. Robots move in :class:`iocs_sim.world.World`
(the same step as the batch simulator's).

Modes (the scenario's ``run.mode``):
    lockstep: tick k -> k+1 only when the command of tick k of every agent has arrived; stamps and
        ``/clock`` are sim time ``k * dt``, so the run goes as fast as messages allow.
    free: a wall-clock timer at 1/dt; a robot keeps its last command at most ``command_timeout``,
        then stops. The simulator counts the steps before which every robot's command was new (it
        arrived after the step before) and says so at the end (:meth:`SimNode.commanded_line`).

Parameters:
    scenario_file (str): the scenario YAML. Required.
    seed (int, default -1): initial-pose seed; -1 keeps the scenario's ``initial.seed``.
    min_separation (float, m, default 0): initial robots at least this far apart (with
        ``run.sim_collisions`` at least a body diameter).
    pose_prefix (str, default ''): ``/sim/truth`` publishes the true poses there, for a rendered
        camera, while the vision node publishes ``/agent_<i>/pose``.
    check_publishers (bool, default true): once a second, check that only agent i
        (``/agent_<i>/iocs_agent``) publishes ``/agent_<i>/cmd_vel``; a robot with a stranger on its
        command topic is stopped for the rest of the run, and the stranger logged.
"""

from __future__ import annotations

import re
import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from iocs_agent import names, qos
from iocs_agent.conversions import (
    command_fields,
    msg_to_formation,
    ns_to_stamp,
    points_to_bytes,
    pose_to_bytes,
    stamp_to_ns,
)
from iocs_agent.graph import PublisherWatch
from iocs_agent.nearby import NearbyPublishers
from iocs_agent.runtime import tick_of_stamp
from iocs_agent.scenario import ScenarioError, load_scenario
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, clock_ns, run_node
from iocs_msgs.msg import FormationGoal
from iocs_sim.world import World


class SimNode(Node):
    """Kinematic simulation of all agents of a scenario."""

    def __init__(self, scenario_file: str | None = None, **node_kwargs: Any) -> None:
        overrides = list(node_kwargs.pop('parameter_overrides', []))
        if scenario_file is not None:
            overrides.append(Parameter('scenario_file', value=str(scenario_file)))
        super().__init__('iocs_sim', parameter_overrides=overrides, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('scenario_file', '', ParameterDescriptor(description='scenario YAML'))
        self.declare_parameter('seed', -1, ParameterDescriptor(
            description='initial-pose seed; -1 keeps the scenario seed'))
        self.declare_parameter('min_separation', 0.0, ParameterDescriptor(
            description='redraw the initial poses until robots are this far apart [m] (0: paper draw)'))
        self.declare_parameter('check_publishers', True, ParameterDescriptor(
            description='stop a robot whose command topic has a publisher that is not its agent'))
        self.declare_parameter('pose_prefix', '', ParameterDescriptor(
            description='prefix of the pose topics (/sim/truth when a rendered camera and the vision node '
                        'publish /agent_<i>/pose)'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ScenarioError('parameter scenario_file is not set')
        self.scenario = load_scenario(path)
        sc = self.scenario
        seed = int(self.get_parameter('seed').value)
        self.n = sc.num_agents
        self._now_ns = clock_ns(self)
        self.mode = sc.run.mode
        self.dt = sc.control.dt
        self.dt_ns = int(round(self.dt * 1e9))
        self.world = World.of_scenario(sc)
        self.poses = sc.initial.draw(self.n, seed=None if seed < 0 else seed,
                                     min_separation=max(float(self.get_parameter('min_separation').value),
                                                        2.0 * self.world.body_radius))
        self.total_ticks = sc.formation.phases[-1].start_tick + sc.run.max_ticks
        self.tick = 0
        self.started = False
        self.t0_ns: int | None = None  # stamp of tick 0, from the referee's goal
        self.commands = np.zeros((self.n, 2))
        self.received = np.zeros(self.n, dtype=bool)  # lock-step: command of this tick is in
        self.command_time_ns = np.zeros(self.n, dtype=np.int64)  # free: arrival of the last command
        self.blocked = np.zeros(self.n, dtype=bool)  # a stranger published on the robot's command topic
        # free: steps taken, those before which every robot's command was new, and robot-steps with a new one
        self.steps_taken = 0
        self.steps_all_commanded = 0
        self.robot_steps_commanded = 0
        self._last_step_ns = 0

        pub_events = qos.no_pub_events()
        self.pose_pubs = [
            self.create_publisher(PoseStamped, str(self.get_parameter('pose_prefix').value) + names.pose_topic(i),
                                  qos.publisher_qos(self.mode),
                                  event_callbacks=pub_events)
            for i in range(self.n)
        ]
        self.truth_array_pub = self.create_publisher(PoseArray, names.TRUTH_ARRAY_TOPIC, qos.publisher_qos(self.mode),
                                                     event_callbacks=pub_events)
        self.clock_pub = self.create_publisher(Clock, names.CLOCK_TOPIC, qos.CLOCK_QOS, event_callbacks=pub_events)
        # Behind a camera the vision node senses; here only when these poses are the agents' inputs.
        self.nearby = NearbyPublishers(self, sc, enabled=not str(self.get_parameter('pose_prefix').value))
        self.cmd_subs = [
            self.create_subscription(Twist, names.cmd_topic(i), lambda m, i=i: self._on_cmd(i, m),
                                     qos.command_qos(self.mode), event_callbacks=qos.no_sub_events(), raw=True)
            for i in range(self.n)
        ]
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS,
                                 event_callbacks=qos.no_sub_events())
        self._start_timer = self.create_timer(0.01, self._try_start)
        self._watch = PublisherWatch(self)
        if bool(self.get_parameter('check_publishers').value):
            self.create_timer(1.0, self._check_publishers)
        self._free_timer = None
        self.get_logger().info(f'{sc.name}: {self.n} agents, {self.mode}, up to {self.total_ticks} ticks')

    # -- start -------------------------------------------------------------------------------

    def _on_goal(self, msg: FormationGoal) -> None:
        if self.t0_ns is not None:
            if stamp_to_ns(msg.header.stamp) != self.t0_ns:
                self.get_logger().error('ignoring a second formation goal with another start stamp',
                                        throttle_duration_sec=5.0)
            return
        try:
            formation = msg_to_formation(msg)
        except ValueError as exc:
            self.get_logger().error(f'ignoring an invalid formation goal: {exc}', throttle_duration_sec=5.0)
            return
        if formation.num_agents != self.n:
            self.get_logger().error(f'ignoring a formation goal of {formation.num_agents} agents (the scenario has '
                                    f'{self.n})', throttle_duration_sec=5.0)
            return
        self.t0_ns = stamp_to_ns(msg.header.stamp)

    def _try_start(self) -> None:
        if self.started or self.t0_ns is None:
            return
        if any(sub.get_publisher_count() == 0 for sub in self.cmd_subs):
            return
        self._start_timer.cancel()
        self.started = True
        self.get_logger().info('every agent matched: starting')
        if self.mode == 'free':
            now = self.get_clock().now().nanoseconds
            self._publish_tick(now)
            self.command_time_ns[:] = now
            self._last_step_ns = now
            self._free_timer = self.create_timer(self.dt, self._free_step)
        else:
            self._publish_tick()

    def _check_publishers(self) -> None:
        for i in np.flatnonzero(~self.blocked):
            topic = names.cmd_topic(int(i))
            strangers = self._watch.strangers(topic, {names.full_node_name(names.AGENT_NODE,
                                                                           names.agent_namespace(int(i)))})
            if strangers:
                self.blocked[i] = True
                self.commands[i] = 0.0
                self.get_logger().error(f'unexpected publisher {strangers[0]} on {topic}: robot {i} stopped for the '
                                        'rest of the run')

    # -- stepping ----------------------------------------------------------------------------

    def _on_cmd(self, agent: int, data: bytes) -> None:
        """A command of ``agent`` as the CDR bytes of its Twist (raw subscription, see iocs_agent.wire)."""
        try:
            command = np.array(command_fields(data))
        except ValueError as exc:
            self.get_logger().error(f'agent {agent}: a command that is not a Twist, applied as a stop: {exc}',
                                    throttle_duration_sec=5.0)
            command = np.zeros(2)
        if not np.all(np.isfinite(command)):
            self.get_logger().error(f'agent {agent}: ignoring a non-finite command {command.tolist()}',
                                    throttle_duration_sec=5.0)
            command = np.zeros(2)
        if not self.started:
            return
        if self.blocked[agent]:
            command = np.zeros(2)
        if self.mode == 'free':
            self.commands[agent] = command
            self.command_time_ns[agent] = self._now_ns()
            return
        if self.received[agent]:
            self.get_logger().error(f'agent {agent}: a second command for tick {self.tick}; keeping the first',
                                    throttle_duration_sec=5.0)
            return
        self.commands[agent] = command
        self.received[agent] = True
        if self.received.all():
            self.received[:] = False
            self._advance()

    def _free_step(self) -> None:
        now = self.get_clock().now().nanoseconds
        timed_out = (now - self.command_time_ns) > self.scenario.run.command_timeout * 1e9
        self.commands[timed_out] = 0.0
        if self.tick < self.total_ticks:
            new = self.command_time_ns > self._last_step_ns
            self.steps_taken += 1
            self.steps_all_commanded += bool(new.all())
            self.robot_steps_commanded += int(new.sum())
            self._last_step_ns = now
        self._advance(now)

    def commanded_line(self) -> str:
        """Free-running: how many steps had a new command of every robot (arrived after the step before,
        the simulator's own account), e.g. ``commanded: 990 of 1000 steps (99.0 %), robot-steps 99.8 %``
        (read back by :func:`parse_commanded`)."""
        steps = max(self.steps_taken, 1)
        return (f'commanded: {self.steps_all_commanded} of {self.steps_taken} steps '
                f'({100.0 * self.steps_all_commanded / steps:.1f} %), robot-steps '
                f'{100.0 * self.robot_steps_commanded / (steps * self.n):.1f} %')

    def shutdown(self) -> None:
        """Say how well the robots were commanded (free-running); on SIGINT/SIGTERM."""
        if self.mode == 'free' and self.steps_taken:
            self.get_logger().info(self.commanded_line())

    def _advance(self, stamp_ns: int | None = None) -> None:
        """Move every robot by its command for one tick and publish the new poses."""
        if self.tick >= self.total_ticks:
            return
        self.poses = self.world.step(self.poses, self.commands[:, 0], self.commands[:, 1])
        self.tick += 1
        if stamp_ns is not None and self.t0_ns is not None:  # free-running: the tick of the wall clock
            self.tick = max(self.tick, tick_of_stamp(stamp_ns, self.t0_ns, self.dt))
        self._publish_tick(stamp_ns)
        if self.tick % 500 == 0:
            self.get_logger().info(f'tick {self.tick}')
        if self.tick >= self.total_ticks:
            self.get_logger().info(f'reached the last tick ({self.total_ticks}); holding')
            if self._free_timer is not None:
                self._free_timer.cancel()

    def _publish_tick(self, stamp_ns: int | None = None) -> None:
        if stamp_ns is None:
            assert self.t0_ns is not None
            stamp_ns = self.t0_ns + self.tick * self.dt_ns
        if self.mode == 'lockstep':
            self.clock_pub.publish(Clock(clock=ns_to_stamp(stamp_ns)))
        self.nearby.publish(self.poses, stamp_ns)
        for pub, pose in zip(self.pose_pubs, self.poses, strict=True):
            pub.publish(pose_to_bytes(pose, stamp_ns))
        self.truth_array_pub.publish(points_to_bytes(self.poses, stamp_ns, names.WORLD_FRAME))


_COMMANDED = re.compile(r'commanded: (\d+) of (\d+) steps \([0-9.]+ %\), robot-steps ([0-9.]+) %')


def parse_commanded(log: str) -> tuple[int, int, float] | None:
    """``(steps with every robot's command new, steps, fraction of robot-steps)`` from the last
    :meth:`SimNode.commanded_line` in a simulator's log, or None if it has none."""
    found = _COMMANDED.findall(log)
    if not found:
        return None
    every, steps, robot_pct = found[-1]
    return int(every), int(steps), float(robot_pct) / 100.0


def main(args: list[str] | None = None) -> int:
    """``iocs-sim --ros-args -p scenario_file:=FILE``."""
    return run_node(SimNode, 'iocs-sim', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
