"""The dead man: a bridge process killed with SIGKILL leaves its robot running; stop_robot stops it."""

import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from conftest import spin_until
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor

from epuck_bridge import protocol as p
from epuck_bridge.client import LinkError
from epuck_bridge.deadman import main, stop_robot
from epuck_bridge.emulator import PtyRobot
from iocs_agent import names, qos


@pytest.mark.parametrize('generation', ['epuck1', 'epuck2'])
def test_a_sigkilled_bridge_leaves_the_wheels_turning_and_stop_robot_stops_them(generation, domain_id, spawn):
    robot = PtyRobot(generation)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    bridge = subprocess.Popen([sys.executable, '-m', 'epuck_bridge.node', '--ros-args', '-r',
                               f'__ns:={names.agent_namespace(0)}', '-p', f'device:={robot.device}',
                               '-p', f'generation:={generation}', '-p', 'command_rate:=50.0',
                               '-p', 'command_publishers:=/driver'],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    spawn.append(bridge)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    driver = rclpy.create_node('driver', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(driver)
    try:
        pub = driver.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
        msg = Twist()
        msg.linear.x, msg.angular.z = 0.06, 0.5

        def publish_until(condition):
            return spin_until(executor, lambda: pub.publish(msg) or condition(), 60.0)
        assert publish_until(lambda: robot.wheel_rates()[0] > 0)
        requests = len(robot.received)
        assert publish_until(lambda: len(robot.received) > requests + 20)  # the bridge is busy on the wire
        bridge.send_signal(signal.SIGKILL)
        bridge.wait()
        assert robot.wheel_rates()[0] > 0  # the firmware has no watchdog: it keeps its last speed
        stop_robot(robot.device, timeout=2.0)  # generous: the machine is shared; bench/epuck_faults.py times it
        assert robot.wheel_rates() == (0.0, 0.0)
        assert robot.speed_log[-1][1] == (0, 0)
    finally:
        driver.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        robot.close()


@pytest.mark.parametrize('left_behind', [bytes([p.SET_SPEED, 0x2C, 0x01]), b'D,500,5', bytes([0x89]) + b'\x01' * 20])
def test_stop_robot_converges_from_what_a_dead_bridge_may_leave(left_behind):
    robot = PtyRobot('epuck1')
    try:
        robot.emulator.feed(p.ascii_set_speed(700, 700) + left_behind)  # running, parser mid-chain or mid-line
        stop_robot(robot.device, timeout=2.0)
        assert robot.wheel_rates() == (0.0, 0.0)
    finally:
        robot.close()


def test_a_robot_that_does_not_answer_is_reported():
    robot = PtyRobot('epuck1')
    try:
        robot.emulator.feed(p.ascii_set_speed(700, 700))
        robot.set_mute(True)
        with pytest.raises(LinkError, match='stop written, but the robot did not confirm'):
            stop_robot(robot.device, timeout=0.2)
        deadline = time.monotonic() + 10.0  # the robot's thread reads the pty when it gets the CPU
        while robot.wheel_rates() != (0.0, 0.0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert robot.wheel_rates() == (0.0, 0.0)  # it heard, so it stopped
        with pytest.raises(LinkError, match='cannot stop the robot on /dev/rfcomm_missing'):
            stop_robot('/dev/rfcomm_missing')
        assert main([robot.device]) == 1
        assert main(['--help']) == 0 and main([]) == 2
    finally:
        robot.close()
