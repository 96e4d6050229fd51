"""`perception bag recover BAG`: a bag whose writer died (SIGKILL, power cut) made whole again.

A killed recorder leaves its storage files without metadata.yaml, and the file it was writing cut
short: an MCAP without its summary and footer, perhaps ending in half a chunk; a sqlite3 file beside
its write-ahead log. Recovery keeps what was flushed, drops only what was not:

- MCAP: a complete file (footer, summary) is kept as it is; a cut one is rewritten from every complete
  chunk, each checked against its CRC, in file order, up to the first chunk that is cut or corrupt.
- sqlite3: opening the file replays its write-ahead log, which keeps every committed transaction and
  drops the one in flight; the log is then folded into the .db3.

Then a fresh metadata.yaml lists the files in split order with their topics, counts and times.
"""
from __future__ import annotations

import os
import shutil
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapReader

from perception_nodes.bag.layout import FileStats, TopicDef, storage_files, storage_of, write_metadata
from perception_nodes.bag.reader import BagError, BagNotFoundError
from perception_nodes.bag.storage import McapFile, finish_sqlite
from perception_nodes.bag.types import ensure_type, typestore

WORK_SUFFIX = ".recovering"  # the rewritten file until it replaces the cut one
KEPT_SUFFIX = ".damaged"     # --keep-damaged: the original beside the rewritten file


@dataclass
class FileReport:
    """What recovery did to one storage file."""

    path: Path
    state: str            # complete | salvaged | committed rows kept | nothing complete
    messages: int
    chunks: int = 0       # MCAP: complete chunks read from a cut file
    dropped_bytes: int = 0  # MCAP: the cut tail left out
    reason: str = ""      # why reading stopped there


@dataclass
class Recovery:
    bag: Path
    storage: str
    files: list[FileReport]
    metadata: Path

    @property
    def messages(self) -> int:
        return sum(f.messages for f in self.files)


def recover_bag(path: str | Path, keep_damaged: bool = False) -> Recovery:
    """Recover the bag directory at `path` in place; its new metadata.yaml lists what it now holds."""
    bag = Path(path).expanduser()
    if not bag.exists():
        raise BagNotFoundError(f"bag {bag} does not exist")
    if not bag.is_dir():
        raise BagError(f"{bag} is a file: give its bag directory (the folder that holds it)")
    files = storage_files(bag)
    if not files:
        raise BagError(f"bag {bag} has no .mcap or .db3 file: nothing to recover")
    storages = {storage_of(f) for f in files}
    if len(storages) > 1:
        raise BagError(f"bag {bag} mixes storages ({', '.join(f.name for f in files)}); recover one kind at a time")
    storage = storages.pop()
    recover_file = _recover_mcap if storage == "mcap" else _recover_sqlite3
    topics: dict[str, TopicDef] = {}
    reports, kept = [], []
    for file in files:
        report, stats = recover_file(file, topics, keep_damaged)
        reports.append(report)
        if stats is not None:
            kept.append(stats)
    return Recovery(bag, storage, reports, write_metadata(bag, storage, kept, topics.values()))


# -- MCAP ------------------------------------------------------------------------------------
def _type_hash(msgtype: str, msgdef: str) -> str:
    """RIHS01 hash of a type whose channel did not carry one (a file written by rosbags)."""
    try:
        ensure_type(msgtype, msgdef)
        return typestore().hash_rihs01(msgtype)
    except Exception:  # a definition the typestore cannot take: metadata.yaml then has no hash
        return ""


def _topic_from(channel: Channel, schema: Schema | None) -> TopicDef:
    msgtype = schema.name if schema is not None else ""
    msgdef = schema.data.decode() if schema is not None else ""
    qos = tuple(parse_qos(channel.metadata.get("offered_qos_profiles", "")))
    type_hash = channel.metadata.get("topic_type_hash") or _type_hash(msgtype, msgdef)
    return TopicDef(channel.topic, msgtype, msgdef, type_hash, qos, channel.message_encoding,
                    schema.encoding if schema is not None else "ros2msg")


def _complete_summary(path: Path) -> Any | None:
    """The summary of a finished MCAP (end magic, footer, statistics; rosbags reads it), else None."""
    try:
        reader = McapReader(path)
        reader.open()
        reader.close()
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except Exception:  # cut or corrupt: rewritten from its chunks
        return None
    return summary if summary is not None and summary.statistics is not None else None


def _summary_stats(path: Path, summary: Any, topics: dict[str, TopicDef]) -> FileStats:
    stats = FileStats(path)
    statistics = summary.statistics
    for channel_id, channel in summary.channels.items():
        topics.setdefault(channel.topic, _topic_from(channel, summary.schemas.get(channel.schema_id)))
        count = statistics.channel_message_counts.get(channel_id, 0)
        if count:
            stats.add(channel.topic, statistics.message_start_time, count, statistics.message_end_time)
    return stats


class _Salvage:
    """Records of a cut MCAP, chunk by complete chunk, into a new file."""

    def __init__(self, source: Path, target: Path, topics: dict[str, TopicDef]) -> None:
        self.source, self.target, self.topics = source, target, topics
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.out: McapFile | None = None
        self.chunks = 0
        self.good_bytes = 0
        self.reason = ""

    def _output(self, compression: str) -> McapFile:
        if self.out is None:
            self.out = McapFile(self.target, compression or "none")
        return self.out

    def _records(self, stream: Any) -> Iterator[tuple[list[Any], str]]:
        """(records, compression) per top-level record, a chunk's only once it is whole and its CRC matches."""
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, DataEnd):  # the summary after it repeats what the data held
                return
            if isinstance(record, Chunk):
                yield breakup_chunk(record, validate_crc=True), record.compression
                self.chunks += 1
            else:
                yield [record], ""
            self.good_bytes = stream.tell()

    def run(self) -> None:
        with open(self.source, "rb") as stream:
            try:
                for records, compression in self._records(stream):
                    for record in records:
                        self._take(record, compression)
            except EndOfFile:
                self.reason = "the file ends inside a record"
            except Exception as error:  # a corrupt chunk: everything before it is kept
                self.reason = f"{type(error).__name__}: {error}"

    def _take(self, record: Any, compression: str) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel) and record.id not in self.channels:
            topic = _topic_from(record, self.schemas.get(record.schema_id))
            self.topics.setdefault(topic.name, topic)
            self._output(compression).add_topic(topic)
            self.channels[record.id] = topic.name
        elif isinstance(record, Message) and record.channel_id in self.channels:
            self._output(compression).write(self.channels[record.channel_id], record.log_time, record.data)


def _recover_mcap(path: Path, topics: dict[str, TopicDef], keep_damaged: bool) -> tuple[FileReport, FileStats | None]:
    summary = _complete_summary(path)
    if summary is not None:
        stats = _summary_stats(path, summary, topics)
        return FileReport(path, "complete", stats.count), stats
    target = path.with_name(path.name + WORK_SUFFIX)
    target.unlink(missing_ok=True)
    salvage = _Salvage(path, target, topics)
    salvage.run()
    dropped = path.stat().st_size - salvage.good_bytes
    if salvage.out is None:  # not one complete chunk: the file stays, out of metadata.yaml
        return FileReport(path, "nothing complete", 0, 0, dropped, salvage.reason), None
    salvage.out.close()
    if keep_damaged:
        os.replace(path, path.with_name(path.name + KEPT_SUFFIX))
    os.replace(target, path)
    stats = salvage.out.stats
    stats.path = path
    return FileReport(path, "salvaged", stats.count, salvage.chunks, dropped, salvage.reason), stats


# -- sqlite3 ---------------------------------------------------------------------------------
SIDECARS = ("-wal", "-shm", "-journal")


def _sqlite_topics(db: sqlite3.Connection) -> list[TopicDef]:
    definitions = {row[0]: (row[1], row[2]) for row in db.execute(
        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions")}
    found = []
    for name, msgtype, serialization, qos, type_hash in db.execute(
            "SELECT name, type, serialization_format, offered_qos_profiles, type_description_hash "
            "FROM topics ORDER BY id"):
        encoding, msgdef = definitions.get(msgtype, ("ros2msg", ""))
        found.append(TopicDef(name, msgtype, msgdef, type_hash, tuple(parse_qos(qos)), serialization, encoding))
    return found


def _sqlite_stats(path: Path, db: sqlite3.Connection) -> FileStats:
    stats = FileStats(path)
    for topic, count, first, last in db.execute(
            "SELECT topics.name, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
            "JOIN topics ON topics.id = messages.topic_id GROUP BY topics.id"):
        stats.add(topic, int(first), int(count), int(last))
    return stats


def _recover_sqlite3(path: Path, topics: dict[str, TopicDef], keep_damaged: bool
                     ) -> tuple[FileReport, FileStats | None]:
    unclean = [path.with_name(path.name + s) for s in SIDECARS if path.with_name(path.name + s).exists()]
    if keep_damaged and unclean:
        for original in [path, *unclean]:
            shutil.copy2(original, original.with_name(original.name + KEPT_SUFFIX))
    try:
        db = sqlite3.connect(path, isolation_level=None)  # opening replays the log: commits stay, the rest goes
        try:
            tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"topics", "messages"} <= tables:
                return FileReport(path, "nothing complete", 0, reason="no rosbag2 tables committed"), None
            finish_sqlite(db)
            for topic in _sqlite_topics(db):
                topics.setdefault(topic.name, topic)
            stats = _sqlite_stats(path, db)
        finally:
            db.close()
    except sqlite3.DatabaseError as error:
        return FileReport(path, "nothing complete", 0, reason=f"not readable as sqlite3: {error}"), None
    return FileReport(path, "committed rows kept" if unclean else "complete", stats.count), stats
