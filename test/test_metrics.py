"""The paper's metrics on small hand-computed cases."""
import math

import numpy as np
import pytest

from perception_nodes import classes as C
from perception_nodes import metrics as M


def test_mask_iou_hand_case():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0:2, 0:2] = True          # 4 px
    b[1:3, 1:3] = True          # 4 px, overlap 1 px -> IoU 1/7
    assert M.mask_iou(a, b) == pytest.approx(1 / 7)
    assert M.mask_iou(a, a) == 1.0
    assert M.mask_iou(np.zeros((2, 2)), np.zeros((2, 2))) == 1.0


def test_iou_stats_share_over_half():
    stats = M.iou_stats([0.9, 0.5, 0.6, 0.1])
    assert stats["mean_iou"] == pytest.approx(0.525)
    assert stats["confidence"] == pytest.approx(0.5)   # 0.5 is not > 0.5


def test_polygon_mask_square():
    m = M.polygon_mask(np.array([[1, 1], [4, 1], [4, 4], [1, 4]], np.float32), (6, 6))
    assert m.sum() == 16 and m[1, 1] and m[4, 4] and not m[0, 0]


def test_box_iou():
    assert M.box_iou((0, 0, 2, 2), (1, 1, 3, 3)) == pytest.approx(1 / 7)
    assert M.box_iou((0, 0, 1, 1), (2, 2, 3, 3)) == 0.0


def test_detection_scores_counts_and_light_colour():
    gt = [M.GTBox((0, 0, 10, 10), "vehicle"), M.GTBox((20, 0, 30, 10), "vehicle"),
          M.GTBox((50, 0, 55, 15), "traffic_light", attr=1)]
    pred = [M.PredBox((0, 0, 10, 11), "vehicle", 0.9),           # TP (IoU 10/11)
            M.PredBox((60, 60, 70, 70), "vehicle", 0.8),         # FP
            M.PredBox((50, 0, 55, 15), "traffic_light", 0.7, attr=3)]  # right box, wrong colour: FP + FN
    s = M.detection_scores([(gt, pred)])
    v = s["vehicle"]
    assert (v["tp"], v["fp"], v["fn"]) == (1, 1, 1)
    assert v["precision"] == pytest.approx(0.5) and v["recall"] == pytest.approx(0.5)
    assert v["f1"] == pytest.approx(0.5) and v["accuracy"] == pytest.approx(1 / 3)
    tl = s["traffic_light"]
    assert (tl["tp"], tl["fp"], tl["fn"]) == (0, 1, 1)
    assert (s["all"]["tp"], s["all"]["fp"], s["all"]["fn"]) == (1, 2, 2)


def test_a_colour_the_image_does_not_show_is_matched_by_any():
    gt = [M.GTBox((50, 0, 55, 15), "traffic_light", attr=M.light_gt_attr(C.LIGHT_UNKNOWN)),
          M.GTBox((70, 0, 75, 15), "traffic_light", attr=M.light_gt_attr(C.LIGHT_RED))]
    pred = [M.PredBox((50, 0, 55, 15), "traffic_light", 0.9, attr=C.LIGHT_GREEN),
            M.PredBox((70, 0, 75, 15), "traffic_light", 0.8, attr=C.LIGHT_GREEN)]
    tl = M.detection_scores([(gt, pred)])["traffic_light"]
    assert (tl["tp"], tl["fp"], tl["fn"]) == (1, 1, 1)   # the box counts; a visible colour must still match


def test_class_must_match_and_one_match_per_gt():
    gt = [M.GTBox((0, 0, 10, 10), "stop")]
    pred = [M.PredBox((0, 0, 10, 10), "give_way", 0.9), M.PredBox((0, 0, 10, 10), "stop", 0.8),
            M.PredBox((0, 0, 10, 10), "stop", 0.7)]
    s = M.detection_scores([(gt, pred)])
    assert (s["stop"]["tp"], s["stop"]["fp"], s["stop"]["fn"]) == (1, 1, 0)
    assert (s["give_way"]["tp"], s["give_way"]["fp"]) == (0, 1)


def test_average_precision_hand_case():
    # 2 GT; ranked TP, FP, TP -> PR points (0.5, 1), (0.5, .5), (1, 2/3)
    # envelope: recall 0-0.5 at precision 1, 0.5-1 at 2/3 -> AP = 0.5 + 1/3
    ap = M.average_precision([True, False, True], [0.9, 0.8, 0.7], 2)
    assert ap == pytest.approx(0.5 + 1 / 3)
    assert M.average_precision([], [], 3) == 0.0
    assert math.isnan(M.average_precision([], [], 0))


def test_map50_over_frames():
    f1 = ([M.GTBox((0, 0, 10, 10), "vehicle")], [M.PredBox((0, 0, 10, 10), "vehicle", 0.9)])
    f2 = ([M.GTBox((0, 0, 10, 10), "pedestrian")], [M.PredBox((30, 30, 40, 40), "pedestrian", 0.9)])
    res = M.map50([f1, f2])
    assert res["vehicle"] == pytest.approx(1.0) and res["pedestrian"] == pytest.approx(0.0)
    assert res["mAP"] == pytest.approx(0.5)


def test_distance_ra():
    ra = M.distance_ra([10.0, 20.0, 40.0], [12.0, 10.0, 40.0])
    assert np.allclose(ra, [0.8, 0.5, 1.0])
    s = M.distance_stats([10.0, 20.0, 40.0], [12.0, 10.0, 40.0])
    assert s["mean_ra"] == pytest.approx(2.3 / 3)
    assert s["share_correct"] == pytest.approx(1 / 3)   # RA 0.8 is not > 0.8


def test_depth_metrics():
    gt = np.array([[10.0, 20.0], [np.inf, 100.0]])
    pred = np.array([[11.0, 30.0], [5.0, 50.0]])
    # valid: 10, 20 (inf and 100 > 80 excluded); abs rel = (0.1 + 0.5) / 2; ratios 1.1, 1.5
    s = M.depth_metrics(pred, gt)
    assert s["n"] == 2
    assert s["abs_rel"] == pytest.approx(0.3)
    assert s["delta1"] == pytest.approx(0.5)


def test_lane_area_mask_between_lines_in_roi():
    left = np.array([[2, 9], [2, 0]], np.float32)
    right = np.array([[6, 9], [6, 0]], np.float32)
    m = M.lane_area_mask(left, right, (10, 10), roi_rows=(5, 10))
    assert m[5:, 2:7].all() and not m[:5].any() and not m[:, 7:].any() and not m[:, :2].any()
    assert not M.lane_area_mask(left, right[:1], (10, 10)).any()
