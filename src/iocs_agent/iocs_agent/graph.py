"""Who publishes on a topic, from the ROS graph: the one check of "only the run's nodes publish here".

Fast DDS in the PyPI wheels has no DDS-Security, so anyone on the domain can publish on any topic,
and rclpy 7.1.6 tells a subscriber nothing about the publisher of a message. What the graph does
give is every publisher's node name, namespace and GID per topic: nodes and the orchestrator compare
those with the publishers the run expects and treat anyone else as a fault.
"""

from __future__ import annotations

from collections.abc import Collection

from rclpy.node import Node

from iocs_agent.names import full_node_name


def unexpected_publishers(node: Node, topic: str, allowed: Collection[str]) -> list[str]:
    """Publishers of ``topic`` (``full name (gid ...)``) that are not in ``allowed`` (fully qualified names)."""
    out = []
    for info in node.get_publishers_info_by_topic(topic):
        full = full_node_name(info.node_name, info.node_namespace)
        if full not in allowed:
            gid = '.'.join(f'{x:02x}' for x in info.endpoint_gid)
            out.append(f'{full} (gid {gid})')
    return out
