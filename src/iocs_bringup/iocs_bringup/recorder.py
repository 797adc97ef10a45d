"""The recorder node: every listed topic into one MCAP bag, with the QoS its publishers offer.

Parameters:
    bag_path (str): bag directory to create. Required.
    topics (string array): ``topic=package/msg/Type`` entries. Required.
    flush_period (float, s, default 0.5): a SIGKILL loses at most about this much.

A topic is subscribed once it has publishers, with their QoS (reliable only if all publishers are,
transient local only if all are), so that a best-effort camera and a latched goal are both recorded.
Messages are written as the serialised bytes that arrive, stamped with their receive time.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from iocs_agent import names, qos
from iocs_agent.spin import LEAN_EXECUTOR, NODE_DEFAULTS, clock_ns, run_node
from iocs_bringup.bag import BagError, BagWriter, make_qos

NODE_NAME = names.RECORDER_NODE
_DEPTH = 1000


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
    """Records topics to an MCAP bag."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{**NODE_DEFAULTS, **node_kwargs})
        self.declare_parameter('bag_path', '', ParameterDescriptor(description='bag directory to create'))
        self.declare_parameter('topics', [''], ParameterDescriptor(description='topic=package/msg/Type entries'))
        self.declare_parameter('flush_period', 0.5, ParameterDescriptor(description='seconds between flushes'))
        path = str(self.get_parameter('bag_path').value)
        if not path:
            raise ValueError('parameter bag_path is not set')
        self.wanted = parse_topics([t for t in self.get_parameter('topics').value if t])
        if not self.wanted:
            raise ValueError('parameter topics is empty')
        try:
            self.bag = BagWriter(path, float(self.get_parameter('flush_period').value))
        except BagError as exc:
            raise ValueError(str(exc)) from None
        for msgtype in set(self.wanted.values()):
            message_class(msgtype)  # fail now on a type that does not import
        self._topic_subs: dict[str, Any] = {}
        self._now_ns = clock_ns(self)
        self._poll = self.create_timer(0.05, self._subscribe_new)
        self.create_timer(self.bag.flush_period, self.bag.flush)
        self.get_logger().info(f'recording {len(self.wanted)} topics to {path}')

    def _subscribe_new(self) -> None:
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
            self._topic_subs[topic] = self.create_subscription(
                message_class(msgtype), topic, lambda data, t=topic: self._on_message(t, data), profile, raw=True,
                event_callbacks=qos.no_sub_events())
        if len(self._topic_subs) == len(self.wanted):
            self._poll.cancel()

    def _on_message(self, topic: str, data: bytes) -> None:
        self.bag.write(topic, self._now_ns(), data)

    def shutdown(self) -> None:
        """Close the bag (summary and metadata.yaml); called on SIGINT/SIGTERM."""
        self.bag.close()
        self.get_logger().info(f'closed the bag: {self.bag.count} messages')


def main(args: list[str] | None = None) -> int:
    """``iocs-recorder --ros-args -p bag_path:=DIR -p topics:="[...]"``."""
    return run_node(RecorderNode, 'iocs-recorder', args, executor=LEAN_EXECUTOR)


if __name__ == '__main__':
    sys.exit(main())
