"""Lane detection of one frame: pre-processing, PINet, post-processing, ROI, ego lane (no rclpy).

    detector = LaneDetector.from_weights(path)        # eval mode, strict load
    detector = lane_detector(p)                        # as lane_node's parameters p describe it
    result = detector.detect(bgr, class_ids=None)      # class_ids: road mask source, None -> static ROI
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import torch

from perception_nodes.core.ego_mask import EgoMask, is_auto, parse_ego_mask
from perception_nodes.inference.backends import Backend, network_runner
from perception_nodes.lanes.ego import EgoLane, ego_lane
from perception_nodes.lanes.postprocess import (MIN_POINTS, THRESHOLD_INSTANCE, THRESHOLD_POINT, RawLane,
                                                fit_polyline, postprocess)
from perception_nodes.lanes.roi import Roi, road_roi, static_trapezoid
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.pinet import INPUT_HW, PINET_EXPECTED, PINet, build_from_checkpoint
from perception_nodes.models.weights_file import for_parameter
from perception_nodes.paths import bundled_weights

DEFAULT_WEIGHTS = bundled_weights("pinet")


@dataclass
class LaneConfig:
    threshold_point: float = THRESHOLD_POINT
    threshold_instance: float = THRESHOLD_INSTANCE
    min_points: int = MIN_POINTS
    # a line found alone (the ego lane then rests on it and a width prior) needs this mean key-point
    # confidence; at or below threshold_point it is off (the published checkpoints: off)
    lone_line_min_confidence: float = 0.0
    polyline_step_px: float = 10.0
    polyline_degree: int = 2
    roi_dilate_px: int = 15
    roi_erode_px: int = 5
    static_roi: tuple[float, float, float, float, float] = (0.55, 0.40, 0.60, 0.0, 1.0)  # top_y, tl, tr, bl, br
    lane_width_m: float = 3.3      # width prior for an ego lane with one unmarked edge
    camera_height_m: float = 1.5
    # the car's own hood / dashboard: cut out of the ROI, so no lane point, polyline or ego-lane area lies on it
    ego_mask: EgoMask | None = None


@dataclass
class Line:
    points: np.ndarray      # smooth polyline (M,2) px, bottom-up, clipped to the ROI
    confidence: float       # mean raw key-point confidence
    position: int = 0


@dataclass
class LaneResult:
    lines: list[Line]
    roi: Roi
    ego: EgoLane
    timings_ms: dict[str, float] = field(default_factory=dict)


RESIZE = {"linear": cv2.INTER_LINEAR, "area": cv2.INTER_AREA}


def preprocess(bgr: np.ndarray, input_hw: tuple[int, int], resize: str = "linear") -> torch.Tensor:
    """HxWx3 uint8 BGR -> 1x3xhxw float BGR / 255, no normalisation (as the original).

    resize "linear" is the original's cv2 default (published checkpoints); our weights are
    trained with "area" (anti-aliased, so the input does not depend on the source resolution).
    """
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise ValueError(f"expected an HxWx3 uint8 BGR image, got shape {bgr.shape} dtype {bgr.dtype}")
    if min(bgr.shape[:2]) < 8:
        raise ValueError(f"image of {bgr.shape[1]}x{bgr.shape[0]} is too small for lane detection")
    resized = cv2.resize(bgr, (input_hw[1], input_hw[0]), interpolation=RESIZE[resize])
    return torch.from_numpy(np.ascontiguousarray(resized.transpose(2, 0, 1))).float().div_(255.0)[None]


def make_roi(class_ids: np.ndarray | None, image_size: tuple[int, int], cfg: LaneConfig) -> Roi:
    """Dynamic ROI from the class-id map when there is one with road in it, else the static trapezoid; less
    cfg.ego_mask (the polygon stays the ROI's outline)."""
    roi = None
    if class_ids is not None:
        roi = road_roi(class_ids, image_size, cfg.roi_dilate_px, cfg.roi_erode_px)
    roi = roi if roi is not None else static_trapezoid(*image_size, *cfg.static_roi)
    if cfg.ego_mask is not None:
        roi.mask[cfg.ego_mask.mask(*image_size)] = 0
    return roi


def lanes_from_outputs(confidence: np.ndarray, offset: np.ndarray, instance: np.ndarray,
                       roi: Roi, cfg: LaneConfig) -> tuple[list[Line], EgoLane]:
    """Raw last-block outputs of one image -> ROI-clipped smooth lines with positions, and the ego lane."""
    height, width = roi.mask.shape
    raw: list[RawLane] = postprocess(confidence, offset, instance, (width, height), cfg.threshold_point,
                                     cfg.threshold_instance, cfg.min_points)
    lines: list[Line] = []
    for lane in raw:
        inside = roi.contains(lane.points)
        if inside.sum() < 2:
            continue
        smooth = fit_polyline(lane.points[inside], height, cfg.polyline_step_px, cfg.polyline_degree)
        lines.append(Line(smooth, float(lane.confidence[inside].mean())))
    if len(lines) == 1 and lines[0].confidence < cfg.lone_line_min_confidence:
        lines = []  # a weak lone line is mostly a kerb or crosswalk edge on an unmarked road
    ego = ego_lane([line.points for line in lines], roi, width_ratio=cfg.lane_width_m / cfg.camera_height_m)
    for line, position in zip(lines, ego.positions):
        line.position = position
        line.points = line.points[roi.contains(line.points)]
    return [line for line in lines if len(line.points) >= 2], ego


class LaneDetector:
    """PINet + post-processing for full frames; one instance per node / eval."""

    def __init__(self, model: PINet, input_hw: tuple[int, int], cfg: LaneConfig | None = None,
                 resize: str = "linear", backend: Backend = Backend()) -> None:
        if resize not in RESIZE:
            raise ValueError(f"resize must be one of {sorted(RESIZE)}, got '{resize}'")
        self.model = model.eval()
        self.input_hw = input_hw
        self.cfg = cfg or LaneConfig()
        self.resize = resize
        # the last block's three maps: the export leaves out the earlier blocks' heads
        self.runner = network_runner(self.model, "pinet", lambda out: out[0][-1], torch.zeros(1, 3, *input_hw),
                                     backend)
        self.weights_defaults = {"threshold_point": self.cfg.threshold_point, "min_points": self.cfg.min_points,
                                 "lone_line_min_confidence": self.cfg.lone_line_min_confidence}

    @classmethod
    def from_weights(cls, path: str, n_blocks: int | None = None, cfg: LaneConfig | None = None,
                     backend: Backend = Backend()) -> "LaneDetector":
        model, config = build_from_checkpoint(path, n_blocks)
        prepare_for_inference(model)
        cfg = cfg or LaneConfig()
        # our weights may carry a calibrated key-point threshold (published ones: the original 0.96)
        cfg.threshold_point = float(config.get("threshold_point", cfg.threshold_point))
        # and a minimum lane length for their grid (the original's 6 points are for 32 grid rows)
        cfg.min_points = int(config.get("min_points", cfg.min_points))
        cfg.lone_line_min_confidence = float(config.get("lone_line_min_confidence", cfg.lone_line_min_confidence))
        return cls(model, tuple(config.get("input_hw", INPUT_HW)), cfg, config.get("resize", "linear"), backend)

    def infer(self, tensor: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The last block's (confidence, offset, instance) maps."""
        return self.runner(tensor)

    def detect(self, bgr: np.ndarray, class_ids: np.ndarray | None = None) -> LaneResult:
        t0 = time.perf_counter()
        tensor = preprocess(bgr, self.input_hw, self.resize)
        t1 = time.perf_counter()
        confidence, offset, instance = (t[0].float().numpy() for t in self.infer(tensor))
        t2 = time.perf_counter()
        roi = make_roi(class_ids, (bgr.shape[1], bgr.shape[0]), self.cfg)
        lines, ego = lanes_from_outputs(confidence, offset, instance, roi, self.cfg)
        t3 = time.perf_counter()
        timings = {"pre_ms": (t1 - t0) * 1e3, "model_ms": (t2 - t1) * 1e3, "post_ms": (t3 - t2) * 1e3}
        timings["total_ms"] = sum(timings.values())
        return LaneResult(lines, roi, ego, timings)


def lane_config(p: Mapping[str, Any], own: Mapping[str, float], ego_mask: EgoMask | None = None) -> LaneConfig:
    """LaneConfig from lane_node's parameters p (config/lane_node.yaml keys); where threshold_point, min_points
    or lone_line_min_confidence is 0, `own`'s value: the weights' (LaneDetector.weights_defaults)."""
    return LaneConfig(
        threshold_point=float(p["threshold_point"]) or own["threshold_point"],
        threshold_instance=float(p["threshold_instance"]), min_points=int(p["min_points"]) or own["min_points"],
        lone_line_min_confidence=float(p["lone_line_min_confidence"]) or own["lone_line_min_confidence"],
        polyline_step_px=float(p["polyline_step_px"]), polyline_degree=int(p["polyline_degree"]),
        roi_dilate_px=int(p["roi_dilate_px"]), roi_erode_px=int(p["roi_erode_px"]),
        static_roi=tuple(float(p[f"static_roi_{k}"]) for k in
                         ("top_y", "top_left", "top_right", "bottom_left", "bottom_right")),
        lane_width_m=float(p["lane_width_m"]), camera_height_m=float(p["camera_height_m"]), ego_mask=ego_mask)


def lane_detector(p: Mapping[str, Any]) -> LaneDetector:
    """The LaneDetector lane_node's parameters p describe (the node, eval / bench lane and the graph baseline
    share it). ego_mask 'auto' leaves cfg.ego_mask None: the node sets it once it is estimated."""
    weights = Path(p["weights"]) if p["weights"] else DEFAULT_WEIGHTS
    with for_parameter("weights", weights, PINET_EXPECTED):
        detector = LaneDetector.from_weights(str(weights), int(p["n_blocks"]) or None, backend=Backend.from_params(p))
    ego_mask = None if is_auto(p["ego_mask"]) else parse_ego_mask(p["ego_mask"])
    detector.cfg = lane_config(p, detector.weights_defaults, ego_mask)
    return detector
