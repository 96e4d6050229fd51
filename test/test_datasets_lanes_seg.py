"""The lane (TuSimple, CULane) and segmentation (Cityscapes, CamVid) readers, and the lane benchmarks' metrics.

Fixtures are tiny files written in tmp_path; the real Cityscapes / CamVid samples under ../shared are
read when present.
"""
from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception_nodes.classes import CITYSCAPES_TRAIN_IDS
from perception_nodes.datasets import DatasetError, camvid, cityscapes, culane, read_dataset, tusimple
from perception_nodes.lanes import benchmarks as B
from perception_nodes.paths import shared_dir


def _image(path: Path, width: int = 8, height: int = 6) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((height, width, 3), 90, np.uint8))
    return path


def _mask(path: Path, values: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), values)
    return path


def _raises(match_file: Path, line: int | None, call, *args, **kwargs) -> DatasetError:
    with pytest.raises(DatasetError) as info:
        call(*args, **kwargs)
    message = str(info.value)
    assert match_file.name in message
    if line is not None:
        assert f"{match_file.name}:{line}:" in message and info.value.line == line
    return info.value


def test_registry_names_our_modules():
    for module in (tusimple, culane, cityscapes, camvid):
        assert callable(module.read) and isinstance(module.CLASS_MAP, dict)


# ---------------------------------------------------------------------------------------
# TuSimple
# ---------------------------------------------------------------------------------------
TU_LINE = {"lanes": [[-2, 100, 110, 120, 130], [-2, -2, -2, -2, 300], [50, 60, 70, 80, 90]],
           "h_samples": [160, 170, 180, 190, 200], "raw_file": "clips/0313-1/6040/20.jpg"}


def _tusimple(tmp_path: Path, *lines: str) -> Path:
    _image(tmp_path / "clips/0313-1/6040/20.jpg")
    label = tmp_path / "label_data_0313.json"
    label.write_text("\n".join(lines) + "\n")
    return label


def test_tusimple_reads_lanes_bottom_up(tmp_path):
    label = _tusimple(tmp_path, json.dumps(TU_LINE))
    data = read_dataset("tusimple", tmp_path)
    assert data.format == "tusimple" and data.tasks == ("lanes",) and data.class_map == {"lane": "lane"}
    assert len(data) == 1
    frame = data.frames[0]
    assert frame.name == "clips/0313-1/6040/20"
    assert frame.image_path == tmp_path / "clips/0313-1/6040/20.jpg" and frame.image().shape == (6, 8, 3)
    assert len(frame.lanes) == 2  # the lane with one valid point is dropped ...
    np.testing.assert_array_equal(frame.lanes[0], [[130, 200], [120, 190], [110, 180], [100, 170]])
    np.testing.assert_array_equal(frame.lanes[1], [[90, 200], [80, 190], [70, 180], [60, 170], [50, 160]])
    assert frame.lanes[0].dtype == np.float64
    assert any("1 lane(s) with fewer than 2 valid points" in n for n in data.notes)  # ... and counted
    assert frame.meta["tusimple"] == {"h_samples": TU_LINE["h_samples"], "lanes": TU_LINE["lanes"]}
    same = tusimple.read(label)  # a single JSON file reads the same
    assert [f.name for f in same.frames] == [frame.name] and same.root == tmp_path


def test_tusimple_malformed_lines_name_file_and_line(tmp_path):
    good = json.dumps(TU_LINE)
    label = _tusimple(tmp_path, good, "{not json")
    _raises(label, 2, tusimple.read, tmp_path)
    label = _tusimple(tmp_path, json.dumps({"lanes": [], "raw_file": "clips/0313-1/6040/20.jpg"}))
    assert "h_samples" in str(_raises(label, 1, tusimple.read, tmp_path))
    short = dict(TU_LINE, lanes=[[1, 2, 3]])
    label = _tusimple(tmp_path, "", json.dumps(short))  # a blank line still counts
    assert "h_samples has 5" in str(_raises(label, 2, tusimple.read, tmp_path))
    label = _tusimple(tmp_path, json.dumps(dict(TU_LINE, raw_file="clips/missing/20.jpg")))
    error = _raises(label, 1, tusimple.read, tmp_path)
    assert "clips/missing/20.jpg" in str(error)  # both files named
    label = _tusimple(tmp_path, good, good)
    assert "twice" in str(_raises(label, 2, tusimple.read, tmp_path))


def test_tusimple_folder_without_labels(tmp_path):
    _raises(tmp_path, None, tusimple.read, tmp_path)


# ---------------------------------------------------------------------------------------
# CULane
# ---------------------------------------------------------------------------------------
def _culane(tmp_path: Path) -> Path:
    clip = tmp_path / "driver_100_30frame/05251517_0433.MP4"
    _image(clip / "00000.jpg")
    (clip / "00000.lines.txt").write_text("10.5 50 20 40 30 30 \n5 10 6 20 7 30\n")
    _image(clip / "00030.png")
    (clip / "00030.lines.txt").write_text("")
    return clip


def test_culane_reads_lanes_and_empty_files(tmp_path):
    _culane(tmp_path)
    data = read_dataset("culane", tmp_path)
    assert data.tasks == ("lanes",) and data.class_map == {"lane": "lane"}
    assert [f.name for f in data.frames] == ["driver_100_30frame/05251517_0433.MP4/00000",
                                              "driver_100_30frame/05251517_0433.MP4/00030"]
    first, empty = data.frames
    np.testing.assert_array_equal(first.lanes[0], [[10.5, 50], [20, 40], [30, 30]])
    np.testing.assert_array_equal(first.lanes[1], [[7, 30], [6, 20], [5, 10]])  # written top-down: reversed
    assert empty.lanes == [] and empty.image_path.suffix == ".png"


def test_culane_list_file_restricts_and_orders(tmp_path):
    _culane(tmp_path)
    (tmp_path / "list").mkdir()
    (tmp_path / "list/test.txt").write_text("/driver_100_30frame/05251517_0433.MP4/00030.png\n"
                                            "/driver_100_30frame/05251517_0433.MP4/00000.jpg 1 1 0 0\n")
    data = culane.read(tmp_path, list_file="list/test.txt")
    assert [f.name[-5:] for f in data.frames] == ["00030", "00000"]
    (tmp_path / "list/one.txt").write_text("driver_100_30frame/05251517_0433.MP4/00000.jpg\n")
    assert len(culane.read(tmp_path, list_file=tmp_path / "list/one.txt")) == 1
    (tmp_path / "list/bad.txt").write_text("\n/driver_100_30frame/05251517_0433.MP4/00099.jpg\n")
    _raises(tmp_path / "list/bad.txt", 2, culane.read, tmp_path, list_file="list/bad.txt")


@pytest.mark.parametrize("text, line", [("1 2 3 4\n1 2 3\n", 2), ("1 2 x 4\n", 1), ("1 2\n", 1),
                                         ("1 2 3 4\n\n1 nan 3 4\n", 3)])
def test_culane_malformed_lines(tmp_path, text, line):
    clip = _culane(tmp_path)
    (clip / "00000.lines.txt").write_text(text)
    _raises(clip / "00000.lines.txt", line, culane.read, tmp_path)


def test_culane_label_without_image_names_both(tmp_path):
    clip = _culane(tmp_path)
    (clip / "00000.jpg").unlink()
    error = _raises(clip / "00000.lines.txt", None, culane.read, tmp_path)
    assert "00000.jpg" in str(error)


# ---------------------------------------------------------------------------------------
# Cityscapes
# ---------------------------------------------------------------------------------------
# the cityscapesScripts labelIds -> trainIds table, written out independently of the module
CITYSCAPES_TABLE = {7: 0, 8: 1, 11: 2, 12: 3, 13: 4, 17: 5, 19: 6, 20: 7, 21: 8, 22: 9, 23: 10, 24: 11,
                    25: 12, 26: 13, 27: 14, 28: 15, 31: 16, 32: 17, 33: 18}
LABEL_IDS = np.array([[7, 8, 26, 0, 255, 33], [24, 25, 19, 20, 23, 21], [1, 2, 3, 4, 5, 6],
                      [9, 10, 14, 15, 16, 18], [29, 30, 31, 32, 27, 28], [11, 12, 13, 17, 22, 7]], np.uint8)


def test_cityscapes_lut_is_the_standard_table():
    lut = cityscapes.label_id_lut()
    for label_id in range(34):
        assert lut[label_id] == CITYSCAPES_TABLE.get(label_id, 255), label_id
    assert lut[255] == 255 and (lut[34:255] == -1).all()
    for name, ours in cityscapes.CLASS_MAP.items():
        assert ours == "" or ours in CITYSCAPES_TRAIN_IDS, name
    assert cityscapes.CLASS_MAP["license plate"] == "" and cityscapes.CLASS_MAP["traffic light"] == "traffic_light"


def _cityscapes(tmp_path: Path, split: str = "val", name: str = "testcity_000000_000019") -> tuple[Path, Path]:
    city = name.split("_")[0]
    image = _image(tmp_path / f"leftImg8bit/{split}/{city}/{name}_leftImg8bit.png", 6, 6)
    label = _mask(tmp_path / f"gtFine/{split}/{city}/{name}_gtFine_labelIds.png", LABEL_IDS)
    return image, label


def test_cityscapes_reads_label_ids_and_camera(tmp_path):
    image, _ = _cityscapes(tmp_path)
    camera = tmp_path / "camera/val/testcity/testcity_000000_000019_camera.json"
    camera.parent.mkdir(parents=True)
    camera.write_text(json.dumps({"extrinsic": {}, "intrinsic": {"fx": 2262.5, "fy": 2265.3, "u0": 1096.9,
                                                                  "v0": 513.1}}))
    _cityscapes(tmp_path, "train", "othercity_000001_000019")
    _image(tmp_path / "leftImg8bit/val/testcity/testcity_000009_000019_leftImg8bit.png")  # no label: noted
    data = read_dataset("cityscapes", tmp_path)
    assert any("1 image(s) under leftImg8bit/ without a gtFine label" in n for n in data.notes)
    assert data.tasks == ("segmentation",) and [f.name for f in data.frames] == ["othercity_000001_000019",
                                                                                  "testcity_000000_000019"]
    other, frame = data.frames
    assert frame.image_path == image and frame.meta["split"] == "val" and frame.meta["label_kind"] == "labelIds"
    assert (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy) == \
        (2262.5, 2265.3, 1096.9, 513.1)
    assert other.intrinsics is None and any("1 frame(s) without camera" in n for n in data.notes)
    expected = np.vectorize(lambda v: CITYSCAPES_TABLE.get(int(v), 255))(LABEL_IDS).astype(np.uint8)
    ids = frame.class_ids()
    assert ids.dtype == np.uint8 and ids.shape == (6, 6)
    np.testing.assert_array_equal(ids, expected)
    assert [f.name for f in cityscapes.read(tmp_path, split="val").frames] == ["testcity_000000_000019"]


def test_cityscapes_prefers_train_ids(tmp_path):
    _cityscapes(tmp_path)
    train_ids = np.full((6, 6), 255, np.uint8)
    train_ids[0, :3] = [0, 1, 18]
    _mask(tmp_path / "gtFine/val/testcity/testcity_000000_000019_gtFine_labelTrainIds.png", train_ids)
    frame = cityscapes.read(tmp_path).frames[0]
    assert frame.meta["label_kind"] == "labelTrainIds"
    np.testing.assert_array_equal(frame.class_ids(), train_ids)
    train_ids[1, 1] = 19
    label = _mask(tmp_path / "gtFine/val/testcity/testcity_000000_000019_gtFine_labelTrainIds.png", train_ids)
    assert "19" in str(_raises(label, None, cityscapes.read(tmp_path).frames[0].class_ids))


def test_cityscapes_bad_masks(tmp_path):
    _, label = _cityscapes(tmp_path)
    bad = LABEL_IDS.copy()
    bad[2, 2] = 34
    _mask(label, bad)
    frame = cityscapes.read(tmp_path).frames[0]  # masks are read lazily: no error yet
    assert "[34]" in str(_raises(label, None, frame.class_ids))
    _mask(label, np.zeros((5, 6), np.uint8))
    assert "6x5" in str(_raises(label, None, frame.class_ids))
    (tmp_path / "leftImg8bit/val/testcity/testcity_000000_000019_leftImg8bit.png").unlink()
    assert "leftImg8bit.png" in str(_raises(label, None, cityscapes.read, tmp_path))


def test_cityscapes_bad_camera_json(tmp_path):
    _cityscapes(tmp_path)
    camera = tmp_path / "camera/val/testcity/testcity_000000_000019_camera.json"
    camera.parent.mkdir(parents=True)
    camera.write_text('{"intrinsic": {"fx": 1}}')
    _raises(camera, None, cityscapes.read, tmp_path)


def test_cityscapes_real_sample():
    root = shared_dir() / "realdata/validation/cityscapes"
    if not root.is_dir():
        pytest.skip(f"{root} absent")
    data = read_dataset("cityscapes", root)
    assert [f.name for f in data.frames] == [f"aachen_{i:06d}_000019" for i in range(1, 8)]
    assert all(f.intrinsics is None for f in data.frames)
    for frame in data.frames:
        ids = frame.class_ids()
        assert ids.shape == (1024, 2048) and ids.dtype == np.uint8
        present = set(np.unique(ids).tolist())
        assert {0, 1} <= present and present <= set(range(19)) | {255}


# ---------------------------------------------------------------------------------------
# CamVid
# ---------------------------------------------------------------------------------------
SEGNET_TO_OURS = [10, 2, 5, 0, 1, 8, 7, 4, 13, 11, 18, 255]


def _camvid(tmp_path: Path) -> tuple[Path, Path]:
    values = np.arange(12, dtype=np.uint8).reshape(3, 4)
    for name in ("0001TP_006690", "0001TP_006720"):
        _image(tmp_path / f"train/{name}.png", 4, 3)
        _mask(tmp_path / f"trainannot/{name}.png", values)
    _image(tmp_path / "val/0016E5_07959.png", 4, 3)
    _mask(tmp_path / "valannot/0016E5_07959.png", values)
    return tmp_path / "train/0001TP_006690.png", tmp_path / "trainannot/0001TP_006690.png"


def test_camvid_reads_split_and_maps_classes(tmp_path):
    image, _ = _camvid(tmp_path)
    _image(tmp_path / "train/0001TP_009999.png", 4, 3)  # no mask: not a frame, noted
    data = read_dataset("camvid", tmp_path)
    assert any("1 image(s) in train/ without a mask" in n for n in data.notes)
    assert data.tasks == ("segmentation",) and [f.name for f in data.frames] == ["0001TP_006690", "0001TP_006720"]
    assert data.frames[0].image_path == image and data.frames[0].intrinsics is None
    np.testing.assert_array_equal(data.frames[0].class_ids(), np.array(SEGNET_TO_OURS, np.uint8).reshape(3, 4))
    assert [f.name for f in camvid.read(tmp_path, split="val").frames] == ["0016E5_07959"]
    assert camvid.CLASS_MAP["Pavement"] == "sidewalk" and camvid.CLASS_MAP["Unlabelled"] == ""


def test_camvid_list_file(tmp_path):
    _camvid(tmp_path)
    (tmp_path / "train.txt").write_text("/SegNet/CamVid/train/0001TP_006720.png /SegNet/CamVid/trainannot/"
                                        "0001TP_006720.png\n/SegNet/CamVid/val/0016E5_07959.png "
                                        "/SegNet/CamVid/valannot/0016E5_07959.png\n")
    data = camvid.read(tmp_path, list_file="train.txt")
    assert [(f.name, f.meta["split"]) for f in data.frames] == [("0001TP_006720", "train"), ("0016E5_07959", "val")]
    (tmp_path / "bad.txt").write_text("/SegNet/CamVid/train/0001TP_006720.png\n")
    _raises(tmp_path / "bad.txt", 1, camvid.read, tmp_path, list_file="bad.txt")


def test_camvid_bad_masks(tmp_path):
    image, mask = _camvid(tmp_path)
    _mask(mask, np.full((3, 4), 12, np.uint8))
    frame = camvid.read(tmp_path).frames[0]
    assert "[12]" in str(_raises(mask, None, frame.class_ids))
    _mask(mask, np.zeros((3, 5), np.uint8))
    _raises(mask, None, frame.class_ids)
    image.unlink()
    assert image.name in str(_raises(mask, None, camvid.read, tmp_path))


def test_camvid_boxes_from_mask_components(tmp_path):
    mask = np.full((120, 200), 3, np.uint8)                # road
    mask[40:70, 10:60] = 8                                  # one car, 50x30
    mask[40:60, 80:180] = 8                                 # a row of parked cars, 100x20: don't care
    mask[75:105, 20:30] = 9                                 # one pedestrian, 10x30
    mask[75:95, 50:70] = 9                                  # two people side by side, 20x20: don't care
    mask[5:15, 150:156] = 6                                 # a sign or light: don't care
    mask[110:112, 190:191] = 9                              # a speck: nothing
    _image(tmp_path / "train/0001TP_000001.png", 200, 120)
    _mask(tmp_path / "trainannot/0001TP_000001.png", mask)
    data = read_dataset("camvid-boxes", tmp_path)
    assert data.tasks == ("detection",) and data.format == "camvid-boxes"
    frame = data.frames[0]
    boxes = [(o.label, o.box) for o in frame.objects if not o.dont_care]
    assert sorted(boxes) == [("pedestrian", (20.0, 75.0, 30.0, 105.0)), ("vehicle", (10.0, 40.0, 60.0, 70.0))]
    margin = camvid.DONT_CARE_MARGIN
    regions = sorted((o.source_class, o.box) for o in frame.objects if o.dont_care)
    assert regions == [("Car", (80.0 - margin, 40.0 - margin, 180.0 + margin, 60.0 + margin)),
                       ("Pedestrian", (50.0 - margin, 75.0 - margin, 70.0 + margin, 95.0 + margin)),
                       ("SignSymbol", (150.0 - margin, 5.0 - margin, 156.0 + margin, 15.0 + margin))]
    assert all(o.category == -1 for o in frame.objects if o.dont_care)
    assert frame.meta["detection_scale"] == camvid.SEGNET_SCALE and "1 vehicle, 1 pedestrian" in data.notes[-1]
    _mask(tmp_path / "trainannot/0001TP_000001.png", np.full((120, 200), 12, np.uint8))
    assert "[12]" in str(_raises(tmp_path / "trainannot/0001TP_000001.png", None, camvid.read_boxes, tmp_path))


def test_camvid_real_sample():
    root = shared_dir() / "realdata/training/camvid_segnet/CamVid"
    if not root.is_dir():
        pytest.skip(f"{root} absent")
    data = camvid.read(root)
    listed = camvid.read(root, list_file="train.txt")
    assert len(data) == 367
    assert sorted((f.image_path, f.meta["label_file"]) for f in listed.frames) == \
        [(f.image_path, f.meta["label_file"]) for f in data.frames]
    ids = data.frames[0].class_ids()
    assert ids.shape == (360, 480)
    assert {CITYSCAPES_TRAIN_IDS["road"], CITYSCAPES_TRAIN_IDS["sidewalk"]} <= set(np.unique(ids).tolist())


# ---------------------------------------------------------------------------------------
# TuSimple metric
# ---------------------------------------------------------------------------------------
ROWS = list(range(200, 300, 10))  # 10 h_samples


def _vertical(x: float, rows=ROWS) -> np.ndarray:
    return np.array([[x, rows[-1]], [x, rows[0]]], np.float64)


def test_tusimple_shift_10_vs_25_px():
    label = {"h_samples": ROWS, "lanes": [[100] * 10]}
    assert B.tusimple_scores([([_vertical(110)], label)]) == {"accuracy": 1.0, "fp": 0.0, "fn": 0.0, "frames": 1}
    assert B.tusimple_scores([([_vertical(125)], label)]) == {"accuracy": 0.0, "fp": 1.0, "fn": 1.0, "frames": 1}
    # averaged over frames, not pooled
    both = B.tusimple_scores([([_vertical(110)], label), ([_vertical(125)], label)])
    assert both == {"accuracy": 0.5, "fp": 0.5, "fn": 0.5, "frames": 2}


def test_tusimple_threshold_grows_with_the_lane_angle():
    # x = 100 + y - 200: 45 degrees, threshold 20 / cos 45 = 28.3 px, so a 25 px shift still counts
    gt = [100 + y - 200 for y in ROWS]
    lane = np.array([[x + 25, y] for x, y in zip(gt, ROWS)][::-1], np.float64)
    assert B.tusimple_scores([([lane], {"h_samples": ROWS, "lanes": [gt]})])["accuracy"] == 1.0
    assert B.tusimple_angle(np.array(gt, float), np.array(ROWS, float)) == pytest.approx(math.pi / 4)


def test_tusimple_rows_where_the_gt_lane_is_absent():
    gt = [-2] * 5 + [100] * 5  # labelled on the 5 lower rows only
    label = {"h_samples": ROWS, "lanes": [gt]}
    exact = B.tusimple_scores([([_vertical(100, ROWS[5:])], label)])
    assert exact["accuracy"] == 1.0  # absent where the GT is absent: correct
    longer = B.tusimple_scores([([_vertical(100)], label)])
    assert longer["accuracy"] == 0.5 and longer["fn"] == 1.0  # 5 of 10 rows right < 0.85


def test_tusimple_fp_fn_and_caps():
    label = {"h_samples": ROWS, "lanes": [[100] * 10, [300] * 10]}
    one_right_one_wrong = B.tusimple_frame([_vertical(100), _vertical(500)], label)
    assert one_right_one_wrong == (0.5, 0.5, 0.5)
    assert B.tusimple_frame([], label) == (0.0, 0.0, 1.0)
    too_many = [_vertical(100), _vertical(300)] + [_vertical(600 + 50 * i) for i in range(3)]
    assert B.tusimple_frame(too_many, label) == (0.0, 0.0, 1.0)  # more than gt + 2 predictions
    five = {"h_samples": ROWS, "lanes": [[100 * (i + 1)] * 10 for i in range(5)]}
    four_found = [_vertical(100 * (i + 1)) for i in range(4)]
    assert B.tusimple_frame(four_found, five) == (1.0, 0.0, 0.0)  # > 4 GT lanes: the worst one is forgiven


def test_tusimple_sampling():
    lane = np.array([[10, 290], [30, 250]], np.float64)
    xs = B.sample_at_rows(lane, np.array(ROWS))
    np.testing.assert_allclose(xs, [-2] * 5 + [30, 25, 20, 15, 10])


# ---------------------------------------------------------------------------------------
# CULane metric
# ---------------------------------------------------------------------------------------
SHAPE = (100, 200)
LANE = np.array([[50, 90], [50, 50], [50, 10]], np.float64)


def test_culane_iou_identical_and_shifted():
    ious = B.lane_ious([LANE, LANE + [30, 0], LANE + [10, 0], LANE + [100, 0]], [LANE], SHAPE)
    assert ious[0, 0] == 1.0
    assert ious[0, 1] < 0.05             # 30 px apart at 30 px width: the stripes barely touch
    assert ious[0, 2] == pytest.approx(21 / 41, abs=0.02)  # 31-px stripes 10 px apart: 21 shared columns of 41
    assert ious[0, 3] == 0.0
    assert B.lane_ious([LANE[:1]], [LANE], SHAPE)[0, 0] == 0.0  # fewer than 2 points


def test_culane_scores_counts():
    frames = [([LANE, LANE + [100, 0]], [LANE], SHAPE),          # TP + FP
              ([LANE + [30, 0]], [LANE], SHAPE),                  # FP + FN
              ([], [LANE, LANE + [100, 0]], SHAPE)]               # 2 FN
    scores = B.culane_scores(frames)
    assert (scores["tp"], scores["fp"], scores["fn"], scores["frames"]) == (1, 2, 3, 3)
    assert scores["precision"] == pytest.approx(1 / 3) and scores["recall"] == pytest.approx(1 / 4)
    assert scores["f1"] == pytest.approx(2 / 7)
    # the IoU must exceed the threshold: exactly 1.0 is no TP at threshold 1
    assert B.culane_scores([([LANE], [LANE], SHAPE)], iou_threshold=1.0)["tp"] == 0


def test_culane_matching_maximises_total_iou():
    # greedy on the best pair (0.9) would leave 0.1: the assignment takes 0.8 + 0.8
    score = np.array([[0.9, 0.8], [0.8, 0.1]])
    assert B.max_assignment(score) == [(0, 1), (1, 0)]
    rng = np.random.default_rng(3)
    for rows, cols in [(1, 4), (3, 3), (4, 2), (5, 5)]:
        score = rng.random((rows, cols))
        pairs = B.max_assignment(score)
        assert len(pairs) == min(rows, cols) and len({i for i, _ in pairs}) == len({j for _, j in pairs})
        assert sum(score[i, j] for i, j in pairs) == pytest.approx(_best_total(score))


def _best_total(score: np.ndarray) -> float:
    """The best one-to-one total by trying every assignment (the brute force the Hungarian replaces)."""
    if score.shape[0] > score.shape[1]:
        return _best_total(score.T)
    rows, cols = score.shape
    return max(sum(score[i, c[i]] for i in range(rows)) for c in itertools.permutations(range(cols), rows))


def test_natural_spline_passes_through_the_points():
    points = np.array([[10, 90], [20, 60], [40, 30], [80, 5]], np.float64)
    curve = B.natural_spline(points)
    assert len(curve) == 3 * 50 + 1
    np.testing.assert_allclose(curve[::50], points, atol=1e-9)
    straight = B.natural_spline(np.array([[0, 0], [1, 2], [3, 6], [4, 8]], np.float64))
    np.testing.assert_allclose(straight[:, 1], 2 * straight[:, 0], atol=1e-9)  # collinear points stay on the line


def test_our_labels_of_the_real_highway_frames_read_as_tusimple(shared_dir: Path) -> None:
    """test/data/udacity_lanes: two ego-lane lines on each of the 8 frames, inside the image, left of right."""
    labels = Path(__file__).parent / "data" / "udacity_lanes"
    if not (shared_dir / "realdata" / "validation" / "lanes_unlabelled").is_dir():
        pytest.skip(f"{shared_dir}/realdata/validation/lanes_unlabelled is absent (the labelled images live there)")
    dataset = read_dataset("tusimple", labels)
    assert len(dataset.frames) == 8
    for frame in dataset.frames:
        height, width = cv2.imread(str(frame.image_path)).shape[:2]
        assert (width, height) == (1280, 720)
        left, right = sorted(frame.lanes, key=lambda lane: lane[0, 0])
        assert len(frame.lanes) == 2 and len(left) >= 20 and len(right) >= 20
        for lane in frame.lanes:
            assert (lane[:, 0] >= 0).all() and (lane[:, 0] < width).all() and lane[:, 1].max() <= 670
        assert (left[0, 0] + 300 < right[0, 0]), frame.name  # the ego lane is wide at the bottom row
