"""The publisher check against a real graph: strangers are named, nameless endpoints get a grace period."""

import rclpy
from conftest import spin_until
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from iocs_agent.graph import PublisherWatch


class FakeInfo:
    def __init__(self, name, namespace, gid):
        self.node_name, self.node_namespace, self.endpoint_gid = name, namespace, gid


class FakeNode:
    def __init__(self, infos):
        self.infos = infos

    def get_publishers_info_by_topic(self, _topic):
        return self.infos


def test_strangers_on_a_real_graph_are_named(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        watcher = rclpy.create_node('watcher', context=ctx)
        friend = rclpy.create_node('friend', namespace='/agent_1', context=ctx)
        stranger = rclpy.create_node('intruder', context=ctx)
        friend.create_publisher(String, '/t', 10)
        executor = SingleThreadedExecutor(context=ctx)
        for node in (watcher, friend, stranger):
            executor.add_node(node)
        watch = PublisherWatch(watcher)
        assert spin_until(executor, lambda: watcher.count_publishers('/t') == 1)
        assert spin_until(executor, lambda: watch.strangers('/t', {'/agent_1/friend'}) == [])
        stranger.create_publisher(String, '/t', 10)
        assert spin_until(executor, lambda: watcher.count_publishers('/t') == 2)
        assert spin_until(executor, lambda: any(s.startswith('/intruder (gid ') for s in watch.strangers(
            '/t', {'/agent_1/friend'})))
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_nameless_publisher_is_a_stranger_only_after_the_grace_period():
    now = [0.0]
    node = FakeNode([FakeInfo('_NODE_NAME_UNKNOWN_', '_NODE_NAMESPACE_UNKNOWN_', [1, 2])])
    watch = PublisherWatch(node, grace=5.0, clock=lambda: now[0])
    assert watch.strangers('/t', {'/iocs_sim'}) == []
    now[0] = 4.9
    assert watch.strangers('/t', {'/iocs_sim'}) == []
    now[0] = 5.0
    (stranger,) = watch.strangers('/t', {'/iocs_sim'})
    assert 'without ROS node names' in stranger and 'gid 01.02' in stranger
    node.infos = [FakeInfo('iocs_sim', '/', [1, 2])]  # its names arrived: it was ours after all
    assert watch.strangers('/t', {'/iocs_sim'}) == []


class CountingNode(FakeNode):
    def __init__(self, infos):
        super().__init__(infos)
        self.queries = 0

    def get_publishers_info_by_topic(self, topic):
        self.queries += 1
        return super().get_publishers_info_by_topic(topic)


def test_within_a_round_each_topic_is_asked_of_the_graph_once():
    node = CountingNode([FakeInfo('intruder', '/', [7])])
    watch = PublisherWatch(node)
    with watch.round():
        assert watch.strangers('/t', {'/iocs_sim'}) == ['/intruder (gid 07)']
        assert watch.strangers('/t', {'/intruder'}) == []  # the same answer, another agent's allowed set
        watch.strangers('/u', {'/iocs_sim'})
    assert node.queries == 2
    node.infos = []
    assert watch.strangers('/t', {'/iocs_sim'}) == []  # outside a round: asked again
    assert node.queries == 3
