"""camera_node: sensor_msgs/Image (bgr8) on /camera/image_raw + CameraInfo on /camera/camera_info.

Sources (parameter `source`): a video file, an image folder (sorted), a V4L2 device
(/dev/videoN), `synthetic` (the synthetic world) or `test_pattern`; see core/frame_sources.py.
Topic names are relative (camera/image_raw): a namespace moves them (`-r __ns:=/front` gives
/front/camera/image_raw), remapping renames them (`-r camera/image_raw:=/cam0/image_raw`).
Intrinsics: calibration_file, else fx/fy/cx/cy, else the synthetic camera's own, else hfov_deg.
Stamps come from the node clock and always rise. A managed node (nodes/common.ManagedNode): configure
opens the source (a missing file / folder / device fails it, named; with autostart, the default, the node
exits 1), activate starts publishing, deactivate stops, cleanup closes the source (a device is free again).

    camera_node --ros-args -p source:=video.mp4 -p rate:=30.0 -p loop:=false
"""
from __future__ import annotations

import sys
import time

from rclpy.qos import HistoryPolicy, QoSProfile
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from perception_nodes.core.frame_sources import (
    Intrinsics,
    open_source,
    resize_frame,
    source_intrinsics,
)
from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.nodes.common import (
    RESULTS,
    ManagedNode,
    Stopwatch,
    ns_to_stamp,
    run_node,
)
from perception_nodes.params import camera_node as schema

DISCOVERY_SETTLE_S = 0.5  # after our writer sees the reader, give the reader time to see our writer


def _publisher_qos(depth: int) -> QoSProfile:
    # A reliable KEEP_LAST writer overwrites samples a busy reader has not acknowledged yet
    # (measured: ~2-5 % of 960x540 frames lost at 50-100 Hz); KEEP_ALL blocks instead.
    if depth == 0:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=RESULTS.reliability,
                          durability=RESULTS.durability)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=RESULTS.reliability,
                      durability=RESULTS.durability)


class CameraNode(ManagedNode):
    NAME, SCHEMA = "camera_node", schema

    def configure(self, p: dict) -> None:
        self.source, note = open_source(
            p["source"], loop=p["loop"], seed=p["seed"], width=p["width"], height=p["height"],
            fps=p["rate"] or 30.0)
        if note:
            self.get_logger().warning(note)
        self.frames = 0
        self._last_ns = 0
        self._intrinsics: Intrinsics | None = None
        self.describe(source=self.source.description)  # its input: the frames it reads

    def activate(self, p: dict) -> None:
        rate = p["rate"] or self.source.fps or 30.0
        qos = _publisher_qos(p["qos_depth"])
        # relative names: /camera/... in the root namespace, /<ns>/camera/... under a namespace
        self.image_pub = self.create_publisher(Image, "camera/image_raw", qos)
        self.info_pub = self.create_publisher(CameraInfo, "camera/camera_info", qos)
        self._ready_since: float | None = None
        self.timer = self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f"publishing {self.source.description} at {rate:.3g} Hz")

    def _intrinsics_for(self, width: int, height: int) -> Intrinsics:
        if self._intrinsics is None or (self._intrinsics.width, self._intrinsics.height) != (width, height):
            p = self.p
            if p["calibration_file"]:
                self._intrinsics = Intrinsics.from_file(p["calibration_file"]).scaled(width, height)
            elif p["fx"] > 0:
                self._intrinsics = Intrinsics.from_values(
                    width, height, p["fx"], p["fy"] or p["fx"], p["cx"] or width / 2.0, p["cy"] or height / 2.0)
            elif (native := source_intrinsics(self.source)) is not None:  # synthetic: the true camera
                self._intrinsics = native.scaled(width, height)
            else:
                self._intrinsics = Intrinsics.from_fov(width, height, p["hfov_deg"])
        return self._intrinsics

    def _subscribers_ready(self) -> bool:
        wanted = self.p["wait_for_subscribers"]
        if wanted <= 0:
            return True
        if self.image_pub.get_subscription_count() < wanted:
            self._ready_since = None
            return False
        self._ready_since = self._ready_since or time.monotonic()
        return time.monotonic() - self._ready_since >= DISCOVERY_SETTLE_S

    def _stamp_ns(self) -> int:
        # Node clock, forced strictly rising (two frames within the clock's resolution, a clock step back).
        now = self.get_clock().now().nanoseconds
        self._last_ns = max(now, self._last_ns + 1)
        return self._last_ns

    def _tick(self) -> None:
        if self.frames == 0 and not self._subscribers_ready():
            return
        with Stopwatch() as sw:
            frame = self.source.read()
            if frame is None:
                self.get_logger().info(f"end of {self.source.description} after {self.frames} frame(s)")
                self.timer.cancel()
                return
            self.health.frame_in()
            frame = resize_frame(frame, self.p["width"], self.p["height"])
            header = Header(stamp=ns_to_stamp(self._stamp_ns()), frame_id=self.p["frame_id"])
            self.image_pub.publish(numpy_to_image(frame, "bgr8", header))
            self.info_pub.publish(self._camera_info(header, frame.shape[1], frame.shape[0]))
        self.frames += 1
        self.health.done(sw.ms)

    def _camera_info(self, header: Header, width: int, height: int) -> CameraInfo:
        intr = self._intrinsics_for(width, height)
        return CameraInfo(header=header, width=width, height=height, distortion_model=intr.distortion_model,
                          d=list(intr.d), k=list(intr.k), r=list(intr.r), p=list(intr.projection()))

    def release(self) -> None:
        self.source.close()


def main(args: list[str] | None = None) -> int:
    return run_node(CameraNode, args, "camera_node")


if __name__ == "__main__":
    sys.exit(main())
