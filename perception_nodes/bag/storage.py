"""One storage file of a bag as we write it, crash-safe at every flush():

- MCAP through the mcap library's writer: messages gather in a chunk (compressed with zstd or lz4, or
  not), and flush() writes the chunk to the file; the summary and footer come at close(). A process
  killed in between leaves every flushed chunk complete (bag/recover.py salvages them).
- sqlite3 with rosbag2's schema (version 4) in WAL mode: messages go into a transaction that flush()
  commits; a killed process leaves the committed rows (the write-ahead log holds them).

Only flush() and close() touch the disk beyond the OS buffers; neither calls fsync (a SIGKILL loses
nothing the kernel has; a power cut may).
"""
from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType
from mcap.writer import Writer as McapStreamWriter

from perception_nodes.bag.layout import FileStats, TopicDef, qos_yaml

COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
CHUNK_SIZE = 1024 * 1024  # bytes of messages per MCAP chunk before it is closed without a flush
MESSAGE_OVERHEAD = 31     # bytes of an MCAP message record besides its data
LIBRARY = "roadsense"


class McapFile:
    """A new .mcap file (profile ros2): add_topic, write, flush, close."""

    def __init__(self, path: Path, compression: str = "none", chunk_size: int = CHUNK_SIZE) -> None:
        self.stats = FileStats(path)
        self.compression = compression
        self._stream: BinaryIO = open(path, "xb")
        self._mcap = McapStreamWriter(self._stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._stream.flush()  # the header on disk now: a file killed before its first chunk is still MCAP
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._open_chunk_bytes = 0

    def add_topic(self, topic: TopicDef) -> None:
        if topic.msgtype not in self._schemas:
            self._schemas[topic.msgtype] = self._mcap.register_schema(
                topic.msgtype, topic.encoding, topic.msgdef.encode())
        self._channels[topic.name] = self._mcap.register_channel(
            topic.name, topic.serialization_format, self._schemas[topic.msgtype],
            {"offered_qos_profiles": qos_yaml(topic.qos), "topic_type_hash": topic.type_hash})

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        before = self._stream.tell()
        self._mcap.add_message(self._channels[topic], log_time=timestamp_ns, data=data,
                               publish_time=timestamp_ns, sequence=self.stats.count)
        # the writer closes a full chunk by itself: then this message went out with it
        self._open_chunk_bytes = 0 if self._stream.tell() != before else \
            self._open_chunk_bytes + len(data) + MESSAGE_OVERHEAD
        self.stats.add(topic, timestamp_ns)

    @property
    def size(self) -> int:
        """Bytes of the file once the open chunk is written (that chunk counted uncompressed)."""
        return self._stream.tell() + self._open_chunk_bytes

    def flush(self) -> None:
        """Write the open chunk to the file (a chunk with no message is not written)."""
        self._mcap.flush()
        self._open_chunk_bytes = 0

    def close(self) -> None:
        self._mcap.finish()
        self._stream.close()


# rosbag2's sqlite3 schema, version 4 (Jazzy): message definitions and type hashes beside the topics
SQLITE_SCHEMA = """
CREATE TABLE schema (schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata (id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                     serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                     type_description_hash TEXT NOT NULL);
CREATE TABLE message_definitions (id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, encoding TEXT NOT NULL,
                                  encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL);
CREATE TABLE messages (id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
                       data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
INSERT INTO schema (schema_version, ros_distro) VALUES (4, 'jazzy');
"""
ROW_OVERHEAD = 40  # bytes a message row and its index entry take besides the data, roughly


def finish_sqlite(db: sqlite3.Connection) -> None:
    """Fold the write-ahead log into the .db3 and leave WAL mode: the file stands alone (readers open it
    immutable, so they would not see a -wal beside it)."""
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.execute("PRAGMA journal_mode=DELETE")


class Sqlite3File:
    """A new .db3 file: add_topic, write, flush (commit), close."""

    def __init__(self, path: Path, compression: str = "none", chunk_size: int = 0) -> None:
        if compression != "none":
            raise ValueError(f"{path}: sqlite3 files are not compressed (compression applies to MCAP chunks)")
        if path.exists():
            raise FileExistsError(f"{path} exists already")
        self.stats = FileStats(path)
        self.compression = compression
        # autocommit mode: the transactions are ours (BEGIN at the first row, COMMIT at flush)
        self._db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")  # WAL: a process crash loses no commit
        self._db.executescript(SQLITE_SCHEMA)
        self._ids: dict[str, int] = {}
        self._types: set[str] = set()
        self._in_transaction = False
        self._bytes = 0

    def _begin(self) -> None:
        if not self._in_transaction:
            self._db.execute("BEGIN")
            self._in_transaction = True

    def add_topic(self, topic: TopicDef) -> None:
        self._begin()
        if topic.msgtype not in self._types:
            self._db.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                             "type_description_hash) VALUES (?, ?, ?, ?)",
                             (topic.msgtype, topic.encoding, topic.msgdef, topic.type_hash))
            self._types.add(topic.msgtype)
        self._ids[topic.name] = len(self._ids) + 1
        self._db.execute("INSERT INTO topics VALUES (?, ?, ?, ?, ?, ?)",
                         (self._ids[topic.name], topic.name, topic.msgtype, topic.serialization_format,
                          qos_yaml(topic.qos), topic.type_hash))

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        self._begin()
        self._db.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                         (self._ids[topic], timestamp_ns, data))
        self._bytes += len(data) + ROW_OVERHEAD
        self.stats.add(topic, timestamp_ns)

    @property
    def size(self) -> int:
        return self._bytes

    def flush(self) -> None:
        if self._in_transaction:
            self._db.execute("COMMIT")
            self._in_transaction = False

    def close(self) -> None:
        self.flush()
        finish_sqlite(self._db)
        self._db.close()


STORAGE_FILES = {"mcap": McapFile, "sqlite3": Sqlite3File}
