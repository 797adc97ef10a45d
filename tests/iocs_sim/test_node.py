"""The simulator node with real rclpy: lock-step ticking, the free-running command timeout and its count
of the steps with every command new, and the true poses of a tick in one array."""

import time

import numpy as np
import pytest
import rclpy
from conftest import spin_until
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from iocs_agent import names, qos
from iocs_agent.conversions import msg_to_points, msg_to_pose, stamp_to_ns
from iocs_agent.wire import encode_twist
from iocs_bringup.referee import RefereeNode
from iocs_sim.node import SimNode, parse_commanded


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


def test_each_tick_the_true_poses_also_go_out_in_one_array_in_agent_order(graph, scenario_path, tmp_path):
    """The orchestrator's monitor takes ``/sim/poses`` instead of every pose topic: the same poses, stamp and order."""
    scenario = tmp_path / 's.yaml'
    scenario.write_text(scenario_path.read_text().replace('../', f'{scenario_path.parent.parent}/'))
    sim, pubs, executor = start(graph, scenario, [])
    ctx, nodes, _ = graph
    listener = rclpy.create_node('listener', context=ctx)
    nodes.append(listener)
    executor.add_node(listener)
    arrays: list[PoseArray] = []
    poses: dict[int, list[PoseStamped]] = {i: [] for i in range(4)}
    listener.create_subscription(PoseArray, names.TRUTH_ARRAY_TOPIC, arrays.append, qos.subscriber_qos('lockstep'))
    for i in range(4):
        listener.create_subscription(PoseStamped, names.pose_topic(i), poses[i].append, qos.subscriber_qos('lockstep'))
    assert spin_until(executor, lambda: sim.truth_array_pub.get_subscription_count() == 1 and all(
        pub.get_subscription_count() == 1 for pub in sim.pose_pubs), 120.0)
    for i, pub in enumerate(pubs):  # tick 0 -> 1, every robot differently
        pub.publish(twist(0.05 * (i + 1), 0.5 * i))
    assert spin_until(executor, lambda: sim.tick == 1 and any(
        stamp_to_ns(a.header.stamp) == sim.t0_ns + sim.dt_ns for a in arrays), 120.0)
    array = next(a for a in arrays if stamp_to_ns(a.header.stamp) == sim.t0_ns + sim.dt_ns)
    assert array.header.frame_id == names.WORLD_FRAME
    np.testing.assert_allclose(msg_to_points(array, names.WORLD_FRAME), sim.poses, atol=1e-12)
    assert spin_until(executor, lambda: all(any(stamp_to_ns(m.header.stamp) == sim.t0_ns + sim.dt_ns for m in poses[i])
                                            for i in range(4)), 120.0)
    for i in range(4):
        mine = next(m for m in poses[i] if stamp_to_ns(m.header.stamp) == sim.t0_ns + sim.dt_ns)
        np.testing.assert_allclose(msg_to_pose(mine), sim.poses[i], atol=1e-12)


def test_free_running_the_simulator_counts_the_steps_whose_commands_were_all_new(graph, scenario_path, tmp_path):
    """Its own account of "every robot commanded in the tick": a command that arrived after the step before.
    Stepped by hand here (the executor is not spun after the start, so its timer steps nothing)."""
    scenario = tmp_path / 's.yaml'
    text = scenario_path.read_text().replace('../', f'{scenario_path.parent.parent}/')
    scenario.write_text(text.replace('mode: lockstep', 'mode: free'))
    sim, _, _ = start(graph, scenario, [])
    steps, every, robots = sim.steps_taken, sim.steps_all_commanded, sim.robot_steps_commanded
    sim._free_step()  # nothing came since the last step
    for i in range(4):
        sim._on_cmd(i, encode_twist(0.01, 0.0))
    sim._free_step()  # all four new
    for i in range(3):
        sim._on_cmd(i, encode_twist(0.01, 0.0))
    sim._free_step()  # robot 3 kept its last command
    assert (sim.steps_taken - steps, sim.steps_all_commanded - every, sim.robot_steps_commanded - robots) == (3, 1, 7)
    parsed = parse_commanded(f'[INFO] tick 500\n[INFO] {sim.commanded_line()}\n')
    assert parsed == (sim.steps_all_commanded, sim.steps_taken,
                      pytest.approx(sim.robot_steps_commanded / (4 * sim.steps_taken), abs=5e-4))  # 0.1 %


def test_the_last_commanded_line_of_a_log_is_read_back():
    log = ('[INFO] [1.0] [iocs_sim]: commanded: 1 of 2 steps (50.0 %), robot-steps 62.5 %\n'
           '[INFO] [2.0] [iocs_sim]: commanded: 990 of 1000 steps (99.0 %), robot-steps 99.8 %\n')
    assert parse_commanded(log) == (990, 1000, pytest.approx(0.998))
    assert parse_commanded('[INFO] a lock-step run says nothing of it\n') is None
