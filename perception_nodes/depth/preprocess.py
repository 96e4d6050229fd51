"""SGDepth input pre-processing: resize (no crop), BGR -> RGB, [0, 1], ImageNet mean / std, NCHW.

Upstream resizes a PIL image with bilinear filtering; PIL's bilinear is antialiased when shrinking,
so cv2.INTER_AREA is the closer OpenCV match for downscaling (INTER_LINEAR when enlarging).
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
PUBLISHED_INPUT_SIZE = (640, 192)  # (width, height) of the released model
DEFAULT_INPUT_SIZE = (288, 160)    # weights of ours that store no size: the whole 16:9 frame, multiples of 32


def check_input_size(size: tuple[int, int]) -> tuple[int, int]:
    width, height = int(size[0]), int(size[1])
    if width < 32 or height < 32 or width % 32 or height % 32:
        raise ValueError(f"SGDepth input size {width}x{height} must be multiples of 32, at least 32x32")
    return width, height


def resize_bgr(bgr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """HxWx3 uint8 -> size (width, height), area filter when shrinking."""
    if bgr.ndim != 3 or bgr.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 BGR image, got shape {bgr.shape}")
    height, width = bgr.shape[:2]
    if height < 2 or width < 2:
        raise ValueError(f"image of {width}x{height} pixels is too small for SGDepth")
    shrinking = size[0] <= width and size[1] <= height
    return cv2.resize(bgr, size, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def normalise_rgb(rgb: np.ndarray) -> np.ndarray:
    """HxWx3 (or NxHxWx3) uint8 RGB -> float32 normalised, same layout."""
    return (rgb.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD


def to_tensor(bgr_small: np.ndarray) -> torch.Tensor:
    """Already-resized HxWx3 uint8 BGR -> 1x3xHxW normalised RGB tensor."""
    rgb = bgr_small[:, :, ::-1]
    return torch.from_numpy(np.ascontiguousarray(normalise_rgb(rgb).transpose(2, 0, 1)))[None]


def preprocess(bgr: np.ndarray, size: tuple[int, int] = DEFAULT_INPUT_SIZE) -> torch.Tensor:
    """Camera frame (HxWx3 uint8 BGR, any size) -> the network's 1x3xHxW input."""
    return to_tensor(resize_bgr(bgr, check_input_size(size)))
