"""Detection-side dataset readers (KITTI, BDD100K, COCO, YOLO) and the KITTI AP metric.

Fixtures are written into tmp_path by each test; the real KITTI samples under ../shared are read only
where present (skipped otherwise)."""
from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception_nodes import classes
from perception_nodes.datasets import DONT_CARE, OTHER_CLASS, BoxLabel, DatasetError, read_dataset
from perception_nodes.detection.kitti_ap import kitti_ap, score_thresholds
from perception_nodes.paths import shared_dir

VEHICLE, PEDESTRIAN = classes.CATEGORY_VEHICLE, classes.CATEGORY_PEDESTRIAN


def _image(path: Path, width: int = 32, height: int = 16) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.zeros((height, width, 3), np.uint8))
    return path


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------
# KITTI
# ---------------------------------------------------------------------------------------
KITTI_LINES = [
    # Car, ry 0, bottom centre (2, 1.5, 10), h 1.5 w 1.6 l 4 -> centre (2, 0.75, 10); vertical face centres
    # (4, .75, 10) |10.80|, (0, .75, 10) |10.03|, (2, .75, 10.8), (2, .75, 9.2) |sqrt(89.2025) = 9.4447| -> z 9.2
    "Car 0.50 1 -1.57 100.00 120.00 300.00 250.00 1.50 1.60 4.00 2.00 1.50 10.00 0.00",
    # Van, ry pi/2: length along (0, 0, -1); centre (-3, .8, 20); faces (-3, .8, 17.5) |17.77|, (-3, .8, 22.5),
    # (-2, .8, 20) |20.12|, (-4, .8, 20) -> z 17.5
    "Van 0.00 0 1.00 10.00 20.00 60.00 70.00 1.60 2.00 5.00 -3.00 1.60 20.00 1.5707963267948966",
    # Pedestrian off to the side, ry 0: centre (10, 0, 5); faces (12, 0, 5) |13|, (8, 0, 5) |sqrt(89) = 9.434|,
    # (10, 0, 6) |11.66|, (10, 0, 4) |10.77| -> the nearest face is (8, 0, 5), z 5 (not the smallest z, 4)
    "Pedestrian 0.00 2 0.10 400.00 100.00 420.00 160.00 2.00 2.00 4.00 10.00 1.00 5.00 0.00",
    "Cyclist 0.10 3 0.20 500.00 100.00 530.00 170.00 1.80 0.60 1.80 1.00 1.50 30.00 0.00",
    "Tram 0.00 0 0.30 600.00 100.00 700.00 180.00 3.50 2.60 15.00 -8.00 1.70 40.00 0.00",
    "DontCare -1 -1 -10 400.00 150.00 450.00 200.00 -1 -1 -1 -1000 -1000 -1000 -10",
]
CALIB = ("P0: 7 0 6 0 0 7 1 0 0 0 1 0\n"
         "P2: 7.0e+02 0 6.0e+02 4.5e+01 0 7.1e+02 1.7e+02 2.0e-01 0 0 1 3.0e-03\n"
         "R0_rect: 1 0 0 0 1 0 0 0 1\n")


def _kitti_root(tmp_path: Path, lines: list[str] = KITTI_LINES, calib: str | None = CALIB,
                suffix: str = ".png") -> Path:
    root = tmp_path / "kitti"
    _image(root / "image_2" / f"000000{suffix}")
    _write(root / "label_2" / "000000.txt", "\n".join(lines) + "\n")
    if calib is not None:
        _write(root / "calib" / "000000.txt", calib)
    return root


def test_kitti_boxes_classes_and_attributes(tmp_path):
    data = read_dataset("kitti", _kitti_root(tmp_path))
    assert data.format == "kitti" and data.tasks == ("detection", "distance") and len(data) == 1
    frame = data.frames[0]
    assert frame.name == "000000" and frame.image_path.name == "000000.png"
    car, van, ped, cyclist, tram, dc = frame.objects
    assert car.box == (100.0, 120.0, 300.0, 250.0) and car.label == "vehicle" and car.kind == "car"
    assert car.category == VEHICLE and car.source_class == "Car"
    assert car.truncation == 0.5 and car.occlusion_level == 1 and car.occlusion == 0.25
    assert car.attributes["dimensions_hwl"] == (1.5, 1.6, 4.0) and car.attributes["location_xyz"] == (2.0, 1.5, 10.0)
    assert car.attributes["alpha"] == -1.57 and car.attributes["rotation_y"] == 0.0
    assert (van.label, van.kind, van.category) == ("vehicle", "van", VEHICLE)
    assert (ped.label, ped.kind, ped.category, ped.occlusion) == ("pedestrian", "person", PEDESTRIAN, 0.6)
    assert (cyclist.label, cyclist.category, cyclist.occlusion) == (DONT_CARE, PEDESTRIAN, 0.9)
    assert (tram.label, tram.category) == (DONT_CARE, VEHICLE)
    assert dc.label == DONT_CARE and dc.category == -1 and dc.dont_care and dc.occlusion_level == -1
    assert data.class_map["Person_sitting"] == DONT_CARE and data.class_map["Truck"] == "vehicle"


def test_kitti_distances_from_the_nearest_face(tmp_path):
    car, van, ped, _, _, dc = read_dataset("kitti", _kitti_root(tmp_path)).frames[0].objects
    assert car.distance_m == pytest.approx(9.2) and car.centre_distance_m == pytest.approx(10.0)
    assert car.attributes["nearest_face_euclidean_m"] == pytest.approx(math.sqrt(89.2025))
    assert van.distance_m == pytest.approx(17.5) and van.centre_distance_m == pytest.approx(20.0)
    assert van.attributes["nearest_face_euclidean_m"] == pytest.approx(math.sqrt(9 + 0.64 + 17.5 ** 2))
    assert ped.distance_m == pytest.approx(5.0)
    assert ped.attributes["nearest_face_euclidean_m"] == pytest.approx(math.sqrt(89.0))
    assert math.isnan(dc.distance_m) and math.isnan(dc.centre_distance_m)
    assert "nearest_face_euclidean_m" not in dc.attributes


def test_kitti_intrinsics_score_and_jpeg(tmp_path):
    lines = [KITTI_LINES[0] + " 0.87"]
    frame = read_dataset("kitti", _kitti_root(tmp_path, lines, suffix=".jpeg")).frames[0]
    assert frame.image_path.suffix == ".jpeg"
    assert (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy) == (700, 710, 600, 170)
    assert frame.meta["P2"].shape == (3, 4) and frame.meta["P2"][2, 3] == pytest.approx(3e-3)
    assert frame.objects[0].attributes["score"] == 0.87
    assert frame.image().shape == (16, 32, 3)


def test_kitti_without_calib_and_with_ids(tmp_path):
    root = _kitti_root(tmp_path, calib=None)
    data = read_dataset("kitti", root)
    assert data.frames[0].intrinsics is None and any("no calib/" in n for n in data.notes)
    data = read_dataset("kitti", root, ids=["000000", "000007"])
    assert [f.name for f in data.frames] == ["000000"]
    assert any("000007" in n and "no label file" in n for n in data.notes)
    split = _write(tmp_path / "val.txt", "000009\n000000\n\n")
    data = read_dataset("kitti", root, split_file=split)
    assert [f.name for f in data.frames] == ["000000"] and any("000009" in n for n in data.notes)


def test_kitti_dont_care_only_has_no_distance_task(tmp_path):
    data = read_dataset("kitti", _kitti_root(tmp_path, [KITTI_LINES[-1]]))
    assert data.tasks == ("detection",)


@pytest.mark.parametrize("lines, line, what", [
    ([KITTI_LINES[0], "Car 0.0 0 1 2 3 4"], 2, "expected 15 or 16 space-separated fields"),
    (["Car 0.0 0 1 300 120 100 250 1.5 1.6 4 2 1.5 10 0"], 1, "expected x2 > x1"),
    (["Car 0.0 0 1 100 250 300 250 1.5 1.6 4 2 1.5 10 0"], 1, "expected x2 > x1 and y2 > y1"),
    (["Bus 0.0 0 1 100 120 300 250 1.5 1.6 4 2 1.5 10 0"], 1, "unknown type 'Bus'"),
    (["", "Car 0.0 0 1 abc 120 300 250 1.5 1.6 4 2 1.5 10 0"], 2, "field 5 (x1) is 'abc'"),
    (["Car 0.0 4 1 100 120 300 250 1.5 1.6 4 2 1.5 10 0"], 1, "occluded = 4"),
    (["Car 1.5 0 1 100 120 300 250 1.5 1.6 4 2 1.5 10 0"], 1, "truncated = 1.5"),
])
def test_kitti_malformed_label_names_file_and_line(tmp_path, lines, line, what):
    with pytest.raises(DatasetError) as err:
        read_dataset("kitti", _kitti_root(tmp_path, lines))
    assert f"000000.txt:{line}" in str(err.value) and what in str(err.value)
    assert err.value.line == line and err.value.path.name == "000000.txt"


@pytest.mark.parametrize("calib, line, what", [
    ("P0: 1 2 3 4 5 6 7 8 9 10 11 12\nP1: 1\n", None, "no 'P2:' line"),
    ("P0: 1 2 3 4 5 6 7 8 9 10 11 12\nP1: 1\nP2: 1 2 3 4 5 6 7 8 9 10 11\n", 3, "expected 12 numbers"),
    ("P2: 1 2 3 4 5 6 x 8 9 10 11 12\n", 1, "non-number"),
])
def test_kitti_malformed_calib(tmp_path, calib, line, what):
    with pytest.raises(DatasetError) as err:
        read_dataset("kitti", _kitti_root(tmp_path, calib=calib))
    assert err.value.path.name == "000000.txt" and err.value.path.parent.name == "calib"
    assert err.value.line == line and what in str(err.value)


def test_kitti_missing_image_names_both_files(tmp_path):
    root = _kitti_root(tmp_path)
    _write(root / "label_2" / "000005.txt", KITTI_LINES[0] + "\n")
    with pytest.raises(DatasetError) as err:
        read_dataset("kitti", root)
    assert "label_2/000005.txt" in str(err.value) and "image_2/000005" in str(err.value)


def test_kitti_missing_folder(tmp_path):
    with pytest.raises(DatasetError, match="image_2"):
        read_dataset("kitti", tmp_path)


def _real(*parts: str) -> Path:
    path = shared_dir().joinpath("realdata", *parts)
    if not path.is_dir():
        pytest.skip(f"{path} absent (real KITTI samples)")
    return path


def _type_counts(data) -> Counter:
    return Counter(o.source_class for f in data.frames for o in f.objects)


def test_real_kitti_validation_counts():
    data = read_dataset("kitti", _real("validation", "kitti"))
    assert len(data) == 10 and data.tasks == ("detection", "distance")
    assert _type_counts(data) == {"Car": 26, "Pedestrian": 13, "Cyclist": 5, "Van": 1, "Truck": 1, "Misc": 1,
                                  "DontCare": 20}
    assert all(f.intrinsics is not None and f.intrinsics.fx > 700 for f in data.frames)
    cars = [o for f in data.frames for o in f.objects if o.source_class == "Car"]
    assert all(0 < o.distance_m <= o.centre_distance_m for o in cars)


def test_real_kitti_tiny_counts_and_split():
    root = _real("training", "kitti_tiny_mmdet")
    data = read_dataset("kitti", root / "training")
    assert len(data) == 64 and all(f.intrinsics is None for f in data.frames)
    assert _type_counts(data) == {"Car": 187, "Pedestrian": 34, "Van": 25, "Cyclist": 11, "Tram": 9, "Truck": 8,
                                  "Person_sitting": 5, "Misc": 2, "DontCare": 160}
    train = read_dataset("kitti", root / "training", split_file=root / "train.txt")
    assert len(train) == 39   # 000000-000049 listed; 000000-000009 and 000023 are not in the sample
    assert any(n.startswith("11 of 50 listed ids") for n in train.notes)
    assert len(read_dataset("kitti", root / "training", split_file=root / "val.txt")) == 25


# ---------------------------------------------------------------------------------------
# BDD100K
# ---------------------------------------------------------------------------------------
def _bdd_labels(box: dict | None = None) -> list[dict]:
    light = {"category": "traffic light", "attributes": {"occluded": False, "truncated": False,
                                                         "trafficLightColor": "green"},
             "box2d": {"x1": 50.0, "y1": 10.0, "x2": 60.0, "y2": 30.0}}
    return [
        {"name": "a.jpg", "attributes": {"weather": "clear", "timeofday": "night"}, "labels": [
            {"category": "car", "attributes": {"occluded": True, "truncated": False, "trafficLightColor": "none"},
             "box2d": box or {"x1": 1.5, "y1": 2.0, "x2": 40.0, "y2": 30.5}},
            light,
            {**light, "attributes": {"trafficLightColor": "NA"}},
            {**light, "attributes": {"trafficLightColor": "red", "truncated": True}},
            {"category": "rider", "box2d": {"x1": 0, "y1": 0, "x2": 5, "y2": 9}},
            {"category": "traffic sign", "box2d": {"x1": 0, "y1": 0, "x2": 5, "y2": 5}},
            {"category": "motor", "box2d": {"x1": 0, "y1": 0, "x2": 5, "y2": 5}},
            {"category": "lane/single white", "poly2d": [[0, 0], [5, 5]]},
        ]},
        {"name": "b.jpg", "labels": [{"category": "person", "box2d": {"x1": 3, "y1": 4, "x2": 8, "y2": 20}},
                                     {"category": "bike", "box2d": {"x1": 3, "y1": 4, "x2": 8, "y2": 20}}]},
        {"name": "c.jpg"},
    ]


def _bdd(tmp_path: Path, entries: list) -> Path:
    for name in ("a.jpg", "b.jpg", "c.jpg"):
        _image(tmp_path / "images" / name)
    return _write(tmp_path / "labels.json", json.dumps(entries))


def test_bdd100k_detection(tmp_path):
    data = read_dataset("bdd100k", _bdd(tmp_path, _bdd_labels()))
    assert [f.name for f in data.frames] == ["a", "b", "c"] and data.tasks == ("detection",)
    assert data.frames[0].image_path == tmp_path / "images" / "a.jpg"
    car, green, na, red, rider, sign = data.frames[0].objects
    assert car.box == (1.5, 2.0, 40.0, 30.5) and (car.label, car.kind, car.category) == ("vehicle", "car", VEHICLE)
    assert car.occlusion == 0.5 and car.truncation == 0.0 and car.attributes["occluded"] is True
    assert green.label == "traffic_light" and green.light_state == classes.LIGHT_GREEN
    assert na.light_state == classes.LIGHT_UNKNOWN and red.light_state == classes.LIGHT_RED
    assert red.truncation == 0.5 and red.attributes["truncated"] is True
    assert (rider.label, rider.category) == (DONT_CARE, PEDESTRIAN)
    assert (sign.label, sign.category) == (DONT_CARE, classes.CATEGORY_TRAFFIC_SIGN)
    (person,) = data.frames[1].objects
    assert (person.label, person.source_class) == ("pedestrian", "person")
    assert data.frames[2].objects == [] and data.frames[0].meta["attributes"]["timeofday"] == "night"
    notes = " | ".join(data.notes)
    assert "1 labels: no box2d" in notes and "dropped 'motor'" in notes and "dropped 'bike'" in notes


def test_bdd100k_images_option(tmp_path):
    labels = _bdd(tmp_path / "x", _bdd_labels())
    data = read_dataset("bdd100k", labels, images=tmp_path / "x" / "images")
    assert data.frames[1].image_path == tmp_path / "x" / "images" / "b.jpg"


@pytest.mark.parametrize("mutate, line, what", [
    (lambda e: e.__setitem__(1, "b.jpg"), 1, "entry 1: expected a dict"),
    (lambda e: e[0]["labels"][0].__setitem__("box2d", {"x1": 9, "y1": 2, "x2": 4, "y2": 8}), 0, "expected x2 > x1"),
    (lambda e: e[0]["labels"][0].__setitem__("box2d", {"x1": 1, "y1": 2}), 0, "labels[0]: box2d expected"),
    (lambda e: e[0]["labels"][1]["attributes"].__setitem__("trafficLightColor", "blue"), 0, "'blue'"),
    (lambda e: e[2].__setitem__("name", "missing.jpg"), 2, "missing.jpg does not exist"),
])
def test_bdd100k_malformed(tmp_path, mutate, line, what):
    entries = _bdd_labels()
    mutate(entries)
    with pytest.raises(DatasetError) as err:
        read_dataset("bdd100k", _bdd(tmp_path, entries))
    assert f"labels.json:{line}" in str(err.value) and what in str(err.value)


def test_bdd100k_not_a_list(tmp_path):
    with pytest.raises(DatasetError, match="labels.json: expected a JSON list"):
        read_dataset("bdd100k", _bdd(tmp_path, {"frames": []}))


def test_bdd100k_drivable_id_and_colour_maps(tmp_path):
    masks = tmp_path / "drivable"
    masks.mkdir()
    ids = np.array([[0, 1, 2], [2, 2, 0]], np.uint8)
    cv2.imwrite(str(masks / "a_drivable_id.png"), ids)
    colour = np.zeros((2, 3, 3), np.uint8)
    colour[0, 0] = (0, 0, 255)     # red (BGR): direct
    colour[0, 1] = (255, 0, 0)     # blue: alternative
    cv2.imwrite(str(masks / "b_drivable_color.png"), colour)
    _image(tmp_path / "images" / "a.jpg")
    _image(tmp_path / "images" / "b.jpg")
    data = read_dataset("bdd100k-drivable", masks)
    assert [f.name for f in data.frames] == ["a", "b"] and data.tasks == ("segmentation",)
    road, other = classes.ROAD, OTHER_CLASS
    expected = np.array([[road, road, other], [other, other, road]], np.uint8)
    assert np.array_equal(data.frames[0].class_ids(), expected)
    assert data.frames[0].class_ids().dtype == np.uint8
    assert np.array_equal(data.frames[1].class_ids(), np.array([[road, road, other], [other] * 3], np.uint8))


def test_bdd100k_drivable_bad_values(tmp_path):
    masks = tmp_path / "drivable"
    masks.mkdir()
    cv2.imwrite(str(masks / "a_drivable_id.png"), np.array([[0, 3]], np.uint8))
    colour = np.zeros((1, 2, 3), np.uint8)
    colour[0, 1] = (0, 255, 0)
    cv2.imwrite(str(masks / "b_drivable_color.png"), colour)
    _image(tmp_path / "images" / "a.jpg")
    _image(tmp_path / "images" / "b.jpg")
    frames = read_dataset("bdd100k-drivable", masks).frames
    with pytest.raises(DatasetError, match=r"a_drivable_id.png: pixel value 3 outside 0..2"):
        frames[0].class_ids()
    with pytest.raises(DatasetError, match=r"b_drivable_color.png: pixel \(1, 0\)"):
        frames[1].class_ids()
    (tmp_path / "images" / "b.jpg").unlink()
    with pytest.raises(DatasetError, match=r"b_drivable_color.png: no image .*b.jpg"):
        read_dataset("bdd100k-drivable", masks)


# ---------------------------------------------------------------------------------------
# COCO
# ---------------------------------------------------------------------------------------
def _coco(tmp_path: Path, annotations: list[dict] | None = None) -> Path:
    data = {
        "images": [{"id": 1, "file_name": "a.jpg", "width": 32, "height": 16},
                   {"id": 2, "file_name": "b.jpg", "width": 32, "height": 16}],
        "categories": [{"id": 1, "name": "person"}, {"id": 2, "name": "bicycle"}, {"id": 3, "name": "car"},
                       {"id": 10, "name": "traffic light"}, {"id": 13, "name": "stop sign"}],
        "annotations": annotations if annotations is not None else [
            {"id": 5, "image_id": 1, "category_id": 1, "bbox": [10, 20, 30, 40], "iscrowd": 0},
            {"id": 6, "image_id": 1, "category_id": 3, "bbox": [0, 0, 100, 50.5], "iscrowd": 1},
            {"id": 7, "image_id": 1, "category_id": 2, "bbox": [1, 1, 2, 2], "iscrowd": 0},
            {"id": 8, "image_id": 1, "category_id": 10, "bbox": [5, 5, 4, 9], "iscrowd": 0},
            {"id": 9, "image_id": 1, "category_id": 13, "bbox": [7, 7, 8, 8], "iscrowd": 0},
        ],
    }
    _image(tmp_path / "val2017" / "a.jpg")
    _image(tmp_path / "val2017" / "b.jpg")
    return _write(tmp_path / "annotations" / "instances_val2017.json", json.dumps(data))


def test_coco_detection(tmp_path):
    data = read_dataset("coco", _coco(tmp_path))
    assert [f.name for f in data.frames] == ["a", "b"] and data.frames[1].objects == []
    assert data.frames[0].image_path == tmp_path / "val2017" / "a.jpg"
    person, crowd, light, stop = data.frames[0].objects
    assert person.box == (10.0, 20.0, 40.0, 60.0) and (person.label, person.category) == ("pedestrian", PEDESTRIAN)
    assert (crowd.label, crowd.category, crowd.source_class) == (DONT_CARE, VEHICLE, "car")
    assert light.label == "traffic_light" and light.light_state == classes.LIGHT_UNKNOWN
    assert (stop.label, stop.category, stop.sign_type) == ("stop", classes.CATEGORY_TRAFFIC_SIGN, 1)
    assert data.class_map == {"person": "pedestrian", "bicycle": "", "car": "vehicle",
                              "traffic light": "traffic_light", "stop sign": "stop"}
    assert any("bicycle 1" in n for n in data.notes)


@pytest.mark.parametrize("annotation, what", [
    ({"id": 7, "image_id": 1, "category_id": 1, "bbox": [1, 1, 0, 2]}, "annotations[0] (id 7): bbox"),
    ({"id": 8, "image_id": 1, "category_id": 99, "bbox": [1, 1, 2, 2]}, "annotations[0] (id 8): category_id 99"),
    ({"id": 9, "image_id": 3, "category_id": 1, "bbox": [1, 1, 2, 2]}, "annotations[0] (id 9): image_id 3"),
    ({"id": 4, "image_id": 1, "category_id": 1, "bbox": [1, 1]}, "annotations[0] (id 4): bbox expected"),
])
def test_coco_malformed(tmp_path, annotation, what):
    with pytest.raises(DatasetError) as err:
        read_dataset("coco", _coco(tmp_path, [annotation]))
    assert "instances_val2017.json" in str(err.value) and what in str(err.value)


def test_coco_missing_image(tmp_path):
    labels = _coco(tmp_path)
    (tmp_path / "val2017" / "b.jpg").unlink()
    with pytest.raises(DatasetError, match=r"instances_val2017.json: image id 2: .*b.jpg does not exist"):
        read_dataset("coco", labels)


# ---------------------------------------------------------------------------------------
# YOLO
# ---------------------------------------------------------------------------------------
def _yolo(tmp_path: Path, lines: str = "0 0.5 0.5 0.2 0.4\n1 0.25 0.25 0.1 0.1\n2 0.5 0.5 0.5 0.5\n") -> Path:
    root = tmp_path / "yolo"
    _image(root / "images" / "train" / "a.png", width=200, height=100)
    _image(root / "images" / "train" / "b.png")
    _write(root / "labels" / "train" / "a.txt", lines)
    _write(root / "data.yaml", "path: .\nnames:\n  0: car\n  1: stop sign\n  2: dog\n")
    return root


def test_yolo_ultralytics_layout(tmp_path):
    data = read_dataset("yolo", _yolo(tmp_path))
    assert [f.name for f in data.frames] == ["train/a", "train/b"] and data.frames[1].objects == []
    car, stop = data.frames[0].objects     # 200x100 image: car centre (100, 50) size 40x40; dog dropped
    assert car.box == pytest.approx((80.0, 30.0, 120.0, 70.0)) and car.label == "vehicle"
    assert stop.box == pytest.approx((40.0, 20.0, 60.0, 30.0)) and stop.sign_type == 1
    assert data.class_map == {"car": "vehicle", "stop sign": "stop", "dog": ""}
    assert any("dog 1" in n for n in data.notes) and any("1 images have no label file" in n for n in data.notes)


def test_yolo_beside_images_with_our_names_and_jpeg_header(tmp_path):
    root = tmp_path / "flat"
    _image(root / "x.jpg", width=64, height=48)
    _write(root / "x.txt", "1 0.5 0.5 0.5 0.5\n\n0 0.25 0.5 0.25 0.5\n")
    _write(root / "classes.txt", "pedestrian\nspeed_limit_50\n")
    data = read_dataset("yolo", root)
    sign, ped = data.frames[0].objects
    assert sign.box == pytest.approx((16.0, 12.0, 48.0, 36.0)) and sign.label == "speed_limit_50"
    assert sign.category == classes.CATEGORY_TRAFFIC_SIGN and sign.sign_type == classes.SIGN_NAMES.index(
        "speed_limit_50")
    assert ped.box == pytest.approx((8.0, 12.0, 24.0, 36.0)) and ped.category == PEDESTRIAN


@pytest.mark.parametrize("lines, line, what", [
    ("0 0.5 0.5 0.2 0.4\n0 0.5 0.5\n", 2, "expected 5 space-separated fields"),
    ("0 0.5 0.5 0.2 0.4\n\n3 0.5 0.5 0.2 0.4\n", 3, "class index 3 out of range"),
    ("0 1.2 0.5 0.2 0.4\n", 1, "cx = 1.2, expected a normalised value in [0, 1]"),
    ("0 0.5 0.5 0 0.4\n", 1, "x_max > x_min"),
    ("0 0.5 nan 0.2 0.4\n", 1, "field 3 (cy)"),
])
def test_yolo_malformed(tmp_path, lines, line, what):
    with pytest.raises(DatasetError) as err:
        read_dataset("yolo", _yolo(tmp_path, lines))
    assert f"a.txt:{line}" in str(err.value) and what in str(err.value)


def test_yolo_label_without_image_and_no_names(tmp_path):
    root = _yolo(tmp_path)
    _write(root / "labels" / "train" / "z.txt", "0 0.5 0.5 0.2 0.4\n")
    with pytest.raises(DatasetError, match=r"z.txt: no image for this label file"):
        read_dataset("yolo", root)
    (root / "data.yaml").unlink()
    with pytest.raises(DatasetError, match="no class-names file"):
        read_dataset("yolo", root)


# ---------------------------------------------------------------------------------------
# KITTI AP
# ---------------------------------------------------------------------------------------
def _gt(kind: str, box, occlusion_level: int = 0, truncation: float = 0.0) -> BoxLabel:
    return BoxLabel(box=tuple(float(v) for v in box), category=-1, label="", source_class=kind,
                    occlusion_level=occlusion_level, truncation=truncation)


def _dets(rows: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    boxes = np.array([r[0] for r in rows], np.float64).reshape(-1, 4)
    return boxes, np.array([r[1] for r in rows], np.float64), np.array([r[2] for r in rows], np.int64)


def _hand_frames() -> list:
    # frame 1: Car A (evaluable everywhere), Car B 30 px tall and partly occluded (easy: ignored), a Van
    # (neighbour: ignored), a DontCare region.
    f1 = [_gt("Car", (0, 0, 100, 100)), _gt("Car", (200, 0, 300, 30), occlusion_level=1),
          _gt("Van", (400, 0, 500, 100)), _gt("DontCare", (600, 0, 700, 100), -1, -1)]
    d1 = [((0, 0, 100, 100), 0.9, VEHICLE),        # d1 on A
          ((200, 0, 300, 30), 0.8, VEHICLE),       # d2 on B (30 px: an ignored detection in easy)
          ((400, 0, 500, 100), 0.7, VEHICLE),      # d3 on the Van: never an FP
          ((600, 0, 700, 100), 0.6, VEHICLE),      # d4 inside DontCare: never an FP
          ((800, 0, 900, 100), 0.5, VEHICLE)]      # d5 background: FP
    # frame 2: Car E, Car T truncated 0.2 (easy: ignored), a Pedestrian (not there for the Car evaluation)
    f2 = [_gt("Car", (0, 0, 100, 100)), _gt("Car", (500, 0, 600, 100), truncation=0.2),
          _gt("Pedestrian", (300, 0, 340, 80))]
    d2 = [((30, 0, 130, 100), 0.95, VEHICLE),      # d6: IoU 7000 / 13000 = 0.54 with E < 0.7: FP
          ((0, 0, 100, 100), 0.4, VEHICLE),        # d7 on E
          ((300, 0, 340, 80), 0.45, VEHICLE),      # d8 on the pedestrian: FP
          ((500, 0, 600, 100), 0.85, VEHICLE),     # d9 on T
          ((300, 0, 340, 80), 0.99, PEDESTRIAN)]   # a pedestrian detection: not looked at for Car
    return [(f1, *_dets(d1)), (f2, *_dets(d2))]


def test_kitti_ap_hand_worked():
    # moderate (hard alike): evaluable A, B, E, T (n_gt 4). TP scores 0.9, 0.85, 0.8, 0.4 -> 4 thresholds
    # (each TP is 1/4 of recall, more than 1/40: none skipped). At each threshold (TP, FP):
    #   0.9: d1 / d6 -> 1, 1 -> P 1/2;  0.85: +d9 -> 2, 1 -> 2/3;  0.8: +d2 -> 3, 1 -> 3/4
    #   0.4: +d7, FP d5, d8 (d3 on the Van, d4 in DontCare not FP) -> 4, 3 -> 4/7
    # monotone from the right: [3/4, 3/4, 3/4, 4/7, 0 ...]; R40 = (3/4 + 3/4 + 4/7) / 40; R11 = (3/4) / 11
    # easy: B (occluded) and T (truncated) ignored; n_gt 2 (A, E); TP scores 0.9, 0.4;
    #   0.9: 1 TP, FP d6 -> 1/2;  0.4: 2 TP (d2 takes ignored B, d9 ignored T), FP d5 d6 d8 -> 2/5
    #   R40 = (2/5) / 40; R11 = (1/2) / 11
    frames = _hand_frames()
    r40 = kitti_ap(frames, VEHICLE)
    assert r40["moderate"] == pytest.approx((0.75 + 0.75 + 4 / 7) / 40)
    assert r40["hard"] == pytest.approx(r40["moderate"])
    assert r40["easy"] == pytest.approx(0.4 / 40)
    r11 = kitti_ap(frames, VEHICLE, recall_points=11)
    assert r11["moderate"] == pytest.approx(0.75 / 11) and r11["easy"] == pytest.approx(0.5 / 11)
    # pedestrians: the one Pedestrian is 80 px, its detection (score 0.99) is exact -> precision 1 at the one
    # threshold, in index 0: R40 counts indices 1..40 -> 0; R11 counts index 0 -> 1/11
    ped = kitti_ap(frames, PEDESTRIAN)
    assert ped["moderate"] == 0.0 and kitti_ap(frames, PEDESTRIAN, 11)["easy"] == pytest.approx(1 / 11)


def test_kitti_ap_many_frames():
    # 80 frames, each one 50 px Car detected exactly (score falling with the frame) plus a background box
    # scoring just below it, and a Person_sitting / Pedestrian pair for the pedestrian class.
    # thresholds (score_thresholds, n_gt 80, one TP = 1/80 of recall): TPs no. 1, 2, 4, 6, ..., 80 -> 41.
    # At the k-th TP: k TP, k - 1 FP -> P = k / (2k - 1): index 0 k = 1 (P 1), index j >= 1 k = 2j.
    frames = []
    for i in range(80):
        score = 1.0 - i / 100
        objects = [_gt("Car", (0, 0, 100, 50)), _gt("Person_sitting", (300, 0, 330, 60)),
                   _gt("Pedestrian", (400, 0, 430, 60))]
        rows = [((0, 0, 100, 50), score, VEHICLE), ((800, 0, 900, 50), score - 0.005, VEHICLE),
                ((300, 0, 330, 60), 0.9, PEDESTRIAN), ((400, 0, 430, 60), score, PEDESTRIAN)]
        frames.append((objects, *_dets(rows)))
    assert len(score_thresholds([1.0 - i / 100 for i in range(80)], 80)) == 41
    expected_r40 = sum(2 * j / (4 * j - 1) for j in range(1, 41)) / 40
    expected_r11 = (1 + sum(2 * j / (4 * j - 1) for j in range(4, 41, 4))) / 11
    ap = kitti_ap(frames, VEHICLE)
    assert ap["easy"] == pytest.approx(expected_r40) and ap["moderate"] == pytest.approx(expected_r40)
    assert kitti_ap(frames, VEHICLE, 11)["hard"] == pytest.approx(expected_r11)
    # pedestrians: every Pedestrian found, the Person_sitting detections are ignored (no FP) -> AP 1
    assert kitti_ap(frames, PEDESTRIAN) == {"easy": 1.0, "moderate": 1.0, "hard": 1.0}
    # 40 frames: thresholds at TPs 1..40 fill indices 0..39 only -> a perfect detector gets 39/40 (devkit)
    perfect = [(f[0], f[1][:1], f[2][:1], f[3][:1]) for f in frames[:40]]
    assert kitti_ap(perfect, VEHICLE)["moderate"] == pytest.approx(39 / 40)


def test_kitti_ap_heights_and_no_ground_truth():
    # a 25 px Car is "height <= 25": ignored even in moderate / hard, so nothing is evaluable -> NaN
    frames = [([_gt("Car", (0, 0, 50, 25))], *_dets([((0, 0, 50, 25), 0.9, VEHICLE)]))]
    assert all(math.isnan(v) for v in kitti_ap(frames, VEHICLE).values())
    with pytest.raises(ValueError):
        kitti_ap(frames, classes.CATEGORY_TRAFFIC_LIGHT)
