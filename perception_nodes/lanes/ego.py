"""Ego lane from smooth lane polylines: line positions, the ego-lane polygon inside the ROI, its area, the offset.

The ego lane is bounded by the two lines nearest the image centre at the bottom row:
the nearest with x < centre is the left line, the nearest with x >= centre the right line
(the camera is mounted on the vehicle's centre line). Positions follow perception_msgs/Lane:
-1 / +1 ego left / right, -2 / +2 any line further out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from perception_nodes.lanes.roi import Roi

POSITION_UNKNOWN, POSITION_EGO_LEFT, POSITION_EGO_RIGHT = 0, -1, 1
POSITION_OUTER_LEFT, POSITION_OUTER_RIGHT = -2, 2


@dataclass
class EgoLane:
    positions: list[int]                       # per input line, POSITION_*
    polygon: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    area_px: float = 0.0
    offset: float = math.nan                   # 0 centred, -1 on the left line, +1 on the right line
    mask: np.ndarray | None = None             # HxW uint8 ego-lane region (for the IoU), None when unknown
    left: int | None = None                    # index of the left / right line in the input list
    right: int | None = None


def x_at(line: np.ndarray, y: float) -> float:
    """x of a bottom-up polyline at row y (linear interpolation; the end segment extended linearly)."""
    line = np.asarray(line, dtype=np.float64)
    if len(line) == 1:
        return float(line[0, 0])
    ys, xs = line[::-1, 1], line[::-1, 0]  # increasing y for np.interp
    if y > ys[-1]:  # below the lowest point: extend along the lowest segment
        return float(xs[-1] + (xs[-1] - xs[-2]) / max(ys[-1] - ys[-2], 1e-6) * (y - ys[-1]))
    return float(np.interp(y, ys, xs))


def line_positions(lines: list[np.ndarray], width: int, height: int) -> tuple[list[int], int | None, int | None]:
    """POSITION_* per line, and the indices of the ego left / right lines (None if absent)."""
    centre = (width - 1) / 2.0
    bottom_x = [x_at(line, height - 1) for line in lines]
    left_ids = [i for i, x in enumerate(bottom_x) if x < centre]
    right_ids = [i for i, x in enumerate(bottom_x) if x >= centre]
    left = max(left_ids, key=lambda i: bottom_x[i]) if left_ids else None
    right = min(right_ids, key=lambda i: bottom_x[i]) if right_ids else None
    positions = []
    for i, x in enumerate(bottom_x):
        if i == left:
            positions.append(POSITION_EGO_LEFT)
        elif i == right:
            positions.append(POSITION_EGO_RIGHT)
        else:
            positions.append(POSITION_OUTER_LEFT if x < centre else POSITION_OUTER_RIGHT)
    return positions, left, right


def roi_edges(mask: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leftmost / rightmost ROI pixel per row (NaN where the row is empty)."""
    rows = mask[np.clip(np.round(ys).astype(np.int64), 0, mask.shape[0] - 1)] > 0
    any_ = rows.any(axis=1)
    left = np.where(any_, rows.argmax(axis=1), np.nan)
    right = np.where(any_, mask.shape[1] - 1 - rows[:, ::-1].argmax(axis=1), np.nan)
    return left.astype(np.float64), right.astype(np.float64)


def ego_lane(lines: list[np.ndarray], roi: Roi, step_px: float = 5.0, road_edge: bool = True,
             width_factor: float = 1.0, width_ratio: float | None = 2.2) -> EgoLane:
    """Positions, and the region between the ego lines (over their common rows) inside the ROI.

    With road_edge, a missing ego line (an unmarked road edge) is replaced by the ROI edge on
    that side, capped at width_factor x the neighbouring lane's width (adjacent lanes have the same
    pixel width on a row of a flat road) when an outer line on the
    other side gives one. Without a neighbour, the width prior of a flat road is used:
    width_px(y) = width_ratio * (y - y_far), width_ratio = lane width / camera height (square
    pixels; 3.3 m / 1.5 m = 2.2) and y_far the ROI's top row (the road's vanishing end); None
    disables the prior (ROI edge only). Without any ego line the ego lane is unknown.
    """
    height, width = roi.mask.shape
    positions, left, right = line_positions(lines, width, height)
    result = EgoLane(positions, left=left, right=right)
    if (left is None and right is None) or (not road_edge and (left is None or right is None)):
        return result
    present = [i for i in (left, right) if i is not None]
    top = max(lines[i][:, 1].min() for i in present)
    ys = np.arange(height - 1, top - 1e-6, -step_px)
    if len(ys) < 2:
        return result
    xl = _line_x(lines, left, ys)
    xr = _line_x(lines, right, ys)
    if left is None or right is None:
        edge_l, edge_r = roi_edges(roi.mask, ys)
        outer = _nearest_outer(lines, positions, POSITION_OUTER_RIGHT if left is None else POSITION_OUTER_LEFT, height)
        if outer is not None:
            span = width_factor * np.abs(_line_x(lines, outer, ys) - (xr if left is None else xl))
        elif width_ratio is not None:
            y_far = float(np.nonzero(roi.mask.any(axis=1))[0].min())
            span = width_ratio * np.maximum(ys - y_far, 0.0)
        else:
            span = np.full(len(ys), np.inf)
        if left is None:
            xl = np.fmax(edge_l, xr - span)
        else:
            xr = np.fmin(edge_r, xl + span)
    keep = np.isfinite(xl) & np.isfinite(xr) & (xr > xl)  # the lines meet towards the horizon: stop there
    if keep.sum() < 2:
        return result
    first = int(np.argmax(keep))  # rows below the ROI (if any) are skipped
    cut = first + (int(np.argmin(keep[first:])) if not keep[first:].all() else len(ys) - first)
    ys, xl, xr = ys[first:cut], xl[first:cut], xr[first:cut]
    if len(ys) < 2:
        return result
    outline = np.concatenate([np.stack([xl, ys], 1), np.stack([xr, ys], 1)[::-1]])
    region = np.zeros((height, width), np.uint8)
    cv2.fillPoly(region, [np.round(outline).astype(np.int32)], 1)
    region &= roi.mask
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return result
    best = max(contours, key=cv2.contourArea)
    result.polygon = best.reshape(-1, 2).astype(np.float32)
    result.area_px = float(cv2.contourArea(best))
    result.mask = region
    half = (xr[0] - xl[0]) / 2.0
    result.offset = float(((width - 1) / 2.0 - (xl[0] + xr[0]) / 2.0) / half)
    return result


def _line_x(lines: list[np.ndarray], index: int | None, ys: np.ndarray) -> np.ndarray:
    if index is None:
        return np.full(len(ys), np.nan)
    return np.array([x_at(lines[index], y) for y in ys])


def _nearest_outer(lines: list[np.ndarray], positions: list[int], side: int, height: int) -> int | None:
    """The outer line on `side` nearest the image centre at the bottom (None if there is none)."""
    ids = [i for i, p in enumerate(positions) if p == side]
    if not ids:
        return None
    xs = {i: x_at(lines[i], height - 1) for i in ids}
    return max(ids, key=xs.get) if side == POSITION_OUTER_LEFT else min(ids, key=xs.get)
