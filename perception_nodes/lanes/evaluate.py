"""Lane IoU on the synthetic world (the paper's lane metric).

    evaluate_lanes(seed: int, frames: int, p: dict | None = None, *, segmenter=None, roi: str = "gt",
                   width: int = 1280, height: int = 720, progress: bool = False) -> dict
    -> {"lane_iou": mean IoU, "lane_share_iou_gt_0_5": share of frames with IoU > 0.5,
        "lane_frames": n, "lane_unmarked_frames": n unmarked, "lane_seed": seed, "lane_ms_mean": ...}

Scenes are render_scene(seed + i) for i < frames, at width x height (default the 1280x720 camera).
Per frame: predicted lane area = region between the detected ego-lane lines inside the ROI
(ego.EgoLane.mask); ground truth = the filled SynthFrame.ego_lane_polygon. IoU of the two masks.
Convention (documented, paper-compatible): a frame where BOTH the prediction and the ground
truth have no lane area (unmarked road, or no ego lane) has IoU 1 (correct); exactly one empty
gives IoU 0.

ROI source: `segmenter(bgr) -> class-id map` when given (e.g. SGDepth's segmentation); else
roi="gt" uses the frame's true class ids (road id 0), roi="static" the fallback trapezoid.
The detector is the one lane_node's parameters p describe (pipeline.lane_detector; None: those of
config/lane_node.yaml): weights '' = the bundled pinet_synth.pt, a key-point threshold and minimum
points per lane of 0 = the weights' own (published checkpoints: the original 0.96 and 6); ego_mask
'auto', which needs a drive, is none on these independent scenes.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

import cv2
import numpy as np
import torch

from perception_nodes import metrics


def mask_iou(pred: np.ndarray | None, truth: np.ndarray | None) -> float:
    """metrics.mask_iou, with None for "no lane area": both empty -> 1.0, exactly one empty -> 0.0."""
    if pred is None and truth is None:
        return 1.0
    empty = np.zeros((pred if pred is not None else truth).shape, bool)
    return metrics.mask_iou(empty if pred is None else pred, empty if truth is None else truth)


def polygon_mask(polygon: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """Filled polygon (M,2) px -> HxW uint8 mask; None for an empty / degenerate polygon."""
    poly = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 3:
        return None
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    return mask if mask.any() else None


def evaluate_lanes(seed: int, frames: int, p: Mapping[str, Any] | None = None, *,
                   segmenter: Callable[[np.ndarray], np.ndarray] | None = None, roi: str = "gt",
                   width: int = 1280, height: int = 720, progress: bool = False) -> dict:
    """Mean lane IoU, share of frames with IoU > 0.5 and the frame count over render_scene(seed .. seed+frames-1)
    with lane_node's parameters p (None: config/lane_node.yaml's)."""
    from perception_nodes.lanes.pipeline import lane_detector
    from perception_nodes.params import load_defaults
    from perception_nodes.synth import CameraModel, render_scene

    if roi not in ("gt", "static"):
        raise ValueError(f"roi must be 'gt' or 'static', got '{roi}'")
    p = load_defaults("lane_node") if p is None else p
    torch.set_num_threads(int(p["threads"]))
    detector = lane_detector(p)
    camera = CameraModel().scaled(width, height)
    ious, ms, unmarked = [], [], 0
    for i in range(frames):
        frame = render_scene(seed + i, camera=camera)
        if segmenter is not None:
            class_ids = segmenter(frame.image)
        else:
            class_ids = frame.class_ids if roi == "gt" else None
        result = detector.detect(frame.image, class_ids)
        truth = polygon_mask(frame.ego_lane_polygon, width, height)
        ious.append(mask_iou(result.ego.mask, truth))
        ms.append(result.timings_ms["total_ms"])
        unmarked += bool(frame.meta.get("unmarked", False))
        if progress and (i + 1) % 20 == 0:
            print(f"  {i + 1}/{frames} frames, mean IoU so far {np.mean(ious):.3f}", flush=True)
    arr = np.asarray(ious) if ious else np.zeros(0)
    return {
        "lane_iou": float(arr.mean()) if len(arr) else float("nan"),
        "lane_share_iou_gt_0_5": float((arr > 0.5).mean()) if len(arr) else float("nan"),
        "lane_frames": int(len(arr)),
        "lane_unmarked_frames": int(unmarked),
        "lane_seed": int(seed),
        "lane_roi": "segmenter" if segmenter is not None else roi,
        "lane_ms_mean": float(np.mean(ms)) if ms else float("nan"),
        "lane_threshold_point": detector.cfg.threshold_point,
        "lane_min_points": detector.cfg.min_points,
        "lane_lone_line_min_confidence": detector.cfg.lone_line_min_confidence,
        "lane_ious": [float(v) for v in arr],
    }


def evaluate_lanes_dataset(detector, dataset, frames: int | None = None,
                           segmenter: Callable[[np.ndarray], np.ndarray] | None = None,
                           progress: bool = False) -> dict:
    """The paper's lane IoU and the benchmarks' own metrics on a real lane dataset.

    Lane IoU: the ego lane between the detected lines inside the ROI against the ego lane between the
    labelled lines inside the same ROI (both lines labelled; a frame where neither side has an ego lane
    counts 1, as the synthetic eval). TuSimple accuracy / FP / FN where the frames carry TuSimple's
    h_samples; CULane F1 (30 px wide lanes, IoU 0.5) on every dataset. The predicted lanes are what
    lane_node publishes: clipped to the ROI (SGDepth's road mask via `segmenter`, else the static trapezoid).
    """
    from perception_nodes.lanes.benchmarks import culane_scores, tusimple_scores
    from perception_nodes.lanes.ego import ego_lane

    labelled = dataset.labelled("lanes", frames)
    ious, culane, tusimple, ms = [], [], [], []
    for k, frame in enumerate(labelled):
        image = frame.image()
        result = detector.detect(image, segmenter(image) if segmenter is not None else None)
        predicted = [line.points for line in result.lines]
        truth = ego_lane(list(frame.lanes), result.roi, road_edge=False)
        ious.append(mask_iou(result.ego.mask, truth.mask))
        culane.append((predicted, list(frame.lanes), image.shape[:2]))
        if "tusimple" in frame.meta:
            tusimple.append((predicted, frame.meta["tusimple"]))
        ms.append(result.timings_ms["total_ms"])
        if progress and (k + 1) % 20 == 0:
            print(f"  {k + 1}/{len(labelled)} frames, mean IoU so far {np.mean(ious):.3f}", flush=True)
    arr = np.asarray(ious, np.float64)
    out = {"dataset": dataset.format, "root": str(dataset.root), "frames": len(labelled),
           "roi": "segmenter" if segmenter is not None else "static",
           "lane_iou": float(arr.mean()) if len(arr) else float("nan"),
           "lane_share_iou_gt_0_5": float((arr > 0.5).mean()) if len(arr) else float("nan"),
           "culane": culane_scores(culane) if culane else {},
           "tusimple": tusimple_scores(tusimple) if tusimple else {},
           "lane_ms_mean": float(np.mean(ms)) if ms else float("nan"),
           "lane_threshold_point": detector.cfg.threshold_point, "lane_min_points": detector.cfg.min_points}
    return out


def sweep_postprocess(seed: int, frames: int, weights: str, variants: dict[str, dict], *, threads: int = 1,
                      width: int = 1280, height: int = 720) -> dict[str, float]:
    """Mean lane IoU per post-processing variant (LaneConfig field overrides), each scene rendered and
    run through the network once. For calibrating our weights on the VAL split, never on the test split.
    """
    import copy

    from perception_nodes.lanes.pipeline import LaneDetector, lanes_from_outputs, make_roi, preprocess
    from perception_nodes.synth import CameraModel, render_scene

    torch.set_num_threads(threads)
    detector = LaneDetector.from_weights(weights)
    camera = CameraModel().scaled(width, height)
    ious: dict[str, list[float]] = {name: [] for name in variants}
    for i in range(frames):
        frame = render_scene(seed + i, camera=camera)
        outputs = [t[0].float().numpy() for t in detector.infer(preprocess(frame.image, detector.input_hw,
                                                                             detector.resize))]
        roi = make_roi(frame.class_ids, (width, height), detector.cfg)
        truth = polygon_mask(frame.ego_lane_polygon, width, height)
        for name, overrides in variants.items():
            cfg = copy.copy(detector.cfg)
            for key, value in overrides.items():
                setattr(cfg, key, value)
            _, ego = lanes_from_outputs(*outputs, roi, cfg)
            ious[name].append(mask_iou(ego.mask, truth))
    return {name: float(np.mean(v)) for name, v in ious.items()}
