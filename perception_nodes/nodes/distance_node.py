"""distance_node: detections + the same frame's depth / segmentation (+ lanes) -> objects with distance, scene.

In:  /perception/detections (perception_msgs/DetectionArray)
     /perception/depth_seg   (perception_msgs/DepthSegmentation: depth 32FC1 [m], class_ids mono8)
     /perception/lanes       (perception_msgs/LaneArray; ego-lane polygon and ego_offset), when use_lanes
     /camera/camera_info     (sensor_msgs/CameraInfo; the source image size, else image_width/height)
Out: /perception/objects (perception_msgs/ObjectArray), /perception/scene (perception_msgs/Scene),
     both with the header of the source camera frame.

Streams are paired by source stamp (core.stamp_sync, bounded), anchored on the detections: depth and lanes,
which are usually faster, wait for their frame's detections however long these take. A frame is fused as
soon as its depth and lanes are in, or known never to come (each stage works frame after frame, so a later
stamp from it means it skipped this one), else after the safety net sync_timeout_s from its detections
(longer when depth / lanes have lately come later than that). A frame without depth is still published:
its detections without distance (DISTANCE_NO_DEPTH, depth_missing, counted in depth_timeouts_total) and a
scene flagged WARN_PARTIAL. Depth / lanes of a frame whose detections never come are dropped and counted.
The algorithms live in perception_nodes.fusion.
Detections on ego_mask (the car's own hood / dashboard; core.ego_mask's box rule, on the source image size) get
no distance and are left out of the objects (counted): an unmasked upstream must not make the hood an obstacle.
With ego_mask auto this node, which sees no images, relies on detection_node's estimate.
A managed node (nodes/common.ManagedNode): configure builds the fusion engine and the stamp matcher (a bad
ego_mask fails it), activate subscribes and publishes.
"""
from __future__ import annotations

import sys
from typing import Any

import numpy as np
from perception_msgs.msg import (
    DepthSegmentation,
    Detection,
    DetectionArray,
    LaneArray,
    ObjectArray,
    Scene,
    StageLatency,
)
from sensor_msgs.msg import CameraInfo

from perception_nodes.bag.messages import lane_info, to_fused, to_object_msg, to_scene_msg
from perception_nodes.core.ego_mask import is_auto, parse_ego_mask
from perception_nodes.core.image_codec import image_to_numpy
from perception_nodes.core.stamp_sync import MatchedFrame, StampMatcher
from perception_nodes.fusion.engine import FusionEngine, fusion_config
from perception_nodes.nodes.common import (
    LATEST_ONLY,
    RESULTS,
    ManagedNode,
    Stopwatch,
    guarded,
    latency_ms,
    run_node,
    stamp_to_ns,
)
from perception_nodes.params import distance_node as schema

STREAMS = ("detections", "depth_seg", "lanes")


class DistanceNode(ManagedNode):
    NAME, SCHEMA = "distance_node", schema

    def configure(self, p: dict) -> None:
        try:
            self.ego_mask = None if is_auto(p["ego_mask"]) else parse_ego_mask(p["ego_mask"])
        except ValueError as error:
            raise ValueError(f"parameter 'ego_mask': {error}") from None
        self.on_ego = 0    # detections on the ego mask, skipped
        self.engine = FusionEngine(fusion_config(p))
        self.image_size = (int(p["image_width"]), int(p["image_height"]))
        streams = STREAMS if p["use_lanes"] else STREAMS[:2]
        self.matcher = StampMatcher(streams, timeout_s=float(p["sync_timeout_s"]), max_pending=int(p["max_pending"]),
                                    anchor="detections", in_order=True)
        self.depth_timeouts = 0
        self.partial = {"skipped upstream": 0, "timed out": 0}
        self.orphans = 0   # depth / lanes whose detections never came
        self.published = 0
        self.describe(method=p["method"])
        self.get_logger().info(
            f"fusing with the {p['method']} method, mask {'on' if p['use_mask'] else 'off'}, occluders "
            f"{'excluded' if p['exclude_occluders'] else 'kept'}, lanes "
            f"{'on' if p['use_lanes'] else 'off'}, sync timeout {p['sync_timeout_s']} s; ego mask "
            f"{self.ego_mask.spec if self.ego_mask else 'from upstream' if is_auto(p['ego_mask']) else 'off'}")

    def activate(self, p: dict) -> None:
        self.pub_objects = self.create_publisher(ObjectArray, "perception/objects", RESULTS)
        self.pub_scene = self.create_publisher(Scene, "perception/scene", RESULTS)
        # results of other nodes: a small queue (not latest-only), so one of a pair is not lost while we fuse
        self.create_subscription(DetectionArray, "perception/detections", self.on_detections, RESULTS)
        self.create_subscription(DepthSegmentation, "perception/depth_seg", self.on_depth, RESULTS)
        if p["use_lanes"]:
            self.create_subscription(LaneArray, "perception/lanes", self.on_lanes, RESULTS)
        self.create_subscription(CameraInfo, "camera/camera_info", self.on_camera_info, LATEST_ONLY)
        self.create_timer(0.02, self.on_timer)

    def _stage(self, stage: str, msg: Any) -> StageLatency:
        return StageLatency(stage=stage, latency_ms=float(latency_ms(self, msg.header.stamp)),
                            processing_ms=float(msg.processing_ms))

    @guarded("camera/camera_info")
    def on_camera_info(self, msg: CameraInfo) -> None:
        if msg.width > 0 and msg.height > 0:
            self.image_size = (int(msg.width), int(msg.height))

    @guarded("perception/detections")
    def on_detections(self, msg: DetectionArray) -> None:
        self.health.frame_in()
        self._handle(self.matcher.add("detections", stamp_to_ns(msg.header.stamp),
                                      (msg, self._stage("detection", msg))))

    @guarded("perception/depth_seg")
    def on_depth(self, msg: DepthSegmentation) -> None:
        if msg.depth.encoding != "32FC1":
            raise ValueError(f"depth must be 32FC1, got '{msg.depth.encoding}'")
        depth = image_to_numpy(msg.depth)
        ids = image_to_numpy(msg.class_ids) if msg.class_ids.height and msg.class_ids.width else None
        if ids is not None and ids.shape != depth.shape:
            raise ValueError(f"class_ids {ids.shape} and depth {depth.shape} differ in size")
        self._handle(self.matcher.add("depth_seg", stamp_to_ns(msg.header.stamp),
                                      (depth, ids, self._stage("depth_seg", msg))))

    @guarded("perception/lanes")
    def on_lanes(self, msg: LaneArray) -> None:
        self._handle(self.matcher.add("lanes", stamp_to_ns(msg.header.stamp), (msg, self._stage("lanes", msg))))

    def on_timer(self) -> None:
        self._handle(self.matcher.expire())

    def _handle(self, frames: list[MatchedFrame]) -> None:
        for frame in frames:
            if "detections" not in frame.items:
                self.orphans += 1
                continue
            if frame.missing:
                self.partial["timed out" if frame.timed_out else "skipped upstream"] += 1
            self._fuse(frame)

    def _fuse(self, frame: MatchedFrame) -> None:
        with Stopwatch() as sw:
            det_msg, det_stage = frame.items["detections"]
            depth, ids, depth_stage = frame.items.get("depth_seg", (None, None, None))
            lanes_msg, lanes_stage = frame.items.get("lanes", (None, None))
            missing = list(frame.missing)
            detections = self._off_ego(det_msg.detections)
            objects = [to_fused(d) for d in detections]
            summary = self.engine.process(frame.stamp_ns * 1e-9, objects, self.image_size, depth, ids,
                                          lane_info(lanes_msg), missing)
            out = ObjectArray(header=det_msg.header, depth_missing=depth is None,
                              objects=[to_object_msg(d, o) for d, o in zip(detections, objects)])
        if depth is None:
            self.depth_timeouts += 1
        out.depth_timeouts_total = self.depth_timeouts
        out.processing_ms = float(sw.ms)
        self.health.done(sw.ms)
        self.pub_objects.publish(out)
        stages = [s for s in (det_stage, depth_stage, lanes_stage) if s is not None]
        stages.append(StageLatency(stage="fusion", latency_ms=float(latency_ms(self, det_msg.header.stamp)),
                                   processing_ms=float(sw.ms)))
        self.pub_scene.publish(to_scene_msg(summary, det_msg.header, stages))
        self.published += 1

    def _off_ego(self, detections: list[Detection]) -> list[Detection]:
        """The detections not on the ego mask (all without one)."""
        if self.ego_mask is None or not detections:
            return list(detections)
        boxes = np.array([[d.x_min, d.y_min, d.x_max, d.y_max] for d in detections], np.float64)
        keep = self.ego_mask.keep_off_ego(boxes, *self.image_size)
        self.on_ego += int((~keep).sum())
        return [d for d, k in zip(detections, keep) if k]

    def release(self) -> None:
        self.get_logger().info(
            f"published {self.published} frame(s) ({self.partial['skipped upstream']} partial as a stage skipped "
            f"them, {self.partial['timed out']} timed out), {self.depth_timeouts} without depth, {self.on_ego} "
            "detection(s) on the ego mask skipped; "
            f"{self.orphans} depth / lane message(s) without detections; "
            f"{self.matcher.dropped_late} late duplicate(s) dropped")


def main(args: list[str] | None = None) -> int:
    return run_node(DistanceNode, args, "distance_node")


if __name__ == "__main__":
    sys.exit(main())
