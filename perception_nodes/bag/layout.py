"""The rosbag2 directory layout we write: storage files `<bag>_<index>.mcap` / `.db3` (index from 0, one
more per split, as rosbag2 names them) and metadata.yaml (version 9, as Jazzy writes it), plus what
the writer, the recovery and `perception bag info` share about a bag's topics and files. No rclpy.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import yaml
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.interfaces import Qos

SUFFIXES = {"mcap": ".mcap", "sqlite3": ".db3"}
METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9  # Jazzy's rosbag2: QoS policies as names
ROS_DISTRO = "jazzy"
_INDEX_RE = re.compile(r"_(\d+)$")


@dataclass(frozen=True)
class TopicDef:
    """A recorded topic: what the storage file and metadata.yaml say about it."""

    name: str
    msgtype: str
    msgdef: str           # the ros2msg text, its dependencies included
    type_hash: str        # RIHS01_...
    qos: tuple[Qos, ...]
    serialization_format: str = "cdr"
    encoding: str = "ros2msg"


@dataclass
class FileStats:
    """One storage file's messages: count per topic and the span of their log times."""

    path: Path
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return sum(self.counts.values())

    def add(self, topic: str, timestamp_ns: int, n: int = 1, last_ns: int | None = None) -> None:
        """Count n messages of `topic` from timestamp_ns (to last_ns when n > 1)."""
        self.counts[topic] = self.counts.get(topic, 0) + n
        self.start_ns = min(self.start_ns, timestamp_ns)
        self.end_ns = max(self.end_ns, timestamp_ns if last_ns is None else last_ns)


def storage_file_name(bag: Path, index: int, storage: str) -> Path:
    """rosbag2's name for the index-th file of `bag`: <bag>/<bag name>_<index>.<ext>."""
    return bag / f"{bag.name}_{index}{SUFFIXES[storage]}"


def _file_order(path: Path) -> tuple[int, str]:
    match = _INDEX_RE.search(path.stem)
    return (int(match.group(1)) if match else -1, path.name)


def storage_files(bag: Path) -> list[Path]:
    """The .mcap / .db3 files in a bag directory, in split order."""
    if not bag.is_dir():
        return []
    found = [p for p in bag.iterdir() if p.is_file() and p.suffix in SUFFIXES.values()]
    return sorted(found, key=_file_order)


def storage_of(path: Path) -> str:
    """'mcap' or 'sqlite3' from a storage file's suffix."""
    return next(name for name, suffix in SUFFIXES.items() if suffix == path.suffix)


def qos_yaml(qos: Iterable[Qos]) -> str:
    """offered_qos_profiles as rosbag2 stores it in an MCAP channel / the sqlite3 topics table."""
    return yaml.safe_dump(dump_qos_v9(list(qos)), default_flow_style=False).strip() if qos else ""


def _span(start_ns: int, end_ns: int, count: int) -> dict[str, Any]:
    start = start_ns if count else 0
    return {"starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": max(0, end_ns - start_ns) if count else 0}}


def _topic_entry(topic: TopicDef, count: int) -> dict[str, Any]:
    return {"topic_metadata": {"name": topic.name, "type": topic.msgtype,
                               "serialization_format": topic.serialization_format,
                               "offered_qos_profiles": dump_qos_v9(list(topic.qos)),
                               "type_description_hash": topic.type_hash},
            "message_count": count}


def metadata(storage: str, files: list[FileStats], topics: Iterable[TopicDef]) -> dict[str, Any]:
    """The metadata.yaml mapping of a bag made of `files` (in split order)."""
    counted = [f for f in files if f.count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    total = sum(f.count for f in files)
    info = {"version": METADATA_VERSION, "storage_identifier": storage,
            "relative_file_paths": [f.path.name for f in files], **_span(start, end, total), "message_count": total,
            "topics_with_message_count": [_topic_entry(t, sum(f.counts.get(t.name, 0) for f in files))
                                          for t in topics],
            # MCAP chunk compression is the storage's own business: rosbag2 leaves these empty for it
            "compression_format": "", "compression_mode": "",
            "files": [{"path": f.path.name, **_span(f.start_ns, f.end_ns, f.count), "message_count": f.count}
                      for f in files],
            "custom_data": None, "ros_distro": ROS_DISTRO}
    return {"rosbag2_bagfile_information": info}


def write_metadata(bag: Path, storage: str, files: list[FileStats], topics: Iterable[TopicDef]) -> Path:
    """Write <bag>/metadata.yaml atomically (a reader never sees half of one)."""
    path = bag / METADATA_FILE
    temporary = path.with_suffix(".yaml.tmp")
    temporary.write_text(yaml.safe_dump(metadata(storage, files, topics), sort_keys=False))
    os.replace(temporary, path)
    return path
