"""``iocs replay BAG``: republish a recorded run into ROS with its original timing.

Parameters (ROS) / options (CLI):
    bag (str): bag directory or .mcap file (complete or cut short).
    rate (float, default 1.0): 2.0 plays twice as fast.
    start_offset (float, s, default 0): skip the first seconds of the recording.
    loop (bool, default false): start again at the end.
    topics (string array, default all): only these topics.
    clock (bool, default true): publish /clock from the recording's timeline when the bag has none.
    delay (float, s, default 0.5): wait before playing, so that subscribers can match.

Messages go out as the recorded bytes, each topic with the QoS its publishers offered (reliable or
best effort, transient local or volatile), on a thread that sleeps until each message is due.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from iocs_agent import names, qos
from iocs_agent.conversions import ns_to_stamp
from iocs_agent.spin import run_node
from iocs_bringup.bag import BagError
from iocs_bringup.bagread import BagContents, TopicQos, read_bag
from iocs_bringup.recorder import message_class


def schedule(contents: BagContents, selected: set[str] | None,
             start_offset: float) -> list[tuple[float, str, bytes, int]]:
    """``(seconds after the start, topic, bytes, recorded time ns)`` of every message to play, in order."""
    chosen = [m for m in contents.messages if selected is None or m[0] in selected]
    if not chosen:
        return []
    first = contents.messages[0][1] + int(start_offset * 1e9)
    return [((t - first) / 1e9, topic, data, t) for topic, t, data in chosen if t >= first]


def qos_of(recorded: TopicQos) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(recorded.depth, 10),
        reliability=ReliabilityPolicy.RELIABLE if recorded.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if recorded.transient_local else DurabilityPolicy.VOLATILE,
    )


class ReplayNode(Node):
    """Plays a bag; :attr:`finished` is set when the last message has gone out (without loop)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('iocs_replay', **node_kwargs)
        d = ParameterDescriptor
        self.declare_parameter('bag', '', d(description='bag directory or .mcap file'))
        self.declare_parameter('rate', 1.0, d(description='playback speed factor'))
        self.declare_parameter('start_offset', 0.0, d(description='seconds of the recording to skip'))
        self.declare_parameter('loop', False, d(description='start again at the end'))
        self.declare_parameter('topics', [''], d(description='topics to play (default: all)'))
        self.declare_parameter('clock', True, d(description='publish /clock when the bag has none'))
        self.declare_parameter('delay', 0.5, d(description='seconds to wait before playing, for subscribers to match'))
        path = str(self.get_parameter('bag').value)
        if not path:
            raise ValueError('parameter bag is not set')
        self.rate = float(self.get_parameter('rate').value)
        if not self.rate > 0:
            raise ValueError(f'rate must be positive, got {self.rate}')
        self.loop = bool(self.get_parameter('loop').value)
        try:
            contents = read_bag(path)
        except BagError as exc:
            raise ValueError(str(exc)) from None
        if contents.note:
            self.get_logger().warning(contents.note)
        wanted = [t for t in self.get_parameter('topics').value if t]
        unknown = sorted(set(wanted) - set(contents.topics))
        if unknown:
            raise ValueError(f'{path}: no such topics in the bag: {unknown} (it has {sorted(contents.topics)})')
        self.plan = schedule(contents, set(wanted) if wanted else None, float(self.get_parameter('start_offset').value))
        if not self.plan:
            raise ValueError(f'{path}: nothing to play')
        self.publishers_by_topic = {}
        for topic in sorted({p[1] for p in self.plan}):
            self.publishers_by_topic[topic] = self.create_publisher(
                message_class(contents.topics[topic]), topic, qos_of(contents.qos.get(topic, TopicQos())))
        self.clock_pub = None
        if bool(self.get_parameter('clock').value) and names.CLOCK_TOPIC not in contents.topics:
            self.clock_pub = self.create_publisher(Clock, names.CLOCK_TOPIC, qos.CLOCK_QOS)
        self.finished = threading.Event()
        self._stop = threading.Event()
        self.played = 0
        self.get_logger().info(f'playing {len(self.plan)} messages on {len(self.publishers_by_topic)} topics, '
                               f'{self.plan[-1][0]:.1f} s at rate {self.rate}')
        self.delay = float(self.get_parameter('delay').value)
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()

    def _play(self) -> None:
        if self._stop.wait(self.delay):
            return
        while not self._stop.is_set():
            start = time.monotonic()
            for offset, topic, data, recorded_ns in self.plan:
                delay = start + offset / self.rate - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
                try:
                    if self.clock_pub is not None:
                        self.clock_pub.publish(Clock(clock=ns_to_stamp(recorded_ns)))
                    self.publishers_by_topic[topic].publish(data)
                except Exception:  # the context went away (shutdown) while playing
                    return
                self.played += 1
            if not self.loop:
                self.finished.set()
                self.get_logger().info(f'replay finished: {self.played} messages')
                return

    def shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    """``python -m iocs_bringup.replay --ros-args -p bag:=DIR [-p rate:=2.0] ...``; exits when done."""
    def factory() -> ReplayNode:
        node = ReplayNode()

        def stop_when_done() -> None:
            if node.finished.is_set():
                raise KeyboardInterrupt
        node.create_timer(0.1, stop_when_done)
        return node
    return run_node(factory, 'iocs-replay', args)


if __name__ == '__main__':
    sys.exit(main())
