"""The paper's accuracy tables for a graph run: the results bag scored against the drive's ground truth.

Results are matched to ground-truth frames by the recorded stamp: /bag_player/time_reference
(recorded with the results) maps each sent stamp to the stamp in the source bag; without it the
result stamps are taken as recorded stamps. Only frames the player sent are scored (all of them
when the bag has no time references); a sent frame without results counts its objects as missed.
Metrics are perception_nodes.metrics (../shared/DESIGN.md section 7):
- lane: IoU of the ego-lane polygon (LaneArray.ego_lane_polygon) with the true one, over frames
  whose ground truth has an ego lane; sidewalk: IoU of the filled sidewalk polygons, over frames
  with a true sidewalk. "confidence" = share of frames with IoU > 0.5.
- detection per paper row (vehicles, pedestrians, traffic lights with the right colour, signs
  with the right type) at IoU 0.5, scored exactly as `perception eval detection` scores a scene
  (detection.evaluate.frame_records): ground truth under 12 px tall, more than 50 % hidden or
  more than half outside the image is "don't care", predictions on it count neither way.
- distance: RA of each valid vehicle distance whose box matches a true vehicle at IoU 0.5.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from perception_nodes import metrics
from perception_nodes.bag.reader import BagReader
from perception_nodes.classes import CATEGORY_VEHICLE
from perception_nodes.detection.detector import Detections, empty_detections
from perception_nodes.detection.evaluate import (
    DEFAULT_MAX_OCCLUSION, DEFAULT_MIN_HEIGHT, ROWS, frame_records, no_scores)
from perception_nodes.synth.types import ObjectGT

TIME_REFERENCE_TOPIC = "/bag_player/time_reference"
RESULT_TOPICS = {"detections": "/perception/detections", "lanes": "/perception/lanes",
                 "depth_seg": "/perception/depth_seg", "objects": "/perception/objects"}


def _stamp(obj: Any) -> int:
    return int(obj.header.stamp.sec) * 1_000_000_000 + int(obj.header.stamp.nanosec)


def load_results(path: str | Path) -> tuple[dict[int, dict[str, Any]], set[int] | None]:
    """(recorded stamp -> {"detections": msg, "lanes": msg, "depth_seg": msg, "objects": msg} as rosbags
    objects, recorded stamps of the frames the player sent or None when the bag does not say)."""
    with BagReader(path) as bag:
        present = {t.name for t in bag.topics}
        sent_to_recorded: dict[int, int] = {}
        if TIME_REFERENCE_TOPIC in present:
            for message in bag.messages([TIME_REFERENCE_TOPIC]):
                ref = bag.deserialize(message)
                sent_to_recorded[_stamp(ref)] = int(ref.time_ref.sec) * 1_000_000_000 + int(ref.time_ref.nanosec)
        frames: dict[int, dict[str, Any]] = defaultdict(dict)
        for key, topic in RESULT_TOPICS.items():
            for message in bag.messages([topic]) if topic in present else []:
                obj = bag.deserialize(message)
                frames[sent_to_recorded.get(_stamp(obj), _stamp(obj))][key] = obj
    return dict(frames), (set(sent_to_recorded.values()) if sent_to_recorded else None)


def _points(points: Any) -> np.ndarray:
    return np.array([[p.x, p.y] for p in points], np.float64).reshape(-1, 2)


def _truth(objects: list[dict]) -> list[ObjectGT]:
    """A frame's recorded ground-truth objects as the synthetic world gives them."""
    return [ObjectGT(**{**o, "box": tuple(o["box"])}) for o in objects]   # demo.frame_ground_truth wrote its fields


def _detections(msg: Any) -> Detections:
    """A recorded perception_msgs/DetectionArray (None: no result) as the detector's Detections."""
    dets = msg.detections if msg is not None else []
    if not dets:
        return empty_detections()
    return Detections(np.array([(d.x_min, d.y_min, d.x_max, d.y_max) for d in dets], np.float32).reshape(-1, 4),
                      np.array([d.score for d in dets], np.float32), [str(d.label) for d in dets],
                      np.zeros(len(dets), np.int64), np.array([d.light_state for d in dets], np.int64))


def _distance_pairs(objects: Any, gt_objects: list[dict]) -> list[tuple[float, float]]:
    pairs = []
    truth = [o for o in gt_objects if o["category"] == CATEGORY_VEHICLE]
    for od in objects.objects if objects is not None else []:
        d = od.detection
        if d.category != CATEGORY_VEHICLE or not od.distance_valid:
            continue
        box = (d.x_min, d.y_min, d.x_max, d.y_max)
        ious = [metrics.box_iou(box, o["box"]) for o in truth]
        if ious and max(ious) >= 0.5:
            pairs.append((truth[int(np.argmax(ious))]["distance_m"], float(od.distance_m)))
    return pairs


def evaluate_results(path: str | Path, ground_truth: dict[str, Any]) -> dict[str, Any]:
    """Accuracy figures of the results bag at `path` against a demo ground truth (load_ground_truth)."""
    shape = (int(ground_truth["camera"]["height"]), int(ground_truth["camera"]["width"]))
    results, sent = load_results(path)
    lane_ious, sidewalk_ious, row_frames, label_frames, distances = [], [], [], [], []
    matched = 0
    # frames never sent (a --frames N replay) are not scored; sent frames without results count as misses
    scored_frames = [gt for gt in ground_truth["frames"] if sent is None or gt["stamp_ns"] in sent]
    for gt in scored_frames:
        result = results.get(gt["stamp_ns"], {})
        matched += bool(result)
        if "lanes" in result and len(gt["ego_lane_polygon"]) >= 3:
            pred = metrics.polygon_mask(_points(result["lanes"].ego_lane_polygon), shape)
            lane_ious.append(metrics.mask_iou(pred, metrics.polygon_mask(np.array(gt["ego_lane_polygon"]), shape)))
        if "depth_seg" in result and gt.get("sidewalk_polygons"):
            pred = metrics.polygons_mask([_points(p.points) for p in result["depth_seg"].sidewalk_polygons], shape)
            truth = metrics.polygons_mask([np.array(p) for p in gt["sidewalk_polygons"]], shape)
            sidewalk_ious.append(metrics.mask_iou(pred, truth))
        row_gt, row_pred, label_gt, label_pred = frame_records(
            _detections(result.get("detections")), _truth(gt["objects"]), DEFAULT_MIN_HEIGHT, DEFAULT_MAX_OCCLUSION)
        row_frames.append((row_gt, row_pred))
        label_frames.append((label_gt, label_pred))
        distances += _distance_pairs(result.get("objects"), gt["objects"])
    rows = metrics.detection_scores(row_frames)
    d_true, d_pred = (np.array(v) for v in zip(*distances)) if distances else (np.zeros(0), np.zeros(0))
    return {
        "frames_gt": len(ground_truth["frames"]), "frames_scored": len(scored_frames), "frames_with_results": matched,
        "lane": metrics.iou_stats(lane_ious), "sidewalk": metrics.iou_stats(sidewalk_ious),
        "detection": {name: rows.get(key, no_scores()) for key, name in ROWS.items()},
        "detection_per_label": metrics.detection_scores(label_frames),   # boxes and classes only
        "distance": metrics.distance_stats(d_true, d_pred),
    }


def accuracy_tables(figures: dict[str, Any]) -> list[tuple[str, list[str], list[list[Any]]]]:
    """(title, columns, rows) for report.print_table: segmentation, detection, distance."""
    seg = [[name, figures[name]["mean_iou"], figures[name]["confidence"], figures[name]["n"]]
           for name in ("lane", "sidewalk")]
    det = [[name, r["tp"], r["fp"], r["fn"], r["precision"], r["recall"], r["f1"], r["accuracy"]]
           for name, r in figures["detection"].items()]
    dist = figures["distance"]
    return [
        ("segmentation (IoU)", ["mask", "mean IoU", "confidence (IoU>0.5)", "frames"], seg),
        ("detection (IoU 0.5)", ["class", "TP", "FP", "FN", "precision", "recall", "F1", "accuracy"], det),
        ("distance (vehicles)", ["mean RA", "share RA>0.8", "objects"],
         [[dist["mean_ra"], dist["share_correct"], dist["n"]]]),
    ]
