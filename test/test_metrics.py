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


# --------------------------------------------------------------------------------------------
# boundaries and edge cases (issue 30: each of these was a mutation no test caught)
# --------------------------------------------------------------------------------------------
def test_matching_takes_predictions_highest_score_first():
    # the GT box can go to one prediction only: the 0.9 one (IoU 0.6) takes it, not the 0.3 one listed
    # first (IoU 1.0); taking them in list order or lowest score first would flip the flags
    gt = [M.GTBox((0, 0, 10, 10), "vehicle")]
    pred = [M.PredBox((0, 0, 10, 10), "vehicle", 0.3), M.PredBox((0, 0, 10, 6), "vehicle", 0.9)]
    tp, gt_ok = M.match_frame(gt, pred)
    assert tp == [False, True] and gt_ok == [True]
    pred = [M.PredBox((0, 0, 10, 6), "vehicle", 0.3), M.PredBox((0, 0, 10, 10), "vehicle", 0.9)]
    assert M.match_frame(gt, pred)[0] == [False, True]


def test_matching_takes_the_best_free_gt_of_the_class_at_iou_threshold_or_more():
    gt = [M.GTBox((0, 0, 10, 10), "stop"), M.GTBox((0, 0, 10, 10), "give_way"),
          M.GTBox((0, 0, 10, 20), "give_way")]
    # the give_way prediction skips the stop box (another class), then the first give_way box is taken
    # by the 0.9 one; the 0.8 one matches the second at IoU exactly 0.5 (>= 0.5 counts)
    pred = [M.PredBox((0, 0, 10, 10), "give_way", 0.9), M.PredBox((0, 0, 10, 10), "give_way", 0.8)]
    tp, gt_ok = M.match_frame(gt, pred)
    assert tp == [True, True] and gt_ok == [False, True, True]
    # of two free GT boxes the higher IoU wins: (0,0,10,12) has IoU 10/12 with the first, 12/20 with the second
    tp, gt_ok = M.match_frame(gt[1:], [M.PredBox((0, 0, 10, 12), "give_way", 0.9)])
    assert tp == [True] and gt_ok == [True, False]
    # the threshold is a parameter: IoU 0.4 matches at 0.3 only
    gt = [M.GTBox((0, 0, 10, 10), "vehicle")]
    pred = [M.PredBox((0, 0, 10, 4), "vehicle", 0.9)]
    assert M.match_frame(gt, pred)[0] == [False] and M.match_frame(gt, pred, 0.3)[0] == [True]
    assert M.detection_scores([(gt, pred)], 0.3)["vehicle"]["tp"] == 1
    assert M.map50([(gt, pred)], 0.3)["vehicle"] == pytest.approx(1.0)


def test_detection_scores_count_several_per_class_and_degenerate_rates():
    gt = [M.GTBox((0, 0, 10, 10), "vehicle"), M.GTBox((20, 0, 30, 10), "vehicle"),
          M.GTBox((40, 0, 50, 10), "vehicle"), M.GTBox((60, 0, 70, 10), "vehicle")]
    pred = [M.PredBox((0, 0, 10, 10), "vehicle", 0.9), M.PredBox((20, 0, 30, 10), "vehicle", 0.9),
            M.PredBox((100, 0, 110, 10), "vehicle", 0.5), M.PredBox((200, 0, 210, 10), "vehicle", 0.5),
            M.PredBox((0, 50, 5, 60), "pedestrian", 0.5), M.PredBox((0, 80, 5, 90), "pedestrian", 0.5)]
    s = M.detection_scores([(gt, pred)])
    v = s["vehicle"]   # TP 2, FP 2, FN 2: F1 = 4 / 8, accuracy = 2 / 6
    assert (v["tp"], v["fp"], v["fn"]) == (2, 2, 2)
    assert v["f1"] == pytest.approx(0.5) and v["accuracy"] == pytest.approx(1 / 3)
    p = s["pedestrian"]  # only FPs: precision 0, recall undefined, F1 and accuracy 0
    assert (p["tp"], p["fp"], p["fn"]) == (0, 2, 0)
    assert p["precision"] == 0.0 and math.isnan(p["recall"]) and p["f1"] == 0.0 and p["accuracy"] == 0.0
    only_fn = M.detection_scores([([M.GTBox((0, 0, 1, 1), "sign")], [])])["sign"]
    assert (only_fn["tp"], only_fn["fp"], only_fn["fn"]) == (0, 0, 1)
    assert math.isnan(only_fn["precision"]) and only_fn["recall"] == 0.0 and only_fn["f1"] == 0.0
    # TP 1, FP 2, FN 1 (tp - fp + fn = 0 must not read as "nothing"): F1 = 2 / 5, accuracy 1 / 4
    gt = [M.GTBox((0, 0, 10, 10), "x"), M.GTBox((20, 0, 30, 10), "x")]
    pred = [M.PredBox((0, 0, 10, 10), "x"), M.PredBox((50, 0, 60, 10), "x"), M.PredBox((70, 0, 80, 10), "x")]
    x = M.detection_scores([(gt, pred)])["x"]
    assert (x["tp"], x["fp"], x["fn"]) == (1, 2, 1) and x["f1"] == pytest.approx(0.4)
    assert x["accuracy"] == pytest.approx(0.25) and x["precision"] == pytest.approx(1 / 3)
    # TP 0, FP 1, FN 1 (tp + fp - fn = 0): F1 = 0, accuracy 0
    y = M.detection_scores([([M.GTBox((0, 0, 1, 1), "y")], [M.PredBox((5, 5, 6, 6), "y")])])["y"]
    assert y["f1"] == 0.0 and y["accuracy"] == 0.0


def test_detection_scores_of_nothing():
    s = M.detection_scores([])
    assert list(s) == ["all"]
    assert (s["all"]["tp"], s["all"]["fp"], s["all"]["fn"]) == (0, 0, 0)
    assert all(math.isnan(s["all"][k]) for k in ("precision", "recall", "f1", "accuracy"))
    assert set(s["all"]) == {"tp", "fp", "fn", "precision", "recall", "f1", "accuracy"}


def test_average_precision_ranks_by_score_whatever_the_input_order():
    # ranked: TP 0.9, TP 0.8, FP 0.5; 3 GT -> precision 1 up to recall 2/3: AP = 2/3
    assert M.average_precision([False, True, True], [0.5, 0.9, 0.8], 3) == pytest.approx(2 / 3)
    # ranked TP, FP, TP, FP, FP, TP with 3 GT: precisions 1, .5, 2/3, .5, .4, .5 at recall 1/3, 1/3, 2/3, ..., 1
    # envelope: 1 on (0, 1/3], 2/3 on (1/3, 2/3], 1/2 on (2/3, 1] -> AP = (1 + 2/3 + 1/2) / 3
    flags = [True, False, True, False, False, True]
    assert M.average_precision(flags, [0.9, 0.8, 0.7, 0.6, 0.5, 0.4], 3) == pytest.approx((1 + 2 / 3 + 0.5) / 3)


def test_average_precision_keeps_tied_scores_in_input_order():
    # 300 equal scores, the 150 FPs listed first: precision rises to 0.5 at full recall, so AP = 0.5
    flags = [False] * 150 + [True] * 150
    assert M.average_precision(flags, [0.5] * 300, 150) == pytest.approx(0.5)


def test_map50_counts_each_gt_and_has_no_mean_without_gt():
    gt = [M.GTBox((0, 0, 10, 10), "vehicle"), M.GTBox((20, 0, 30, 10), "vehicle")]
    pred = [M.PredBox((20, 0, 30, 10), "vehicle", 0.4), M.PredBox((50, 0, 60, 10), "vehicle", 0.9)]
    # ranked FP 0.9, TP 0.4; 2 GT: precision 1/2 at recall 1/2 -> AP = 0.25
    assert M.map50([(gt, pred)])["vehicle"] == pytest.approx(0.25)
    res = M.map50([])
    assert list(res) == ["mAP"] and math.isnan(res["mAP"])
    only_pred = M.map50([([], [M.PredBox((0, 0, 1, 1), "vehicle", 0.9)])])
    assert list(only_pred) == ["mAP"] and math.isnan(only_pred["mAP"])


def test_box_iou_boundaries():
    assert M.box_iou((10, 30, 20, 40), (12, 30, 22, 40)) == pytest.approx(80 / 120)   # x1 != y1 on purpose
    assert M.box_iou((0, 10, 10, 20), (0, 12, 10, 22)) == pytest.approx(80 / 120)
    assert M.box_iou((0, 0, 1, 1), (2, 0, 3, 1)) == 0.0          # apart in x only: no negative IoU
    assert M.box_iou((0, 0, 1, 1), (0, 2, 1, 3)) == 0.0          # apart in y only
    assert M.box_iou((0, 0, 0.5, 0.5), (0, 0, 0.5, 0.5)) == pytest.approx(1.0)   # union under 1 px
    assert M.box_iou((0, 0, 2, 2), (2, 0, 4, 2)) == 0.0          # touching


def test_light_gt_attr():
    assert M.light_gt_attr(C.LIGHT_RED) == C.LIGHT_RED and M.light_gt_attr(C.LIGHT_GREEN) == C.LIGHT_GREEN
    assert M.light_gt_attr(C.LIGHT_UNKNOWN) is None


def test_stats_of_nothing_and_of_one():
    assert M.iou_stats([float("nan")]) == {"mean_iou": pytest.approx(float("nan"), nan_ok=True),
                                           "confidence": pytest.approx(float("nan"), nan_ok=True), "n": 0}
    assert M.iou_stats([0.7]) == {"mean_iou": pytest.approx(0.7), "confidence": 1.0, "n": 1}
    assert M.iou_stats([0.7, float("nan"), 0.2], threshold=0.1) == {"mean_iou": pytest.approx(0.45),
                                                                    "confidence": 1.0, "n": 2}
    empty = M.distance_stats([], [])
    assert set(empty) == {"mean_ra", "share_correct", "n"} and empty["n"] == 0
    assert math.isnan(empty["mean_ra"]) and math.isnan(empty["share_correct"])
    assert M.distance_stats([10.0], [9.0]) == {"mean_ra": pytest.approx(0.9), "share_correct": 1.0, "n": 1}
    assert M.distance_stats([10.0, 10.0], [9.0, 7.5], threshold=0.7)["share_correct"] == 1.0


def test_depth_metrics_bounds_clipping_and_errors():
    # GT 1 (== min_depth: out), 80 (== max_depth: in), 40, 4; predictions 0 (clipped up to 1), 200 (clipped
    # to 80), NaN (read as max_depth 80), 5 (ratio 1.25 exactly: not under 1.25)
    gt = np.array([1.0, 80.0, 40.0, 4.0])
    pred = np.array([3.0, 200.0, np.nan, 5.0])
    s = M.depth_metrics(pred, gt, max_depth=80.0, min_depth=1.0)
    assert s["n"] == 3
    assert s["abs_rel"] == pytest.approx((0.0 + 1.0 + 0.25) / 3)
    assert s["delta1"] == pytest.approx(1 / 3)
    s = M.depth_metrics(np.array([0.0, np.inf]), np.array([2.0, 50.0]), max_depth=80.0, min_depth=1.0)
    assert s["abs_rel"] == pytest.approx((0.5 + 0.6) / 2)              # 0 -> 1, inf -> 80
    empty = M.depth_metrics(np.ones((2, 2)), np.zeros((2, 2)))
    assert set(empty) == {"abs_rel", "delta1", "n"} and empty["n"] == 0
    assert math.isnan(empty["abs_rel"]) and math.isnan(empty["delta1"])
    with pytest.raises(ValueError, match=r"depth shapes differ: \(2,\) vs \(3,\)"):
        M.depth_metrics(np.ones(2), np.ones(3))
    with pytest.raises(ValueError, match=r"mask shapes differ: \(2, 2\) vs \(2, 3\)"):
        M.mask_iou(np.ones((2, 2)), np.ones((2, 3)))


def test_polygon_masks_scale_dtype_and_union():
    m = M.polygon_mask(np.array([[10, 10], [20, 10], [20, 20], [10, 20]]), (30, 30, 3))   # an image shape
    assert m.shape == (30, 30) and m.dtype == bool
    assert m[10:21, 10:21].all() and m.sum() == 121                  # the corners are on the line (LINE_8)
    tri = M.polygon_mask(np.array([[0, 0], [8, 0], [0, 8]]), (10, 10))
    assert tri[0, 0] and tri[0, 8] and tri[8, 0] and not tri[8, 8]
    assert not M.polygon_mask(np.array([[0, 0], [8, 8]]), (10, 10)).any()
    both = M.polygons_mask([np.array([[0, 0], [2, 0], [2, 2], [0, 2]]), np.array([[5, 5], [7, 5], [7, 7], [5, 7]])],
                           (10, 10, 3))
    assert both.shape == (10, 10) and both.dtype == bool and both.sum() == 18
    assert both[0, 0] and both[6, 6] and not both[4, 4]
    assert not M.polygons_mask([], (4, 4)).any() and M.polygons_mask([], (4, 4)).shape == (4, 4)


def test_lane_area_mask_roi_edges_and_missing_lines():
    left = np.array([[2, 9], [2, 0]])
    right = np.array([[6, 9], [6, 0]])
    m = M.lane_area_mask(left, right, (10, 10), roi_rows=(0, 5))
    assert m[0:5, 2:7].all() and not m[5:].any()                    # row 0 stays, rows 5.. go
    m = M.lane_area_mask(left, right, (10, 10), roi_rows=(2, 6))
    assert m[2:6, 2:7].all() and not m[:2].any() and not m[6:].any()
    assert not M.lane_area_mask(left, right, (10, 10), roi_rows=(0, 0)).any()
    assert M.lane_area_mask(left, right, (10, 10, 3)).shape == (10, 10)
    missing = M.lane_area_mask(left[:1], right, (10, 10, 3))
    assert missing.shape == (10, 10) and missing.dtype == bool and not missing.any()


def test_depth_metrics_default_range_is_1_mm_to_80_m():
    gt = np.array([80.5, 80.0, 0.5, 0.0005])                 # 80.5 m and 0.5 mm are out, 80 m and 0.5 m in
    s = M.depth_metrics(gt.copy(), gt)
    assert s["n"] == 2 and s["abs_rel"] == 0.0 and s["delta1"] == 1.0
