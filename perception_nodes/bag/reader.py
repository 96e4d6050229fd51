"""Reading rosbag2 bags (sqlite3 and mcap storage, metadata v4 .. v9) with rosbags.

`BagReader(path)` opens a bag directory (or a bare .mcap / .db3 file), lists its topics with
types and counts, and iterates messages of chosen topics as raw CDR, rosbags objects or real
ROS message objects. Every failure is a BagError that names the bag.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from rosbags.rosbag2 import Reader

from perception_nodes.bag.layout import METADATA_FILE, storage_files, storage_of
from perception_nodes.bag.types import IMAGE_TYPES, ensure_type, to_ros, typestore

RECOVER_COMMAND = "perception bag recover"


class BagError(ValueError):
    """A bag that cannot be used; the message names the bag and says why."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist."""


class BagNeedsRecoveryError(BagError):
    """A bag directory with storage files but no metadata.yaml: its writer never closed it."""


class NoImageTopicError(BagError):
    """The bag has no sensor_msgs Image / CompressedImage topic (or not the one asked for)."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    timestamp_ns: int  # the bag's receive (log) time, not the header stamp
    raw: bytes         # CDR with its 4-byte encapsulation header, as rclpy publishes / receives


def describe_topics(topics: Iterable[TopicInfo]) -> str:
    return ", ".join(f"{t.name} ({t.msgtype}, {t.count} msgs)" for t in topics) or "none"


class BagReader:
    """A rosbag2 bag opened for reading. Use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()
        if not self.path.exists():
            raise BagNotFoundError(f"bag {self.path} does not exist")
        self._reader: Reader | None = None

    # -- open / close ---------------------------------------------------------------------
    def open(self) -> "BagReader":
        try:
            reader = Reader(self.path)
            reader.open()
        except Exception as error:  # rosbags raises ReaderError, FileNotFoundError, yaml / db errors
            unclosed = self.path.is_dir() and not (self.path / METADATA_FILE).exists() and storage_files(self.path)
            raise (BagNeedsRecoveryError if unclosed else BagError)(self._why_unreadable(error)) from error
        self._reader = reader
        return self

    def _why_unreadable(self, error: Exception) -> str:
        if self.path.is_dir() and not (self.path / METADATA_FILE).exists():
            files = storage_files(self.path)
            if files:  # what a killed recorder leaves: its files, no metadata.yaml
                return (f"bag {self.path} needs recovering: it has {', '.join(f.name for f in files)} but no "
                        f"{METADATA_FILE} (its recorder did not close it: killed, or the machine stopped); "
                        f"run `{RECOVER_COMMAND} {self.path}`: it keeps what reached the files (every complete "
                        f"MCAP chunk, every committed sqlite3 transaction) and writes one")
            return f"bag {self.path} is not a rosbag2 directory (no metadata.yaml)"
        hint = (f"; if its recording was cut short, `{RECOVER_COMMAND} {self.path}` salvages what reached the files"
                if self.path.is_dir() else "")
        return (f"bag {self.path} cannot be read, it may be truncated or corrupt "
                f"({type(error).__name__}: {error}){hint}")

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> "BagReader":
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def reader(self) -> Reader:
        if self._reader is None:
            raise BagError(f"bag {self.path} is not open")
        return self._reader

    # -- what is in it ------------------------------------------------------------------
    @property
    def storage(self) -> str:
        """'sqlite3' or 'mcap'."""
        storages = getattr(self.reader.storage, "storages", [self.reader.storage])
        if not storages:  # metadata.yaml lists no file (a recovery that found nothing complete)
            files = storage_files(self.path)
            return storage_of(files[0]) if files else "mcap"
        return "mcap" if "Mcap" in storages[0].__class__.__name__ else "sqlite3"

    @property
    def topics(self) -> list[TopicInfo]:
        merged: dict[str, TopicInfo] = {}
        for conn in self.reader.connections:
            old = merged.get(conn.topic)
            merged[conn.topic] = TopicInfo(conn.topic, conn.msgtype, conn.msgcount + (old.count if old else 0))
        return list(merged.values())

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def duration_ns(self) -> int:
        return int(self.reader.duration) if self.reader.message_count else 0

    @property
    def message_count(self) -> int:
        return int(self.reader.message_count)

    def image_topics(self) -> list[TopicInfo]:
        return [t for t in self.topics if t.msgtype in IMAGE_TYPES]

    def image_topic(self, requested: str = "") -> TopicInfo:
        """The image topic to play: `requested`, or the only image topic of the bag."""
        images = self.image_topics()
        if requested:
            found = [t for t in images if t.name == requested]
            if not found:
                raise NoImageTopicError(
                    f"bag {self.path} has no image topic '{requested}'; its topics: {describe_topics(self.topics)}")
            return found[0]
        if not images:
            raise NoImageTopicError(
                f"bag {self.path} has no image topics (sensor_msgs/msg/Image or CompressedImage); "
                f"its topics: {describe_topics(self.topics)}")
        if len(images) > 1:
            raise NoImageTopicError(
                f"bag {self.path} has {len(images)} image topics, choose one with topic: "
                f"{describe_topics(images)}")
        return images[0]

    # -- messages -----------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages of `topics` (all when None) in time order, as raw CDR."""
        wanted = None if topics is None else set(topics)
        known = {t.name for t in self.topics}
        if wanted is not None and wanted - known:
            raise BagError(f"bag {self.path} has no topic(s) {', '.join(sorted(wanted - known))}; "
                           f"its topics: {describe_topics(self.topics)}")
        # Match on the storage files' own connections: real bags' metadata.yaml QoS can differ
        # from the QoS stored in the .db3 / .mcap, and rosbags then silently yields nothing.
        storage = self.reader.storage
        own = [c for st in getattr(storage, "storages", [storage]) for c in st.connections
               if wanted is None or c.topic in wanted]
        if not own:
            return
        try:
            for conn, stamp, data in storage.messages(own, start_ns, stop_ns):
                yield BagMessage(conn.topic, conn.msgtype, int(stamp), bytes(data))
        except Exception as error:  # a corrupt chunk / page found while reading
            raise BagError(self._why_unreadable(error)) from error

    def deserialize(self, message: BagMessage) -> Any:
        """Raw CDR -> rosbags message object (numpy arrays for primitive sequences; cheap)."""
        self._ensure_type(message.msgtype)
        return typestore().deserialize_cdr(message.raw, message.msgtype)

    def to_ros(self, message: BagMessage) -> Any:
        """Raw CDR -> the real ROS message object (e.g. sensor_msgs.msg.Image)."""
        return to_ros(self.deserialize(message))

    def _ensure_type(self, msgtype: str) -> None:
        conn = next((c for c in self.reader.connections if c.msgtype == msgtype), None)
        msgdef = conn.msgdef.data if conn is not None and conn.msgdef is not None else ""
        try:
            ensure_type(msgtype, msgdef or "")
        except Exception as error:
            raise BagError(f"bag {self.path}: cannot decode {msgtype} ({error})") from error


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, Any]]:
    """Convenience: (message, ROS object) for every message of `topics` in the bag at `path`."""
    with BagReader(path) as bag:
        for message in bag.messages(topics):
            yield message, bag.to_ros(message)
