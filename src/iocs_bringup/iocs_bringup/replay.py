"""``iocs replay BAG``: republish a recorded run into ROS with its original timing.

Parameters (ROS) / options (CLI):
    bag (str): bag directory or .mcap file (complete or cut short).
    rate (float, default 1.0): 2.0 plays twice as fast.
    start_offset (float, s, default 0): skip the first seconds of the recording.
    loop (bool, default false): start again at the end.
    topics (string array, default all): only these topics.
    clock (bool, default true): publish /clock from the recording's timeline when the bag has none.
    wait_for (string array, default none): before the first message, wait until each of these
        played topics has a subscriber matched to the replay's publisher (``*``: every played topic),
        like rosbag's ``--wait-for-subscribers``; without it, messages sent before a subscriber has
        matched are lost to it.
    wait_timeout (float, s, default 60): give up (exit code 2, nothing played) when the subscribers
        of ``wait_for`` have not matched by then; 0 waits for ever.
    delay (float, s, default 0.5): wait this long before playing (after ``wait_for`` is satisfied), so
        that the subscribers' side of discovery finishes too.

Messages go out as the recorded bytes, each topic with the QoS its publishers offered (reliable or
best effort, transient local or volatile), on a thread that sleeps until each message is due.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

import numpy as np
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
        self.declare_parameter('wait_for', [''], d(description='played topics that need a matched subscriber before '
                                                              'the first message (* = every played topic)'))
        self.declare_parameter('wait_timeout', 60.0, d(description='seconds to wait for wait_for (0: for ever)'))
        self.declare_parameter('delay', 0.5, d(description='seconds to wait before playing, after wait_for'))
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
        wait_for = [t for t in self.get_parameter('wait_for').value if t]
        self.wait_for = sorted(self.publishers_by_topic) if '*' in wait_for else wait_for
        not_played = sorted(set(self.wait_for) - set(self.publishers_by_topic))
        if not_played:
            raise ValueError(f'wait_for: {not_played} are not played (played: {sorted(self.publishers_by_topic)})')
        self.wait_timeout = float(self.get_parameter('wait_timeout').value)
        if self.wait_timeout < 0:
            raise ValueError(f'wait_timeout must not be negative, got {self.wait_timeout}')
        self.finished = threading.Event()
        self.error = ''  # set when the replay gave up (the process then exits with code 2)
        self._stop = threading.Event()
        self.played = 0
        self.lateness = np.zeros(0)
        self.get_logger().info(f'playing {len(self.plan)} messages on {len(self.publishers_by_topic)} topics, '
                               f'{self.plan[-1][0]:.1f} s at rate {self.rate}')
        self.delay = float(self.get_parameter('delay').value)
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()

    def _wait_for_subscribers(self) -> bool:
        """Until every ``wait_for`` topic has a matched subscriber; False on timeout or stop."""
        if not self.wait_for:
            return True
        self.get_logger().info(f'waiting for a subscriber on {", ".join(self.wait_for)}'
                               + (f' (up to {self.wait_timeout:g} s)' if self.wait_timeout else ''))
        deadline = time.monotonic() + self.wait_timeout if self.wait_timeout else math.inf
        while True:
            missing = [t for t in self.wait_for if self.publishers_by_topic[t].get_subscription_count() == 0]
            if not missing:
                self.get_logger().info(f'subscribers matched: playing in {self.delay:g} s')
                return True
            if time.monotonic() >= deadline:
                self.error = (f'no subscriber matched on {", ".join(missing)} within {self.wait_timeout:g} s: nothing '
                              'was played (start the subscribers first, or raise --wait-timeout)')
                self.get_logger().error(self.error)
                self.finished.set()
                return False
            if self._stop.wait(0.01):
                return False

    def _play(self) -> None:
        if not self._wait_for_subscribers() or self._stop.wait(self.delay):
            return
        while not self._stop.is_set():
            start = time.monotonic()
            self.lateness = np.zeros(len(self.plan))  # s after its due time that each message went out
            for index, (offset, topic, data, recorded_ns) in enumerate(self.plan):
                due = start + offset / self.rate
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
                try:
                    if self.clock_pub is not None:
                        self.clock_pub.publish(Clock(clock=ns_to_stamp(recorded_ns)))
                    self.publishers_by_topic[topic].publish(data)
                except Exception:  # the context went away (shutdown) while playing
                    return
                self.lateness[index] = time.monotonic() - due
                self.played += 1
            if not self.loop:
                late = self.lateness * 1e3
                self.get_logger().info(
                    f'replay finished: {self.played} messages, published late by p50 {np.percentile(late, 50):.1f} ms, '
                    f'p95 {np.percentile(late, 95):.1f} ms, max {late.max():.1f} ms')
                self.finished.set()
                return

    def done(self) -> bool:
        """Whether the replay has ended (played once without ``loop``, or failed): the process then exits."""
        return self.finished.is_set()

    def shutdown(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    """``python -m iocs_bringup.replay --ros-args -p bag:=DIR [-p rate:=2.0] ...``; exits when done."""
    made: list[ReplayNode] = []

    def factory() -> ReplayNode:
        made.append(ReplayNode())
        return made[-1]
    code = run_node(factory, 'iocs-replay', args)
    if made and made[0].error:
        print(f'iocs-replay: {made[0].error}', file=sys.stderr)
        return 2
    return code


if __name__ == '__main__':
    sys.exit(main())
