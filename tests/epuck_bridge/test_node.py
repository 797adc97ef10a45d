"""The bridge node over real DDS, against an emulated robot on a real pty."""

import time

import numpy as np
import pytest
import rclpy
from conftest import spin_until
from geometry_msgs.msg import PoseArray, Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from epuck_bridge import proximity
from epuck_bridge.emulator import PtyRobot
from epuck_bridge.kinematics import EpuckGeometry, twist_to_steps
from epuck_bridge.node import BridgeNode
from iocs_agent import names, qos


@pytest.fixture
def graph(domain_id):
    """A bridge for /agent_0 on an emulated e-puck2, a driver node, one executor; all cleaned up."""
    robot = PtyRobot('epuck2')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    bridge = BridgeNode(namespace=names.agent_namespace(0), context=context, parameter_overrides=[
        Parameter('device', value=robot.device), Parameter('generation', value='epuck2'),
        Parameter('command_rate', value=50.0), Parameter('reply_timeout', value=60.0),
        Parameter('command_publishers', value='/driver')])
    driver = rclpy.create_node('driver', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(bridge)
    executor.add_node(driver)
    try:
        yield robot, bridge, driver, executor
    finally:
        robot.release_replies()
        bridge.shutdown()
        for node in (bridge, driver):
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        robot.close()


def twist(v, omega):
    msg = Twist()
    msg.linear.x, msg.angular.z = v, omega
    return msg


def test_commands_are_taken_while_the_worker_waits_for_the_robot(graph):
    # Issue 11, fault 2: the subscription never waits for serial I/O.
    robot, bridge, driver, executor = graph
    pub = driver.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
    geometry = EpuckGeometry.of('epuck2')
    first = twist_to_steps(0.05, 0.0, geometry)

    def drive(msg, condition):
        return spin_until(executor, lambda: pub.publish(msg) or condition(), 20.0)
    assert drive(twist(0.05, 0.0), lambda: tuple(robot.emulator.commanded) == first)
    robot.hold_replies()  # the robot's answers wait: the worker sits in an exchange (reply_timeout 60 s)
    assert drive(twist(0.05, 0.0), lambda: robot.pending_replies() > 0)
    written = len(robot.received)
    assert drive(twist(-0.04, 0.3), lambda: bridge.core.latest_command()[:2] == (-0.04, 0.3))
    assert robot.pending_replies() > 0 and bridge.core.errors == 0  # still in the same exchange...
    since = bytes(robot.received[written:])  # ...writing at most setter chains, when a command expired
    assert since == b''.join(since[k:k + 7] for k in range(0, len(since), 7) if since[k] == 0xBC)
    robot.release_replies()
    second = twist_to_steps(-0.04, 0.3, geometry)
    unsigned = (second[0] & 0xFFFF, second[1] & 0xFFFF)  # e-puck2 keeps binary rates unsigned
    assert drive(twist(-0.04, 0.3), lambda: tuple(robot.emulator.commanded) == unsigned)


def test_proximity_is_published_as_points_in_the_body_frame(graph):
    robot, bridge, driver, executor = graph
    got = []
    driver.create_subscription(PoseArray, names.proximity_topic(0), got.append, qos.subscriber_qos('free'))
    readings = [0, 0, 0, 0, 0, 0, 1466, 600]  # ps6 (45 deg, left front) 10 mm, ps7 (15 deg) 15 mm
    robot.set_proximity(readings)
    assert spin_until(executor, lambda: any(len(m.poses) == 2 for m in got), 20.0)
    msg = next(m for m in got if len(m.poses) == 2)
    assert msg.header.frame_id == names.body_frame(0) == 'agent_0/base_link'
    points, _ = proximity.obstacle_points(readings)
    xy = np.array([[p.position.x, p.position.y] for p in msg.poses])
    assert xy == pytest.approx(points)
    assert msg.poses[0].orientation.z == pytest.approx(np.sin(np.radians(45) / 2))  # facing along ps6
    robot.set_proximity([0] * 8)
    count = len(got)
    assert spin_until(executor, lambda: len(got) > count + 2 and got[-1].poses == [], 20.0)


def test_shutdown_stops_the_wheels(graph):
    robot, bridge, driver, executor = graph
    pub = driver.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
    assert spin_until(executor, lambda: pub.publish(twist(0.05, 0.5)) or robot.wheel_rates()[0] != 0.0, 20.0)
    bridge.shutdown()
    assert not bridge._worker.is_alive()
    # Nothing else writes to the robot now: it stops only if the shutdown sent the stop.
    deadline = time.monotonic() + 10.0
    while robot.wheel_rates() != (0.0, 0.0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert robot.wheel_rates() == (0.0, 0.0)


def test_a_stranger_on_cmd_vel_stops_the_robot_for_the_rest_of_the_run(graph):
    robot, bridge, driver, executor = graph
    pub = driver.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
    geometry = EpuckGeometry.of('epuck2')
    moving = twist_to_steps(0.05, 0.0, geometry)
    assert spin_until(executor, lambda: pub.publish(twist(0.05, 0.0)) or tuple(robot.emulator.commanded) == moving,
                      20.0)
    stranger = rclpy.create_node('stranger', context=bridge.context)
    executor.add_node(stranger)
    try:
        rogue = stranger.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
        assert spin_until(executor, lambda: rogue.publish(twist(0.1, 0.0)) or bool(bridge.intruder), 30.0)
        assert '/stranger' in bridge.intruder
        # The driver's commands do not move it again either: stopped for good.
        assert spin_until(executor, lambda: pub.publish(twist(0.05, 0.0)) or tuple(robot.emulator.commanded) == (0, 0),
                          20.0)
        for _ in range(20):
            pub.publish(twist(0.05, 0.0))
            executor.spin_once(timeout_sec=0.02)
        assert tuple(robot.emulator.commanded) == (0, 0)
    finally:
        stranger.destroy_node()
