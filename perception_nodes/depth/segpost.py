"""Segmentation post-processing as the paper: morphology, contours by area, small ones dropped, hulls.

Sidewalks: the sidewalk mask is closed (fills holes from poles / pedestrians), its outer contours
are sorted by area, those under `min_area_frac` of the image are dropped, and each survivor becomes
its convex hull. Departure: a region whose hull it fills poorly (solidity < `min_solidity`: a curved
strip, or the left and right sidewalks joined at the vanishing point) keeps its simplified contour
instead, since its hull would cover the road between them. Road: opened (removes specks) then closed, the largest connected region kept; the
road polygon is its convex hull. Polygons are returned in source-image pixels.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from perception_nodes.classes import ROAD, SIDEWALK


@dataclass(frozen=True)
class SegPostConfig:
    kernel_frac: float = 0.02       # morphology kernel size as a share of the mask width
    min_area_frac: float = 0.001    # contours smaller than this share of the image are dropped (val-tuned)
    max_sidewalks: int = 4
    min_solidity: float = 0.95      # contour area / hull area below which the contour is kept (val-tuned)


@dataclass
class SegPostResult:
    road_mask: np.ndarray                       # HxW bool, cleaned (mask resolution)
    sidewalk_mask: np.ndarray                   # HxW bool, the filled hulls (mask resolution)
    road_polygon: np.ndarray                    # (M, 2) float32 source px, empty (0, 2) when no road
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)  # (M, 2) float32 source px, largest first


def _kernel(width: int, frac: float) -> np.ndarray:
    size = max(3, int(round(width * frac)) | 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _contours_by_area(mask: np.ndarray, min_area: float) -> list[np.ndarray]:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    kept = [c for c in contours if cv2.contourArea(c) >= min_area]
    return sorted(kept, key=cv2.contourArea, reverse=True)


def _to_source(points: np.ndarray, mask_shape: tuple[int, int], source_size: tuple[int, int]) -> np.ndarray:
    """Mask pixel coordinates -> source pixels (pixel-centre convention of a resize)."""
    sx, sy = source_size[0] / mask_shape[1], source_size[1] / mask_shape[0]
    pts = points.reshape(-1, 2).astype(np.float32)
    return np.stack([(pts[:, 0] + 0.5) * sx - 0.5, (pts[:, 1] + 0.5) * sy - 0.5], axis=1)


def clean_road_mask(road: np.ndarray, cfg: SegPostConfig = SegPostConfig()) -> np.ndarray:
    """Open + close the road mask and keep its largest connected region."""
    kernel = _kernel(road.shape[1], cfg.kernel_frac)
    mask = cv2.morphologyEx(road.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    if count <= 1:
        return np.zeros(road.shape, bool)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == largest


def sidewalk_hulls(sidewalk: np.ndarray, cfg: SegPostConfig = SegPostConfig()) -> list[np.ndarray]:
    """Closed sidewalk mask -> polygons (mask px, int32 (M,1,2)), largest first, small ones dropped:
    the convex hull, or the simplified contour where the hull would be mostly not sidewalk."""
    closed = cv2.morphologyEx(sidewalk.astype(np.uint8), cv2.MORPH_CLOSE, _kernel(sidewalk.shape[1], cfg.kernel_frac))
    min_area = cfg.min_area_frac * sidewalk.size
    polygons = []
    for contour in _contours_by_area(closed, min_area)[: cfg.max_sidewalks]:
        hull = cv2.convexHull(contour)
        solid = cv2.contourArea(contour) >= cfg.min_solidity * cv2.contourArea(hull)
        polygons.append(hull if solid else cv2.approxPolyDP(contour, 0.5, True))
    return polygons


def postprocess_segmentation(road: np.ndarray, sidewalk: np.ndarray, source_size: tuple[int, int],
                             cfg: SegPostConfig = SegPostConfig()) -> SegPostResult:
    """Raw road / sidewalk masks (HxW bool, any resolution) -> cleaned masks and polygons in source
    pixels (width, height)."""
    shape = road.shape
    road = clean_road_mask(road, cfg)
    road_polygon = np.zeros((0, 2), np.float32)
    road_contours = _contours_by_area(road, 1.0)
    if road_contours:
        road_polygon = _to_source(cv2.convexHull(road_contours[0]), shape, source_size)
    hulls = sidewalk_hulls(sidewalk, cfg)
    sidewalk_mask = np.zeros(shape, np.uint8)
    if hulls:
        cv2.fillPoly(sidewalk_mask, hulls, 1)
    return SegPostResult(road_mask=road, sidewalk_mask=sidewalk_mask.astype(bool), road_polygon=road_polygon,
                         sidewalk_polygons=[_to_source(h, shape, source_size) for h in hulls])


def postprocess_class_ids(class_ids: np.ndarray, source_size: tuple[int, int],
                          cfg: SegPostConfig = SegPostConfig()) -> SegPostResult:
    """The same from a train-id map."""
    return postprocess_segmentation(class_ids == ROAD, class_ids == SIDEWALK, source_size, cfg)
