"""Who publishes on a topic, from the ROS graph: the one check of "only the run's nodes publish here".

Fast DDS in the PyPI wheels has no DDS-Security, so anyone on the domain can publish on any topic,
and rclpy 7.1.6 tells a subscriber nothing about the publisher of a message. What the graph does
give is every publisher's node name, namespace and GID per topic: nodes and the orchestrator compare
those with the publishers the run expects and treat anyone else as a fault.

Discovery delivers a publisher's endpoint before its participant's node names, so for a moment a
run's own publisher shows as ``_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_``. Such a publisher
counts as a stranger only when its name is still unknown after a grace period (a plain DDS program
without ROS node names stays unknown for good).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from typing import Any

from rclpy.node import Node

from iocs_agent.names import full_node_name

# s a publisher may stay nameless before it counts as a stranger: longer than Fast DDS's 20 s lease,
# because the endpoints of a killed (and restarted) agent linger nameless until their lease ends.
UNKNOWN_NAME_GRACE = 25.0
_UNKNOWN = '_NODE_NAME_UNKNOWN_'


class PublisherWatch:
    """Finds publishers of a topic that are not in the allowed set (fully qualified node names)."""

    def __init__(self, node: Node, grace: float = UNKNOWN_NAME_GRACE,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.node = node
        self.grace = grace
        self.clock = clock
        self._nameless_since: dict[tuple[str, str], float] = {}
        self._round: dict[str, list[Any]] | None = None

    @contextmanager
    def round(self) -> Iterator[None]:
        """Within it, each topic's publishers are asked of the graph once, however many callers check it."""
        self._round = {}
        try:
            yield
        finally:
            self._round = None

    def _publishers(self, topic: str) -> list[Any]:
        if self._round is None:
            return self.node.get_publishers_info_by_topic(topic)
        infos = self._round.get(topic)
        if infos is None:
            infos = self._round[topic] = self.node.get_publishers_info_by_topic(topic)
        return infos

    def strangers(self, topic: str, allowed: Collection[str]) -> list[str]:
        """``full name (gid ...)`` of every publisher of ``topic`` that is not allowed."""
        now = self.clock()
        out = []
        for info in self._publishers(topic):
            full = full_node_name(info.node_name, info.node_namespace)
            if info.node_name == _UNKNOWN:
                gid = _gid(info)
                first = self._nameless_since.setdefault((topic, gid), now)
                if now - first < self.grace:
                    continue
                full = f'a DDS participant without ROS node names, for {now - first:.0f} s'
            if full not in allowed:
                out.append(f'{full} (gid {_gid(info)})')
        return out


def _gid(info: Any) -> str:
    return '.'.join(f'{x:02x}' for x in info.endpoint_gid)
