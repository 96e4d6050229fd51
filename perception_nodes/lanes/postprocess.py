"""PINet post-processing exactly as the original (CULane test.py / parameters.py), then a smooth polyline.

Steps, for the last block's outputs of one image:
1. keep cells whose raw confidence > 0.96 (no sigmoid: confidence is an L2 regression to 0/1);
2. x = trunc((offset_x + col) * 8), y = trunc((offset_y + row) * 8); drop points outside
   [0, input_w] x [0, input_h] (inclusive, so a truncated -0.x becomes 0 and is kept);
3. greedy clustering in raster order on the instance vectors: distance to a cluster mean is
   ||(f - mean)^2||_2 = sqrt(sum d^4); join the nearest if <= 0.08 (running-average mean),
   else open a new cluster while there are fewer than 12;
4. keep lanes with more than 5 points; sort each lane's points by y, descending;
5. back to the original image size: x / (input_w / W), y / (input_h / H).
Then `fit_polyline` replaces the raw points by a smooth polyline (own least-squares fit).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

THRESHOLD_POINT = 0.96
THRESHOLD_INSTANCE = 0.08
MAX_LANES = 12
MIN_POINTS = 6  # "more than 5"
GRID_STRIDE = 8


@dataclass
class RawLane:
    """One clustered lane: points (N,2) float x,y [px] sorted by y descending, and their confidences."""

    points: np.ndarray
    confidence: np.ndarray


def decode_points(confidence: np.ndarray, offset: np.ndarray, instance: np.ndarray,
                  threshold: float = THRESHOLD_POINT, stride: int = GRID_STRIDE,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells over threshold -> integer input-pixel points (M,2), their instance vectors (M,K), confidences (M,).

    confidence HxW (or 1xHxW), offset 2xHxW, instance KxHxW. Raster order is kept (row-major).
    """
    confidence = np.asarray(confidence, dtype=np.float32).reshape(offset.shape[-2:])
    grid_h, grid_w = confidence.shape
    rows, cols = np.nonzero(confidence > threshold)  # row-major = raster order
    xs = np.trunc((offset[0, rows, cols] + cols) * stride).astype(np.int64)
    ys = np.trunc((offset[1, rows, cols] + rows) * stride).astype(np.int64)
    inside = (xs >= 0) & (xs <= grid_w * stride) & (ys >= 0) & (ys <= grid_h * stride)
    points = np.stack([xs, ys], axis=1)[inside]
    feats = np.asarray(instance)[:, rows, cols].T[inside].astype(np.float32)
    return points, feats, confidence[rows, cols][inside]


def cluster_points(points: np.ndarray, feats: np.ndarray, confidences: np.ndarray,
                   threshold: float = THRESHOLD_INSTANCE, max_lanes: int = MAX_LANES,
                   ) -> list[tuple[list[np.ndarray], list[float]]]:
    """Greedy raster-order clustering on instance vectors (the original's loop, kept sequential on purpose)."""
    means: list[np.ndarray] = []
    members: list[tuple[list[np.ndarray], list[float]]] = []
    for point, feat, conf in zip(points, feats, confidences):
        if means:
            dist = np.linalg.norm((np.stack(means) - feat) ** 2, axis=1)  # sqrt(sum d^4)
            best = int(np.argmin(dist))
            if dist[best] <= threshold:
                n = len(members[best][0])
                means[best] = (means[best] * n + feat) / (n + 1)
                members[best][0].append(point)
                members[best][1].append(float(conf))
                continue
        if len(means) < max_lanes:
            means.append(feat.astype(np.float64))
            members.append(([point], [float(conf)]))
    return members


def postprocess(confidence: np.ndarray, offset: np.ndarray, instance: np.ndarray,
                image_size: tuple[int, int], threshold: float = THRESHOLD_POINT,
                instance_threshold: float = THRESHOLD_INSTANCE, min_points: int = MIN_POINTS,
                max_lanes: int = MAX_LANES) -> list[RawLane]:
    """Last-block outputs of ONE image -> lanes in original-image pixels. image_size = (W, H) original."""
    grid_h, grid_w = offset.shape[-2:]
    input_w, input_h = grid_w * GRID_STRIDE, grid_h * GRID_STRIDE
    points, feats, confs = decode_points(confidence, offset, instance, threshold)
    lanes = []
    for pts, cs in cluster_points(points, feats, confs, instance_threshold, max_lanes):
        if len(pts) < min_points:
            continue
        pts_arr = np.asarray(pts, dtype=np.float64)
        order = np.argsort(-pts_arr[:, 1], kind="stable")  # y descending: bottom first
        scaled = pts_arr[order] / np.array([input_w / image_size[0], input_h / image_size[1]])
        lanes.append(RawLane(scaled.astype(np.float32), np.asarray(cs, dtype=np.float32)[order]))
    return lanes


def fit_polyline(points: np.ndarray, image_h: int, step_px: float = 10.0, degree: int = 2,
                 extend_to_bottom: bool = True) -> np.ndarray:
    """Smooth polyline x = p(y) through noisy lane points; (M,2) float32 bottom-up.

    Least-squares polynomial in normalised y (degree capped by the distinct rows), one robust
    re-weighting pass to drop outlier points, sampled every step_px rows. Below the lowest point
    it is extended linearly to the image bottom (as the original's CULane output).
    """
    pts = np.asarray(points, dtype=np.float64)
    ys_unique = np.unique(np.round(pts[:, 1]))
    deg = int(min(degree, max(len(ys_unique) - 1, 0)))
    y0, scale = pts[:, 1].mean(), max(np.ptp(pts[:, 1]), 1.0)
    t = (pts[:, 1] - y0) / scale
    weights = np.ones(len(pts))
    for _ in range(2):
        coef = _weighted_polyfit(t, pts[:, 0], deg, weights)
        resid = np.abs(np.polyval(coef, t) - pts[:, 0])
        cutoff = 3.0 * np.median(resid) + 2.0
        weights = (resid <= cutoff).astype(np.float64)
        if weights.sum() < deg + 1:
            break
    y_top, y_bottom = pts[:, 1].min(), pts[:, 1].max()
    ys = np.arange(y_bottom, y_top - 1e-6, -step_px)
    if ys[-1] > y_top + 1e-6:
        ys = np.append(ys, y_top)
    xs = np.polyval(coef, (ys - y0) / scale)
    line = np.stack([xs, ys], axis=1)
    if extend_to_bottom and y_bottom < image_h - 1 and len(line) >= 2:
        line = np.concatenate([_linear_extension(line, image_h - 1, step_px), line])
    return line.astype(np.float32)


def _weighted_polyfit(t: np.ndarray, x: np.ndarray, deg: int, w: np.ndarray) -> np.ndarray:
    vander = np.vander(t, deg + 1)
    coef, *_ = np.linalg.lstsq(vander * w[:, None], x * w, rcond=None)
    return coef


def _linear_extension(line: np.ndarray, y_end: float, step_px: float) -> np.ndarray:
    """Points below line[0] down to y_end along the slope of the two lowest samples (bottom-up order)."""
    (x0, y0), (x1, y1) = line[0], line[1]
    slope = (x0 - x1) / (y0 - y1) if y0 != y1 else 0.0  # dx/dy
    ys = np.arange(y_end, y0, -step_px)
    ys = ys[ys > y0 + 1e-6]
    return np.stack([x0 + slope * (ys - y0), ys], axis=1)
