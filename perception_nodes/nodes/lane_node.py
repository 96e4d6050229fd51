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
A missing or mismatched weights file stops the node at start-up naming it (exit 1); a bad message
is logged and dropped, the node keeps running.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from rclpy.node import Node
from geometry_msgs.msg import Point32
from sensor_msgs.msg import Image

from perception_msgs.msg import DepthSegmentation, Lane, LaneArray
from perception_nodes.core.image_codec import image_to_bgr, image_to_numpy, numpy_to_image
from perception_nodes.core.stamp_sync import MatchedFrame, StampMatcher
from perception_nodes.models.weights_file import for_parameter
from perception_nodes.nodes.common import (EGO_MASK_FRAMES_PARAM, EGO_MASK_PARAM, RESULTS, Param, declare_parameters,
                                           ego_mask_source, followed_summary, guarded, run_node, stamp_to_ns,
                                           subscribe_camera, update_ego_mask)

PARAMS = [
    Param("weights", "PINet weights (ours or a published CULane .pkl); empty = the bundled "
                     "perception_nodes/weights/pinet_synth.pt", read_only=True),
    Param("n_blocks", "hourglass blocks to run (cuts the network); 0 = all in the checkpoint", 0, 8, read_only=True),
    Param("threshold_point", "key-point threshold on the raw confidence; 0 = the value stored with the "
                             "weights (the published checkpoints: the original 0.96)", 0.0, 2.0),
    Param("threshold_instance", "instance clustering distance threshold (original: 0.08)", 0.0, 10.0),
    Param("min_points", "a lane needs at least this many key points; 0 = the value stored with the weights "
                        "(the published checkpoints: the original 6, i.e. more than 5)", 0, 100),
    Param("lone_line_min_confidence", "a line found alone needs this mean key-point confidence (else no lane "
                                      "is reported); 0 = the value stored with the weights, at or below "
                                      "threshold_point = off", 0.0, 2.0),
    Param("polyline_step_px", "row spacing of the output polylines [px]", 1.0, 100.0),
    Param("polyline_degree", "degree of the smooth x(y) fit per lane", 1, 3),
    Param("dynamic_roi", "pair frames with /perception/depth_seg and clip lanes to the road ROI", read_only=True),
    Param("roi_timeout_s", "wait this long for the frame's segmentation, then use the static ROI [s]",
          0.0, 10.0, read_only=True),
    Param("roi_dilate_px", "dilation of the filled road hull [px]", 0, 200),
    Param("roi_erode_px", "erosion after the dilation [px]", 0, 200),
    Param("static_roi_top_y", "static trapezoid: top edge as a fraction of the image height", 0.0, 1.0),
    Param("static_roi_top_left", "static trapezoid: top-left x as a fraction of the width", 0.0, 1.0),
    Param("static_roi_top_right", "static trapezoid: top-right x as a fraction of the width", 0.0, 1.0),
    Param("static_roi_bottom_left", "static trapezoid: bottom-left x as a fraction of the width", 0.0, 1.0),
    Param("static_roi_bottom_right", "static trapezoid: bottom-right x as a fraction of the width", 0.0, 1.0),
    Param("lane_width_m", "lane width prior, used where one ego-lane edge is unmarked [m]", 1.0, 10.0),
    Param("camera_height_m", "camera height above the road, for that prior [m]", 0.1, 10.0),
    Param("max_pending", "frames waiting for their segmentation at most", 1, 1000, read_only=True),
    Param("follow_frames", "process only the frames detection_node announces on perception/frames_taken "
                           "(every result of the graph then exists for the same frames)", read_only=True),
    Param("threads", "torch CPU threads", 1, 64, read_only=True),
    EGO_MASK_PARAM,
    EGO_MASK_FRAMES_PARAM,
]


def points32(points: np.ndarray) -> list[Point32]:
    return [Point32(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(points).reshape(-1, 2)]


class LaneNode(Node):
    def __init__(self) -> None:
        super().__init__("lane_node")
        p = declare_parameters(self, "lane_node", PARAMS, live=True)
        self.ego = ego_mask_source(self, p)
        import torch  # heavy imports after the parameters are known to be valid

        from perception_nodes.lanes.evaluate import BUNDLED_WEIGHTS
        from perception_nodes.lanes.pipeline import LaneConfig, LaneDetector

        torch.set_num_threads(int(p["threads"]))
        weights = Path(p["weights"]) if p["weights"] else BUNDLED_WEIGHTS
        with for_parameter("weights", weights, "a PINet checkpoint: a roadsense .pt or a published CULane .pkl"):
            if not weights.is_file():
                raise FileNotFoundError(f"PINet weights file {weights} does not exist")
            self.detector = LaneDetector.from_weights(str(weights), int(p["n_blocks"]) or None,
                                                      LaneConfig(ego_mask=self.ego.mask))
        self._apply(p)
        self.add_on_set_parameters_callback(self._on_set)
        streams = ("image", "seg")
        self.matcher = StampMatcher(streams, required=streams if p["dynamic_roi"] else ("image",),
                                    timeout_s=float(p["roi_timeout_s"]), max_pending=int(p["max_pending"]),
                                    anchor="image", in_order=True)
        self.pub = self.create_publisher(LaneArray, "perception/lanes", RESULTS)
        self.pub_debug = self.create_publisher(Image, "perception/lanes/debug", RESULTS)
        self.gate = subscribe_camera(self, self.on_image, bool(p["follow_frames"]))
        if p["dynamic_roi"]:
            # a small queue: a segmentation that arrives while we process a frame must not be lost
            self.create_subscription(DepthSegmentation, "perception/depth_seg", self.on_seg, RESULTS)
        self.create_timer(0.02, self.on_timer)
        self.frames = {"dynamic": 0, "static": 0}
        self.get_logger().info(f"PINet from {weights} ({self.detector.model.n_blocks} block(s), input "
                               f"{self.detector.input_hw[1]}x{self.detector.input_hw[0]}); dynamic ROI "
                               f"{bool(p['dynamic_roi'])}, timeout {p['roi_timeout_s']} s")

    def _apply(self, p: dict) -> None:
        cfg = self.detector.cfg
        own = self.detector.weights_defaults
        cfg.threshold_point = float(p["threshold_point"]) or own["threshold_point"]
        cfg.threshold_instance = float(p["threshold_instance"])
        cfg.min_points = int(p["min_points"]) or own["min_points"]
        cfg.lone_line_min_confidence = float(p["lone_line_min_confidence"]) or own["lone_line_min_confidence"]
        cfg.polyline_step_px = float(p["polyline_step_px"])
        cfg.polyline_degree = int(p["polyline_degree"])
        cfg.roi_dilate_px, cfg.roi_erode_px = int(p["roi_dilate_px"]), int(p["roi_erode_px"])
        cfg.lane_width_m, cfg.camera_height_m = float(p["lane_width_m"]), float(p["camera_height_m"])
        cfg.static_roi = tuple(float(p[f"static_roi_{k}"]) for k in
                               ("top_y", "top_left", "top_right", "bottom_left", "bottom_right"))

    def _on_set(self, params: list):
        from rcl_interfaces.msg import SetParametersResult

        current = {name: self.get_parameter(name).value for name in (q.name for q in PARAMS)}
        current.update({q.name: q.value for q in params})
        self._apply(current)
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
                self.get_logger().error(f"dropped frame {frame.stamp_ns} ({type(error).__name__}: {error}); "
                                        f"{self._bad_messages} bad message(s) so far")

    def _process(self, msg: Image, bgr: np.ndarray, class_ids: np.ndarray | None) -> None:
        if self.ego.estimating:
            self.detector.cfg.ego_mask = update_ego_mask(self, self.ego, bgr)
        result = self.detector.detect(bgr, class_ids)
        out = LaneArray()
        out.header = msg.header
        out.lanes = [Lane(points=points32(line.points), confidence=float(min(max(line.confidence, 0.0), 1.0)),
                          position=int(line.position)) for line in result.lines]
        out.roi_polygon = points32(result.roi.polygon)
        out.roi_source = LaneArray.ROI_DYNAMIC if result.roi.dynamic else LaneArray.ROI_STATIC
        out.ego_lane_polygon = points32(result.ego.polygon)
        out.ego_lane_area_px = float(result.ego.area_px)
        out.ego_offset = float(result.ego.offset) if math.isfinite(result.ego.offset) else math.nan
        out.processing_ms = float(result.timings_ms["total_ms"])
        self.pub.publish(out)
        self.frames["dynamic" if result.roi.dynamic else "static"] += 1
        if self.pub_debug.get_subscription_count() > 0:  # drawing + encoding costs ms: only for a viewer
            from perception_nodes.lanes.draw import draw_lanes

            self.pub_debug.publish(numpy_to_image(draw_lanes(bgr, result), "bgr8", msg.header))

    def close(self) -> None:
        self.get_logger().info(f"frames: {self.frames['dynamic']} with dynamic ROI, {self.frames['static']} "
                               f"static{followed_summary(self.gate)}")


def main(args: list[str] | None = None) -> int:
    return run_node(LaneNode, args, "lane_node")


if __name__ == "__main__":
    sys.exit(main())
