"""Writing rosbag2 bags (MCAP by default, or sqlite3) with metadata.yaml, via rosbags' writer.

Messages go in as raw CDR (what an rclpy raw subscription delivers) or as rosbags objects
(serialised here). Each topic's message definition and RIHS01 hash come from the shared
typestore, which knows the Jazzy standard types and our perception_msgs, so the files carry
full schemas (Foxglove, `ros2 bag info`, rosbags can all decode them).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from perception_nodes.bag.reader import BagError
from perception_nodes.bag.types import ensure_type, typestore

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
# Jazzy's rosbag2 writes metadata version 9 (QoS policies as names).
METADATA_VERSION = 9


def reliable_qos(depth: int = 10) -> Qos:
    """The QoS a player should offer for a recorded topic (reliable, volatile, keep last)."""
    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


class BagWriter:
    """A new rosbag2 bag. `add_topic` then `write`; `close` writes metadata.yaml. Context manager."""

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        if storage not in STORAGES:
            raise BagError(f"bag {path}: unknown storage '{storage}' (choose {', '.join(STORAGES)})")
        self.path = Path(path).expanduser()
        if self.path.exists():
            raise BagError(f"bag {self.path} exists already; not overwriting it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self._writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos: Qos | None = None) -> None:
        """Register a topic once; its type must be known (standard, perception_msgs, or a share/ .msg)."""
        if topic in self._connections:
            return
        try:
            ensure_type(msgtype)
        except KeyError as error:
            raise BagError(f"bag {self.path}: cannot record {topic}: {error}") from error
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(), offered_qos_profiles=[qos or reliable_qos()])
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, message: bytes | memoryview | Any) -> None:
        """Write raw CDR bytes, or a rosbags message object (serialised with the typestore)."""
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"bag {self.path}: topic {topic} was not added")
        if not isinstance(message, (bytes, bytearray, memoryview)):
            message = typestore().serialize_cdr(message, connection.msgtype)
        self._writer.write(connection, int(timestamp_ns), message)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the storage file and write metadata.yaml (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
