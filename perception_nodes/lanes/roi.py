"""Region of interest for lanes: dynamic from the road mask of the same frame, or a static trapezoid.

Dynamic (as the paper): road mask (Cityscapes train id 0) -> external contours (small blobs
dropped) -> one convex hull over them -> filled -> dilated then eroded (a larger dilation
than erosion leaves a margin, so lines painted on the road edge are kept). Lane points
outside the ROI are dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception_nodes.classes import ROAD


@dataclass
class Roi:
    """mask HxW uint8 (0/1) at image size, polygon (M,2) float32 px, dynamic: built from a road mask."""

    mask: np.ndarray
    polygon: np.ndarray
    dynamic: bool

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean per point (N,2 x,y px): inside the ROI mask (points off the image are outside)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        h, w = self.mask.shape
        xi, yi = np.floor(pts[:, 0]).astype(np.int64), np.floor(pts[:, 1]).astype(np.int64)
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        inside = np.zeros(len(pts), dtype=bool)
        inside[ok] = self.mask[yi[ok], xi[ok]] > 0
        return inside


def static_trapezoid(width: int, height: int, top_y: float = 0.55, top_left: float = 0.40,
                     top_right: float = 0.60, bottom_left: float = 0.0, bottom_right: float = 1.0) -> Roi:
    """Fallback ROI: trapezoid from the image bottom to top_y (fractions of the image size)."""
    poly = np.array([[bottom_left * (width - 1), height - 1], [top_left * (width - 1), top_y * (height - 1)],
                     [top_right * (width - 1), top_y * (height - 1)], [bottom_right * (width - 1), height - 1]],
                    dtype=np.float32)
    mask = np.zeros((height, width), np.uint8)
    cv2.fillConvexPoly(mask, np.round(poly).astype(np.int32), 1)
    return Roi(mask, poly, dynamic=False)


def road_roi(class_ids: np.ndarray, image_size: tuple[int, int], dilate_px: int = 15, erode_px: int = 5,
             min_area_frac: float = 0.002, road_id: int = ROAD, work_width: int = 320) -> Roi | None:
    """ROI from a Cityscapes train-id map (any size; scaled to image_size = (W, H)). None when no road.

    The morphology runs at a working width of at most `work_width` px (radii scaled): the
    hull is convex, so the result is the same up to a pixel and costs ~1 ms instead of ~80 ms
    at 1280x720; the outline is then scaled up and filled at the image size.
    """
    width, height = image_size
    scale = min(1.0, work_width / width)
    work = (max(int(round(width * scale)), 1), max(int(round(height * scale)), 1))
    road = (np.asarray(class_ids) == road_id).astype(np.uint8)
    if road.shape != (work[1], work[0]):
        road = cv2.resize(road, work, interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(road, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    min_area = min_area_frac * work[0] * work[1]
    big = [c for c in contours if cv2.contourArea(c) >= min_area]
    if not big:
        return None
    mask = np.zeros((work[1], work[0]), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.concatenate(big)), 1)
    if dilate_px > 0:
        mask = cv2.dilate(mask, _disk(max(int(round(dilate_px * scale)), 1)))
    if erode_px > 0:
        mask = cv2.erode(mask, _disk(max(int(round(erode_px * scale)), 1)))
    outline, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(max(outline, key=cv2.contourArea)).reshape(-1, 2).astype(np.float64)
    # edge pixels map to edge pixels, so a road reaching the image border keeps its bottom row
    gain = np.array([(width - 1) / max(work[0] - 1, 1), (height - 1) / max(work[1] - 1, 1)])
    polygon = np.clip(hull * gain, 0, [width - 1, height - 1]).astype(np.float32)
    full = np.zeros((height, width), np.uint8)
    cv2.fillConvexPoly(full, np.round(polygon).astype(np.int32), 1)
    return Roi(full, polygon, dynamic=True)


def clip_lane(points: np.ndarray, roi: Roi) -> np.ndarray:
    """Keep the points of one lane that lie inside the ROI (order kept)."""
    pts = np.asarray(points).reshape(-1, 2)
    return pts[roi.contains(pts)]


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
