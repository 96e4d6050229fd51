"""SGDepth on the synthetic test split: the paper's sidewalk IoU, road IoU, depth AbsRel / delta<1.25.

Scenes render_scene(seed + i), i < frames, at the 1280x720 camera. Per frame the network runs once;
both metric-scale methods are applied to the same relative depth so they are compared on equal terms.
Depth follows the KITTI protocol of the original (prediction upsampled bilinearly to the ground-truth
size, pixels with 1e-3 < depth < 80 m, per-frame means averaged over frames) but WITHOUT the median
rescaling: our depth is meant to be metric. Sidewalk IoU is averaged over the frames whose ground truth
has a sidewalk (the others are scored separately: share with no sidewalk predicted).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import cv2
import numpy as np

from perception_nodes.classes import ROAD, SIDEWALK, VEHICLE_TRAIN_IDS
from perception_nodes.metrics import depth_metrics, mask_iou, polygons_mask

if TYPE_CHECKING:
    from perception_nodes.depth.pipeline import PipelineConfig

MAX_EVAL_DEPTH = 80.0


def depth_errors(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float, int]:
    """(AbsRel, share delta < 1.25, pixels) over valid ground truth (and mask), by metrics.depth_metrics."""
    if mask is not None:
        gt = np.where(mask, gt, np.nan)
    figures = depth_metrics(pred, gt, max_depth=MAX_EVAL_DEPTH)
    return figures["abs_rel"], figures["delta1"], figures["n"]


def vehicle_median_errors(pred: np.ndarray, frame, min_pixels: int = 50) -> list[float]:
    """Per visible vehicle: |median pred - median gt| / median gt over its true pixels inside its box
    (what a distance estimate from the depth inside a box can at best get)."""
    errors = []
    for obj in frame.objects:
        if obj.label != "vehicle" or obj.occlusion > 0.5:
            continue
        x0, y0, x1, y1 = (int(round(v)) for v in obj.box)
        mask = np.isin(frame.class_ids[y0:y1, x0:x1], VEHICLE_TRAIN_IDS) & np.isfinite(frame.depth[y0:y1, x0:x1])
        if mask.sum() < min_pixels:
            continue
        gt = float(np.median(frame.depth[y0:y1, x0:x1][mask]))
        if gt < MAX_EVAL_DEPTH:
            errors.append(abs(float(np.median(pred[y0:y1, x0:x1][mask])) - gt) / gt)
    return errors


def upsample_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear in disparity (as the original's eval), back to depth at size (width, height)."""
    return 1.0 / cv2.resize(1.0 / depth, size, interpolation=cv2.INTER_LINEAR)


def _nanmean(values: list[float]) -> float:
    arr = np.asarray(values, np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if len(arr) else float("nan")


class _Accumulator:
    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {}

    def add(self, key: str, value: float) -> None:
        self.values.setdefault(key, []).append(value)

    def mean(self, key: str) -> float:
        return _nanmean(self.values.get(key, []))

    def share_above(self, key: str, threshold: float) -> float:
        arr = np.asarray(self.values.get(key, []))
        return float((arr > threshold).mean()) if len(arr) else float("nan")


def evaluate_depth_seg(seed: int, frames: int, weights: str | Path | None = None, threads: int = 1,
                       progress: bool = False, on_frame: Callable | None = None,
                       cfg: PipelineConfig | None = None) -> dict:
    """Figures over render_scene(seed .. seed+frames-1); see the module doc. cfg: a PipelineConfig
    (default: the dataclass defaults with the fixed factor)."""
    import torch

    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline, PipelineConfig
    from perception_nodes.depth.scale import GroundPlaneScaler
    from perception_nodes.synth import CameraModel, render_scene

    torch.set_num_threads(threads)
    pipeline = DepthSegPipeline.from_weights(weights or DEFAULT_WEIGHTS, cfg or PipelineConfig(scale_method="fixed"))
    camera = CameraModel()
    acc = _Accumulator()
    fitted = 0
    for i in range(frames):
        frame = render_scene(seed + i, camera=camera)
        result = pipeline(frame.image)
        size = (frame.image.shape[1], frame.image.shape[0])
        _score_masks(acc, result, frame.class_ids, size)
        k = pipeline.intrinsics(size).scaled(*result.rel_depth.shape[::-1])
        gp_factor, ok = GroundPlaneScaler(pipeline.cfg.camera_height_m, fallback=pipeline.fixed_factor).factor(
            result.rel_depth, result.fit_road, k)
        fitted += ok
        rel_full = upsample_depth(result.rel_depth, size)
        vehicles = np.isin(frame.class_ids, VEHICLE_TRAIN_IDS)
        for name, factor in (("fixed", pipeline.fixed_factor), ("ground_plane", gp_factor)):
            absrel, delta, _ = depth_errors(rel_full * factor, frame.depth)
            acc.add(f"{name}_absrel", absrel)
            acc.add(f"{name}_delta", delta)
            acc.add(f"{name}_vehicle_absrel", depth_errors(rel_full * factor, frame.depth, vehicles)[0])
            for err in vehicle_median_errors(rel_full * factor, frame):
                acc.add(f"{name}_vehicle_median_err", err)
        acc.add("ms", result.processing_ms)
        if on_frame is not None:
            on_frame(frame, result)
        if progress and (i + 1) % 10 == 0:
            print(f"  {i + 1}/{frames} frames: sidewalk IoU {acc.mean('sidewalk_iou'):.3f}, "
                  f"AbsRel fixed {acc.mean('fixed_absrel'):.3f} ground-plane {acc.mean('ground_plane_absrel'):.3f}",
                  flush=True)
    return _summary(acc, seed, frames, fitted, pipeline.fixed_factor)


def _score_masks(acc: _Accumulator, result, class_ids: np.ndarray, size: tuple[int, int],
                 valid: np.ndarray | None = None) -> None:
    """Sidewalk (paper: filled hulls, as the published polygons; also the raw mask) and road IoU at source
    resolution; `valid`: the labelled pixels, where a real dataset has void ones (both masks cut to it)."""
    def up(mask: np.ndarray) -> np.ndarray:
        mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        return mask if valid is None else mask & valid

    truth_sw, truth_road = class_ids == SIDEWALK, class_ids == ROAD
    hulls = polygons_mask(result.seg.sidewalk_polygons, (size[1], size[0]))  # as published, at source size
    if valid is not None:
        hulls &= valid
    if truth_sw.any():  # IoU over frames that have a sidewalk; the others score false alarms
        acc.add("sidewalk_iou", mask_iou(hulls, truth_sw))
        extent = "large" if truth_sw.mean() >= SMALL_SIDEWALK_SHARE else "small"
        acc.add(f"sidewalk_iou_{extent}", mask_iou(hulls, truth_sw))
        acc.add("sidewalk_mask_iou", mask_iou(up(result.class_ids == SIDEWALK), truth_sw))
    else:
        acc.add("no_sidewalk_correct", float(not hulls.any()))
    acc.add("road_iou", mask_iou(up(result.seg.road_mask), truth_road))


SMALL_SIDEWALK_SHARE = 0.005  # a true sidewalk under 0.5 % of the image (a far or partly hidden patch)


def _summary(acc: _Accumulator, seed: int, frames: int, fitted: int, fixed_factor: float) -> dict:
    out = {"seed": seed, "frames": frames, "fixed_factor": fixed_factor,
           "ground_plane_fitted_share": fitted / max(frames, 1), "sgdepth_ms_mean": acc.mean("ms"),
           "sidewalk_frames": len(acc.values.get("sidewalk_iou", [])),
           "no_sidewalk_frames": len(acc.values.get("no_sidewalk_correct", [])),
           "no_sidewalk_correct_share": acc.mean("no_sidewalk_correct")}
    for size in ("large", "small"):  # the breakdown by how much of the image the true sidewalk covers
        out[f"sidewalk_{size}_frames"] = len(acc.values.get(f"sidewalk_iou_{size}", []))
        out[f"sidewalk_iou_{size}"] = acc.mean(f"sidewalk_iou_{size}")
    for key in ("sidewalk_iou", "sidewalk_mask_iou", "road_iou"):
        out[key] = acc.mean(key)
        out[f"{key}_share_gt_0_5"] = acc.share_above(key, 0.5)
    for name in ("fixed", "ground_plane"):
        for metric in ("absrel", "delta", "vehicle_absrel", "vehicle_median_err"):
            out[f"depth_{name}_{metric}"] = acc.mean(f"{name}_{metric}")
        out[f"depth_{name}_vehicles_within_10pct"] = 1.0 - acc.share_above(f"{name}_vehicle_median_err", 0.10)
    out["vehicles_scored"] = len(acc.values.get("fixed_vehicle_median_err", []))
    return out


def _run_on_labels(pipeline, frames: list, what: str) -> Iterator[tuple]:
    """(frame, its label, (width, height), pipeline output) per frame: the label is the frame's class ids
    (what "label") or depth (what "depth"), which must be the image's size; the frame's own intrinsics,
    where it has them, go to the depth scale."""
    for frame in frames:
        image = frame.image()
        truth = frame.class_ids() if what == "label" else frame.depth()
        size = (image.shape[1], image.shape[0])
        if truth.shape != image.shape[:2]:
            raise ValueError(f"{frame.name}: {what} {truth.shape[1]}x{truth.shape[0]} is not the image's "
                             f"{size[0]}x{size[1]}")
        yield frame, truth, size, pipeline(image, intrinsics=frame.intrinsics.for_image(*size) if frame.intrinsics
                                           else None)


CITYSCAPES_CLASSES = 19  # train ids 0..18; the network's 20th channel is unused


def confusion_matrix(pred: np.ndarray, truth: np.ndarray, n: int = CITYSCAPES_CLASSES) -> np.ndarray:
    """(n + 1) x (n + 1) counts [true class, predicted class] over the labelled pixels; row n gathers the
    pixels labelled as none of our classes (datasets.OTHER_CLASS), column n those predicted as none (the
    network's unused channel); void (255) is left out."""
    truth = truth.astype(np.int64).ravel()
    pred = pred.astype(np.int64).ravel()
    labelled = truth != 255
    truth = np.where(truth[labelled] < n, truth[labelled], n)
    pred = np.where(pred[labelled] < n, pred[labelled], n)  # the unused 20th channel: "none of these"
    return np.bincount(truth * (n + 1) + pred, minlength=(n + 1) * (n + 1)).reshape(n + 1, n + 1)


def class_ious(confusion: np.ndarray) -> np.ndarray:
    """Cityscapes' per-class IoU = TP / (TP + FP + FN) over a dataset's confusion; NaN for a class that
    neither the truth nor the prediction has."""
    n = confusion.shape[0] - 1
    tp = np.diag(confusion)[:n].astype(np.float64)
    fp = confusion[:, :n].sum(0) - tp
    fn = confusion[:n].sum(1) - tp
    union = tp + fp + fn
    return np.where(union > 0, tp / np.maximum(union, 1), np.nan)


def evaluate_segmentation_dataset(pipeline, dataset, frames: int | None = None, progress: bool = False) -> dict:
    """The paper's road / sidewalk IoU and Cityscapes' per-class IoU on a real labelled dataset.

    Per frame, at the label's resolution and over its labelled pixels (void left out): sidewalk IoU of
    the published polygons (as the synthetic eval; frames without a true sidewalk score false alarms),
    road IoU of the clean road mask. Per class: the network's class ids upsampled (nearest) to the label,
    accumulated into one confusion matrix over the dataset. The frame's intrinsics, where the dataset
    has them, go to the depth scale.
    """
    from perception_nodes.classes import CITYSCAPES_TRAIN_IDS

    labelled = dataset.labelled("segmentation", frames)
    acc = _Accumulator()
    confusion = np.zeros((CITYSCAPES_CLASSES + 1, CITYSCAPES_CLASSES + 1), np.int64)
    for k, (frame, truth, size, result) in enumerate(_run_on_labels(pipeline, labelled, "label")):
        _score_masks(acc, result, truth, size, valid=truth != 255)
        confusion += confusion_matrix(cv2.resize(result.class_ids, size, interpolation=cv2.INTER_NEAREST), truth)
        acc.add("ms", result.processing_ms)
        if progress and (k + 1) % 5 == 0:
            print(f"  {k + 1}/{len(labelled)} frames: road IoU {acc.mean('road_iou'):.3f}", flush=True)
    ious = class_ious(confusion)
    names = sorted(CITYSCAPES_TRAIN_IDS, key=CITYSCAPES_TRAIN_IDS.get)
    present = confusion[:CITYSCAPES_CLASSES].sum(1) > 0
    out = {"dataset": dataset.format, "root": str(dataset.root), "frames": len(labelled),
           "sgdepth_ms_mean": acc.mean("ms"), "sidewalk_frames": len(acc.values.get("sidewalk_iou", [])),
           "no_sidewalk_frames": len(acc.values.get("no_sidewalk_correct", [])),
           "no_sidewalk_correct_share": acc.mean("no_sidewalk_correct"),
           "class_iou": {name: float(ious[i]) for i, name in enumerate(names)},
           "mean_iou_present_classes": float(np.nanmean(ious[present])) if present.any() else float("nan"),
           "classes_present": [names[i] for i in np.flatnonzero(present)]}
    for key in ("sidewalk_iou", "sidewalk_mask_iou", "road_iou"):
        out[key] = acc.mean(key)
        out[f"{key}_share_gt_0_5"] = acc.share_above(key, 0.5)
    return out


GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)  # rows, cols kept (KITTI Eigen-split convention)


def evaluate_depth_dataset(pipeline, dataset, frames: int | None = None, progress: bool = False) -> dict:
    """Metric depth against a real dataset's sparse depth (KITTI raw's projected LiDAR).

    Per frame, as the synthetic eval: prediction upsampled in disparity to the label's size, pixels with a
    measurement (0 < depth <= 80 m) inside the Garg crop (KITTI's customary crop, which drops the sky
    and the car's hood), AbsRel and delta < 1.25 of the metric prediction (no median scaling: our depth is
    meant to be metric), then the same after a per-frame median scaling (the monocular protocol), which
    tells the scale error from the shape error. The frame's intrinsics go to the ground-plane scale.
    """
    labelled = dataset.labelled("depth", frames)
    acc = _Accumulator()
    for k, (frame, truth, size, result) in enumerate(_run_on_labels(pipeline, labelled, "depth")):
        pred = upsample_depth(result.depth, size)
        h, w = truth.shape
        crop = np.zeros_like(truth, bool)
        crop[int(GARG_CROP[0] * h):int(GARG_CROP[1] * h), int(GARG_CROP[2] * w):int(GARG_CROP[3] * w)] = True
        gt = np.where(crop & (truth > 0), truth, np.nan)
        absrel, delta, n = depth_errors(pred, gt)
        valid = np.isfinite(gt) & (gt <= MAX_EVAL_DEPTH)
        ratio = float(np.median(gt[valid] / pred[valid])) if valid.any() else float("nan")
        acc.add("absrel", absrel)
        acc.add("delta", delta)
        acc.add("median_ratio", ratio)
        acc.add("pixels", n)
        scaled_absrel, scaled_delta, _ = depth_errors(pred * ratio, gt)
        acc.add("scaled_absrel", scaled_absrel)
        acc.add("scaled_delta", scaled_delta)
        if progress:
            print(f"  {k + 1}/{len(labelled)} frames: AbsRel {acc.mean('absrel'):.3f}", flush=True)
    return {"dataset": dataset.format, "root": str(dataset.root), "frames": len(labelled),
            "scale_method": pipeline.cfg.scale_method, "camera_height_m": pipeline.cfg.camera_height_m,
            "depth_absrel": acc.mean("absrel"), "depth_delta": acc.mean("delta"),
            "median_scaled_absrel": acc.mean("scaled_absrel"), "median_scaled_delta": acc.mean("scaled_delta"),
            "median_gt_over_pred": acc.mean("median_ratio"), "pixels_per_frame": acc.mean("pixels")}


def calibrate_fixed_factor(pipeline, seed: int, frames: int) -> float:
    """Median over frames of median(gt / relative prediction): the one constant for 'fixed' scaling."""
    from perception_nodes.synth import CameraModel, render_scene

    ratios = []
    for i in range(frames):
        frame = render_scene(seed + i, camera=CameraModel())
        result = pipeline(frame.image)
        rel = upsample_depth(result.rel_depth, frame.image.shape[1::-1])
        valid = np.isfinite(frame.depth) & (frame.depth > 1e-3) & (frame.depth < MAX_EVAL_DEPTH)
        ratios.append(float(np.median(frame.depth[valid] / rel[valid])))
    return float(np.median(ratios))
