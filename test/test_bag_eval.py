"""graph_eval.py: a results bag scored against demo-style ground truth, matched through
/bag_player/time_reference (restamped replay)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception_nodes.bag import BagWriter, typestore
from perception_nodes.graph_eval import evaluate_results

T = typestore().types
RECORDED = [5_000_000_000 + i * 100_000_000 for i in range(3)]
SENT = [9_000_000_000 + i * 70_000_000 for i in range(3)]
LANE = [[500.0, 719.0], [780.0, 719.0], [660.0, 400.0], [620.0, 400.0]]
SIDEWALK = [[0.0, 500.0], [300.0, 500.0], [300.0, 719.0], [0.0, 719.0]]


def _time(ns: int):
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int):
    return T["std_msgs/msg/Header"](stamp=_time(ns), frame_id="camera")


def _gt_objects() -> list[dict]:
    return [
        {"track_id": 1, "label": "vehicle", "kind": "car", "category": 0, "box": [600, 400, 700, 480],
         "distance_m": 20.0, "light_state": 0, "sign_type": 0, "occlusion": 0.0},
        {"track_id": 2, "label": "traffic_light", "kind": "traffic_light", "category": 2, "box": [900, 100, 920, 150],
         "distance_m": 30.0, "light_state": 1, "sign_type": 0, "occlusion": 0.0},
        {"track_id": 3, "label": "stop", "kind": "sign", "category": 3, "box": [1000, 300, 1030, 330],
         "distance_m": 25.0, "light_state": 0, "sign_type": 1, "occlusion": 0.0},
        {"track_id": 4, "label": "pedestrian", "kind": "person", "category": 1, "box": [100, 300, 104, 305],
         "distance_m": 60.0, "light_state": 0, "sign_type": 0, "occlusion": 0.0},  # 5 px high: ignored
    ]


def _ground_truth() -> dict:
    frames = [{"index": i, "stamp_ns": ns, "segment": "city", "objects": _gt_objects(), "lanes": [],
               "ego_lane_polygon": LANE, "sidewalk_polygons": [SIDEWALK], "road_polygons": []}
              for i, ns in enumerate(RECORDED)]
    return {"camera": {"width": 1280, "height": 720}, "frames": frames}


def _detection(box, label: str, category: int, light: int = 0, sign: int = 0):
    return T["perception_msgs/msg/Detection"](
        x_min=box[0], y_min=box[1], x_max=box[2], y_max=box[3], class_id=0, label=label, category=category,
        score=0.9, light_state=light, light_confidence=0.9 if light else 0.0, sign_type=sign)


def _points(points):
    return [T["geometry_msgs/msg/Point32"](x=x, y=y, z=0.0) for x, y in points]


def _write_results(path: Path, wrong_light_in_frame: int) -> None:
    with BagWriter(path) as writer:
        for topic, msgtype in [("/bag_player/time_reference", "sensor_msgs/msg/TimeReference"),
                               ("/perception/detections", "perception_msgs/msg/DetectionArray"),
                               ("/perception/lanes", "perception_msgs/msg/LaneArray"),
                               ("/perception/depth_seg", "perception_msgs/msg/DepthSegmentation"),
                               ("/perception/objects", "perception_msgs/msg/ObjectArray")]:
            writer.add_topic(topic, msgtype)
        empty = T["sensor_msgs/msg/Image"](header=_header(0), height=0, width=0, encoding="32FC1", is_bigendian=0,
                                           step=0, data=np.zeros(0, np.uint8))
        for i, (sent, recorded) in enumerate(zip(SENT, RECORDED)):
            h = _header(sent)
            writer.write("/bag_player/time_reference", sent, T["sensor_msgs/msg/TimeReference"](
                header=h, time_ref=_time(recorded), source="/cam"))
            light = 3 if i == wrong_light_in_frame else 1
            dets = [_detection((600, 400, 700, 480), "vehicle", 0), _detection((900, 100, 920, 150), "traffic_light", 2,
                                                                                 light=light),
                    _detection((1000, 300, 1030, 330), "stop", 3, sign=1),
                    _detection((100, 300, 104, 305), "pedestrian", 1)]  # on the ignored GT: not an FP
            writer.write("/perception/detections", sent + 1, T["perception_msgs/msg/DetectionArray"](
                header=h, detections=dets, model="m", processing_ms=1.0))
            writer.write("/perception/lanes", sent + 1, T["perception_msgs/msg/LaneArray"](
                header=h, lanes=[], roi_polygon=[], roi_source=0, ego_lane_polygon=_points(LANE),
                ego_lane_area_px=0.0, ego_offset=0.0, processing_ms=1.0))
            polygon = T["geometry_msgs/msg/Polygon"]
            writer.write("/perception/depth_seg", sent + 1, T["perception_msgs/msg/DepthSegmentation"](
                header=h, depth=empty, class_ids=empty, scale_method=2, scale_factor=1.0,
                road_polygon=polygon(points=[]), sidewalk_polygons=[polygon(points=_points(SIDEWALK))],
                processing_ms=1.0))
            objects = [T["perception_msgs/msg/ObjectDistance"](
                detection=dets[0], distance_m=18.0, distance_valid=True, distance_status=0, track_id=1,
                smoothed_distance_m=18.0, range_rate_mps=0.0, ttc_s=float("inf"), in_ego_lane=True)]
            writer.write("/perception/objects", sent + 2, T["perception_msgs/msg/ObjectArray"](
                header=h, objects=objects, depth_missing=False, depth_timeouts_total=0, processing_ms=1.0))


def test_perfect_run_scores_one_and_a_wrong_colour_counts(tmp_path: Path) -> None:
    _write_results(tmp_path / "results", wrong_light_in_frame=2)
    figures = evaluate_results(tmp_path / "results", _ground_truth())
    assert figures["frames_with_results"] == 3
    assert figures["lane"]["mean_iou"] == pytest.approx(1.0) and figures["lane"]["n"] == 3
    assert figures["sidewalk"]["mean_iou"] == pytest.approx(1.0)
    det = figures["detection"]
    assert (det["vehicles"]["tp"], det["vehicles"]["fp"], det["vehicles"]["fn"]) == (3, 0, 0)
    assert (det["signs"]["tp"], det["signs"]["f1"]) == (3, 1.0)
    assert (det["lights"]["tp"], det["lights"]["fp"], det["lights"]["fn"]) == (2, 1, 1)
    assert det["pedestrians"]["tp"] == det["pedestrians"]["fp"] == det["pedestrians"]["fn"] == 0
    assert figures["distance"]["n"] == 3 and figures["distance"]["mean_ra"] == pytest.approx(0.9)


def test_unmatched_stamps_give_no_results(tmp_path: Path) -> None:
    _write_results(tmp_path / "results", wrong_light_in_frame=-1)
    gt = _ground_truth()
    for frame in gt["frames"]:
        frame["stamp_ns"] += 1  # not what the player recorded
    figures = evaluate_results(tmp_path / "results", gt)
    assert figures["frames_scored"] == 0  # the player never sent these frames: not scored
    gt_no_refs = _ground_truth()
    _strip_time_references(tmp_path / "results", tmp_path / "plain")
    for frame in gt_no_refs["frames"]:
        frame["stamp_ns"] += 1
    figures = evaluate_results(tmp_path / "plain", gt_no_refs)  # no time references: every frame scored
    assert figures["frames_scored"] == 3 and figures["frames_with_results"] == 0 and figures["lane"]["n"] == 0
    assert figures["detection"]["vehicles"]["fn"] == 3


def _strip_time_references(source: Path, target: Path) -> None:
    from perception_nodes.bag import BagReader

    with BagReader(source) as bag, BagWriter(target) as writer:
        for topic in bag.topics:
            if topic.name != "/bag_player/time_reference":
                writer.add_topic(topic.name, topic.msgtype)
        for message in bag.messages([t.name for t in bag.topics if t.name != "/bag_player/time_reference"]):
            writer.write(message.topic, message.timestamp_ns, message.raw)
