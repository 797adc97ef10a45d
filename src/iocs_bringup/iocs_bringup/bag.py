"""rosbag2 MCAP bags of iocs runs, written with rosbags, that survive a killed recorder.

rosbags writes ``metadata.yaml`` and the MCAP summary only on close, and keeps the open chunk in
memory. :class:`BagWriter` therefore closes the chunk and flushes the file every ``flush_period``
seconds: a writer killed with SIGKILL leaves every message but those of the last period in
complete chunks, which an MCAP stream reader (the ``mcap`` package) still reads.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable
from pathlib import Path

from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

IOCS_MESSAGES = ('AgentState', 'FormationPhase', 'FormationGoal')


class BagError(RuntimeError):
    """A bag that cannot be written or a type that cannot be resolved."""


def iocs_msgs_dir() -> Path:
    """The installed ``share/iocs_msgs/msg`` directory (ament prefixes, then this Python's prefix)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p] + [sys.prefix]
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / 'iocs_msgs' / 'msg'
        if (candidate / 'AgentState.msg').is_file():
            return candidate
    raise BagError(f'iocs_msgs message files not found under {prefixes}; run the bootstrap (make setup)')


def iocs_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with the iocs_msgs types registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    folder = iocs_msgs_dir()
    types = {}
    for name in IOCS_MESSAGES:
        types.update(get_types_from_msg((folder / f'{name}.msg').read_text(), f'iocs_msgs/msg/{name}'))
    store.register(types)
    return store


def make_qos(reliable: bool, transient_local: bool, depth: int) -> Qos:
    """A rosbags QoS record (what the publishers offered)."""
    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


class BagWriter:
    """A rosbag2 MCAP bag that is flushed periodically.

    Args:
        path: bag directory to create (must not exist).
        flush_period: at most this long [s] between flushes of complete chunks.
    """

    def __init__(self, path: str | Path, flush_period: float = 0.5, typestore: Typestore | None = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; a bag is never overwritten')
        self.typestore = typestore or iocs_typestore()
        self.flush_period = flush_period
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._last_flush = time.monotonic()
        self.count = 0

    def add_topic(self, topic: str, msgtype: str, offered_qos: Iterable[Qos] = ()) -> Connection:
        """Register a topic; ``msgtype`` like ``geometry_msgs/msg/PoseStamped``."""
        if msgtype not in self.typestore.fielddefs:
            raise BagError(f'unknown message type {msgtype!r} for {topic}')
        conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                           offered_qos_profiles=list(offered_qos))
        self._connections[topic] = conn
        return conn

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Write one CDR-serialised message (as rclpy delivers it with ``raw=True``)."""
        self._writer.write(self._connections[topic], timestamp_ns, data)
        self.count += 1
        if time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Put every message written so far into a complete chunk on disk."""
        storage = self._writer.storage
        # rosbags has no public flush: close its pending chunk and flush the file.
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()
            storage.bio.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the bag: summary, index and metadata.yaml."""
        self._writer.close()
