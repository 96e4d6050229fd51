"""The perception result messages, built from the cores' outputs: one definition shared by the nodes (which
publish them) and `perception batch` (which writes them into a results bag without a ROS graph); and back
into the cores' types for the viewers (gui_node, foxglove_node). No rclpy:
the generated message classes are plain Python objects; `to_cdr` serialises one with the bag typestore.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, Polygon
from perception_msgs.msg import (
    DepthSegmentation,
    Detection,
    DetectionArray,
    Lane,
    LaneArray,
    ObjectArray,
    ObjectDistance,
    Scene,
    StageLatency,
)
from rosbags.interfaces import Nodetype
from sensor_msgs.msg import TimeReference
from std_msgs.msg import Empty, Header

from perception_nodes import classes
from perception_nodes.bag.types import typestore
from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.fusion.scene import FusedObject, LaneInfo, SceneSummary


def ns_to_time(ns: int) -> Time:
    return Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000)


def header_message(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=ns_to_time(stamp_ns), frame_id=frame_id)


# -- bag_player ---------------------------------------------------------------------------------
def time_reference_message(header: Header, recorded_ns: int, source: str) -> TimeReference:
    """/bag_player/time_reference of a frame sent with `header` that the bag recorded at recorded_ns."""
    return TimeReference(header=header, time_ref=ns_to_time(recorded_ns), source=source)


def done_message() -> Empty:
    return Empty()


# -- sgdepth_node ------------------------------------------------------------------------------
def to_polygon(points: np.ndarray) -> Polygon:
    return Polygon(points=[Point32(x=float(x), y=float(y), z=0.0) for x, y in points])


def depth_seg_message(header: Any, result: Any) -> DepthSegmentation:
    """/perception/depth_seg of one frame from depth.pipeline's result."""
    out = DepthSegmentation()
    out.header = header
    out.depth = numpy_to_image(result.depth, "32FC1", header)
    out.class_ids = numpy_to_image(result.class_ids, "mono8", header)
    out.scale_method = int(result.scale_method)
    out.scale_factor = float(result.scale_factor)
    out.road_polygon = to_polygon(result.seg.road_polygon)
    out.sidewalk_polygons = [to_polygon(poly) for poly in result.seg.sidewalk_polygons]
    out.processing_ms = float(result.processing_ms)
    return out


# -- lane_node ---------------------------------------------------------------------------------
def points32(points: np.ndarray) -> list[Point32]:
    return [Point32(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(points).reshape(-1, 2)]


def lane_array_message(header: Any, result: Any) -> LaneArray:
    """/perception/lanes of one frame from lanes.pipeline's LaneResult."""
    out = LaneArray()
    out.header = header
    out.lanes = [Lane(points=points32(line.points), confidence=float(min(max(line.confidence, 0.0), 1.0)),
                      position=int(line.position)) for line in result.lines]
    out.roi_polygon = points32(result.roi.polygon)
    out.roi_source = LaneArray.ROI_DYNAMIC if result.roi.dynamic else LaneArray.ROI_STATIC
    out.ego_lane_polygon = points32(result.ego.polygon)
    out.ego_lane_area_px = float(result.ego.area_px)
    out.ego_offset = float(result.ego.offset) if math.isfinite(result.ego.offset) else math.nan
    out.processing_ms = float(result.timings_ms["total_ms"])
    return out


# -- detection_node ----------------------------------------------------------------------------
def detection_message(dets: Any, i: int) -> Detection:
    x0, y0, x1, y1 = (float(v) for v in dets.boxes[i])
    label = dets.labels[i]
    return Detection(
        x_min=x0, y_min=y0, x_max=x1, y_max=y1, class_id=int(dets.class_ids[i]), label=label,
        category=classes.category_of_class(label), score=float(dets.scores[i]),
        light_state=int(dets.light_states[i]), light_confidence=float(dets.light_confidences[i]),
        sign_type=classes.sign_type_of_class(label))


def detection_array_message(header: Any, model: str, dets: Any, processing_ms: float) -> DetectionArray:
    """/perception/detections of one frame from the detection pipeline's Detections."""
    out = DetectionArray(header=header, model=model, processing_ms=float(processing_ms))
    out.detections = [detection_message(dets, i) for i in range(len(dets))]
    return out


# -- distance_node -----------------------------------------------------------------------------
def to_fused(d: Detection) -> FusedObject:
    return FusedObject(box=(float(d.x_min), float(d.y_min), float(d.x_max), float(d.y_max)),
                       category=int(d.category), label=d.label, score=float(d.score),
                       light_state=int(d.light_state), light_confidence=float(d.light_confidence),
                       sign_type=int(d.sign_type))


def objects_from_msg(msg: ObjectArray) -> list[FusedObject]:
    """An ObjectArray back into FusedObjects (the viewers draw them)."""
    return [replace(to_fused(o.detection), distance_m=float(o.distance_m), distance_status=int(o.distance_status),
                    track_id=int(o.track_id), smoothed_distance_m=float(o.smoothed_distance_m),
                    range_rate_mps=float(o.range_rate_mps), ttc_s=float(o.ttc_s), in_ego_lane=bool(o.in_ego_lane))
            for o in msg.objects]


def scene_from_msg(msg: Scene) -> SceneSummary:
    return SceneSummary(light_state=int(msg.light_state), light_confidence=float(msg.light_confidence),
                        signs_ahead=[int(s) for s in msg.signs_ahead], vehicle_ahead=bool(msg.vehicle_ahead),
                        nearest_track_id=int(msg.nearest_track_id), nearest_distance_m=float(msg.nearest_distance_m),
                        nearest_ttc_s=float(msg.nearest_ttc_s), warnings=int(msg.warnings),
                        warning_texts=list(msg.warning_texts))


def lane_info(msg: LaneArray | None) -> LaneInfo | None:
    if msg is None:
        return None
    polygon = np.array([[p.x, p.y] for p in msg.ego_lane_polygon], np.float32).reshape(-1, 2)
    return LaneInfo(ego_polygon=polygon, ego_offset=float(msg.ego_offset))


def to_object_msg(det: Detection, obj: FusedObject) -> ObjectDistance:
    valid = obj.distance_status == ObjectDistance.DISTANCE_VALID
    return ObjectDistance(detection=det, distance_m=float(obj.distance_m) if valid else math.nan,
                          distance_valid=valid, distance_status=int(obj.distance_status),
                          track_id=int(obj.track_id), smoothed_distance_m=float(obj.smoothed_distance_m),
                          range_rate_mps=float(obj.range_rate_mps), ttc_s=float(obj.ttc_s),
                          in_ego_lane=bool(obj.in_ego_lane))


def object_array_message(header: Any, detections: list[Detection], objects: list[FusedObject],
                         processing_ms: float, depth_missing: bool = False,
                         depth_timeouts_total: int = 0) -> ObjectArray:
    """/perception/objects: each detection with its fused object."""
    return ObjectArray(header=header, depth_missing=bool(depth_missing), depth_timeouts_total=int(depth_timeouts_total),
                       processing_ms=float(processing_ms),
                       objects=[to_object_msg(d, o) for d, o in zip(detections, objects)])


def stage_latency(stage: str, latency_ms: float, processing_ms: float) -> StageLatency:
    return StageLatency(stage=stage, latency_ms=float(latency_ms), processing_ms=float(processing_ms))


def to_scene_msg(summary: SceneSummary, header: Any, latency: list[StageLatency]) -> Scene:
    return Scene(header=header, light_state=int(summary.light_state),
                 light_confidence=float(summary.light_confidence),
                 signs_ahead=[int(s) for s in summary.signs_ahead], vehicle_ahead=bool(summary.vehicle_ahead),
                 nearest_track_id=int(summary.nearest_track_id),
                 nearest_distance_m=float(summary.nearest_distance_m), nearest_ttc_s=float(summary.nearest_ttc_s),
                 warnings=int(summary.warnings), warning_texts=list(summary.warning_texts), latency=latency)


# -- serialising without rclpy -------------------------------------------------------------------
_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
          "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def _field(value: Any, node: tuple[Any, Any]) -> Any:
    kind, detail = node
    if kind == Nodetype.NAME:
        return to_rosbags(value, detail)
    if kind == Nodetype.BASE:
        return value
    element, _ = detail
    if element[0] == Nodetype.BASE and element[1][0] in _NUMPY:
        data = value.tobytes() if hasattr(value, "tobytes") and not isinstance(value, np.ndarray) else value
        if isinstance(data, (bytes, bytearray)):
            return np.frombuffer(data, _NUMPY[element[1][0]]).copy()
        return np.asarray(data, _NUMPY[element[1][0]])
    return [_field(v, element) for v in value]


def to_rosbags(msg: Any, msgtype: str) -> Any:
    """A generated ROS message object as the typestore's object of `msgtype` (the inverse of types.to_ros)."""
    store = typestore()
    _, fields = store.fielddefs[msgtype]
    # an empty message (std_msgs/Empty) has a placeholder member in the typestore, none in the class
    return store.types[msgtype](**{name: _field(getattr(msg, name), node) if hasattr(msg, name) else 0
                                   for name, node in fields})


def to_cdr(msg: Any, msgtype: str) -> bytes:
    """A generated ROS message object as CDR (what a raw subscription receives), without rclpy."""
    return bytes(typestore().serialize_cdr(to_rosbags(msg, msgtype), msgtype))
