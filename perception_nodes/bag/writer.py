"""Writing rosbag2 bags (MCAP by default, or sqlite3) with metadata.yaml, crash-safe and split as rosbag2 does.

Messages go in as raw CDR (what an rclpy raw subscription delivers) or as rosbags objects
(serialised here). Each topic's message definition and RIHS01 hash come from the shared
typestore, which knows the Jazzy standard types and our perception_msgs, so the files carry
full schemas (Foxglove, `ros2 bag info`, rosbags can all decode them).

Crash safety: nothing a message waits for stays in memory longer than `flush_interval_s` once the
next write or flush_if_due() comes (an MCAP chunk is written, a sqlite3 transaction committed); a
killed writer leaves no metadata.yaml, and `perception bag recover` (bag/recover.py) rebuilds the bag
from what was flushed. Splitting: a new file when the current one has reached `max_bag_size` bytes or
spans `max_bag_duration_s` of log time (0 = never), named and listed as rosbag2 does (bag/layout.py).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rosbags.rosbag2.metadata import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from perception_nodes.bag.layout import FileStats, TopicDef, storage_file_name, write_metadata
from perception_nodes.bag.reader import BagError
from perception_nodes.bag.storage import CHUNK_SIZE, COMPRESSIONS, STORAGE_FILES
from perception_nodes.bag.types import ensure_type, typestore

STORAGES = tuple(STORAGE_FILES)
__all__ = ["BagWriter", "STORAGES", "check_compression", "reliable_qos", "topic_def"]


def reliable_qos(depth: int = 10) -> Qos:
    """The QoS a player should offer for a recorded topic (reliable, volatile, keep last)."""
    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


def topic_def(topic: str, msgtype: str, qos: Qos | None = None) -> TopicDef:
    """A topic of a known type (standard, perception_msgs, or a share/ .msg) with its schema and hash."""
    ensure_type(msgtype)
    msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return TopicDef(topic, msgtype, msgdef, typestore().hash_rihs01(msgtype), (qos or reliable_qos(),))


def check_compression(storage: str, compression: str) -> str:
    """The compression name to use ('' means none); ValueError naming the choices."""
    compression = compression or "none"
    if compression not in COMPRESSIONS:
        raise ValueError(f"unknown compression '{compression}' (choose {', '.join(COMPRESSIONS)})")
    if storage != "mcap" and compression != "none":
        raise ValueError(f"compression {compression} applies to MCAP chunks; {storage} files are not compressed")
    return compression


class BagWriter:
    """A new rosbag2 bag. `add_topic` then `write`; `close` writes metadata.yaml. Context manager."""

    def __init__(self, path: str | Path, storage: str = "mcap", compression: str = "none",
                 flush_interval_s: float = 1.0, max_bag_size: int = 0, max_bag_duration_s: float = 0.0,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path).expanduser()
        if storage not in STORAGE_FILES:
            raise BagError(f"bag {self.path}: unknown storage '{storage}' (choose {', '.join(STORAGES)})")
        try:
            self.compression = check_compression(storage, compression)
        except ValueError as error:
            raise BagError(f"bag {self.path}: {error}") from None
        if self.path.exists():
            raise BagError(f"bag {self.path} exists already; not overwriting it")
        self.path.mkdir(parents=True)
        self.storage = storage
        self.flush_interval_s = float(flush_interval_s)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(max_bag_duration_s * 1e9)
        self.chunk_size = int(chunk_size)
        self._topics: dict[str, TopicDef] = {}
        self._closed: list[FileStats] = []
        self._file: Any = self._open_file()
        self._oldest_unflushed: float | None = None  # monotonic time of the first message since the last flush
        self.counts: dict[str, int] = {}

    def _open_file(self) -> Any:
        path = storage_file_name(self.path, len(self._closed), self.storage)
        return STORAGE_FILES[self.storage](path, self.compression, self.chunk_size)

    @property
    def files(self) -> list[Path]:
        """The storage files so far, in split order."""
        return [f.path for f in self._closed] + ([self._file.stats.path] if self._file is not None else [])

    def add_topic(self, topic: str, msgtype: str, qos: Qos | None = None) -> None:
        """Register a topic once; its type must be known (standard, perception_msgs, or a share/ .msg)."""
        if topic in self._topics:
            return
        try:
            definition = topic_def(topic, msgtype, qos)
        except KeyError as error:
            raise BagError(f"bag {self.path}: cannot record {topic}: {error}") from error
        self._topics[topic] = definition
        self._file.add_topic(definition)
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, message: bytes | memoryview | Any) -> None:
        """Write raw CDR bytes, or a rosbags message object (serialised with the typestore)."""
        definition = self._topics.get(topic)
        if definition is None or self._file is None:
            raise BagError(f"bag {self.path}: topic {topic} was not added" if self._file is not None
                           else f"bag {self.path} is closed")
        if not isinstance(message, (bytes, bytearray, memoryview)):
            message = typestore().serialize_cdr(message, definition.msgtype)
        timestamp_ns = int(timestamp_ns)
        if self._split_due(timestamp_ns):
            self._split()
        self._file.write(topic, timestamp_ns, bytes(message))
        self.counts[topic] += 1
        if self._oldest_unflushed is None:
            self._oldest_unflushed = time.monotonic()
        self.flush_if_due()

    def _split_due(self, timestamp_ns: int) -> bool:
        stats = self._file.stats
        if not stats.count:  # every file holds at least one message
            return False
        too_big = self.max_bag_size > 0 and self._file.size >= self.max_bag_size
        too_long = self.max_bag_duration_ns > 0 and timestamp_ns - stats.start_ns >= self.max_bag_duration_ns
        return too_big or too_long

    def _split(self) -> None:
        self._file.close()
        self._closed.append(self._file.stats)
        self._file = self._open_file()
        for definition in self._topics.values():
            self._file.add_topic(definition)
        self._oldest_unflushed = None

    def flush_if_due(self) -> bool:
        """Flush when a message has waited flush_interval_s; a recorder calls this on a timer too, so a
        quiet topic's last messages reach the file without a next one. True when it flushed."""
        if self._oldest_unflushed is None or time.monotonic() - self._oldest_unflushed < self.flush_interval_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Everything written so far into the file (an MCAP chunk, a sqlite3 commit)."""
        if self._file is not None:
            self._file.flush()
        self._oldest_unflushed = None

    def close(self) -> None:
        """Finish the storage file(s) and write metadata.yaml (idempotent)."""
        if self._file is None:
            return
        self._file.close()
        self._closed.append(self._file.stats)
        self._file = None
        write_metadata(self.path, self.storage, self._closed, self._topics.values())

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
