"""The recorder node: every listed topic into one MCAP bag, with the QoS its publishers offer.

Parameters:
    bag_path (str): bag directory to create. Required.
    topics (string array): ``topic=package/msg/Type`` entries. Required.
    flush_period (float, s, default 0.5): a SIGKILL loses at most about this much (and ``take_period``).
    take_period (float, s, default 0.02): how often the messages that arrived are taken and written.
        It changes no stamp, only how many messages are taken at once.

A topic is subscribed once it has publishers, with their QoS (reliable only if all publishers are,
transient local only if all are), so that a best-effort camera and a latched goal are both recorded.
Messages are written as the serialised bytes that arrive, stamped with the time DDS received them
(never earlier than the topic's message before: a message repaired after a later one keeps its place).

The recorder node is not spun: its subscriptions keep what arrives (depth 1000 each), and a timer of
a second node, ``iocs_recorder_loop``, takes it all every ``take_period``. A callback per message cost
a quarter more CPU per message (the executor woke for each); at 64 agents free-running the recorder
takes 9600 messages a second.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from iocs_agent import names, qos
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, run_node
from iocs_bringup.bag import BagError, BagWriter, make_qos

NODE_NAME = names.RECORDER_NODE
LOOP_NODE_NAME = NODE_NAME + '_loop'
_DEPTH = 1000
_SUBSCRIBE_PERIOD = 0.05  # s between looks for publishers of the topics not yet subscribed


def message_class(msgtype: str) -> type:
    """The rclpy class of ``package/msg/Type``."""
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def parse_topics(entries: list[str]) -> dict[str, str]:
    """``['/a=pkg/msg/T', ...]`` -> ``{'/a': 'pkg/msg/T'}``; raises ValueError on a bad entry."""
    out = {}
    for entry in entries:
        topic, sep, msgtype = entry.partition('=')
        if not sep or not topic.startswith('/') or msgtype.count('/') != 2:
            raise ValueError(f'topics: {entry!r} is not of the form /topic=package/msg/Type')
        out[topic] = msgtype
    return out


class RecorderNode(Node):
    """Records topics to an MCAP bag; not spun (:class:`RecorderLoop` calls it)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('bag_path', '', ParameterDescriptor(description='bag directory to create'))
        self.declare_parameter('topics', [''], ParameterDescriptor(description='topic=package/msg/Type entries'))
        self.declare_parameter('flush_period', 0.5, ParameterDescriptor(description='seconds between flushes'))
        self.declare_parameter('take_period', 0.02, ParameterDescriptor(
            description='seconds between takes of the messages that arrived'))
        path = str(self.get_parameter('bag_path').value)
        if not path:
            raise ValueError('parameter bag_path is not set')
        self.wanted = parse_topics([t for t in self.get_parameter('topics').value if t])
        if not self.wanted:
            raise ValueError('parameter topics is empty')
        self.take_period = float(self.get_parameter('take_period').value)
        if not 0.0 < self.take_period <= 1.0:
            raise ValueError(f'parameter take_period must be in (0, 1] s, not {self.take_period}')
        try:
            self.bag = BagWriter(path, float(self.get_parameter('flush_period').value))
        except BagError as exc:
            raise ValueError(str(exc)) from None
        for msgtype in set(self.wanted.values()):
            message_class(msgtype)  # fail now on a type that does not import
        self._topic_subs: dict[str, Any] = {}
        self._last_stamp: dict[str, int] = {}  # topic -> the stamp [ns] of its newest message written
        self.get_logger().info(f'recording {len(self.wanted)} topics to {path}')

    @property
    def subscribed(self) -> set[str]:
        """The topics subscribed so far."""
        return set(self._topic_subs)

    @property
    def all_subscribed(self) -> bool:
        return len(self._topic_subs) == len(self.wanted)

    def subscribe_new(self) -> None:
        """Subscribe to each wanted topic that has publishers now, with their QoS."""
        for topic, msgtype in self.wanted.items():
            if topic in self._topic_subs:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            depth = max(i.qos_profile.depth for i in infos)
            profile = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=_DEPTH,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.bag.add_topic(topic, msgtype, [make_qos(reliable, latched, depth)])
            # Taken by take_all, never by an executor: the callback is never called.
            self._topic_subs[topic] = self.create_subscription(
                message_class(msgtype), topic, _never_called, profile, raw=True, event_callbacks=qos.no_sub_events())

    def take_all(self) -> int:
        """Write every message that arrived since the last call, each stamped with the time DDS received
        it [ns, system clock], in that order within the call; returns how many.

        A topic's stamps never decrease: DDS stamps a message when it enters the reader's queue, so one
        that was lost and repaired after a later one got the earlier stamp; it keeps its place (the
        readers of a lock-step bag take a topic's j-th message for tick j) with its predecessor's stamp.
        """
        batch: list[tuple[int, str, bytes]] = []
        for topic, sub in self._topic_subs.items():
            handle, msg_type = sub.handle, sub.msg_type
            last = self._last_stamp.get(topic, 0)
            while (taken := handle.take_message(msg_type, True)) is not None:
                last = max(last, taken[1]['received_timestamp'])
                batch.append((last, topic, taken[0]))
            self._last_stamp[topic] = last
        batch.sort(key=lambda m: m[0])  # stable: a topic's equal stamps keep their order
        for stamp_ns, topic, data in batch:
            self.bag.write(topic, stamp_ns, data)
        return len(batch)

    def shutdown(self) -> None:
        """Write what has arrived and close the bag (summary and metadata.yaml); on SIGINT/SIGTERM."""
        try:
            self.take_all()
        finally:
            self.bag.close()
        self.get_logger().info(f'closed the bag: {self.bag.count} messages')


def _never_called(_data: bytes) -> None:
    raise AssertionError('the recorder takes its messages itself (RecorderNode.take_all)')


class RecorderLoop(Node):
    """Drives a :class:`RecorderNode`: its timers subscribe, take and flush (the node spun in its place)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(LOOP_NODE_NAME, **{**NODE_DEFAULTS, **node_kwargs})
        try:
            self.recorder = RecorderNode(context=self.context)
        except BaseException:
            self.destroy_node()
            raise
        rec = self.recorder
        self._subscribe = self.create_timer(_SUBSCRIBE_PERIOD, self._subscribe_new)
        self.create_timer(rec.take_period, rec.take_all)
        self.create_timer(rec.bag.flush_period, rec.bag.flush)

    def _subscribe_new(self) -> None:
        self.recorder.subscribe_new()
        if self.recorder.all_subscribed:
            self._subscribe.cancel()

    def shutdown(self) -> None:
        try:
            self.recorder.shutdown()
        finally:
            self.recorder.destroy_node()


def main(args: list[str] | None = None) -> int:
    """``iocs-recorder --ros-args -p bag_path:=DIR -p topics:="[...]"``."""
    return run_node(RecorderLoop, 'iocs-recorder', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
