"""PINet training targets from lane polylines: confidence / offset / instance-id grids.

As the original's make_ground_truth_point / make_ground_truth_instance: each lane point marks
its cell (x // 8, y // 8) with confidence 1 and the in-cell offset (x / 8 - col, y / 8 - row);
the instance map holds the lane index + 1 (0 = no lane). The polyline is sampled along its
arc every `spacing_px` so that slanted lines mark every cell they cross; a later sample
overwrites an earlier one in the same cell, as in the original.
"""
from __future__ import annotations

import numpy as np

from perception_nodes.lanes.postprocess import GRID_STRIDE


def densify(polyline: np.ndarray, spacing_px: float) -> np.ndarray:
    """Points every spacing_px along a polyline (N,2) -> (M,2)."""
    pts = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return pts
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return pts[:1]
    s = np.arange(0.0, arc[-1] + 1e-9, spacing_px)
    return np.stack([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])], axis=1)


def lane_targets(lanes: list[np.ndarray], input_hw: tuple[int, int], spacing_px: float = 2.0,
                 stride: int = GRID_STRIDE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lane polylines in INPUT pixels -> confidence (gh,gw) f32, offset (2,gh,gw) f32, instance ids (gh,gw) i64."""
    gh, gw = input_hw[0] // stride, input_hw[1] // stride
    conf = np.zeros((gh, gw), np.float32)
    offset = np.zeros((2, gh, gw), np.float32)
    ids = np.zeros((gh, gw), np.int64)
    for index, lane in enumerate(lanes):
        pts = densify(lane, spacing_px)
        if len(pts) == 0:
            continue
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < input_hw[1]) & (pts[:, 1] >= 0) & (pts[:, 1] < input_hw[0])
        pts = pts[ok] / stride
        cols, rows = pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64)
        conf[rows, cols] = 1.0
        offset[0, rows, cols] = pts[:, 0] - cols
        offset[1, rows, cols] = pts[:, 1] - rows
        ids[rows, cols] = index + 1
    return conf, offset, ids
