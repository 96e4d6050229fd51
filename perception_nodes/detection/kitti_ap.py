"""KITTI's official 2D detection AP (devkit_object eval.cpp; same logic as the kitti-object-eval-python port).

Per class and difficulty (easy / moderate / hard = min box height 40 / 25 / 25 px, max occlusion level
0 / 1 / 2, max truncation 0.15 / 0.30 / 0.50); a detection matches a ground-truth box when IoU > 0.7 (Car,
our vehicles) or > 0.5 (Pedestrian). Rules, per frame:
  ground truth: the class with height > min and within the occlusion / truncation limits is evaluable (an
      FN when missed); the class outside them, and the "neighbouring" class (Van for Car, Person_sitting for
      Pedestrian), is ignored: no FN, and the detection matched to it is no FP. Every other class (Truck,
      Cyclist, ...) is not there for this evaluation: a detection on it is an FP.
  detections: those of another category are not looked at; those lower than the minimum height are
      ignored (no FP), though they may still take an ignored ground-truth box.
  DontCare: an unmatched detection whose intersection with a DontCare box exceeds the class's overlap
      threshold (0.7 / 0.5) of the detection's own area is no FP (devkit boxoverlap criterion 0).
Matching at each score threshold: each ground-truth box, in order, takes the unassigned evaluable
detection of highest IoU above the threshold (else the first ignored one that overlaps).

AP: the TP scores at threshold 0 are sampled into at most 41 score thresholds (getThresholds: one per
1/40 of recall); precision at each, made monotone from the right; R40 = mean of the 40 values after the
first (the official metric since 2019), R11 = mean of every 4th of the 41 (0, 4, ..., 40; the old one).
Caveat, as the devkit: the samples are indexed by TP count, not by recall, so with fewer than ~40 evaluable
ground-truth boxes AP is capped near n_gt / 40 even for a perfect detector. Score only sets of many frames.

Input per frame: (objects, boxes Nx4 x_min y_min x_max y_max px, scores N, categories N classes.CATEGORY_*),
objects being the frame's BoxLabels from datasets/kitti.py (source_class, occlusion_level, truncation).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception_nodes import classes
from perception_nodes.datasets.types import BoxLabel

# difficulty -> (min height px, max occlusion level, max truncation)
DIFFICULTIES: dict[str, tuple[float, int, float]] = {
    "easy": (40.0, 0, 0.15), "moderate": (25.0, 1, 0.30), "hard": (25.0, 2, 0.50)}
# our category -> (KITTI class, neighbouring class ignored, min overlap)
KITTI_CLASSES: dict[int, tuple[str, str, float]] = {
    classes.CATEGORY_VEHICLE: ("Car", "Van", 0.7),
    classes.CATEGORY_PEDESTRIAN: ("Pedestrian", "Person_sitting", 0.5),
}
N_SAMPLE_PTS = 41

Frame = tuple[Sequence[BoxLabel], np.ndarray, np.ndarray, np.ndarray]


@dataclass
class _Cleaned:
    """One frame for one class and difficulty: overlaps (N det, G gt) and the devkit's ignore flags."""
    overlaps: np.ndarray     # IoU, detections x ground truth
    dc_overlap: np.ndarray   # intersection / detection area, detections x DontCare boxes
    ignored_gt: np.ndarray   # 0 evaluable, 1 ignored, -1 not this class
    ignored_det: np.ndarray  # 0 evaluable, 1 ignored (too small), -1 another category
    scores: np.ndarray


def _overlaps(det: np.ndarray, other: np.ndarray, over_det_area: bool) -> np.ndarray:
    if not len(det) or not len(other):
        return np.zeros((len(det), len(other)))
    lt = np.maximum(det[:, None, :2], other[None, :, :2])
    rb = np.minimum(det[:, None, 2:], other[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_det = (det[:, 2] - det[:, 0]) * (det[:, 3] - det[:, 1])
    if over_det_area:
        return inter / np.maximum(area_det, 1e-12)[:, None]
    area_other = (other[:, 2] - other[:, 0]) * (other[:, 3] - other[:, 1])
    return inter / np.maximum(area_det[:, None] + area_other[None, :] - inter, 1e-12)


def _clean(frame: Frame, category: int, difficulty: str) -> tuple[_Cleaned, int]:
    """The devkit's cleanData for one frame; also the number of evaluable ground-truth boxes."""
    objects, boxes, scores, cats = frame
    name, neighbour, _ = KITTI_CLASSES[category]
    min_height, max_occlusion, max_truncation = DIFFICULTIES[difficulty]
    ignored_gt = []
    for obj in objects:
        source = obj.source_class.lower()
        valid = 1 if source == name.lower() else 0 if source == neighbour.lower() else -1
        hard = (obj.occlusion_level > max_occlusion or obj.truncation > max_truncation
                or obj.height <= min_height)
        ignored_gt.append(0 if valid == 1 and not hard else 1 if valid >= 0 else -1)
    gt = np.array([o.box for o in objects], np.float64).reshape(-1, 4)
    dc = np.array([o.box for o in objects if o.source_class.lower() == "dontcare"], np.float64).reshape(-1, 4)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    heights = np.abs(boxes[:, 3] - boxes[:, 1])
    ignored_det = np.where(heights < min_height, 1, np.where(np.asarray(cats).reshape(-1) == category, 0, -1))
    ignored = np.array(ignored_gt, np.int64)
    cleaned = _Cleaned(_overlaps(boxes, gt, False), _overlaps(boxes, dc, True), ignored, ignored_det,
                       np.asarray(scores, np.float64).reshape(-1))
    return cleaned, int((ignored == 0).sum())


def _statistics(f: _Cleaned, min_overlap: float, threshold: float, compute_fp: bool
                ) -> tuple[int, int, int, list[float]]:
    """The devkit's computeStatistics for one frame: (tp, fp, fn, scores of the TPs)."""
    n_det = len(f.scores)
    assigned = np.zeros(n_det, bool)
    below = f.scores < threshold if compute_fp else np.zeros(n_det, bool)
    tp = fn = 0
    tp_scores: list[float] = []
    for i in np.flatnonzero(f.ignored_gt != -1):
        candidates = (f.ignored_det != -1) & ~assigned & ~below & (f.overlaps[:, i] > min_overlap)
        det = -1
        if not compute_fp:
            if candidates.any():   # the highest-scoring overlapping detection
                det = int(np.argmax(np.where(candidates, f.scores, -np.inf)))
        else:
            evaluable = candidates & (f.ignored_det == 0)
            if evaluable.any():    # the evaluable detection of highest overlap, else the first ignored one
                det = int(np.argmax(np.where(evaluable, f.overlaps[:, i], -np.inf)))
            elif candidates.any():
                det = int(np.flatnonzero(candidates)[0])
        if det < 0:
            fn += int(f.ignored_gt[i] == 0)
        elif f.ignored_gt[i] == 1 or f.ignored_det[det] == 1:
            assigned[det] = True
        else:
            tp += 1
            tp_scores.append(float(f.scores[det]))
            assigned[det] = True
    fp = 0
    if compute_fp:
        unmatched = ~assigned & (f.ignored_det == 0) & ~below
        on_dont_care = f.dc_overlap.max(axis=1, initial=0.0) > min_overlap
        fp = int((unmatched & ~on_dont_care).sum())
    return tp, fp, fn, tp_scores


def score_thresholds(scores: Sequence[float], n_gt: int, n_sample_pts: int = N_SAMPLE_PTS) -> list[float]:
    """The devkit's getThresholds: TP scores sampled at (about) every 1/(n_sample_pts-1) of recall."""
    ordered = sorted(scores, reverse=True)
    current, out = 0.0, []
    for i, score in enumerate(ordered):
        left = (i + 1) / n_gt
        right = (i + 2) / n_gt if i < len(ordered) - 1 else left
        if right - current < current - left and i < len(ordered) - 1:
            continue
        out.append(score)
        current += 1.0 / (n_sample_pts - 1.0)
    return out


def _difficulty_ap(frames: Sequence[Frame], category: int, difficulty: str, recall_points: int,
                   min_overlap: float) -> float:
    cleaned = [_clean(frame, category, difficulty) for frame in frames]
    n_gt = sum(n for _, n in cleaned)
    if n_gt == 0:
        return float("nan")
    tp_scores = [s for f, _ in cleaned for s in _statistics(f, min_overlap, 0.0, False)[3]]
    thresholds = score_thresholds(tp_scores, n_gt)[:N_SAMPLE_PTS]
    precision = np.zeros(N_SAMPLE_PTS)
    for k, threshold in enumerate(thresholds):
        counts = np.sum([_statistics(f, min_overlap, threshold, True)[:3] for f, _ in cleaned], axis=0)
        tp, fp = counts[0], counts[1]
        precision[k] = tp / (tp + fp) if tp + fp else 0.0
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    if recall_points == 40:
        return float(precision[1:].sum() / 40.0)
    return float(precision[::4].sum() / 11.0)


def kitti_ap(frames: Sequence[Frame], category: int, recall_points: int = 40, min_overlap: float | None = None
             ) -> dict[str, float]:
    """KITTI 2D AP (0..1) per difficulty {"easy", "moderate", "hard"} for our CATEGORY_VEHICLE (KITTI Car) or
    CATEGORY_PEDESTRIAN; recall_points 40 (R40, official) or 11 (R11). min_overlap overrides the class's IoU
    threshold (0.7 / 0.5). NaN for a difficulty without evaluable ground truth."""
    if category not in KITTI_CLASSES:
        raise ValueError(f"KITTI AP is defined for CATEGORY_VEHICLE (Car) and CATEGORY_PEDESTRIAN, not {category}")
    if recall_points not in (40, 11):
        raise ValueError(f"recall_points must be 40 or 11, not {recall_points}")
    overlap = KITTI_CLASSES[category][2] if min_overlap is None else float(min_overlap)
    return {d: _difficulty_ap(frames, category, d, recall_points, overlap) for d in DIFFICULTIES}
