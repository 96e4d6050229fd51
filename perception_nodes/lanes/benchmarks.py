"""The lane benchmarks' own metrics: TuSimple accuracy / FP / FN and CULane F1 (lane IoU).

Both take predicted lanes as polylines (N, 2) px in the image (any point order; ours are bottom-up).

TuSimple, `tusimple_scores`: the official evaluator (tusimple-benchmark evaluate/lane.py,
LaneEval.bench / bench_one_submit), re-implemented:
    * each predicted polyline is sampled at the frame's h_samples (linear interpolation between its
      points; -2 outside its y range), as a submission would write it;
    * x < 0 in prediction or ground truth (absent) becomes -100 before comparing, and a lane's accuracy
      is the share of ALL h_samples where |x_pred - x_gt| < threshold: rows where both are absent count
      as correct, a predicted x where the GT lane is absent (or the reverse) as wrong;
    * threshold per GT lane = 20 / cos(angle), angle = arctan of the least-squares slope of x against y
      over its valid points (0 with fewer than 2);
    * each GT lane takes its best prediction (max accuracy, 0 without predictions; several GT lanes may
      take the same one); best < 0.85 -> a FN, else matched; FP = predictions - matched (can go negative
      when two GT lanes match one prediction: kept, as the official);
    * more than 4 GT lanes: the worst GT lane's accuracy is left out of the sum and one FN is forgiven;
    * frame accuracy = sum / max(min(4, n_gt), 1), FP rate = FP / n_pred (0 without predictions),
      FN rate = FN / max(min(4, n_gt), 1);
    * a frame with more than n_gt + 2 predictions scores accuracy 0, FP 0, FN 1;
    * accuracy / fp / fn = the frame figures averaged over frames (the official normalisation; not
      pooled lane counts). The official's run-time rule (> 200 ms -> as too many predictions) is not
      applied: there is no run time here.

CULane, `culane_scores`: the official evaluator (SCNN tools/lane_evaluation: lane_compare.cpp,
spline.cpp, counter.cpp), re-implemented:
    * lanes with more than 2 points are first resampled on their natural cubic spline, parametrised by
      chord length, 50 points per segment (interpolation="spline", the official; "linear" draws the
      points as given); a lane with fewer than 2 points has IoU 0 with everything;
    * each lane is drawn `width_px` wide (30 at 1640x590) on an image-size mask (cv2 lines, LINE_8,
      points rounded to pixels); IoU = |A & B| / |A | B| of the masks;
    * GT and predicted lanes are matched one-to-one maximising the total IoU (Hungarian assignment),
      then a matched pair is a TP when its IoU > iou_threshold (strictly greater, as the official);
      FP = predictions - TP, FN = GT - TP per frame;
    * precision = TP / (TP + FP), recall = TP / (TP + FN), F1 = 2TP / (2TP + FP + FN) over all frames.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

TUSIMPLE_PIXEL_THRESH = 20.0
TUSIMPLE_MATCH_THRESH = 0.85
_ABSENT = -2.0
_OFFICIAL_ABSENT = -100.0   # what the official evaluator turns every x < 0 into before comparing


# ---------------------------------------------------------------------------------------
# TuSimple
# ---------------------------------------------------------------------------------------
def sample_at_rows(lane: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """x of a polyline at the rows `ys` (linear interpolation), -2 outside its y range."""
    points = np.asarray(lane, np.float64).reshape(-1, 2)
    ys = np.asarray(ys, np.float64)
    if len(points) < 2:
        return np.full(len(ys), _ABSENT)
    points = points[np.argsort(points[:, 1], kind="stable")]  # np.interp needs increasing y
    xs = np.interp(ys, points[:, 1], points[:, 0])
    inside = (ys >= points[0, 1]) & (ys <= points[-1, 1])
    return np.where(inside, xs, _ABSENT)


def tusimple_angle(xs: np.ndarray, ys: np.ndarray) -> float:
    """arctan of the least-squares slope dx/dy over the valid (x >= 0) points; 0 with fewer than 2."""
    valid = xs >= 0
    if valid.sum() < 2 or np.ptp(ys[valid]) == 0:
        return 0.0
    slope = np.polyfit(ys[valid], xs[valid], 1)[0]
    return float(np.arctan(slope))


def tusimple_line_accuracy(pred_xs: np.ndarray, gt_xs: np.ndarray, threshold: float) -> float:
    """Share of all h_samples where |x_pred - x_gt| < threshold, absent x (< 0) compared as -100."""
    pred = np.where(pred_xs >= 0, pred_xs, _OFFICIAL_ABSENT)
    gt = np.where(gt_xs >= 0, gt_xs, _OFFICIAL_ABSENT)
    return float(np.mean(np.abs(pred - gt) < threshold)) if len(gt) else 0.0


def tusimple_frame(pred_lanes: Sequence[np.ndarray], label: dict) -> tuple[float, float, float]:
    """(accuracy, FP rate, FN rate) of one frame, LaneEval.bench's semantics (module docstring)."""
    ys = np.asarray(label["h_samples"], np.float64)
    gts = [np.asarray(lane, np.float64) for lane in label["lanes"]]
    preds = [sample_at_rows(lane, ys) for lane in pred_lanes]
    if len(preds) > len(gts) + 2:
        return 0.0, 0.0, 1.0
    best, matched, fn = [], 0, 0
    for gt in gts:
        threshold = TUSIMPLE_PIXEL_THRESH / np.cos(tusimple_angle(gt, ys))
        acc = max((tusimple_line_accuracy(p, gt, threshold) for p in preds), default=0.0)
        best.append(acc)
        if acc < TUSIMPLE_MATCH_THRESH:
            fn += 1
        else:
            matched += 1
    fp = len(preds) - matched
    total = sum(best)
    if len(gts) > 4:  # the benchmark scores 4 lanes at most: the worst one is forgiven
        total -= min(best)
        fn = fn - 1 if fn > 0 else fn
    norm = max(min(4.0, len(gts)), 1.0)
    return total / norm, fp / len(preds) if preds else 0.0, fn / norm


def tusimple_scores(frames: Sequence[tuple[list[np.ndarray], dict]]) -> dict:
    """TuSimple accuracy, FP and FN (each averaged over frames) of (predicted lanes, meta["tusimple"])."""
    per_frame = np.array([tusimple_frame(pred, label) for pred, label in frames], np.float64).reshape(-1, 3)
    if len(per_frame) == 0:
        return {"accuracy": float("nan"), "fp": float("nan"), "fn": float("nan"), "frames": 0}
    accuracy, fp, fn = per_frame.mean(axis=0)
    return {"accuracy": float(accuracy), "fp": float(fp), "fn": float(fn), "frames": len(per_frame)}


# ---------------------------------------------------------------------------------------
# CULane
# ---------------------------------------------------------------------------------------
def natural_spline(points: np.ndarray, per_segment: int = 50) -> np.ndarray:
    """Points on the natural cubic spline through `points` (M, 2), parametrised by chord length,
    `per_segment` samples per segment plus the last point (the official splineInterpTimes)."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    keep = np.r_[True, np.any(np.diff(points, axis=0) != 0, axis=1)]  # a repeated point has no chord
    points = points[keep]
    n = len(points)
    if n < 3:
        return points
    h = np.linalg.norm(np.diff(points, axis=0), axis=1)
    slopes = np.diff(points, axis=0) / h[:, None]
    # second derivatives M (natural: 0 at both ends) from the tridiagonal continuity equations
    system = np.zeros((n - 2, n - 2))
    idx = np.arange(n - 2)
    system[idx, idx] = 2 * (h[:-1] + h[1:])
    system[idx[1:], idx[:-1]] = h[1:-1]
    system[idx[:-1], idx[1:]] = h[1:-1]
    second = np.zeros((n, 2))
    second[1:-1] = np.linalg.solve(system, 6 * np.diff(slopes, axis=0))
    t = h[:, None] * (np.arange(per_segment) / per_segment)[None, :]              # (n-1, k)
    b = slopes - h[:, None] * (2 * second[:-1] + second[1:]) / 6                  # (n-1, 2)
    c = second[:-1] / 2
    d = (second[1:] - second[:-1]) / (6 * h[:, None])
    curve = (points[:-1, None] + b[:, None] * t[..., None] + c[:, None] * t[..., None] ** 2
             + d[:, None] * t[..., None] ** 3)
    return np.concatenate([curve.reshape(-1, 2), points[-1:]])


def lane_mask(lane: np.ndarray, shape: tuple[int, int], width_px: int = 30, interpolation: str = "spline"
              ) -> np.ndarray:
    """Boolean (H, W) mask of a lane drawn `width_px` wide; empty for fewer than 2 points."""
    mask = np.zeros(shape[:2], np.uint8)
    points = np.asarray(lane, np.float64).reshape(-1, 2)
    if len(points) < 2:
        return mask.astype(bool)
    if interpolation == "spline":
        points = natural_spline(points)
    elif interpolation != "linear":
        raise ValueError(f"interpolation must be 'spline' or 'linear', got '{interpolation}'")
    pixels = np.round(points).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(mask, [pixels], False, 1, thickness=int(width_px), lineType=cv2.LINE_8)
    return mask.astype(bool)


def lane_ious(pred: Sequence[np.ndarray], gt: Sequence[np.ndarray], shape: tuple[int, int], width_px: int = 30,
              interpolation: str = "spline") -> np.ndarray:
    """(n_gt, n_pred) IoU matrix of the lanes drawn as masks (0 for a lane with fewer than 2 points)."""
    gt_masks = [lane_mask(lane, shape, width_px, interpolation) for lane in gt]
    pred_masks = [lane_mask(lane, shape, width_px, interpolation) for lane in pred]
    ious = np.zeros((len(gt_masks), len(pred_masks)))
    for i, g in enumerate(gt_masks):
        for j, p in enumerate(pred_masks):
            union = np.count_nonzero(g | p)
            ious[i, j] = np.count_nonzero(g & p) / union if union else 0.0
    return ious


def max_assignment(score: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one (row, col) pairs maximising the summed score (Hungarian method, O(n^2 m));
    min(rows, cols) pairs."""
    score = np.asarray(score, np.float64)
    if score.size == 0:
        return []
    if score.shape[0] > score.shape[1]:
        return [(r, c) for c, r in max_assignment(score.T)]
    cost = score.max() - score  # minimise cost, rows <= cols
    n, m = cost.shape
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    owner = np.zeros(m + 1, int)  # owner[j]: 1-based row assigned to column j (0 = none; column 0 is a sentinel)
    for row in range(1, n + 1):
        owner[0], col = row, 0
        slack, came_from, used = np.full(m + 1, np.inf), np.zeros(m + 1, int), np.zeros(m + 1, bool)
        while owner[col]:  # grow the alternating tree until it reaches a free column
            used[col] = True
            r = owner[col]
            reduced = cost[r - 1] - u[r] - v[1:]
            better = ~used[1:] & (reduced < slack[1:])
            slack[1:][better] = reduced[better]
            came_from[1:][better] = col
            free = np.flatnonzero(~used[1:]) + 1
            nxt = free[np.argmin(slack[free])]
            delta = slack[nxt]
            u[owner[used]] += delta
            v[used] -= delta
            slack[~used] -= delta
            col = nxt
        while col:  # flip the augmenting path
            prev = came_from[col]
            owner[col] = owner[prev]
            col = prev
    return sorted((int(owner[j]) - 1, j - 1) for j in range(1, m + 1) if owner[j])


def culane_frame(pred: Sequence[np.ndarray], gt: Sequence[np.ndarray], shape: tuple[int, int], width_px: int = 30,
                 iou_threshold: float = 0.5, interpolation: str = "spline") -> tuple[int, int, int]:
    """(TP, FP, FN) of one frame."""
    ious = lane_ious(pred, gt, shape, width_px, interpolation)
    tp = sum(ious[i, j] > iou_threshold for i, j in max_assignment(ious))
    return int(tp), len(pred) - int(tp), len(gt) - int(tp)


def culane_scores(frames: Sequence[tuple[list[np.ndarray], list[np.ndarray], tuple[int, int]]], width_px: int = 30,
                  iou_threshold: float = 0.5, interpolation: str = "spline") -> dict:
    """CULane TP / FP / FN, precision, recall and F1 over frames of (pred lanes, GT lanes, (height, width))."""
    tp = fp = fn = 0
    for pred, gt, shape in frames:
        t, p, n = culane_frame(pred, gt, shape, width_px, iou_threshold, interpolation)
        tp, fp, fn = tp + t, fp + p, fn + n
    nan = float("nan")
    return {"tp": tp, "fp": fp, "fn": fn,
            "precision": tp / (tp + fp) if tp + fp else nan,
            "recall": tp / (tp + fn) if tp + fn else nan,
            "f1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else nan,
            "frames": len(frames)}
