"""recorder: writes chosen topics to a rosbag2 bag (MCAP by default) with its metadata.yaml.

Each topic is subscribed as soon as the graph shows a publisher for it (its type comes from the
graph; perception_msgs included), as raw CDR, so nothing is deserialised and the bytes on disk
are the bytes on the wire. The QoS follows the publishers (best effort if any publisher is).
Log time = receive time on the node clock, as `ros2 bag record` does. close() (Ctrl-C / SIGTERM
through run_node) finishes the file and writes metadata.yaml, so every received message is kept.
"""
from __future__ import annotations

import sys
import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from perception_nodes.bag import BagError, BagWriter, ros_class
from perception_nodes.nodes.common import Param, declare_parameters, deferred_stop, run_node

PARAMS = [
    Param("topics", "topics to record; types are discovered from the graph"),
    Param("output", "bag directory to create; empty: recording_<YYYYmmdd_HHMMSS> in the current directory",
          read_only=True),
    Param("storage", "storage format: mcap or sqlite3", read_only=True),
    Param("queue_depth", "per-topic subscription queue (reliable), room for bursts", 1, 100000),
]
DISCOVERY_PERIOD_S = 0.2


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        self.p = declare_parameters(self, "recorder", PARAMS)
        self.topics = [t for t in self.p["topics"] if t]
        if not self.topics:
            raise BagError("parameter 'topics' is empty: nothing to record")
        output = self.p["output"] or time.strftime("recording_%Y%m%d_%H%M%S")
        self.writer: BagWriter | None = BagWriter(output, storage=self.p["storage"])
        self._subs: dict[str, Any] = {}
        self._unrecordable: set[str] = set()
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.get_logger().info(f"recording {', '.join(self.topics)} to {self.writer.path} [{self.p['storage']}]")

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
            self.get_logger().error(f"cannot record {topic} ({msgtype}): {error}")
            return
        self._subs[topic] = self.create_subscription(
            cls, topic, lambda raw, t=topic: self._write(t, raw), self._qos_for(topic), raw=True)
        self.get_logger().info(f"recording {topic} ({msgtype})")

    def _write(self, topic: str, raw: bytes) -> None:
        if self.writer is not None:
            with deferred_stop():  # a stop signal must not cut a record in half
                self.writer.write(topic, self.get_clock().now().nanoseconds, raw)

    def close(self) -> None:
        """Finish the bag; idempotent. Called by run_node on shutdown."""
        writer, self.writer = self.writer, None
        if writer is None:
            return
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        writer.close()
        counts = ", ".join(f"{t}: {n}" for t, n in writer.counts.items()) or "nothing"
        self.get_logger().info(f"closed {writer.path}: {counts}")


def main(args: list[str] | None = None) -> int:
    return run_node(Recorder, args, "recorder")


if __name__ == "__main__":
    sys.exit(main())
