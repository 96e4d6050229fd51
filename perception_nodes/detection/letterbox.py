"""YOLOv5 letterbox pre-processing (utils/augmentations.py rule) and the inverse box mapping."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

PAD_COLOUR = (114, 114, 114)


def padded_window(image: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """image[y0:y1, x0:x1] with the part outside the image filled with PAD_COLOUR (a copy)."""
    h, w = image.shape[:2]
    out = np.full((y1 - y0, x1 - x0, 3), PAD_COLOUR[0], np.uint8)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


@dataclass(frozen=True)
class LetterboxInfo:
    """How an original image was mapped into the network input: x_in = x_orig * gain + pad."""

    gain: float
    pad_x: float
    pad_y: float
    orig_shape: tuple[int, int]   # (h, w) of the original image
    input_shape: tuple[int, int]  # (h, w) of the letterboxed image


def letterbox_shape(orig_hw: tuple[int, int], new_hw: tuple[int, int], auto: bool = True,
                    stride: int = 32, scaleup: bool = True) -> tuple[float, tuple[int, int], float, float]:
    """(gain, resized (w, h), pad_x, pad_y) of the official rule; pad is per side (may be .5)."""
    h, w = orig_hw
    gain = min(new_hw[0] / h, new_hw[1] / w)
    if not scaleup:
        gain = min(gain, 1.0)
    new_w, new_h = int(round(w * gain)), int(round(h * gain))
    dw, dh = new_hw[1] - new_w, new_hw[0] - new_h
    if auto:  # minimum rectangle: pad only up to the next multiple of the stride
        dw, dh = dw % stride, dh % stride
    return gain, (new_w, new_h), dw / 2, dh / 2


def letterbox(image: np.ndarray, new_hw: tuple[int, int] | int = (640, 640), auto: bool = True,
              stride: int = 32, scaleup: bool = True,
              colour: tuple[int, int, int] = PAD_COLOUR) -> tuple[np.ndarray, LetterboxInfo]:
    """Resize keeping aspect (INTER_LINEAR) and pad with grey, split evenly like upstream."""
    if isinstance(new_hw, int):
        new_hw = (new_hw, new_hw)
    orig_hw = (int(image.shape[0]), int(image.shape[1]))
    gain, (new_w, new_h), dw, dh = letterbox_shape(orig_hw, new_hw, auto, stride, scaleup)
    if (orig_hw[1], orig_hw[0]) != (new_w, new_h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    # upstream rounding: the odd pixel goes to bottom / right
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    image = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=colour)
    info = LetterboxInfo(gain, dw, dh, orig_hw, (int(image.shape[0]), int(image.shape[1])))
    return image, info


def to_tensor(image_bgr: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 BGR -> 1x3xHxW float RGB in [0, 1] (no mean / std, like detect.py)."""
    rgb = np.ascontiguousarray(image_bgr[:, :, ::-1].transpose(2, 0, 1))
    return torch.from_numpy(rgb).float().div_(255.0).unsqueeze(0)


def boxes_to_original(boxes_xyxy: torch.Tensor, info: LetterboxInfo) -> torch.Tensor:
    """Letterboxed-input xyxy -> original-image xyxy: remove pad, divide by gain, clip."""
    out = boxes_xyxy.clone()
    out[:, [0, 2]] -= info.pad_x
    out[:, [1, 3]] -= info.pad_y
    out[:, :4] /= info.gain
    h, w = info.orig_shape
    out[:, [0, 2]] = out[:, [0, 2]].clamp(0, w)
    out[:, [1, 3]] = out[:, [1, 3]].clamp(0, h)
    return out


def boxes_to_input(boxes_xyxy: np.ndarray, info: LetterboxInfo) -> np.ndarray:
    """Original-image xyxy -> letterboxed-input xyxy (training targets)."""
    out = np.asarray(boxes_xyxy, dtype=np.float32).reshape(-1, 4) * info.gain
    out[:, [0, 2]] += info.pad_x
    out[:, [1, 3]] += info.pad_y
    return out
