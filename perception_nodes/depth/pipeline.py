"""One camera frame -> metric depth, class ids, road / sidewalk polygons (the sgdepth_node's core).

Outputs are at the network's width and the source's aspect ratio (e.g. 320x180 for a 1280x720
camera with a 320x192 network), so a consumer maps them to source pixels with one uniform factor.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from perception_nodes.depth.preprocess import (DEFAULT_INPUT_SIZE, PUBLISHED_INPUT_SIZE, check_input_size,
                                               resize_bgr, to_tensor)
from perception_nodes.depth.scale import GroundPlaneScaler, Intrinsics, disp_to_depth
from perception_nodes.classes import ROAD, SIDEWALK
from perception_nodes.depth.segpost import SegPostConfig, SegPostResult, clean_road_mask, postprocess_segmentation
from perception_nodes.inference.backends import Backend, network_runner
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig, load_sgdepth
from perception_nodes.paths import bundled_weights

DEFAULT_WEIGHTS = bundled_weights("sgdepth")
# DepthSegmentation.SCALE_* values
SCALE_RELATIVE, SCALE_FIXED_FACTOR, SCALE_GROUND_PLANE = 0, 1, 2
SCALE_METHODS = {"relative": SCALE_RELATIVE, "fixed": SCALE_FIXED_FACTOR, "ground_plane": SCALE_GROUND_PLANE}


@dataclass(frozen=True)
class PipelineConfig:
    input_size: tuple[int, int] = (0, 0)  # (0, 0): the size stored with the weights (else DEFAULT_INPUT_SIZE)
    scale_method: str = "fixed"
    fixed_factor: float = 0.0          # 0: the factor calibrated with the weights (1 if none)
    camera_height_m: float = 1.5
    fx: float = 0.0                    # source pixels; 0 = derive from hfov_deg
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    hfov_deg: float = 65.0
    mask_width: int = 0                # road / sidewalk masks (and polygons) at this width (source aspect); 0 = output width
    sidewalk_bias: float = 0.0         # subtracted from the sidewalk logit before argmax / masks
    sidewalk_min_area: float = SegPostConfig.min_area_frac  # sidewalk regions under this share of the image are dropped
    sidewalk_min_solidity: float = SegPostConfig.min_solidity  # below it a region keeps its contour, not its hull
    flip_average: bool = False         # average the outputs of the frame and its mirror image (2x compute)
    backend: Backend = Backend()       # how the network runs (inference.Backend)


def pipeline_config(p: dict[str, Any], **overrides: Any) -> PipelineConfig:
    """PipelineConfig from sgdepth_node's parameters (config/sgdepth_node.yaml keys), then overrides."""
    cfg = PipelineConfig(input_size=(int(p["input_width"]), int(p["input_height"])),
                         scale_method=str(p["scale_method"]), fixed_factor=float(p["fixed_factor"]),
                         camera_height_m=float(p["camera_height_m"]), fx=float(p["fx"]), fy=float(p["fy"]),
                         cx=float(p["cx"]), cy=float(p["cy"]), hfov_deg=float(p["hfov_deg"]),
                         mask_width=int(p["mask_width"]), sidewalk_bias=float(p["sidewalk_bias"]),
                         sidewalk_min_area=float(p["sidewalk_min_area"]),
                         sidewalk_min_solidity=float(p["sidewalk_min_solidity"]), flip_average=bool(p["flip_average"]),
                         backend=Backend.from_params(p))
    return dataclasses.replace(cfg, **overrides)


@dataclass
class DepthSegOutput:
    depth: np.ndarray                  # HxW float32 metres
    class_ids: np.ndarray              # HxW uint8 train ids (network argmax)
    rel_depth: np.ndarray              # HxW float32 before the metric factor
    scale_method: int
    scale_factor: float
    seg: SegPostResult
    fit_road: np.ndarray               # HxW bool road mask at the depth's size (the ground-plane fit's pixels)
    processing_ms: float
    timings_ms: dict[str, float] = field(default_factory=dict)


def output_size(input_size: tuple[int, int], source_size: tuple[int, int]) -> tuple[int, int]:
    """(width, height): the network's width, the source's aspect ratio."""
    width = input_size[0]
    return width, max(1, int(round(width * source_size[1] / source_size[0])))


class DepthSegPipeline:
    """Pre-processing + SGDepth + post-processing; numpy in, numpy out; no ROS."""

    def __init__(self, model: SGDepth, cfg: PipelineConfig = PipelineConfig(), calibrated_factor: float = 1.0) -> None:
        if cfg.scale_method not in SCALE_METHODS:
            raise ValueError(f"scale method '{cfg.scale_method}' is not one of {', '.join(SCALE_METHODS)}")
        self.model = model.eval()
        self.cfg = cfg
        self.input_size = check_input_size(cfg.input_size if all(cfg.input_size) else DEFAULT_INPUT_SIZE)
        self.fixed_factor = cfg.fixed_factor or calibrated_factor
        self.scaler = GroundPlaneScaler(cfg.camera_height_m, fallback=self.fixed_factor)
        self.seg_cfg = SegPostConfig(min_area_frac=cfg.sidewalk_min_area, min_solidity=cfg.sidewalk_min_solidity)
        width, height = self.input_size
        self.runner = network_runner(self.model, "sgdepth", lambda out: (out["disp_0"], out["segmentation_logits_0"]),
                                     torch.zeros(2 if cfg.flip_average else 1, 3, height, width), cfg.backend)

    @classmethod
    def from_weights(cls, path: str | Path = DEFAULT_WEIGHTS, cfg: PipelineConfig = PipelineConfig()) -> "DepthSegPipeline":
        model, report = load_sgdepth(path)
        prepare_for_inference(model)
        meta = report.meta
        if not all(cfg.input_size):  # the size it was trained at: stored in our bundles, known for the release
            published = model.config == SGDepthConfig()
            stored = meta.get("input_size") or (PUBLISHED_INPUT_SIZE if published else DEFAULT_INPUT_SIZE)
            cfg = dataclasses.replace(cfg, input_size=tuple(int(v) for v in stored))
        return cls(model, cfg, calibrated_factor=float(meta.get("fixed_scale_factor", 1.0) or 1.0))

    def intrinsics(self, source_size: tuple[int, int]) -> Intrinsics:
        c = self.cfg
        return Intrinsics.from_params(source_size[0], source_size[1], c.fx, c.fy, c.cx, c.cy, c.hfov_deg)

    @torch.inference_mode()
    def infer(self, bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame -> (sigmoid disparity, class ids, road / sidewalk margins 2xHxW) at the network's input size.

        A margin is the class's logit minus the best other logit: > 0 where argmax picks it, and smooth,
        so upsampling it bilinearly gives sub-pixel mask boundaries.
        """
        disp, logits = self._network(to_tensor(resize_bgr(bgr, self.input_size)))
        if self.cfg.sidewalk_bias:
            logits[SIDEWALK] -= self.cfg.sidewalk_bias
        class_ids = logits.argmax(0)
        margins = []
        for cls in (ROAD, SIDEWALK):
            others = logits.clone()
            others[cls] = -torch.inf
            margins.append(logits[cls] - others.max(0).values)
        return disp.numpy(), class_ids.numpy().astype(np.uint8), torch.stack(margins).numpy()

    def _network(self, tensor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(disparity HxW, logits CxHxW) of one frame; with flip_average, the mean with the mirrored
        frame's (mirrored back), as the original evaluation's post-processing does for disparity."""
        batch = torch.cat([tensor, tensor.flip(-1)]) if self.cfg.flip_average else tensor
        disp, logits = self.runner(batch)
        disp = disp[:, 0]
        if self.cfg.flip_average:
            return (disp[0] + disp[1].flip(-1)) / 2, (logits[0] + logits[1].flip(-1)) / 2
        return disp[0], logits[0]  # a fresh output tensor: infer() may shift the sidewalk logit in place

    def __call__(self, bgr: np.ndarray, intrinsics: Intrinsics | None = None) -> DepthSegOutput:
        """intrinsics: the frame's own (e.g. a dataset's calibration), for the ground-plane scale; default
        the configured ones."""
        start = time.perf_counter()
        source_size = (bgr.shape[1], bgr.shape[0])
        disp, ids, margins = self.infer(bgr)
        t_net = time.perf_counter()
        size = output_size(self.input_size, source_size)
        # resize in disparity space (smooth), nearest for labels
        scaled_disp, _ = disp_to_depth(cv2.resize(disp, size, interpolation=cv2.INTER_LINEAR))
        rel_depth = (1.0 / scaled_disp).astype(np.float32)
        class_ids = cv2.resize(ids, size, interpolation=cv2.INTER_NEAREST)
        mask_size = output_size((self.cfg.mask_width or size[0], 0), source_size)
        road, sidewalk = (cv2.resize(m, mask_size, interpolation=cv2.INTER_LINEAR) > 0 for m in margins)
        seg = postprocess_segmentation(road, sidewalk, source_size, self.seg_cfg)
        fit_road = seg.road_mask if mask_size == size else clean_road_mask(class_ids == ROAD, self.seg_cfg)
        method, factor = self._scale(rel_depth, fit_road, intrinsics or self.intrinsics(source_size), size)
        depth = (rel_depth * factor).astype(np.float32)
        end = time.perf_counter()
        return DepthSegOutput(depth, class_ids, rel_depth, method, factor, seg, fit_road, (end - start) * 1e3,
                              {"network_ms": (t_net - start) * 1e3, "post_ms": (end - t_net) * 1e3})

    def _scale(self, rel_depth: np.ndarray, road: np.ndarray, intrinsics: Intrinsics,
               size: tuple[int, int]) -> tuple[int, float]:
        method = self.cfg.scale_method
        if method == "relative":
            return SCALE_RELATIVE, 1.0
        if method == "fixed":
            return SCALE_FIXED_FACTOR, self.fixed_factor
        k = intrinsics.scaled(*size)
        factor, fitted = self.scaler.factor(rel_depth, road, k)
        return (SCALE_GROUND_PLANE, factor) if fitted else (SCALE_FIXED_FACTOR, self.fixed_factor)


