"""The evals on real datasets (`perception eval ... --dataset`), on hand-made datasets with hand-worked figures,
and on ../shared/realdata/validation where present."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception_nodes import classes
from perception_nodes.datasets import DONT_CARE, BoxLabel, Dataset, LabelledFrame
from perception_nodes.detection.detector import Detections


def _image(tmp_path: Path, name: str, w: int = 200, h: int = 100) -> Path:
    path = tmp_path / f"{name}.png"
    cv2.imwrite(str(path), np.full((h, w, 3), 90, np.uint8))
    return path


def _car(box, distance=math.nan, occlusion=0.0) -> BoxLabel:
    return BoxLabel(box, classes.CATEGORY_VEHICLE, "vehicle", "Car", "car", occlusion=occlusion, distance_m=distance)


class FixedDetector:
    """A pipeline that reports the same detections whatever the image."""

    def __init__(self, rows: list[tuple[tuple[float, float, float, float], str, float]]) -> None:
        self.rows = rows

    def __call__(self, image: np.ndarray) -> Detections:
        boxes = np.array([r[0] for r in self.rows], np.float32).reshape(-1, 4)
        labels = [r[1] for r in self.rows]
        return Detections(boxes, np.array([r[2] for r in self.rows], np.float32), labels,
                          np.zeros(len(labels), np.int64))


# ---------------------------------------------------------------- detection

def test_detection_on_a_dataset_scores_only_its_rows_and_skips_dont_care(tmp_path):
    from perception_nodes.detection.evaluate import evaluate_detection_dataset

    objects = [
        _car((10, 10, 60, 50)),                                               # found
        _car((100, 10, 150, 50)),                                             # missed: FN
        _car((160, 60, 190, 70)),                                             # 10 px tall: ignored
        BoxLabel((0, 70, 60, 100), -1, DONT_CARE, "DontCare"),                # every category
        BoxLabel((120, 60, 200, 100), classes.CATEGORY_PEDESTRIAN, DONT_CARE, "Cyclist"),  # pedestrians only
    ]
    frame = LabelledFrame("000000", _image(tmp_path, "a"), objects=objects)
    dataset = Dataset("kitti", tmp_path, [frame], ("detection",),
                      {"Car": "vehicle", "Pedestrian": "pedestrian", "DontCare": DONT_CARE, "Cyclist": DONT_CARE})
    detector = FixedDetector([
        ((11, 10, 60, 50), "vehicle", 0.9),       # TP
        ((5, 75, 40, 98), "vehicle", 0.8),        # inside the DontCare region: not scored
        ((130, 62, 190, 98), "pedestrian", 0.7),  # on the cyclist: not scored
        ((130, 62, 190, 98), "vehicle", 0.6),     # a vehicle there is: the cyclist ignores pedestrians only -> FP
        ((60, 0, 70, 30), "traffic_light", 0.9),  # KITTI labels no lights: not scored, counted
    ])
    figures = evaluate_detection_dataset(detector, dataset, min_height=25)
    vehicles = figures["per_class"]["vehicles"]
    assert (vehicles["tp"], vehicles["fp"], vehicles["fn"]) == (1, 1, 1)
    pedestrians = figures["per_class"]["pedestrians"]
    assert (pedestrians["tp"], pedestrians["fp"], pedestrians["fn"]) == (0, 0, 0)
    assert set(figures["per_class"]) == {"vehicles", "pedestrians"}
    assert figures["rows_not_labelled"] == ["lights", "signs"] and figures["predictions_not_scored"] == 1
    assert len(figures["raw"]) == 1 and figures["raw"][0][1].shape == (5, 4)


# ---------------------------------------------------------------- segmentation

def test_confusion_and_class_iou_by_hand():
    from perception_nodes.datasets import OTHER_CLASS
    from perception_nodes.depth.evaluate import class_ious, confusion_matrix

    truth = np.array([[0, 0, 1, 255], [OTHER_CLASS, 0, 1, 1]], np.uint8)
    pred = np.array([[0, 1, 1, 0], [0, 0, 19, 1]], np.uint8)   # 19: the unused channel, "none"
    conf = confusion_matrix(pred, truth)
    assert conf.shape == (20, 20) and conf.sum() == 7          # the void pixel is left out
    ious = class_ious(conf)
    # road: TP 2 (truth road predicted road), FP 1 (the OTHER pixel), FN 1 (predicted sidewalk) -> 2 / 4
    assert ious[classes.ROAD] == pytest.approx(0.5)
    # sidewalk: TP 2, FP 1 (a road pixel), FN 1 (predicted "none") -> 2 / 4
    assert ious[classes.SIDEWALK] == pytest.approx(0.5)
    assert math.isnan(ious[classes.CAR])


def test_segmentation_dataset_eval_on_real_cityscapes_frames(shared_dir, capsys):
    from perception_nodes.cli import main

    root = shared_dir / "realdata" / "validation" / "cityscapes"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    assert main(["eval", "segmentation", "--dataset", "cityscapes", str(root), "--frames", "1", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "Segmentation on 1 cityscapes frames" in out and "Per-class IoU" in out and "road" in out


# ---------------------------------------------------------------- distance

def test_distance_dataset_eval_by_hand(tmp_path):
    from perception_nodes.fusion.distance import DistanceConfig
    from perception_nodes.fusion.evaluate import evaluate_distance_dataset

    objects = [_car((20, 10, 120, 90), distance=10.0),           # 8000 px^2 on a 200x100 image: counts
               _car((150, 40, 160, 50), distance=30.0),          # 100 px^2: too small
               BoxLabel((0, 0, 200, 100), -1, DONT_CARE, "DontCare", distance_m=5.0)]
    frame = LabelledFrame("f", _image(tmp_path, "d"), objects=objects)
    dataset = Dataset("kitti", tmp_path, [frame], ("detection", "distance"), {"Car": "vehicle"})

    def source(image, frame):  # a flat 12 m depth everywhere: RA = 1 - 2 / 10 = 0.8, not > 0.8
        return np.full(image.shape[:2], 12.0, np.float32), None

    results = evaluate_distance_dataset(dataset, source, base=DistanceConfig())  # 6000 px^2 at 1280x720: 130 here
    row = results["median mask off"]
    assert row["count"] == 1 and row["mean_ra"] == pytest.approx(0.8, abs=1e-6) and row["share_correct"] == 0.0


# ---------------------------------------------------------------- lanes

class LinesDetector:
    """A lane detector that reports fixed lines in a static ROI, as LaneDetector.detect would shape them."""

    def __init__(self, lines: list[np.ndarray]) -> None:
        from perception_nodes.lanes.pipeline import LaneConfig

        self.lines, self.cfg = lines, LaneConfig()

    def detect(self, image: np.ndarray, class_ids=None):
        from perception_nodes.lanes.ego import ego_lane
        from perception_nodes.lanes.pipeline import LaneResult, Line
        from perception_nodes.lanes.roi import static_trapezoid

        roi = static_trapezoid(image.shape[1], image.shape[0], 0.3, 0.0, 1.0)
        ego = ego_lane(self.lines, roi, road_edge=False)
        return LaneResult([Line(p, 1.0) for p in self.lines], roi, ego, {"total_ms": 1.0})


def test_lane_dataset_eval_same_lines_give_iou_1_and_culane_f1_1(tmp_path):
    from perception_nodes.lanes.evaluate import evaluate_lanes_dataset

    left = np.array([[40.0, 99.0], [80.0, 40.0]])
    right = np.array([[160.0, 99.0], [120.0, 40.0]])
    frame = LabelledFrame("l", _image(tmp_path, "l"), lanes=[left, right])
    dataset = Dataset("culane", tmp_path, [frame], ("lanes",), {"lane": "lane"})
    same = evaluate_lanes_dataset(LinesDetector([left, right]), dataset)
    assert same["lane_iou"] == pytest.approx(1.0) and same["culane"]["f1"] == pytest.approx(1.0)
    one = evaluate_lanes_dataset(LinesDetector([left]), dataset)
    assert one["lane_iou"] == 0.0  # no ego lane predicted where the labels have one
    assert one["culane"]["tp"] == 1 and one["culane"]["fn"] == 1


# ---------------------------------------------------------------- the CLI on the real KITTI frames

def test_eval_detection_and_distance_on_real_kitti_frames(shared_dir, tmp_path, capsys):
    import json

    from perception_nodes.cli import main

    root = shared_dir / "realdata" / "validation" / "kitti"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    out_json = tmp_path / "det.json"
    assert main(["eval", "detection", "--dataset", "kitti", str(root), "--frames", "2", "--threads", "1",
                 "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "detection on 2 kitti frames" in text and "KITTI 2D AP" in text and "not scored: lights, signs" in text
    figures = json.loads(out_json.read_text())
    assert set(figures["kitti_ap"]) == {"vehicles (Car)", "pedestrians (Pedestrian)"}
    assert main(["eval", "distance", "--dataset", "kitti", str(root), "--frames", "2"]) == 0
    assert "distance on kitti" in capsys.readouterr().out


# ---------------------------------------------------------------- datasets check

def test_datasets_check_counts_a_folder_and_names_a_bad_line(tmp_path, capsys):
    from perception_nodes.cli import main

    root = tmp_path / "kitti"
    for folder in ("image_2", "label_2"):
        (root / folder).mkdir(parents=True)
    cv2.imwrite(str(root / "image_2" / "000000.png"), np.zeros((375, 1242, 3), np.uint8))
    (root / "label_2" / "000000.txt").write_text(
        "Car 0.00 0 -1.5 100.0 150.0 300.0 300.0 1.5 1.6 4.0 -2.0 1.7 15.0 -1.6\n"
        "DontCare -1 -1 -10 500.0 160.0 540.0 180.0 -1 -1 -1 -1000 -1000 -1000 -10\n")
    assert main(["datasets", "check", "kitti", str(root), "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "1242x375 (1)" in out and "0 problem(s) found" in out
    assert any(line.split()[:3] == ["Car", "vehicle", "1"] for line in out.splitlines())
    (root / "label_2" / "000000.txt").write_text("Car 0.00 0 -1.5 100.0 150.0\n")
    assert main(["datasets", "check", "kitti", str(root)]) == 2
    assert "000000.txt:1" in capsys.readouterr().err


def test_datasets_check_reports_an_unreadable_image(tmp_path, capsys):
    from perception_nodes.cli import main

    root = tmp_path / "kitti"
    for folder in ("image_2", "label_2"):
        (root / folder).mkdir(parents=True)
    (root / "image_2" / "000000.png").write_bytes(b"not a png")
    (root / "label_2" / "000000.txt").write_text("Car 0.00 0 -1.5 100.0 150.0 300.0 300.0 1.5 1.6 4.0 -2.0 1.7 15.0 -1.6\n")
    assert main(["datasets", "check", "kitti", str(root)]) == 1
    assert "000000.png: not a readable image" in capsys.readouterr().out


# ---------------------------------------------------------------- KITTI raw depth

def _kitti_raw_drive(tmp_path: Path, depth: np.ndarray, suffix: str = ".npz") -> Path:
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "proj_depth" / "velodyne" / "image_02").mkdir(parents=True)
    for stem in ("0000000000", "0000000001"):
        cv2.imwrite(str(drive / "image_02" / "data" / f"{stem}.png"), np.full((40, 120, 3), 80, np.uint8))
    np.savez(drive / "proj_depth" / "velodyne" / "image_02" / f"0000000000{suffix}", velodyne_depth=depth)
    (tmp_path / "2011_09_26" / "calib_cam_to_cam.txt").write_text(
        "S_rect_02: 1.242000e+03 3.750000e+02\n"
        "P_rect_02: 7.2e+02 0 6.0e+02 4.4e+01 0 7.1e+02 1.7e+02 2.1e-01 0 0 1 2.7e-03\n")
    return tmp_path


def test_kitti_raw_reads_depth_and_rectified_intrinsics(tmp_path):
    from perception_nodes.datasets import DatasetError, read_dataset

    depth = np.zeros((40, 120), np.float32)
    depth[30, 10:20] = 12.5
    dataset = read_dataset("kitti-raw", _kitti_raw_drive(tmp_path, depth))
    assert len(dataset) == 1 and dataset.tasks == ("depth",)
    assert "1 of 2 image(s) have no depth file" in " ".join(dataset.notes)
    frame = dataset.frames[0]
    assert (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy) == (720, 710, 600, 170)
    assert np.array_equal(frame.depth(), depth)
    (tmp_path / "2011_09_26" / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 3\n")
    with pytest.raises(DatasetError, match=r"calib_cam_to_cam.txt:1: expected 12 numbers, got 3"):
        read_dataset("kitti-raw", tmp_path)


def test_kitti_raw_refuses_a_bad_depth_file(tmp_path):
    from perception_nodes.datasets import DatasetError, read_dataset

    root = _kitti_raw_drive(tmp_path, np.full((40, 120), -1.0, np.float32))
    with pytest.raises(DatasetError, match=r"0000000000.npz: depth must be finite and >= 0"):
        read_dataset("kitti-raw", root).frames[0].depth()


def test_depth_dataset_eval_on_real_kitti_raw(shared_dir, capsys):
    from perception_nodes.cli import main

    root = shared_dir / "realdata" / "validation" / "kitti_raw"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    assert main(["eval", "segmentation", "--dataset", "kitti-raw", str(root), "--frames", "1", "--threads", "1",
                 "--scale-method", "ground_plane", "--camera-height-m", "1.65"]) == 0
    out = capsys.readouterr().out
    assert "Depth on 1 kitti-raw frames" in out and "median-scaled per frame" in out


@pytest.mark.parametrize("size", [(1242, 375), (1640, 590), (2048, 1024)])  # KITTI, CULane, Cityscapes
def test_every_pipeline_takes_the_real_datasets_image_sizes(size):
    import torch

    from perception_nodes.depth.pipeline import DepthSegPipeline
    from perception_nodes.detection.detector import pipeline_from_params
    from perception_nodes.lanes.pipeline import DEFAULT_WEIGHTS, LaneDetector
    from perception_nodes.params import load_defaults

    torch.set_num_threads(1)
    image = np.random.default_rng(0).integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    depth = DepthSegPipeline.from_weights()(image)
    assert depth.depth.shape[1] / depth.depth.shape[0] == pytest.approx(size[0] / size[1], rel=0.05)
    lanes = LaneDetector.from_weights(str(DEFAULT_WEIGHTS)).detect(image, depth.class_ids)
    assert lanes.roi.mask.shape == (size[1], size[0])
    detector, _ = pipeline_from_params(load_defaults("detection_node"))
    dets = detector(image)
    assert len(dets.boxes) == 0 or (dets.boxes[:, 2].max() <= size[0] + 1 and dets.boxes[:, 3].max() <= size[1] + 1)


def test_eval_lane_cli_on_a_culane_folder(tmp_path, capsys):
    import json

    from perception_nodes.cli import main

    folder = tmp_path / "CULane" / "driver_00" / "clip"
    folder.mkdir(parents=True)
    image = np.full((590, 1640, 3), 70, np.uint8)
    for x0, x1 in ((300, 760), (1340, 880)):  # two white lane lines converging to the horizon
        cv2.line(image, (x0, 589), (x1, 300), (255, 255, 255), 12)
    cv2.imwrite(str(folder / "00000.jpg"), image)
    (folder / "00000.lines.txt").write_text("300 589 760 300 \n1340 589 880 300 \n")
    assert main(["eval", "lane", "--dataset", "culane", str(tmp_path / "CULane"), "--roi", "static",
                 "--json", str(tmp_path / "l.json")]) == 0
    assert "lanes on 1 culane frames" in capsys.readouterr().out
    figures = json.loads((tmp_path / "l.json").read_text())
    assert figures["frames"] == 1 and set(figures["culane"]) >= {"precision", "recall", "f1"}
    assert main(["eval", "lane", "--dataset", "culane", str(tmp_path / "CULane"), "--roi", "gt"]) == 2
    assert "--roi gt needs the synthetic world's road mask" in capsys.readouterr().err
