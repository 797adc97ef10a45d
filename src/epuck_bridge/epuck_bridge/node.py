"""The bridge node: ``cmd_vel`` of one agent to its e-puck, odometry and diagnostics back.

Parameters:
    device (str): ``/dev/rfcommN`` (after ``rfcomm bind``), a pty of the emulator, ``bt:MAC`` or
        ``tcp:HOST:PORT``. Required.
    command_rate (float, Hz, default 20): at most this many command round trips per second; one
        request is in flight at a time, so a slower link simply gives fewer.
    watchdog (float, s, default 0.25): commands older than this stop the wheels (at most 0.3).
    reply_timeout (float, s, default 0.2), max_steps_per_second (int, default 1000; e-puck2 1100),
    wheel_diameter (m, 0.041), axle_length (m, 0.053).

In namespace ``/agent_<i>``: subscribes ``cmd_vel`` (geometry_msgs/Twist), publishes ``odom``
(nav_msgs/Odometry from the step counters, int16 wrap handled) and ``/diagnostics``.
The serial I/O runs on a worker thread, so a blocking open or a dead link never stalls callbacks.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from epuck_bridge.bridge import BridgeCore, CycleResult
from epuck_bridge.client import EpuckClient, open_transport
from epuck_bridge.kinematics import EpuckGeometry
from iocs_agent.geometry import yaw_to_quaternion
from iocs_agent.spin import NODE_DEFAULTS, run_node


class BridgeNode(Node):
    """One robot."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('epuck_bridge', **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('device', '', d(description='/dev/rfcommN, emulator pty, bt:MAC or tcp:HOST:PORT'))
        self.declare_parameter('command_rate', 20.0, d(description='largest command rate [Hz]'))
        self.declare_parameter('watchdog', 0.25, d(description='stop when commands are older [s]'))
        self.declare_parameter('reply_timeout', 0.2, d(description='reply timeout [s]'))
        self.declare_parameter('max_steps_per_second', 1000, d(description='1000 e-puck1, 1100 e-puck2'))
        self.declare_parameter('wheel_diameter', 0.041, d(description='[m]'))
        self.declare_parameter('axle_length', 0.053, d(description='[m]'))
        device = str(self.get_parameter('device').value)
        if not device:
            raise ValueError('parameter device is not set')
        self.device = device
        geometry = EpuckGeometry(float(self.get_parameter('wheel_diameter').value),
                                 float(self.get_parameter('axle_length').value), 1000,
                                 int(self.get_parameter('max_steps_per_second').value))
        timeout = float(self.get_parameter('reply_timeout').value)
        self.core = BridgeCore(lambda: EpuckClient(open_transport(device), timeout), geometry,
                               float(self.get_parameter('watchdog').value))
        self.period = 1.0 / float(self.get_parameter('command_rate').value)
        self.lock = threading.Lock()
        self.create_subscription(Twist, 'cmd_vel', self._on_cmd, 10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.last: CycleResult = CycleResult(False, error='starting')
        self.cycles: list[float] = []
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, daemon=True)
        self._worker.start()
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f'bridging {self.get_namespace()}/cmd_vel to {device}')

    def _on_cmd(self, msg: Twist) -> None:
        try:
            with self.lock:
                self.core.set_command(msg.linear.x, msg.angular.z)
        except ValueError as exc:
            self.get_logger().error(f'ignored: {exc}', throttle_duration_sec=5.0)

    def _run(self) -> None:
        was_up = None
        while not self._stop.is_set():
            start = time.monotonic()
            with self.lock:
                result = self.core.cycle()
            self.last = result
            if result.link_up != was_up:
                if result.link_up:
                    self.get_logger().info(f'link to {self.device} up')
                else:
                    self.get_logger().error(f'link to {self.device} down: {result.error}')
                was_up = result.link_up
            if result.link_up and result.pose is not None:
                self.cycles.append(start)
                self._publish_odom(result)
            self._stop.wait(max(0.0, self.period - (time.monotonic() - start)))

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
        try:
            self.odom_pub.publish(msg)
        except Exception:  # the context is shutting down
            pass

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        self.cycles = [t for t in self.cycles if now - t < 5.0]
        rate = len(self.cycles) / 5.0
        r = self.last
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if r.link_up else DiagnosticStatus.ERROR,
            name=f'epuck_bridge: {self.get_namespace()}', hardware_id=self.device,
            message='link up' if r.link_up else f'link down: {r.error}',
            values=[KeyValue(key='round_trip_ms', value=f'{r.round_trip * 1e3:.2f}' if math.isfinite(r.round_trip)
                             else '-'),
                    KeyValue(key='command_rate_hz', value=f'{rate:.1f}'),
                    KeyValue(key='watchdog_stop', value=str(r.stale).lower()),
                    KeyValue(key='errors', value=str(self.core.errors))])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def shutdown(self) -> None:
        """Stop the worker, then the wheels."""
        self._stop.set()
        self._worker.join(timeout=2.0)
        with self.lock:
            self.core.stop()


def fleet_nodes(hardware_file: str, num_agents: int, context: Any = None) -> list[BridgeNode]:
    """One :class:`BridgeNode` per robot of a hardware file, to share one process and executor."""
    from rclpy.parameter import Parameter

    from epuck_bridge.config import load_hardware

    hw = load_hardware(hardware_file, num_agents)
    return [BridgeNode(namespace=f'/agent_{r.agent}', context=context, parameter_overrides=[
        Parameter('device', value=r.device), Parameter('command_rate', value=hw.command_rate),
        Parameter('watchdog', value=hw.watchdog), Parameter('max_steps_per_second', value=hw.max_steps_per_second)])
        for r in hw.robots]


def main(args: list[str] | None = None) -> int:
    """``epuck-bridge --ros-args -r __ns:=/agent_0 -p device:=/dev/rfcomm0`` (one robot), or
    ``epuck-bridge --fleet config/hardware/epuck.yaml --agents 4`` (every robot in one process)."""
    argv = list(sys.argv[1:] if args is None else args)
    if '--fleet' not in argv:
        return run_node(BridgeNode, 'epuck-bridge', args)
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    i = argv.index('--fleet')
    hardware_file = argv[i + 1]
    agents = int(argv[argv.index('--agents') + 1]) if '--agents' in argv else None
    rclpy.init(args=[a for a in argv if a.startswith('--ros-args')] or None)
    nodes: list[BridgeNode] = []
    try:
        if agents is None:
            import yaml
            robots = (yaml.safe_load(Path(hardware_file).read_text()) or {}).get('robots') or []
            agents = len(robots)
        nodes = fleet_nodes(hardware_file, agents)
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (ValueError, OSError) as exc:
        print(f'epuck-bridge: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
