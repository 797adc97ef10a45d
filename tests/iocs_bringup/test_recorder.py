"""The recorder node takes what arrived itself: every message, stamped with the time DDS received it
(not when it was taken), in that order across topics, a topic's stamps never going back; a bad take
period is refused."""

from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from iocs_agent.conversions import pose_to_bytes
from iocs_agent.wire import decode_pose_stamped
from iocs_bringup.bagread import read_bag
from iocs_bringup.recorder import RecorderNode

TOPICS = ['/a=geometry_msgs/msg/PoseStamped', '/b=geometry_msgs/msg/PoseStamped', '/c=std_msgs/msg/String']


def recorder(context, bag, **parameters) -> RecorderNode:
    overrides = [Parameter('bag_path', value=str(bag)), Parameter('topics', value=TOPICS),
                 *(Parameter(k, value=v) for k, v in parameters.items())]
    return RecorderNode(context=context, parameter_overrides=overrides)


def test_messages_are_stamped_when_they_arrived_and_written_in_that_order_across_topics(context, tmp_path):
    rec = recorder(context, tmp_path / 'bag')
    source = Node('source', context=context)
    try:
        pubs = {t: source.create_publisher(PoseStamped, t, 10) for t in ('/a', '/b')}
        deadline = time.monotonic() + 120
        while len(rec.subscribed) < 2:
            rec.subscribe_new()
            assert time.monotonic() < deadline, 'the recorder did not subscribe'
            time.sleep(0.01)
        assert rec.subscribed == {'/a', '/b'} and not rec.all_subscribed  # /c has no publisher yet
        while not all(p.get_subscription_count() for p in pubs.values()):
            assert time.monotonic() < deadline, 'the recorder did not match'
            time.sleep(0.01)
        first_sent = time.time_ns()
        for k in range(10):  # alternately on two topics
            msg = PoseStamped()
            msg.header.frame_id = str(k)
            pubs['/a' if k % 2 else '/b'].publish(msg)
        assert all(p.wait_for_all_acked() for p in pubs.values())  # in the recorder's history, not yet taken
        taken_from = time.time_ns()
        assert rec.take_all() == 10
        assert rec.take_all() == 0
    finally:
        rec.shutdown()
        source.destroy_node()
        rec.destroy_node()
    bag = read_bag(tmp_path / 'bag')
    assert bag.complete
    frames = [decode_pose_stamped(data).frame_id for _, _, data in bag.messages]
    assert frames == [str(k) for k in range(10)]
    assert [topic for topic, _, _ in bag.messages] == ['/b', '/a'] * 5
    stamps = [stamp for _, stamp, _ in bag.messages]
    assert all(first_sent <= s < taken_from for s in stamps), (first_sent, stamps, taken_from)


def test_what_arrived_before_the_end_is_written_at_shutdown(context, tmp_path):
    rec = recorder(context, tmp_path / 'bag')
    source = Node('source', context=context)
    try:
        pub = source.create_publisher(String, '/c', 10)
        deadline = time.monotonic() + 120
        while '/c' not in rec.subscribed or not pub.get_subscription_count():
            rec.subscribe_new()
            assert time.monotonic() < deadline, 'the recorder did not subscribe'
            time.sleep(0.01)
        pub.publish(String(data='last words'))
        assert pub.wait_for_all_acked()
    finally:
        rec.shutdown()  # no take before: shutdown takes it
        source.destroy_node()
        rec.destroy_node()
    bag = read_bag(tmp_path / 'bag')
    assert bag.complete and [topic for topic, _, _ in bag.messages] == ['/c']


@pytest.mark.parametrize('period', [0.0, -0.02, 2.0])
def test_a_take_period_out_of_range_is_refused(context, tmp_path, period):
    with pytest.raises(ValueError, match='take_period'):
        recorder(context, tmp_path / 'bag', take_period=period)


class _Repaired:
    """A subscription whose second message DDS received before its first (the first was lost and repaired)."""

    msg_type = PoseStamped

    def __init__(self, messages: list[tuple[bytes, int]]) -> None:
        self.handle = self
        self._messages = list(messages)

    def take_message(self, _msg_type, _raw):
        if not self._messages:
            return None
        data, received = self._messages.pop(0)
        return data, {'received_timestamp': received}


def test_a_message_repaired_after_a_later_one_keeps_its_place_in_its_topic(context, tmp_path):
    """The readers of a lock-step bag take a topic's j-th command for tick j: stamps never go back."""
    rec = recorder(context, tmp_path / 'bag')
    try:
        rec.bag.add_topic('/a', 'geometry_msgs/msg/PoseStamped', [])
        first, second = (pose_to_bytes(np.array([float(k), 0.0, 0.0]), k) for k in (1, 2))
        rec._topic_subs['/a'] = _Repaired([(first, 2_000), (second, 1_000)])
        assert rec.take_all() == 2
        rec._topic_subs['/a'] = _Repaired([(pose_to_bytes(np.zeros(3), 3), 1_500)])  # the next take, earlier still
        assert rec.take_all() == 1
    finally:
        rec.shutdown()
        rec.destroy_node()
    messages = [(topic, stamp, decode_pose_stamped(data).stamp_ns) for topic, stamp, data in
                read_bag(tmp_path / 'bag').messages]
    assert messages == [('/a', 2_000, 1), ('/a', 2_000, 2), ('/a', 2_000, 3)]
