"""bag_player: replays the image topic of a rosbag2 bag (sqlite3 / mcap) onto /camera/image_raw.

Publishes sensor_msgs/Image bgr8 (CompressedImage is decoded; rgb8 / mono8 converted), keeping
the recorded header stamps unless `restamp`; each frame's sent and recorded stamps also go out as
sensor_msgs/TimeReference on /bag_player/time_reference (header = sent, time_ref = recorded), so
results of a restamped replay can be matched to the bag's ground truth; and a CameraInfo on
`camera_info_topic` (the bag's own CameraInfo of that stamp, else one with the frame size only). Pacing: `rate` x the recorded rate (0 = unpaced).
Lockstep ("as fast as the slowest consumer"): with `wait_for` topics, the player keeps at most
`max_in_flight` frames unanswered: before sending another it waits until every wait_for topic has
published a message carrying the stamp of the oldest frame in flight (or `wait_timeout_s`). With
1, a latest-only consumer is idle when the next frame arrives. With 2 the stages overlap (one
frame processing, one queued per node); nothing is dropped only while the answer comes from a
later stage than every camera consumer (each has taken its queued frame before the answer
arrives); a consumer that answers itself inside its callback can lose frames then. When the bag has played (and not `loop`), it publishes std_msgs/Empty on `done_topic`
(transient local), logs "done: ..." and, with `exit_when_done`, exits with code 0. A bag that
cannot be played (missing, truncated, no image topic) exits with code 1 and a message naming it.
/diagnostics (attach_health): frames read and sent (decoding + publishing time against diagnostics_budget_ms),
unreadable frames skipped, lockstep timeouts, the bag; a bag that fails to play is the last error.
A plain node, not a managed one: it is a finite source with its own start gate (min_subscribers, wait_for),
which under `perception launch` already holds the first frame until the managed consumers are active.
"""
from __future__ import annotations

import struct
import sys
import threading
import time
from collections import deque
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, TimeReference
from std_msgs.msg import Empty, Header

from perception_nodes.bag import BagError, BagMessage, BagReader, ros_class
from perception_nodes.core.image_codec import (
    ImageFormatError,
    compressed_to_bgr,
    image_to_bgr,
    numpy_to_image,
)
from perception_nodes.nodes.common import (
    Stopwatch,
    attach_health,
    declare_parameters,
    ns_to_stamp,
    request_stop,
    run_node,
    stamp_to_ns,
)
from perception_nodes.params.bag_player import PARAMS

OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SETTLE_S = 1.0
ACK_TIMEOUT_S = 5.0
TIME_REFERENCE_TOPIC = "/bag_player/time_reference"
STAMPS_KEPT = 256  # per wait_for topic; a consumer answers recent frames only


def stamp_ns_from_cdr(raw: bytes) -> int:
    """Header stamp of a CDR message whose first field is std_msgs/Header (all perception_msgs are)."""
    little_endian = raw[1] == 1  # encapsulation id 0x0001 = CDR little endian
    sec, nanosec = struct.unpack("<iI" if little_endian else ">iI", raw[4:12])
    return sec * 1_000_000_000 + nanosec


class StampBoard:
    """Which stamps each wait_for topic has answered; the player waits on it."""

    def __init__(self, topics: list[str]) -> None:
        self.topics = topics
        self._seen: dict[str, list[int]] = {t: [] for t in topics}
        self._cond = threading.Condition()

    def add(self, topic: str, stamp_ns: int) -> None:
        with self._cond:
            seen = self._seen[topic]
            seen.append(stamp_ns)
            del seen[:-STAMPS_KEPT]
            self._cond.notify_all()

    def forget(self, stamp_ns: int) -> None:
        """Before re-sending a stamp (loop without restamp), drop old answers to it."""
        with self._cond:
            for seen in self._seen.values():
                while stamp_ns in seen:
                    seen.remove(stamp_ns)

    def wait(self, stamp_ns: int, timeout_s: float, stop: threading.Event) -> list[str]:
        """Wait until every topic answered stamp_ns; return the topics that did not in time."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = [t for t in self.topics if stamp_ns not in self._seen[t]]
                left = deadline - time.monotonic()
                if not missing or left <= 0 or stop.is_set():
                    return missing
                self._cond.wait(min(left, 0.1))


class BagPlayer(Node):
    def __init__(self) -> None:
        super().__init__("bag_player")
        self.p = declare_parameters(self, "bag_player", PARAMS)
        if not self.p["bag"]:
            raise BagError("parameter 'bag' is empty: give the bag to play (-p bag:=PATH)")
        self.bag = BagReader(self.p["bag"]).open()
        self.topic = self.bag.image_topic(self.p["topic"])
        self.start_ns = self.bag.start_ns + int(self.p["start_offset_s"] * 1e9)
        if self.p["start_offset_s"] > 0 and self.start_ns >= self.bag.start_ns + self.bag.duration_ns:
            raise BagError(f"bag {self.bag.path}: start_offset_s {self.p['start_offset_s']} is past its end "
                           f"({self.bag.duration_ns / 1e9:.1f} s)")
        self.wait_topics = [t for t in self.p["wait_for"] if t]
        self.in_flight: deque[int] = deque()  # stamps sent, answers not yet seen (lockstep)
        self.board = StampBoard(self.wait_topics)
        self._wait_subs: dict[str, Any] = {}
        self.publisher = self.create_publisher(Image, self.p["output_topic"], OUTPUT_QOS)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10) if self.p["publish_clock"] else None
        self.done_pub = self.create_publisher(Empty, self.p["done_topic"], LATCHED)
        # sent stamp -> recorded stamp of every frame, so results of a restamped replay can be
        # matched to the bag's ground truth (record it beside the results)
        self.time_ref_pub = self.create_publisher(TimeReference, TIME_REFERENCE_TOPIC, OUTPUT_QOS)
        self.info_pub = (self.create_publisher(CameraInfo, self.p["camera_info_topic"], OUTPUT_QOS)
                         if self.p["camera_info_topic"] else None)
        self.infos = self._load_camera_infos() if self.info_pub is not None else {}
        self.sent = self.skipped = self.timeouts = self.timeouts_in_a_row = 0
        self.failed = False
        attach_health(self, self.p, bag=self.bag.path, topic=self.topic.name)
        self.health.info["lockstep timeouts"] = "0"
        self._stop = threading.Event()
        self.create_timer(0.2, self._subscribe_wait_topics)
        self.get_logger().info(
            f"playing {self.topic.name} ({self.topic.msgtype}, {self.topic.count} msgs) of {self.bag.path} "
            f"[{self.bag.storage}] -> {self.p['output_topic']}; rate {self.p['rate']}"
            + (f", lockstep on {', '.join(self.wait_topics)}" if self.wait_topics else ""))
        self._thread = threading.Thread(target=self._run, name="bag_player", daemon=True)
        self._thread.start()

    def _load_camera_infos(self) -> dict[int, CameraInfo]:
        """recorded stamp -> CameraInfo of the bag's (only) CameraInfo topic; {} when it has none."""
        topics = [t for t in self.bag.topics if t.msgtype == "sensor_msgs/msg/CameraInfo"]
        if len(topics) != 1:
            return {}
        infos = (self.bag.to_ros(m) for m in self.bag.messages([topics[0].name]))
        return {stamp_to_ns(info.header.stamp): info for info in infos}

    def _camera_info(self, image: Image, recorded_ns: int) -> CameraInfo:
        info = self.infos.get(recorded_ns) or (next(reversed(self.infos.values())) if self.infos else None)
        if info is None or (info.width, info.height) != (image.width, image.height):
            info = CameraInfo(width=image.width, height=image.height)  # size only: intrinsics unknown
        info.header = image.header
        return info

    # -- lockstep: answers from the consumers ----------------------------------------------
    def _subscribe_wait_topics(self) -> None:
        missing = [t for t in self.wait_topics if t not in self._wait_subs]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if topic in types:  # type is discovered from the graph; we only read the header stamp
                self._wait_subs[topic] = self.create_subscription(
                    ros_class(types[topic][0]), topic, lambda raw, t=topic: self._on_answer(t, raw),
                    OUTPUT_QOS, raw=True)

    def _on_answer(self, topic: str, raw: bytes) -> None:
        try:
            self.board.add(topic, stamp_ns_from_cdr(raw))
        except (struct.error, IndexError):
            self.get_logger().warning(f"{topic}: message too short to carry a header stamp")

    def _wait_until_ready(self) -> None:
        deadline = time.monotonic() + self.p["startup_timeout_s"]
        while not self._stop.is_set() and time.monotonic() < deadline:
            subs_ok = (self.publisher.get_subscription_count() >= self.p["min_subscribers"] and
                       self.time_ref_pub.get_subscription_count() >= self.p["min_time_reference_subscribers"])
            waits_ok = all(t in self._wait_subs and self.count_publishers(t) > 0 for t in self.wait_topics)
            if subs_ok and waits_ok:
                if self.wait_topics or self.p["min_subscribers"] or self.p["min_time_reference_subscribers"]:
                    # the publisher sees a reader before that reader has matched us (up to ~1 s
                    # on a loaded machine); frames sent in between arrive late or not at all
                    self._stop.wait(SETTLE_S)
                return
            time.sleep(0.05)
        self.get_logger().warning("startup: not every subscriber / wait_for publisher is there; starting anyway")

    # -- playback ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._wait_until_ready()
            started = time.monotonic()
            while not self._stop.is_set():
                self._play_once()
                if not self.p["loop"]:
                    break
            self._drain(0)
            if not self._stop.is_set():
                self._finish(time.monotonic() - started)
        except BagError as error:
            self.failed = True
            self.health.error(str(error))
            self.get_logger().error(str(error))
            request_stop()  # run_node closes us, with the logger still valid

    def _play_once(self) -> None:
        first_bag_ns = first_wall = None
        sent_before = self.sent
        for message in self.bag.messages([self.topic.name], start_ns=self.start_ns):
            if self._stop.is_set() or (self.p["max_frames"] and self.sent - sent_before >= self.p["max_frames"]):
                return
            with Stopwatch() as decoding:
                converted = self._convert(message)  # before pacing: decoding must not push frames late
            if converted is None:
                continue
            if first_bag_ns is None:
                first_bag_ns, first_wall = message.timestamp_ns, time.monotonic()
            self._pace(message.timestamp_ns - first_bag_ns, first_wall)
            self._send(*converted, decoding_ms=decoding.ms)

    def _pace(self, bag_offset_ns: int, first_wall: float) -> None:
        if self.p["rate"] > 0:
            delay = first_wall + bag_offset_ns / 1e9 / self.p["rate"] - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def _convert(self, message: BagMessage) -> tuple[Image, int] | None:
        self.health.frame_in()
        try:
            return self._to_image(message)
        except (ImageFormatError, ValueError) as error:
            self.skipped += 1
            self.health.skip()
            self.get_logger().warning(f"skipped an unreadable frame at {message.timestamp_ns} ns: {error}")
            return None

    def _send(self, image: Image, recorded_ns: int, decoding_ms: float = 0.0) -> None:
        self._drain(self.p["max_in_flight"] - 1)
        sending_started = time.perf_counter()
        if self.p["restamp"]:  # stamped as it goes out, so latencies start at the send
            image.header.stamp = self.get_clock().now().to_msg()
        stamp_ns = stamp_to_ns(image.header.stamp)
        self.board.forget(stamp_ns)
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=image.header.stamp))
        self.time_ref_pub.publish(TimeReference(header=image.header, time_ref=ns_to_stamp(recorded_ns),
                                                source=self.topic.name))
        if self.info_pub is not None:  # before the image: consumers know the size when it lands
            self.info_pub.publish(self._camera_info(image, recorded_ns))
        self.publisher.publish(image)
        self.health.done(decoding_ms + (time.perf_counter() - sending_started) * 1e3)
        self.sent += 1
        if self.wait_topics:
            self.in_flight.append(stamp_ns)

    def _drain(self, keep: int) -> None:
        """Lockstep: wait for answers to the oldest frames in flight until at most `keep` remain."""
        while len(self.in_flight) > keep and not self._stop.is_set():
            stamp_ns = self.in_flight.popleft()
            missing = self.board.wait(stamp_ns, self.p["wait_timeout_s"], self._stop)
            if missing and not self._stop.is_set():
                self._timed_out(stamp_ns, missing)
            else:
                self.timeouts_in_a_row = 0

    def _timed_out(self, stamp_ns: int, missing: list[str]) -> None:
        self.timeouts += 1
        self.timeouts_in_a_row += 1
        self.health.info["lockstep timeouts"] = str(self.timeouts)
        self.get_logger().warning(f"frame {stamp_ns}: no answer from {', '.join(missing)} "
                                  f"within {self.p['wait_timeout_s']} s")
        limit = self.p["max_consecutive_timeouts"]
        if limit and self.timeouts_in_a_row >= limit:  # a dead consumer must not stall us for hours
            raise BagError(f"bag {self.bag.path}: {limit} frames in a row got no answer from "
                           f"{', '.join(missing)}; is the graph running? giving up")

    def _to_image(self, message: BagMessage) -> tuple[Image, int]:
        """The frame as bgr8 Image with its recorded stamp (restamping happens at the send), and that stamp."""
        obj = self.bag.deserialize(message)
        bgr = compressed_to_bgr(obj) if message.msgtype.endswith("CompressedImage") else image_to_bgr(obj)
        # unstamped recordings: the receive time is the best source time there is
        recorded_ns = stamp_to_ns(obj.header.stamp) or message.timestamp_ns
        header = Header(stamp=ns_to_stamp(recorded_ns), frame_id=obj.header.frame_id or "camera")
        return numpy_to_image(bgr, "bgr8", header=header), recorded_ns

    def _finish(self, elapsed_s: float) -> None:
        self.done_pub.publish(Empty())
        self._wait_for_acks()
        fps = self.sent / elapsed_s if elapsed_s > 0 else 0.0
        self.get_logger().info(
            f"done: {self.sent} frames sent from {self.bag.path} in {elapsed_s:.1f} s ({fps:.1f} FPS); "
            f"{self.skipped} unreadable skipped; {self.timeouts} lockstep timeouts")
        if self.p["exit_when_done"]:
            self._stop.wait(0.5)  # let the done message and the last frame reach late readers
            request_stop()  # run_node closes us, with the logger still valid

    def _wait_for_acks(self) -> None:
        """Until every reliable reader has acknowledged what we sent: a sample lost on a loaded
        machine is repaired only at the next heartbeat (seconds), after our exit it never is."""
        for pub in (self.time_ref_pub, self.info_pub, self.publisher, self.done_pub):
            if pub is not None and not pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S)):
                self.get_logger().warning(f"{pub.topic_name}: not every reader acknowledged the last messages")

    @property
    def exit_code(self) -> int:
        """run_node's exit code once closed: 1 when the bag failed to play."""
        return 1 if self.failed else 0

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self.bag.close()


def main(args: list[str] | None = None) -> int:
    return run_node(BagPlayer, args, "bag_player")


if __name__ == "__main__":
    sys.exit(main())
