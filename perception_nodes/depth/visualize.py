"""Colourised debug view of one frame's result: segmentation overlay with polygons above a depth map."""
from __future__ import annotations

import cv2
import numpy as np

# Cityscapes palette (BGR) for train ids 0..18; 19 and 255 black
_RGB = [(128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
        (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
        (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32)]
PALETTE = np.zeros((256, 3), np.uint8)
PALETTE[: len(_RGB)] = np.array(_RGB, np.uint8)[:, ::-1]


def colourise_depth(depth: np.ndarray, max_depth: float = 80.0) -> np.ndarray:
    """Inverse depth through the plasma map (near bright), as upstream's visualisation."""
    inv = 1.0 / np.clip(np.nan_to_num(depth, nan=max_depth), 0.5, max_depth)
    norm = (inv - inv.min()) / max(float(inv.max() - inv.min()), 1e-6)
    return cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_PLASMA)


def debug_image(bgr: np.ndarray, result) -> np.ndarray:
    """Source frame at output size with class colours, road (green) and sidewalk (magenta) hulls; depth below."""
    h, w = result.class_ids.shape
    small = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)
    overlay = cv2.addWeighted(small, 0.5, PALETTE[result.class_ids], 0.5, 0.0)
    sx, sy = w / bgr.shape[1], h / bgr.shape[0]
    polys = [(result.seg.road_polygon, (0, 255, 0))] + [(p, (255, 0, 255)) for p in result.seg.sidewalk_polygons]
    for poly, colour in polys:
        if len(poly):
            pts = np.round(poly * [sx, sy]).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(overlay, [pts], True, colour, 1)
    return np.vstack([overlay, colourise_depth(result.depth)])
