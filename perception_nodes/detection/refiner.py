"""Second stage for small objects: re-score and re-fit each candidate box on an enlarged full-resolution crop.

Why: most pedestrians the detector misses are 12-30 px tall and most signs it misses 12-15 px. It
usually has a candidate on them, but scored under the threshold or placed a pixel or two off — at
6 px width one pixel costs 15 % of the IoU (yolov5_synth.md). This small network sees each
candidate's neighbourhood enlarged (pedestrians and traffic lights 64 x 32 px, signs 32 x 32), says
how well a box fits an object there and moves the box onto it; NMS and the threshold then run on its
scores and boxes. One network per category (refiner_pedestrian.pt, refiner_sign.pt,
refiner_traffic_light.pt). No rclpy.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from perception_nodes.detection.letterbox import PAD_COLOUR, padded_window
from perception_nodes.detection.nms import nms
from perception_nodes.detection.signs import crops_to_tensor
from perception_nodes.models.box_refiner import WINDOW_HEIGHTS, RefinerNet
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.weights_file import (WeightsError, load_strict, load_torch_file, require_keys,
                                                state_dict_of)

BUNDLE_FORMAT = "roadsense-box-refiner"
CROP_HW = {"pedestrian": (64, 32), "sign": (32, 32), "traffic_light": (64, 32)}  # network input (H x W) per category
MAX_LOG_SCALE = 1.0      # predicted size changes are clamped to e^+-1


def crop_region(box: Sequence[float], crop_hw: tuple[int, int], window_heights: float = WINDOW_HEIGHTS
                ) -> tuple[float, float, float, float]:
    """The crop window of a candidate box: window_heights box heights tall, crop_hw's aspect, same centre."""
    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy, h = (x0 + x1) / 2, (y0 + y1) / 2, max(y1 - y0, 1.0) * window_heights
    w = h * crop_hw[1] / crop_hw[0]
    return cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2


def crop_candidate(image_bgr: np.ndarray, box: Sequence[float], crop_hw: tuple[int, int],
                   window_heights: float = WINDOW_HEIGHTS) -> np.ndarray:
    """crop_hw BGR crop of the candidate's window (grey outside the image).

    Enlarging (pedestrians under ~43 px, signs under ~21 px: nearly all candidates) is an affine warp, so the window's
    sub-pixel position is kept: at 6 px width a pixel of offset is 15 % of the IoU. Shrinking
    cuts the whole-pixel window and area-averages it.
    """
    xa, ya, xb, yb = crop_region(box, crop_hw, window_heights)
    out_h, out_w = crop_hw
    sx, sy = out_w / (xb - xa), out_h / (yb - ya)
    if sy >= 1.0:
        # output pixel centre u maps to input x = xa + (u + 0.5) / sx - 0.5 (pixel-centre convention)
        warp = np.array([[sx, 0, (0.5 - xa) * sx - 0.5], [0, sy, (0.5 - ya) * sy - 0.5]], np.float64)
        return cv2.warpAffine(image_bgr, warp, (out_w, out_h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=PAD_COLOUR)
    window = padded_window(image_bgr, int(np.floor(xa)), int(np.floor(ya)), int(np.ceil(xb)), int(np.ceil(yb)))
    return cv2.resize(window, (out_w, out_h), interpolation=cv2.INTER_AREA)


def encode_deltas(boxes: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Targets relative to boxes (both N x 4 xyxy): centre shift in box heights, log size ratios."""
    bw, bh = boxes[:, 2] - boxes[:, 0], np.maximum(boxes[:, 3] - boxes[:, 1], 1e-6)
    tw, th = targets[:, 2] - targets[:, 0], targets[:, 3] - targets[:, 1]
    dx = ((targets[:, 0] + targets[:, 2]) - (boxes[:, 0] + boxes[:, 2])) / 2 / bh
    dy = ((targets[:, 1] + targets[:, 3]) - (boxes[:, 1] + boxes[:, 3])) / 2 / bh
    return np.stack([dx, dy, np.log(np.maximum(tw, 1e-6) / np.maximum(bw, 1e-6)), np.log(np.maximum(th, 1e-6) / bh)],
                    1).astype(np.float32)


def decode_deltas(boxes: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """Inverse of encode_deltas (size changes clamped to e^+-MAX_LOG_SCALE)."""
    bw, bh = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    cx = (boxes[:, 0] + boxes[:, 2]) / 2 + deltas[:, 0] * bh
    cy = (boxes[:, 1] + boxes[:, 3]) / 2 + deltas[:, 1] * bh
    w = bw * np.exp(np.clip(deltas[:, 2], -MAX_LOG_SCALE, MAX_LOG_SCALE))
    h = bh * np.exp(np.clip(deltas[:, 3], -MAX_LOG_SCALE, MAX_LOG_SCALE))
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1).astype(np.float32)


class BoxRefiner:
    """Candidates of one category (boxes, detector scores) -> re-fitted boxes and scores, one box per object.

    score = p ** score_power * detector_score ** (1 - score_power), p the network's score;
    then NMS at `iou` over the re-fitted boxes.
    """

    def __init__(self, weights: str | Path, score_power: float | None = None, iou: float = 0.45) -> None:
        path = Path(weights)
        expected = f"a box refiner bundle (format {BUNDLE_FORMAT}, from perception train refiner)"
        bundle = require_keys(load_torch_file(path, expected), path, (), expected)
        if bundle.get("format") != BUNDLE_FORMAT:
            raise WeightsError(path, f"is not a box refiner bundle (format {bundle.get('format')!r})", ("format",),
                               expected)
        require_keys(bundle, path, ("category", "width", "crop_hw", "state_dict"), expected)
        self.category = str(bundle["category"])
        self.model = RefinerNet(int(bundle["width"]), tuple(int(v) for v in bundle["crop_hw"]),
                                float(bundle.get("window_heights", WINDOW_HEIGHTS)))
        load_strict(self.model, state_dict_of(bundle["state_dict"], path, "a state dict", expected), path,
                    f"RefinerNet(width={self.model.width}, crop {list(self.model.crop_hw)})", expected)
        prepare_for_inference(self.model)
        self.score_power = float(bundle.get("score_power", 1.0) if score_power is None else score_power)
        self.iou = iou

    @torch.inference_mode()
    def predict(self, image_bgr: np.ndarray, boxes_xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(re-fitted boxes N x 4, the network's scores N) for candidate boxes."""
        boxes = np.asarray(boxes_xyxy, np.float32).reshape(-1, 4)
        if not len(boxes):
            return boxes, np.zeros(0, np.float32)
        crops = np.stack([crop_candidate(image_bgr, b, self.model.crop_hw, self.model.window_heights) for b in boxes])
        out = self.model(crops_to_tensor(crops)).numpy()
        return decode_deltas(boxes, out[:, 1:]), (1.0 / (1.0 + np.exp(-out[:, 0]))).astype(np.float32)

    def refine(self, image_bgr: np.ndarray, boxes_xyxy: np.ndarray, scores: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kept indices into the candidates, their new boxes, their new scores), best first."""
        boxes, prob = self.predict(image_bgr, boxes_xyxy)
        if not len(boxes):
            return np.zeros(0, np.int64), boxes, prob
        a = self.score_power
        score = (prob ** a * np.asarray(scores, np.float32) ** (1 - a)).astype(np.float32)
        keep = nms(torch.from_numpy(boxes), torch.from_numpy(score), self.iou).numpy()
        return keep, boxes[keep], score[keep]


def save_refiner(path: str | Path, model: RefinerNet, category: str, extra: dict | None = None) -> None:
    sd = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    torch.save({"format": BUNDLE_FORMAT, "state_dict": sd, "width": model.width, "category": category,
                "crop_hw": list(model.crop_hw), "window_heights": model.window_heights, **(extra or {})}, path)
