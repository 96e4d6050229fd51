"""recorder: writes chosen topics to a rosbag2 bag (MCAP by default) with its metadata.yaml.

Each topic is subscribed as soon as the graph shows a publisher for it (its type comes from the
graph; perception_msgs included), as raw CDR, so nothing is deserialised and the bytes on disk
are the bytes on the wire. The QoS follows the publishers (best effort if any publisher is).
Log time = receive time on the node clock, as `ros2 bag record` does. close() (Ctrl-C / SIGTERM
through run_node) finishes the file and writes metadata.yaml, so every received message is kept.

Crash-safe: no received message waits longer than `flush_interval_s` before it is in the file (an MCAP
chunk, zstd-compressed by default, or a sqlite3 commit; a timer flushes a quiet topic too), so after a
SIGKILL `perception bag recover BAG` gets back all but the last flush_interval_s. Files split at
`max_bag_size` bytes / `max_bag_duration` seconds (0 = off), named and listed as rosbag2 does.
/diagnostics (attach_health): messages in and written (the write time against diagnostics_budget_ms), STALE
when nothing came for diagnostics_stale_s, the bag and a topic it cannot record as the last error.
A plain node, not a managed one: it records from its start, before the graph's managed nodes are
activated, so nothing they publish is missed, and a deactivated recorder would only lose messages.
"""
from __future__ import annotations

import sys
import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from perception_nodes.bag import BagError, BagWriter, ros_class
from perception_nodes.nodes.common import (
    Stopwatch,
    attach_health,
    declare_parameters,
    deferred_stop,
    run_node,
)
from perception_nodes.params.recorder import PARAMS

DISCOVERY_PERIOD_S = 0.2
FLUSH_CHECKS_PER_INTERVAL = 4  # the flush timer's period is a quarter of flush_interval_s


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        self.p = declare_parameters(self, "recorder", PARAMS)
        self.topics = [t for t in self.p["topics"] if t]
        if not self.topics:
            raise BagError("parameter 'topics' is empty: nothing to record")
        output = self.p["output"] or time.strftime("recording_%Y%m%d_%H%M%S")
        self.writer: BagWriter | None = self._open_writer(output)
        self._subs: dict[str, Any] = {}
        self._unrecordable: set[str] = set()
        attach_health(self, self.p, bag=self.writer.path, storage=self.writer.storage)
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.create_timer(self.p["flush_interval_s"] / FLUSH_CHECKS_PER_INTERVAL, self._flush_due)
        self.get_logger().info(f"recording {', '.join(self.topics)} to {self.writer.path} [{self._describe()}]")

    def _open_writer(self, output: str) -> BagWriter:
        storage, compression = self.p["storage"], self.p["compression"] or "none"
        if storage != "mcap" and compression != "none":
            self.get_logger().info(f"compression {compression} applies to MCAP only: {storage} uncompressed")
            compression = "none"
        return BagWriter(output, storage=storage, compression=compression,
                         flush_interval_s=self.p["flush_interval_s"], max_bag_size=self.p["max_bag_size"],
                         max_bag_duration_s=self.p["max_bag_duration"])

    def _describe(self) -> str:
        w = self.writer
        splits = [f"{w.max_bag_size} bytes" if w.max_bag_size else "",
                  f"{self.p['max_bag_duration']} s" if w.max_bag_duration_ns else ""]
        split = " / ".join(s for s in splits if s)
        return (f"{w.storage}, {w.compression if w.storage == 'mcap' else 'no'} compression, flushed within "
                f"{w.flush_interval_s:g} s" + (f", split at {split}" if split else ""))

    def _qos_for(self, topic: str) -> QoSProfile:
        infos = self.get_publishers_info_by_topic(topic)
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.p["queue_depth"],
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE)

    def _discover(self) -> None:
        pending = [t for t in self.topics if t not in self._subs and t not in self._unrecordable]
        if not pending or self.writer is None:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in pending:
            if topic in types:
                self._subscribe(topic, types[topic][0])

    def _subscribe(self, topic: str, msgtype: str) -> None:
        try:
            self.writer.add_topic(topic, msgtype)
            cls = ros_class(msgtype)
        except (BagError, ImportError, AttributeError, ValueError) as error:
            self._unrecordable.add(topic)
            self.health.error(f"cannot record {topic} ({msgtype}): {error}")
            self.get_logger().error(f"cannot record {topic} ({msgtype}): {error}")
            return
        self._subs[topic] = self.create_subscription(
            cls, topic, lambda raw, t=topic: self._write(t, raw), self._qos_for(topic), raw=True)
        self.get_logger().info(f"recording {topic} ({msgtype})")

    def _write(self, topic: str, raw: bytes) -> None:
        if self.writer is not None:
            self.health.frame_in()
            with Stopwatch() as sw, deferred_stop():  # a stop signal must not cut a record in half
                self.writer.write(topic, self.get_clock().now().nanoseconds, raw)
            self.health.done(sw.ms)

    def _flush_due(self) -> None:
        """A quiet topic's last messages reach the file too (write() flushes only when a next one comes)."""
        if self.writer is not None:
            with deferred_stop():  # nor a chunk
                self.writer.flush_if_due()

    def close(self) -> None:
        """Finish the bag; idempotent. Called by run_node on shutdown."""
        writer, self.writer = self.writer, None
        if writer is None:
            return
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        writer.close()
        counts = ", ".join(f"{t}: {n}" for t, n in writer.counts.items()) or "nothing"
        files = f" in {len(writer.files)} files" if len(writer.files) > 1 else ""
        self.get_logger().info(f"closed {writer.path}{files}: {counts}")


def main(args: list[str] | None = None) -> int:
    return run_node(Recorder, args, "recorder")


if __name__ == "__main__":
    sys.exit(main())
