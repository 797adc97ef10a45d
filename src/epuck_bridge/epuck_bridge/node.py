"""The bridge node: ``cmd_vel`` of one agent to its e-puck; odometry, proximity and diagnostics back.

Parameters:
    device (str): ``/dev/rfcommN`` (after ``rfcomm bind``), a pty of the emulator, ``bt:MAC`` or
        ``tcp:HOST:PORT``. Required.
    generation (str, default ``epuck1``): ``epuck1`` or ``epuck2``; sets the wheel-rate limit.
    command_rate (float, Hz, default 20): at most this many command round trips per second; one
        request is in flight at a time, so a slower link simply gives fewer.
    watchdog (float, s, default 0.25): commands older than this stop the wheels (at most 0.3).
    reply_timeout (float, s, default 0.2), wheel_diameter (m, 0.041), axle_length (m, 0.053),
    max_steps_per_second (int, default 0: the generation's limit).
    proximity_every (int, default 1): read the 8 IR proximity sensors in every k-th exchange (0: never).
    source_stamps (bool, default true): a command's age counts from its publisher's stamp (same host,
        or synchronised clocks); false: from when the bridge received it.
    command_publishers (str, default ''): the full node names allowed to publish ``cmd_vel``, comma-
        separated; '' is the agent of this namespace (``/agent_<i>/iocs_agent``), ``*`` anyone (a
        teleop of your own). Checked once a second: a stranger stops the robot for the rest of the run.

In namespace ``/agent_<i>``: subscribes ``cmd_vel`` (geometry_msgs/Twist), publishes ``odom``
(nav_msgs/Odometry from the step counters, int16 wrap handled), ``proximity`` (geometry_msgs/PoseArray
in ``agent_<i>/base_link``: one pose per sensor that sees an obstacle, at the estimated point, facing
along the sensor; empty when nothing is seen) and ``/diagnostics``.

The subscription only stamps the command and hands it over (no lock is ever held across serial
I/O); a worker thread does all the I/O (:func:`epuck_bridge.bridge.run_loop`).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from epuck_bridge import proximity
from epuck_bridge.bridge import BridgeCore, CycleResult, run_loop
from epuck_bridge.client import EpuckClient, open_transport
from epuck_bridge.kinematics import EpuckGeometry, max_steps_per_second
from iocs_agent import names, qos
from iocs_agent.conversions import points_to_msg
from iocs_agent.geometry import yaw_to_quaternion
from iocs_agent.graph import PublisherWatch
from iocs_agent.spin import NODE_DEFAULTS, run_node, run_nodes

#: Measured in bench/epuck_link.py: reading the sensors in every exchange costs little command rate.
DEFAULT_PROXIMITY_EVERY = 1


class BridgeNode(Node):
    """One robot."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(names.BRIDGE_NODE, **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('device', '', d(description='/dev/rfcommN, emulator pty, bt:MAC or tcp:HOST:PORT'))
        self.declare_parameter('generation', 'epuck1', d(description='epuck1 or epuck2'))
        self.declare_parameter('command_rate', 20.0, d(description='largest command rate [Hz]'))
        self.declare_parameter('watchdog', 0.25, d(description='stop when commands are older [s]'))
        self.declare_parameter('reply_timeout', 0.2, d(description='reply timeout [s]'))
        self.declare_parameter('max_steps_per_second', 0, d(description='0: the limit of the generation'))
        self.declare_parameter('wheel_diameter', 0.041, d(description='[m]'))
        self.declare_parameter('axle_length', 0.053, d(description='[m]'))
        self.declare_parameter('proximity_every', DEFAULT_PROXIMITY_EVERY,
                               d(description='read the IR proximity sensors every k-th exchange (0: never)'))
        self.declare_parameter('source_stamps', True, d(description="a command's age from its publisher's stamp"))
        self.declare_parameter('command_publishers', '', d(
            description="comma-separated full node names allowed to publish cmd_vel ('': the agent of this "
                        "namespace, /agent_<i>/iocs_agent; '*': anyone)"))
        device = str(self.get_parameter('device').value)
        if not device:
            raise ValueError('parameter device is not set')
        self.device = device
        limit = int(self.get_parameter('max_steps_per_second').value) or max_steps_per_second(
            str(self.get_parameter('generation').value))
        geometry = EpuckGeometry(float(self.get_parameter('wheel_diameter').value),
                                 float(self.get_parameter('axle_length').value), 1000, limit)
        timeout = float(self.get_parameter('reply_timeout').value)
        rate = float(self.get_parameter('command_rate').value)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f'command_rate must be a positive number of Hz, got {rate}')
        self.core = BridgeCore(lambda: EpuckClient(open_transport(device), timeout), geometry,
                               float(self.get_parameter('watchdog').value), period=1.0 / rate,
                               proximity_every=int(self.get_parameter('proximity_every').value))
        self.source_stamps = bool(self.get_parameter('source_stamps').value)
        parsed = names.parse_agent_topic(f'{self.get_namespace()}/cmd_vel')
        self.body_frame = names.body_frame(parsed[0]) if parsed else 'base_link'
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd, qos.command_qos('free'))
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.proximity_pub = self.create_publisher(PoseArray, 'proximity', qos.publisher_qos('free'))
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.last: CycleResult = CycleResult(False, error='starting')
        self.cycles: list[float] = []
        self.recoveries = 0
        self.old_commands = 0  # refused: published longer ago than the watchdog
        self._state = 'starting'
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._worker = threading.Thread(target=self._run, daemon=True)
        self._worker.start()
        self.create_timer(1.0, self._publish_diagnostics)
        self.intruder = ''  # a stranger published on cmd_vel: the robot is stopped for the rest of the run
        allowed = str(self.get_parameter('command_publishers').value).strip()
        if allowed != '*':
            self.allowed_publishers = ({p.strip() for p in allowed.split(',') if p.strip()} if allowed else
                                       {names.full_node_name(names.AGENT_NODE, self.get_namespace())})
            self._watch = PublisherWatch(self)
            self.create_timer(1.0, self._check_publishers)
        self.get_logger().info(f'bridging {self.get_namespace()}/cmd_vel to {device}')

    def _check_publishers(self) -> None:
        if self.intruder:
            return
        topic = f'{self.get_namespace().rstrip("/")}/cmd_vel'
        strangers = self._watch.strangers(topic, self.allowed_publishers)
        if strangers:
            self.intruder = f'unexpected publisher {strangers[0]} on {topic}'
            self.core.set_command(0.0, 0.0, stamp=time.monotonic())
            self.get_logger().error(f'{self.intruder}: robot stopped for the rest of the run')

    def _on_cmd(self, msg: Twist, info: dict) -> None:
        if self.intruder:
            return
        received = time.monotonic()
        age = 0.0
        published = info.get('source_timestamp', 0) if self.source_stamps else 0
        if published > 0:
            age = max(0.0, (time.time_ns() - published) * 1e-9)
        if age > self.core.watchdog:
            self.old_commands += 1
            self.get_logger().warning(f'ignored a command published {age:.2f} s ago (more than the watchdog; '
                                      'if the publisher runs on another host, are the clocks in sync? '
                                      'source_stamps:=false counts from receipt)', throttle_duration_sec=5.0)
            return
        try:
            self.core.set_command(msg.linear.x, msg.angular.z, stamp=received - age)
        except ValueError as exc:
            self.get_logger().error(f'ignored: {exc}', throttle_duration_sec=5.0)
            return
        self._wake.set()

    def _wait(self, seconds: float) -> None:
        self._wake.wait(seconds)
        self._wake.clear()

    def _run(self) -> None:
        run_loop(self.core, self._wait, lambda: not self._stop.is_set(), self._handle)

    def _handle(self, result: CycleResult) -> None:
        self.last = result
        state = 'up' if result.link_up else ('no answer' if result.connected else 'down')
        log = self.get_logger()
        if state != self._state:
            if state == 'down':
                log.error(f'link to {self.device} down: {result.error}')
            elif state == 'no answer':
                log.warning(f'{self.device}: {result.error}; recovering (the wheels get the current command or a '
                            'stop)', throttle_duration_sec=5.0)
            elif self._state in ('starting', 'down'):
                log.info(f'link to {self.device} up')
            self._state = state
        self.recoveries += result.recovered
        if result.link_up and result.pose is not None:
            self.cycles.append(time.monotonic())
            self._publish_odom(result)
        if result.proximity is not None:
            self._publish_proximity(result.proximity)

    def _publish_odom(self, result: CycleResult) -> None:
        msg = Odometry()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'odom'
        msg.child_frame_id = 'base_link'
        x, y, heading = result.pose
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(x), float(y)
        q = yaw_to_quaternion(float(heading))
        msg.pose.pose.orientation.x, msg.pose.pose.orientation.y = q[0], q[1]
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = q[2], q[3]
        if result.twist is not None:
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = result.twist
        self._publish(self.odom_pub, msg)

    def _publish_proximity(self, readings: tuple[int, ...]) -> None:
        points, angles = proximity.obstacle_points(readings)
        sensed = np.column_stack((points, angles))
        self._publish(self.proximity_pub, points_to_msg(sensed, self.get_clock().now().nanoseconds, self.body_frame))

    @staticmethod
    def _publish(publisher: Any, msg: Any) -> None:
        try:
            publisher.publish(msg)
        except Exception:  # the context is shutting down
            pass

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        self.cycles = [t for t in self.cycles if now - t < 5.0]
        rate = len(self.cycles) / 5.0
        r = self.last
        client = self.core.client
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if r.link_up else DiagnosticStatus.ERROR,
            name=f'epuck_bridge: {self.get_namespace()}', hardware_id=self.device,
            message='link up' if r.link_up else f'link {self._state}: {r.error}',
            values=[KeyValue(key='round_trip_ms', value=f'{r.round_trip * 1e3:.2f}' if math.isfinite(r.round_trip)
                             else '-'),
                    KeyValue(key='command_rate_hz', value=f'{rate:.1f}'),
                    KeyValue(key='watchdog_stop', value=str(r.stale).lower()),
                    KeyValue(key='errors', value=str(self.core.errors)),
                    KeyValue(key='recoveries', value=str(self.recoveries)),
                    KeyValue(key='expiry_stops', value=str(client.expiry_stops if client else 0)),
                    KeyValue(key='old_commands', value=str(self.old_commands))])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._publish(self.diag_pub, msg)

    def shutdown(self) -> None:
        """Stop the worker, then the wheels."""
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=2.0)
        self.core.stop()


def fleet_factories(hardware_file: str, num_agents: int, context: Any = None,
                    command_publishers: str = '') -> list[Callable[[], BridgeNode]]:
    """What makes one :class:`BridgeNode` per robot of a hardware file, to share one process and
    executor (``command_publishers``: see the module docstring).

    Raises:
        HardwareError: the hardware file cannot be used.
    """
    from rclpy.parameter import Parameter

    from epuck_bridge.config import load_hardware

    hw = load_hardware(hardware_file, num_agents)
    return [partial(BridgeNode, namespace=names.agent_namespace(r.agent), context=context, parameter_overrides=[
        Parameter('device', value=r.device), Parameter('command_rate', value=hw.command_rate),
        Parameter('watchdog', value=hw.watchdog), Parameter('generation', value=hw.generation),
        Parameter('command_publishers', value=command_publishers)])
        for r in hw.robots]


def fleet_nodes(hardware_file: str, num_agents: int, context: Any = None,
                command_publishers: str = '') -> list[BridgeNode]:
    """The nodes of :func:`fleet_factories`."""
    return [make() for make in fleet_factories(hardware_file, num_agents, context, command_publishers)]


def main(args: list[str] | None = None) -> int:
    """``epuck-bridge --ros-args -r __ns:=/agent_0 -p device:=/dev/rfcomm0`` (one robot), or
    ``epuck-bridge --fleet config/hardware/epuck.yaml --agents 4`` (every robot in one process)."""
    argv = list(sys.argv[1:] if args is None else args)
    if '--fleet' not in argv:
        return run_node(BridgeNode, 'epuck-bridge', args)
    hardware_file = argv[argv.index('--fleet') + 1]
    try:
        agents = int(argv[argv.index('--agents') + 1]) if '--agents' in argv else None
        if agents is None:
            import yaml
            robots = (yaml.safe_load(Path(hardware_file).read_text()) or {}).get('robots') or []
            agents = len(robots)
        factories = fleet_factories(hardware_file, agents)
    except (ValueError, OSError) as exc:
        print(f'epuck-bridge: {exc}', file=sys.stderr)
        return 2
    return run_nodes(factories, 'epuck-bridge', args)


if __name__ == '__main__':
    sys.exit(main())
