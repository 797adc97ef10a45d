"""The simulator node with real rclpy: lock-step ticking and the free-running command timeout."""

import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from iocs_agent import names, qos
from iocs_bringup.referee import RefereeNode
from iocs_sim.node import SimNode


@pytest.fixture
def graph(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    nodes = []
    executor = SingleThreadedExecutor(context=ctx)
    yield ctx, nodes, executor
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def start(graph, scenario_path, overrides):
    ctx, nodes, executor = graph
    sim = SimNode(str(scenario_path), context=ctx, parameter_overrides=[Parameter('check_publishers', value=False)])
    referee = RefereeNode(str(scenario_path), autostart=True, context=ctx)
    driver = rclpy.create_node('driver', context=ctx)
    pubs = [driver.create_publisher(Twist, names.cmd_topic(i), qos.command_qos(sim.mode)) for i in range(4)]
    nodes += [sim, referee, driver]
    for node in (sim, referee, driver):
        executor.add_node(node)
    deadline = time.monotonic() + 30
    while not sim.started:
        executor.spin_once(timeout_sec=0.05)
        assert time.monotonic() < deadline, 'the sim did not start'
    return sim, pubs, executor


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def twist(v, omega=0.0):
    msg = Twist()
    msg.linear.x, msg.angular.z = v, omega
    return msg


def test_lockstep_advances_only_when_every_command_of_the_tick_is_in(graph, scenario_path, tmp_path):
    scenario = tmp_path / 's.yaml'
    scenario.write_text(scenario_path.read_text().replace('../', f'{scenario_path.parent.parent}/'))
    sim, pubs, executor = start(graph, scenario, [])
    before = sim.poses.copy()
    for pub in pubs[:3]:
        pub.publish(twist(0.1))
    spin_for(executor, 0.3)
    assert sim.tick == 0
    pubs[0].publish(twist(0.1))  # a second command for the same tick is refused, not queued
    spin_for(executor, 0.2)
    pubs[3].publish(twist(0.0, 1.0))
    spin_for(executor, 0.3)
    assert sim.tick == 1
    moved = sim.poses - before
    assert np.hypot(moved[:3, 0], moved[:3, 1]) == pytest.approx([0.1 * 0.02] * 3)
    assert moved[3, 2] == pytest.approx(0.02)


def test_free_running_robot_stops_after_the_command_timeout(graph, scenario_path, tmp_path):
    scenario = tmp_path / 's.yaml'
    text = scenario_path.read_text().replace('../', f'{scenario_path.parent.parent}/')
    scenario.write_text(text.replace('mode: lockstep', 'mode: free').replace('command_timeout: 0.25',
                                                                             'command_timeout: 0.2'))
    sim, pubs, executor = start(graph, scenario, [])
    start_pose = sim.poses[0].copy()
    pubs[0].publish(twist(0.1))
    spin_for(executor, 1.0)
    travelled = float(np.hypot(*(sim.poses[0, :2] - start_pose[:2])))
    # Driven for the timeout (0.2 s, give or take a tick and the start of the timer), then stopped.
    assert 0.1 * 0.14 <= travelled <= 0.1 * 0.26
    still = sim.poses[0].copy()
    spin_for(executor, 0.3)
    assert np.array_equal(sim.poses[0], still)
    assert sim.tick >= 40  # the clock kept running
