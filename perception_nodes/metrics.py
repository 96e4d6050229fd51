"""The paper's metrics (DESIGN section 7), as plain numpy functions.

Masks (lane area, sidewalk)
    mask_iou(pred, gt) per frame; iou_stats(ious) -> mean IoU and "confidence", the share of
    frames with IoU > 0.5. lane_area_mask(left, right, shape, roi_rows) builds the lane area
    (region between two lines inside the ROI); polygon_mask(ego_lane_polygon, shape) the GT one.
Detection (vehicles, pedestrians, lights, signs)
    A detection is correct (TP) when it overlaps an unmatched ground-truth box of the same class
    with IoU >= 0.5 *and* its attribute matches (traffic-light colour; a sign's type is its class
    name already). A GT attribute of None is one the image does not show (a light whose lit lamp is
    outside the frame): any attribute matches it. Per class: precision, recall, F1, accuracy =
    TP / (TP + FP + FN).
    mAP50: VOC-style all-point area under the precision-recall curve per class, averaged over
    classes that have ground truth.
Distance
    RA = 1 - |d_true - d_pred| / d_true; correct when RA > 0.8; mean RA and share correct.
Depth
    AbsRel = mean |p - g| / g and delta1 = share of max(p/g, g/p) < 1.25, over finite GT pixels
    with min_depth < g <= max_depth (default 80 m); predictions clipped to [min_depth, max_depth].

Boxes are (x_min, y_min, x_max, y_max) in pixels.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Hashable, Iterable, Sequence

import numpy as np

Box = Sequence[float]


# ---------------------------------------------------------------------------------------
# masks
# ---------------------------------------------------------------------------------------
def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU of two boolean masks of equal shape; 1.0 when both are empty (they agree)."""
    pred = np.asarray(pred, bool)
    gt = np.asarray(gt, bool)
    if pred.shape != gt.shape:
        raise ValueError(f"mask shapes differ: {pred.shape} vs {gt.shape}")
    union = np.count_nonzero(pred | gt)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(pred & gt) / union)


def polygon_mask(polygon: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean mask (H, W) of a pixel polygon (M, 2); empty polygon -> empty mask."""
    import cv2

    mask = np.zeros(shape[:2], np.uint8)
    polygon = np.asarray(polygon, np.float64).reshape(-1, 2)
    if len(polygon) >= 3:
        cv2.fillPoly(mask, [np.round(polygon * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    return mask.astype(bool)


def polygons_mask(polygons: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Union of polygon_mask over several polygons (e.g. the published sidewalk polygons)."""
    mask = np.zeros(shape[:2], bool)
    for polygon in polygons:
        mask |= polygon_mask(polygon, shape)
    return mask


def lane_area_mask(left: np.ndarray, right: np.ndarray, shape: tuple[int, int],
                   roi_rows: tuple[int, int] | None = None) -> np.ndarray:
    """Mask of the region between two lane polylines (N, 2) px, optionally limited to image rows
    [r0, r1) (the paper's lane area inside the ROI). Missing line -> empty mask."""
    left = np.asarray(left, np.float64).reshape(-1, 2)
    right = np.asarray(right, np.float64).reshape(-1, 2)
    if len(left) < 2 or len(right) < 2:
        return np.zeros(shape[:2], bool)
    mask = polygon_mask(np.concatenate([left, right[::-1]]), shape)
    if roi_rows is not None:
        mask[:max(roi_rows[0], 0)] = False
        mask[max(roi_rows[1], 0):] = False
    return mask


def iou_stats(ious: Iterable[float], threshold: float = 0.5) -> dict[str, float]:
    """Mean IoU and share of frames with IoU > threshold ("confidence"); NaN entries are skipped."""
    arr = np.asarray([v for v in ious if not np.isnan(v)], np.float64)
    if arr.size == 0:
        return {"mean_iou": float("nan"), "confidence": float("nan"), "n": 0}
    return {"mean_iou": float(arr.mean()), "confidence": float((arr > threshold).mean()), "n": int(arr.size)}


# ---------------------------------------------------------------------------------------
# detection
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GTBox:
    box: Box
    label: str
    attr: Hashable = 0          # light colour (classes.LIGHT_*) for traffic lights, else 0; None: any


def light_gt_attr(light_state: int) -> int | None:
    """GT attribute of a traffic light: its colour, or None (any matches) for LIGHT_UNKNOWN (0), the
    synthetic world's label of a light whose lit lamp is outside the image."""
    return int(light_state) or None


@dataclass(frozen=True)
class PredBox:
    box: Box
    label: str
    score: float = 1.0
    attr: Hashable = 0


def box_iou(a: Box, b: Box) -> float:
    """IoU of two boxes (x_min, y_min, x_max, y_max)."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def match_frame(gt: Sequence[GTBox], pred: Sequence[PredBox], iou_threshold: float = 0.5
                ) -> tuple[list[bool], list[bool]]:
    """Greedy matching of one frame, highest score first.

    Each prediction takes the unmatched same-class GT box with the highest IoU (>= threshold);
    it is a TP only if the attribute also matches (a wrong colour is then an FP and its GT box,
    now taken, an FN). Returns (tp flag per prediction, matched-correctly flag per GT box).
    """
    order = sorted(range(len(pred)), key=lambda i: -pred[i].score)
    taken = [False] * len(gt)
    gt_ok = [False] * len(gt)
    tp = [False] * len(pred)
    for i in order:
        p = pred[i]
        best, best_iou = -1, iou_threshold
        for j, g in enumerate(gt):
            if taken[j] or g.label != p.label:
                continue
            iou = box_iou(p.box, g.box)
            if iou >= best_iou:
                best, best_iou = j, iou
        if best >= 0:
            taken[best] = True
            if gt[best].attr is None or gt[best].attr == p.attr:
                tp[i] = True
                gt_ok[best] = True
    return tp, gt_ok


def _scores(tp: int, fp: int, fn: int) -> dict[str, float]:
    nan = float("nan")
    precision = tp / (tp + fp) if tp + fp else nan
    recall = tp / (tp + fn) if tp + fn else nan
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else nan
    accuracy = tp / (tp + fp + fn) if tp + fp + fn else nan
    return {"tp": tp, "fp": fp, "fn": fn, "precision": precision, "recall": recall, "f1": f1, "accuracy": accuracy}


def detection_scores(frames: Iterable[tuple[Sequence[GTBox], Sequence[PredBox]]], iou_threshold: float = 0.5
                     ) -> dict[str, dict[str, float]]:
    """Per-class TP / FP / FN, precision, recall, F1, accuracy over frames of (gt, pred).

    The key "all" holds the same figures over all classes pooled (micro average)."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
    for gt, pred in frames:
        tp, gt_ok = match_frame(gt, pred, iou_threshold)
        for p, ok in zip(pred, tp):
            counts[p.label][0 if ok else 1] += 1
        for g, ok in zip(gt, gt_ok):
            if not ok:
                counts[g.label][2] += 1
    out = {label: _scores(*c) for label, c in sorted(counts.items())}
    total = np.sum([c for c in counts.values()], axis=0) if counts else np.zeros(3, int)
    out["all"] = _scores(*(int(v) for v in total))
    return out


def average_precision(tp_flags: Sequence[bool], scores: Sequence[float], n_gt: int) -> float:
    """VOC all-point AP: area under the monotone (interpolated) precision-recall curve."""
    if n_gt == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    tp = np.asarray(tp_flags, np.float64)[order]
    ctp = np.cumsum(tp)
    cfp = np.cumsum(1 - tp)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]   # precision envelope
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def map50(frames: Iterable[tuple[Sequence[GTBox], Sequence[PredBox]]], iou_threshold: float = 0.5
          ) -> dict[str, float]:
    """Per-class AP at IoU 0.5 and their mean ("mAP") over classes with ground truth.

    Pass all detections with their scores (no score threshold)."""
    flags: dict[str, list[bool]] = defaultdict(list)
    scores: dict[str, list[float]] = defaultdict(list)
    n_gt: dict[str, int] = defaultdict(int)
    for gt, pred in frames:
        tp, _ = match_frame(gt, pred, iou_threshold)
        for p, ok in zip(pred, tp):
            flags[p.label].append(ok)
            scores[p.label].append(p.score)
        for g in gt:
            n_gt[g.label] += 1
    out = {label: average_precision(flags[label], scores[label], n_gt[label]) for label in sorted(n_gt)}
    aps = [v for v in out.values() if not np.isnan(v)]
    out["mAP"] = float(np.mean(aps)) if aps else float("nan")
    return out


# ---------------------------------------------------------------------------------------
# distance and depth
# ---------------------------------------------------------------------------------------
def distance_ra(d_true: np.ndarray | Sequence[float], d_pred: np.ndarray | Sequence[float]) -> np.ndarray:
    """Relative accuracy RA = 1 - |d_true - d_pred| / d_true per object."""
    t = np.asarray(d_true, np.float64)
    p = np.asarray(d_pred, np.float64)
    return 1.0 - np.abs(t - p) / t


def distance_stats(d_true: np.ndarray | Sequence[float], d_pred: np.ndarray | Sequence[float],
                   threshold: float = 0.8) -> dict[str, float]:
    """Mean RA and the share of objects with RA > threshold."""
    ra = distance_ra(d_true, d_pred)
    if ra.size == 0:
        return {"mean_ra": float("nan"), "share_correct": float("nan"), "n": 0}
    return {"mean_ra": float(ra.mean()), "share_correct": float((ra > threshold).mean()), "n": int(ra.size)}


def depth_metrics(pred: np.ndarray, gt: np.ndarray, max_depth: float = 80.0, min_depth: float = 1e-3
                  ) -> dict[str, float]:
    """AbsRel and delta < 1.25 over finite GT pixels in (min_depth, max_depth]."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"depth shapes differ: {pred.shape} vs {gt.shape}")
    valid = np.isfinite(gt) & (gt > min_depth) & (gt <= max_depth)
    if not valid.any():
        return {"abs_rel": float("nan"), "delta1": float("nan"), "n": 0}
    g = gt[valid]
    p = np.clip(np.nan_to_num(pred[valid], nan=max_depth, posinf=max_depth), min_depth, max_depth)
    ratio = np.maximum(p / g, g / p)
    return {"abs_rel": float(np.mean(np.abs(p - g) / g)), "delta1": float(np.mean(ratio < 1.25)), "n": int(g.size)}
