"""lane_node: camera image (+ the same frame's segmentation) -> lanes clipped to a dynamic ROI, ego lane.

In:  /camera/image_raw (sensor_msgs/Image, latest-only)
     /perception/depth_seg (perception_msgs/DepthSegmentation; class_ids mono8, road = 0)
Out: /perception/lanes (perception_msgs/LaneArray, the source image header), and, only while
     someone subscribes, /perception/lanes/debug (bgr8 overlay).
Each image is paired with the DepthSegmentation of the same stamp (core.stamp_sync); if sgdepth_node is
known to have skipped it (its segmentation of a later frame came first) or none arrives within
roi_timeout_s of the image (longer when segmentations have lately lagged more), the frame is processed
with the static trapezoid (roi_source = ROI_STATIC). With follow_frames, only the frames detection_node
announces on /perception/frames_taken (std_msgs/Header) are processed (images are then queued a
few deep instead of latest-only).
ego_mask (the car's own hood / dashboard) is cut out of the ROI: no lane point, polyline or ego-lane
area on it; with ego_mask auto it is estimated from the first processed frames (none until then).
A managed node (nodes/common.ManagedNode): configure loads the weights and builds the detector, activate
subscribes and publishes. A missing or mismatched weights file fails configure naming it (with autostart,
the default, the node exits 1); a bad message is logged and dropped, the node keeps running.
"""
from __future__ import annotations

import sys

import numpy as np
from perception_msgs.msg import DepthSegmentation, LaneArray
from sensor_msgs.msg import Image

from perception_nodes.bag.messages import lane_array_message
from perception_nodes.core.image_codec import (
    image_to_bgr,
    image_to_numpy,
    numpy_to_image,
)
from perception_nodes.core.stamp_sync import MatchedFrame, StampMatcher
from perception_nodes.nodes.common import (
    RESULTS,
    ManagedNode,
    ego_mask_source,
    followed_summary,
    guarded,
    run_node,
    stamp_to_ns,
    subscribe_camera,
    update_ego_mask,
)
from perception_nodes.params import lane_node as schema


class LaneNode(ManagedNode):
    NAME, SCHEMA = "lane_node", schema

    def configure(self, p: dict) -> None:
        self.ego = ego_mask_source(self, p)
        import torch  # heavy imports after the parameters are known to be valid

        from perception_nodes.lanes.pipeline import DEFAULT_WEIGHTS, lane_detector

        torch.set_num_threads(int(p["threads"]))
        self.detector = lane_detector(p)  # a missing / mismatched weights file: an error naming it
        self.add_on_set_parameters_callback(self._on_set)
        streams = ("image", "seg")
        self.matcher = StampMatcher(streams, required=streams if p["dynamic_roi"] else ("image",),
                                    timeout_s=float(p["roi_timeout_s"]), max_pending=int(p["max_pending"]),
                                    anchor="image", in_order=True)
        self.describe(weights=p["weights"] or DEFAULT_WEIGHTS, backend=str(self.detector.runner))
        self.frames = {"dynamic": 0, "static": 0}
        height, width = self.detector.input_hw
        self.get_logger().info(f"PINet from {p['weights'] or DEFAULT_WEIGHTS} ({self.detector.runner}, "
                               f"{self.detector.model.n_blocks} block(s), input {width}x{height}); dynamic ROI "
                               f"{bool(p['dynamic_roi'])}, timeout {p['roi_timeout_s']} s")

    def activate(self, p: dict) -> None:
        self.pub = self.create_publisher(LaneArray, "perception/lanes", RESULTS)
        self.pub_debug = self.create_publisher(Image, "perception/lanes/debug", RESULTS)
        self.gate = subscribe_camera(self, self.on_image, bool(p["follow_frames"]))
        if p["dynamic_roi"]:
            # a small queue: a segmentation that arrives while we process a frame must not be lost
            self.create_subscription(DepthSegmentation, "perception/depth_seg", self.on_seg, RESULTS)
        self.create_timer(0.02, self.on_timer)

    def _on_set(self, params: list):
        from rcl_interfaces.msg import SetParametersResult

        from perception_nodes.lanes.pipeline import lane_config

        current = {name: self.get_parameter(name).value for name in (q.name for q in schema.PARAMS)}
        current.update({q.name: q.value for q in params})
        self.detector.cfg = lane_config(current, self.detector.weights_defaults, self.detector.cfg.ego_mask)
        return SetParametersResult(successful=True)

    @guarded("camera/image_raw")
    def on_image(self, msg: Image) -> None:
        bgr = image_to_bgr(msg)  # ImageFormatError on a bad encoding / buffer, before it is queued
        self._handle(self.matcher.add("image", stamp_to_ns(msg.header.stamp), (msg, bgr)))

    @guarded("perception/depth_seg")
    def on_seg(self, msg: DepthSegmentation) -> None:
        ids = image_to_numpy(msg.class_ids)
        if ids.ndim != 2 or msg.class_ids.encoding not in ("mono8", "8UC1"):
            raise ValueError(f"class_ids must be mono8, got {msg.class_ids.encoding}")
        self._handle(self.matcher.add("seg", stamp_to_ns(msg.header.stamp), ids))

    def on_timer(self) -> None:
        self._handle(self.matcher.expire())

    def _handle(self, frames: list[MatchedFrame]) -> None:
        for frame in frames:
            if "image" not in frame.items:
                continue  # a segmentation whose image was skipped (latest-only): nothing to do
            msg, bgr = frame.items["image"]
            try:
                self._process(msg, bgr, frame.items.get("seg"))
            except Exception as error:  # e.g. a 1x1 image: log, keep running
                self._bad_messages = getattr(self, "_bad_messages", 0) + 1
                self.health.error(f"frame {frame.stamp_ns}: {type(error).__name__}: {error}")
                self.get_logger().error(f"dropped frame {frame.stamp_ns} ({type(error).__name__}: {error}); "
                                        f"{self._bad_messages} bad message(s) so far")

    def _process(self, msg: Image, bgr: np.ndarray, class_ids: np.ndarray | None) -> None:
        if self.ego.estimating:
            self.detector.cfg.ego_mask = update_ego_mask(self, self.ego, bgr)
        result = self.detector.detect(bgr, class_ids)
        out = lane_array_message(msg.header, result)
        self.pub.publish(out)
        self.health.done(out.processing_ms)
        self.frames["dynamic" if result.roi.dynamic else "static"] += 1
        if self.pub_debug.get_subscription_count() > 0:  # drawing + encoding costs ms: only for a viewer
            from perception_nodes.lanes.draw import draw_lanes

            self.pub_debug.publish(numpy_to_image(draw_lanes(bgr, result), "bgr8", msg.header))

    def release(self) -> None:
        self.get_logger().info(f"frames: {self.frames['dynamic']} with dynamic ROI, {self.frames['static']} "
                               f"static{followed_summary(getattr(self, 'gate', None))}")


def main(args: list[str] | None = None) -> int:
    return run_node(LaneNode, args, "lane_node")


if __name__ == "__main__":
    sys.exit(main())
