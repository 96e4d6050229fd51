"""Box decoding, IoU and NMS (detection/decode.py, detection/nms.py) on hand-worked tensors.

Every expected value is worked out in the comments; see also test_yolov5.py (brute-force NMS, the
model's outputs). These are the tests tools/mutation.sh runs against the two modules.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from perception_nodes.detection.decode import box_iou, decode_level, xywh_to_xyxy, xyxy_to_xywh
from perception_nodes.detection.nms import CLASS_OFFSET, MAX_NMS, nms, non_max_suppression


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def assert_close(actual: torch.Tensor, expected: list, atol: float = 1e-5) -> None:
    """Same shape and values (nested lists: pytest.approx takes flat ones only)."""
    assert list(actual.shape) == list(np.shape(expected)), (actual, expected)
    np.testing.assert_allclose(actual.double().numpy(), np.asarray(expected, np.float64), atol=atol, rtol=0)


# --------------------------------------------------------------------------------------------
# box formats and IoU
# --------------------------------------------------------------------------------------------
def test_xywh_and_xyxy_convert_both_ways() -> None:
    xywh = torch.tensor([[10.0, 20.0, 4.0, 6.0], [0.0, 0.0, 2.0, 8.0]])
    xyxy = torch.tensor([[8.0, 17.0, 12.0, 23.0], [-1.0, -4.0, 1.0, 4.0]])
    assert torch.equal(xywh_to_xyxy(xywh), xyxy)
    assert torch.equal(xyxy_to_xywh(xyxy), xywh)
    # any leading shape, extra channels are dropped
    assert xywh_to_xyxy(torch.tensor([[[2.0, 2.0, 2.0, 2.0, 9.0]]])).tolist() == [[[1.0, 1.0, 3.0, 3.0]]]
    assert xyxy_to_xywh(torch.tensor([[[1.0, 1.0, 3.0, 5.0, 9.0]]])).tolist() == [[[2.0, 3.0, 2.0, 4.0]]]


def test_box_iou_pairwise_matrix() -> None:
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 1.0, 1.0]])
    b = torch.tensor([[5.0, 5.0, 15.0, 15.0], [2.0, 2.0, 3.0, 3.0], [0.0, 0.0, 10.0, 20.0]])
    iou = box_iou(a, b)
    assert iou.shape == (2, 3)
    # (0,0,10,10) vs (5,5,15,15): 25 / (100 + 100 - 25); vs (2,2,3,3) inside it: 1 / 100; vs (0,0,10,20): 100 / 200
    # (0,0,1,1) vs (5,5,15,15): disjoint in both axes (rb - lt = (-4, -4), which must clamp to 0, not give 16)
    # (0,0,1,1) vs (2,2,3,3): rb - lt = (-1, -1) -> 0; vs (0,0,10,20): 1 / 200
    expected = [[25 / 175, 0.01, 0.5], [0.0, 0.0, 1 / 200]]
    assert_close(iou, expected)


def test_box_iou_of_boxes_thinner_than_a_pixel() -> None:
    # widths / heights under 1 px must not be clamped up: inter 5, areas 5 and 10 -> 5 / 10
    thin_x = torch.tensor([[0.0, 0.0, 0.5, 10.0]])
    thin_y = torch.tensor([[0.0, 0.0, 10.0, 0.5]])
    full = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    assert box_iou(thin_x, full).item() == pytest.approx(0.05)
    assert box_iou(full, thin_y).item() == pytest.approx(0.05)
    half = torch.tensor([[0.0, 0.0, 1.0, 10.0]])
    assert box_iou(thin_x, half).item() == pytest.approx(0.5)
    # an inverted box has no area and overlaps nothing
    assert box_iou(torch.tensor([[10.0, 10.0, 0.0, 0.0]]), full).item() == 0.0


def test_box_iou_of_two_empty_boxes_is_zero_not_nan() -> None:
    point = torch.tensor([[3.0, 3.0, 3.0, 3.0]])
    assert box_iou(point, point).item() == 0.0   # 0 / (0 + 1e-9)


# --------------------------------------------------------------------------------------------
# decode_level
# --------------------------------------------------------------------------------------------
def test_decode_level_grid_anchor_and_row_order() -> None:
    # bs 1, 2 anchors, a 2 x 3 grid (ny=2, nx=3), 5 + 1 channels; stride 8
    bs, na, ny, nx, no = 1, 2, 2, 3, 6
    raw = torch.zeros(bs, na, ny, nx, no)
    # anchor 1, row 1, column 2: s = 0.75 on x, y, w, 0.6 on h -> xy = (1.5 - 0.5 + cell) * 8,
    # w = (1.5)^2 * anchor w, h = (1.2)^2 * anchor h
    raw[0, 1, 1, 2, :3] = logit(0.75)
    raw[0, 1, 1, 2, 3] = logit(0.6)
    raw[0, 1, 1, 2, 4] = logit(0.9)
    raw[0, 1, 1, 2, 5] = logit(0.2)
    anchors = torch.tensor([[10.0, 13.0], [16.0, 30.0]])
    out = decode_level(raw, anchors, stride=8.0)
    assert out.shape == (1, na * ny * nx, no)
    # rows are anchor-major, then grid row, then column: (a, y, x) -> a*6 + y*3 + x
    for a in range(na):
        for y in range(ny):
            for x in range(nx):
                row = out[0, a * 6 + y * 3 + x].tolist()
                if (a, y, x) == (1, 1, 2):
                    expected = [(1.0 + 2) * 8, (1.0 + 1) * 8, 2.25 * 16.0, 1.44 * 30.0, 0.9, 0.2]
                else:  # s = 0.5: xy = (0.5 + cell) * 8, wh = anchor, obj = cls = 0.5
                    expected = [(0.5 + x) * 8, (0.5 + y) * 8, anchors[a, 0].item(), anchors[a, 1].item(), 0.5, 0.5]
                assert row == pytest.approx(expected, abs=1e-4), (a, y, x)


def test_decode_level_batch_keeps_images_apart() -> None:
    raw = torch.zeros(2, 1, 1, 2, 6)
    raw[1, 0, 0, 1, 4] = logit(0.8)
    out = decode_level(raw, torch.tensor([[4.0, 4.0]]), stride=16.0)
    assert out.shape == (2, 2, 6)
    assert out[0, :, 4].tolist() == pytest.approx([0.5, 0.5])
    assert out[1, :, 4].tolist() == pytest.approx([0.5, 0.8])
    assert out[1, 1, :2].tolist() == pytest.approx([1.5 * 16, 0.5 * 16])


# --------------------------------------------------------------------------------------------
# nms
# --------------------------------------------------------------------------------------------
def test_nms_keeps_by_descending_score_and_returns_original_indices() -> None:
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0],     # 0: overlaps 2 with IoU 81/119 ~ 0.68
                          [50.0, 50.0, 60.0, 60.0],   # 1: alone
                          [1.0, 1.0, 11.0, 11.0],     # 2: best score of the pair
                          [100.0, 0.0, 110.0, 10.0]])  # 3: alone, lowest score
    scores = torch.tensor([0.8, 0.7, 0.9, 0.1])
    assert nms(boxes, scores, 0.5).tolist() == [2, 1, 3]
    assert nms(boxes, scores, 0.7).tolist() == [2, 0, 1, 3]   # 0.68 is under 0.7: both kept
    assert nms(boxes, scores, 0.5, max_keep=2).tolist() == [2, 1]
    assert nms(boxes, scores, 0.5, max_keep=1).tolist() == [2]
    assert nms(boxes, scores, 0.7).dtype == torch.long


def test_nms_suppresses_only_iou_strictly_over_the_threshold() -> None:
    # (0,0,10,10) vs (0,0,10,20): IoU 100 / 200 = 0.5 exactly
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 20.0]])
    scores = torch.tensor([0.9, 0.8])
    assert nms(boxes, scores, 0.5).tolist() == [0, 1]          # IoU 0.5 is not > 0.5
    assert nms(boxes, scores, 0.49).tolist() == [0]


def test_nms_a_suppressed_box_does_not_suppress_others() -> None:
    # A (best) suppresses B; B would suppress C, but B is gone, and A and C do not overlap enough
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [4.0, 0.0, 14.0, 10.0], [8.0, 0.0, 18.0, 10.0]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    # IoU(A,B) = 60/140 = 0.43, IoU(B,C) = 0.43, IoU(A,C) = 20/180 = 0.11
    assert nms(boxes, scores, 0.4).tolist() == [0, 2]


def test_nms_of_nothing_and_of_one_box() -> None:
    empty = nms(torch.zeros((0, 4)), torch.zeros(0), 0.5)
    assert empty.tolist() == [] and empty.dtype == torch.long
    assert nms(torch.tensor([[0.0, 0.0, 1.0, 1.0]]), torch.tensor([0.3]), 0.5).tolist() == [0]


# --------------------------------------------------------------------------------------------
# non_max_suppression
# --------------------------------------------------------------------------------------------
def pred_row(cx: float, cy: float, w: float, h: float, obj: float, *cls: float) -> list[float]:
    return [cx, cy, w, h, obj, *cls]


def test_score_is_objectness_times_class_and_the_best_class_wins() -> None:
    pred = torch.tensor([[pred_row(50, 50, 20, 10, 0.8, 0.5, 0.75)]])
    (det,) = non_max_suppression(pred, conf_thres=0.25)
    # scores 0.4 and 0.6: class 1 with 0.6; xywh -> xyxy (40, 45, 60, 55)
    assert_close(det, [[40.0, 45.0, 60.0, 55.0, 0.6, 1.0]])


def test_objectness_and_score_gates_are_strict() -> None:
    rows = [pred_row(10, 10, 4, 4, 0.5, 0.5),          # score 0.25 == conf: dropped
            pred_row(30, 30, 4, 4, 0.6, 0.5),          # score 0.3 > 0.25: kept
            pred_row(50, 50, 4, 4, 0.25, 1.0)]         # objectness 0.25 == the gate: dropped
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25)
    assert det[:, 4].tolist() == pytest.approx([0.3])
    (det,) = non_max_suppression(torch.tensor([[pred_row(10, 10, 4, 4, 0.5, 1.0)]]), conf_thres=0.5)
    assert det.shape == (0, 6)


def test_per_class_thresholds_gate_objectness_on_the_smallest() -> None:
    # class 0 at 0.2, class 1 at 0.6. A class-0 box with objectness 0.5 passes the objectness gate
    # only if the gate is the SMALLEST threshold (0.2); the largest (0.6) would drop it.
    thresholds = torch.tensor([0.2, 0.6])
    rows = [pred_row(20, 20, 10, 10, 0.5, 0.9, 0.1),   # class 0, score 0.45 > 0.2: kept
            pred_row(60, 20, 10, 10, 0.7, 0.1, 0.8),   # class 1, score 0.56 < 0.6: dropped
            pred_row(100, 20, 10, 10, 0.9, 0.1, 0.8),  # class 1, score 0.72 > 0.6: kept
            pred_row(140, 20, 10, 10, 0.3, 0.5, 0.0)]  # class 0, score 0.15 < 0.2: dropped
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=thresholds)
    assert_close(det[:, 4:], [[0.72, 1.0], [0.45, 0.0]])
    # a scalar threshold is the same for every class
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.5)
    assert_close(det[:, 4:], [[0.72, 1.0], [0.56, 1.0]])


def test_classes_do_not_suppress_each_other_unless_agnostic() -> None:
    rows = [pred_row(50, 50, 20, 20, 0.9, 1.0, 0.0),   # class 0, 0.9
            pred_row(51, 50, 20, 20, 0.8, 0.0, 1.0),   # class 1, 0.8, same place
            pred_row(52, 50, 20, 20, 0.7, 1.0, 0.0)]   # class 0, 0.7: suppressed by the first
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25, iou_thres=0.45)
    assert_close(det[:, 4:], [[0.9, 0.0], [0.8, 1.0]])
    assert det[:, 0].tolist() == pytest.approx([40.0, 41.0])   # boxes come back without the class offset
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25, iou_thres=0.45, agnostic=True)
    assert_close(det[:, 4:], [[0.9, 0.0]])
    assert CLASS_OFFSET == 7680.0 and MAX_NMS == 30000


def test_max_det_and_descending_order_per_image() -> None:
    rows = [pred_row(20 + 40 * k, 20, 10, 10, 0.3 + 0.1 * k, 1.0) for k in range(5)]  # apart, rising score
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25, max_det=3)
    assert det[:, 4].tolist() == pytest.approx([0.7, 0.6, 0.5])
    assert det[:, 0].tolist() == pytest.approx([175.0, 135.0, 95.0])


def test_batch_with_an_empty_image() -> None:
    pred = torch.tensor([[pred_row(20, 20, 10, 10, 0.1, 1.0), pred_row(60, 20, 10, 10, 0.2, 1.0)],
                         [pred_row(20, 20, 10, 10, 0.9, 1.0), pred_row(60, 20, 10, 10, 0.2, 1.0)]])
    first, second = non_max_suppression(pred, conf_thres=0.25)
    assert first.shape == (0, 6) and first.dtype == pred.dtype
    assert_close(second, [[15.0, 15.0, 25.0, 25.0, 0.9, 0.0]])
    # objectness over the gate but no class scoring over it: also empty, with 6 columns
    (none,) = non_max_suppression(torch.tensor([[pred_row(20, 20, 10, 10, 0.9, 0.2)]]), conf_thres=0.25)
    assert none.shape == (0, 6)


def test_non_max_suppression_defaults() -> None:
    # conf 0.25: a 0.3 box stays; IoU 0.45: two same-class boxes at IoU 0.6 keep only the better one
    rows = [pred_row(50, 50, 20, 20, 0.9, 1.0), pred_row(52, 50, 20, 20, 0.8, 1.0),   # IoU 18 / 22 = 0.82
            pred_row(150, 50, 20, 20, 0.3, 1.0)]
    (det,) = non_max_suppression(torch.tensor([rows]))
    assert_close(det[:, 4:], [[0.9, 0.0], [0.3, 0.0]])
    # max_det 1000: 1001 boxes apart from each other (a 20 px grid of 10 px boxes), the 1000 best come out
    grid = [pred_row(10 + 20 * (k % 40), 10 + 20 * (k // 40), 10, 10, 0.5 + k * 1e-4, 1.0) for k in range(1001)]
    (det,) = non_max_suppression(torch.tensor([grid]))
    assert det.shape == (1000, 6) and det[-1, 4].item() == pytest.approx(0.5 + 1e-4)


def test_non_max_suppression_keeps_the_input_dtype() -> None:
    pred = torch.tensor([[pred_row(20, 20, 10, 10, 0.1, 1.0)], [pred_row(20, 20, 10, 10, 0.9, 1.0)]],
                        dtype=torch.float64)
    first, second = non_max_suppression(pred, conf_thres=0.25)
    assert first.shape == (0, 6) and first.dtype == torch.float64 and second.dtype == torch.float64


def test_agnostic_nms_does_not_shift_the_classes_apart() -> None:
    # IoU 50 / 150 = 0.33 > 0.3 between a class-0 and a class-1 box: agnostic, the second goes; moved even
    # 1 px apart per class (IoU 36 / 164 = 0.22) it would stay
    rows = [pred_row(5, 5, 10, 10, 0.9, 1.0, 0.0), pred_row(10, 5, 10, 10, 0.8, 0.0, 1.0)]
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25, iou_thres=0.3, agnostic=True)
    assert_close(det[:, 4:], [[0.9, 0.0]])
    (det,) = non_max_suppression(torch.tensor([rows]), conf_thres=0.25, iou_thres=0.3)
    assert_close(det[:, 4:], [[0.9, 0.0], [0.8, 1.0]])


def test_box_iou_uses_each_side_of_both_boxes() -> None:
    # boxes whose x1 differs from their y1, thin in either direction, on either side of the pair
    offset = torch.tensor([[10.0, 0.0, 20.0, 10.0]])
    assert box_iou(offset, offset).item() == pytest.approx(1.0)
    thin_x = torch.tensor([[0.0, 0.0, 0.5, 10.0]])
    thin_y = torch.tensor([[0.0, 0.0, 10.0, 0.5]])
    full = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    for thin in (thin_x, thin_y):
        assert box_iou(thin, full).item() == pytest.approx(0.05) and box_iou(full, thin).item() == pytest.approx(0.05)
