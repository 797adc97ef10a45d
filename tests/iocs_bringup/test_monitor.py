"""The orchestrator's monitor takes the poses as CDR bytes: true poses (one topic per agent, or the
simulator's one array a tick) feed the tracker, input poses mark an agent as heard, and what is not a
pose (or a "lost" report, or an array of another size) marks nothing."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import spin_until
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.serialization import serialize_message

from iocs_agent import names, qos
from iocs_agent.conversions import formation_to_msg, lost_pose_msg, points_to_bytes, pose_to_bytes
from iocs_agent.formation import Formation, Phase, two_predecessor_graph
from iocs_agent.law import ControlParams
from iocs_agent.scenario import Arena
from iocs_agent.spin import make_executor
from iocs_bringup.monitor import MonitorNode
from iocs_bringup.tracker import ConvergenceTracker
from iocs_msgs.msg import FormationGoal

DT = 0.02
DESIRED = np.array([[0.4, 0.5], [0.7, 0.5]])
TRUTH = [f'/sim/truth/agent_{i}/pose' for i in range(2)]


def monitor(context, truth=TRUTH, truth_array='') -> MonitorNode:
    formation = Formation(2, two_predecessor_graph(2), (Phase(0, DESIRED),))
    tracker = ConvergenceTracker(formation, ControlParams(dt=DT), 0.015, 100, Arena(1.2, 1.0))
    return MonitorNode(tracker, 'free', truth, truth_array, context=context)


def test_input_poses_that_are_not_poses_or_say_lost_mark_no_agent_as_heard(context):
    m = monitor(context)
    try:
        m._on_raw_input(0, b'\x00\x01\x00\x00 not a pose')
        m._on_raw_input(0, bytes(serialize_message(lost_pose_msg(1_000_000))))
        assert m.last_pose_time == {}
        m._on_raw_input(0, pose_to_bytes(np.array([0.4, 0.5, 0.0]), 1_000_000))
        assert list(m.last_pose_time) == [0]
    finally:
        m.destroy_node()


def test_where_the_truth_is_the_cameras_poses_a_lost_report_is_no_pose_heard(context):
    """A vision rig: the truth topics are the agents' pose topics; a robot the camera reports lost must
    stay unheard, or the orchestrator never says it left the camera's view."""
    m = monitor(context, truth=[names.pose_topic(i) for i in range(2)])
    try:
        m._on_truth(1, bytes(serialize_message(lost_pose_msg(1_000_000))))
        assert m.last_pose_time == {} and m.received == 1  # the camera is alive, robot 1 unseen
        m._on_truth(1, b'\x00\x01\x00\x00 not a pose')
        assert m.received == 1
        m._on_truth(1, pose_to_bytes(np.array([0.7, 0.5, 0.0]), 1_000_000))
        assert list(m.last_pose_time) == [1] and m.received == 2
    finally:
        m.destroy_node()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_true_poses_arrive_as_bytes_over_dds_and_complete_the_trackers_ticks(context, kind):
    """On the orchestrator's executor (events) and on rclpy's default one."""
    m = monitor(context)
    source = Node('pose_source', context=context)
    executor = make_executor(kind, context=context)
    try:
        goal_pub = source.create_publisher(FormationGoal, names.GOAL_TOPIC, qos.GOAL_QOS)
        pubs = [source.create_publisher(PoseStamped, topic, qos.publisher_qos('free')) for topic in TRUTH]
        executor.add_node(m)
        executor.add_node(source)
        goal_stamp = 5_000_000_000
        goal_pub.publish(formation_to_msg(m.tracker.formation, DT, goal_stamp))
        assert spin_until(executor, lambda: m.goal_stamp_ns == goal_stamp and all(
            p.get_subscription_count() for p in pubs), 120.0)
        for tick in (3, 4):
            for i, pub in enumerate(pubs):
                pub.publish(pose_to_bytes(np.array([*DESIRED[i], 0.0]), goal_stamp + int(tick * DT * 1e9)))
        pubs[0].publish(b'\x00\x01\x00\x00 not a pose')  # refused (logged), nothing else happens
        assert spin_until(executor, lambda: m.newest_ticks == {0: 4, 1: 4}, 120.0), m.newest_ticks
        assert m.tracker.last is not None and m.tracker.last.tick == 4  # both ticks complete, in order
        assert m.last_pose_time == {}  # the inputs are other topics here (as with a camera)
    finally:
        executor.shutdown()
        source.destroy_node()
        m.destroy_node()


def test_the_simulators_array_of_true_poses_feeds_the_tracker_instead_of_the_truth_topics(context):
    """One PoseArray a tick (agent order) over DDS; the per-agent truth topics are then not subscribed, and
    an array of another size or bytes that are no array are refused whole."""
    m = monitor(context, truth=[names.pose_topic(i) for i in range(2)], truth_array=names.TRUTH_ARRAY_TOPIC)
    source = Node('pose_source', context=context)
    executor = make_executor('events', context=context)
    try:
        assert {sub.topic_name for sub in m.subscriptions} == {names.GOAL_TOPIC, names.TRUTH_ARRAY_TOPIC}
        goal_pub = source.create_publisher(FormationGoal, names.GOAL_TOPIC, qos.GOAL_QOS)
        pub = source.create_publisher(PoseArray, names.TRUTH_ARRAY_TOPIC, qos.publisher_qos('free'))
        executor.add_node(m)
        executor.add_node(source)
        goal_stamp = 5_000_000_000
        goal_pub.publish(formation_to_msg(m.tracker.formation, DT, goal_stamp))
        assert spin_until(executor, lambda: m.goal_stamp_ns == goal_stamp and pub.get_subscription_count(), 120.0)
        poses = np.array([[*DESIRED[0], 0.0], [*DESIRED[1], 0.0]])
        pub.publish(points_to_bytes(poses[:1], goal_stamp + int(2 * DT * 1e9), names.WORLD_FRAME))  # 1 of 2
        pub.publish(b'\x00\x01\x00\x00 not an array')
        for tick in (3, 4):
            pub.publish(points_to_bytes(poses, goal_stamp + int(tick * DT * 1e9), names.WORLD_FRAME))
        assert spin_until(executor, lambda: m.newest_ticks == {0: 4, 1: 4}, 120.0), m.newest_ticks
        assert m.received == 4 and m.handled == 5  # two arrays of two agents taken, two refused
        assert m.tracker.last is not None and m.tracker.last.tick == 4
        assert m.tracker.last.poses == pytest.approx(poses)
        assert m.tracker.converged_tick == 3  # the first complete tick, and in the box
        assert sorted(m.last_pose_time) == [0, 1]  # the simulator's poses are the agents' inputs here
    finally:
        executor.shutdown()
        source.destroy_node()
        m.destroy_node()
