"""Disparity -> depth as SGDepth does, and the two ways to put the relative depth in metres.

(a) fixed factor: one constant for every frame (upstream's optional fixed scaling; ours is
    calibrated once on validation frames and stored with the weights).
(b) ground plane: per frame, back-project the road pixels with the intrinsics, fit a plane, and
    scale so that the camera sits at its known height above it. Exact for any depth that is
    right up to a factor, and insensitive to pitch (the plane's tilt is fitted too).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MIN_DEPTH = 0.1
MAX_DEPTH = 100.0
DEFAULT_HFOV_DEG = 65.0


def disp_to_depth(disp: np.ndarray, min_depth: float = MIN_DEPTH,
                  max_depth: float = MAX_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """Sigmoid disparity -> (scaled disparity in [1/max, 1/min], depth = 1 / scaled)."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled = min_disp + (max_disp - min_disp) * disp
    return scaled, 1.0 / scaled


def depth_to_disp(depth: np.ndarray, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """Inverse of disp_to_depth (the sigmoid target for a metric depth), clipped to the valid range."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled = 1.0 / np.clip(depth, min_depth, max_depth)
    return (scaled - min_disp) / (max_disp - min_disp)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels of an image of width x height."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_params(cls, width: int, height: int, fx: float = 0.0, fy: float = 0.0, cx: float = 0.0,
                    cy: float = 0.0, hfov_deg: float = DEFAULT_HFOV_DEG) -> "Intrinsics":
        """0 for any of fx / fy / cx / cy derives it: fx = fy from the horizontal FOV, centre principal point."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(fx or f, fy or fx or f, cx or width / 2.0, cy or height / 2.0, width, height)

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same camera at another resolution (pixel-centre convention of a plain resize)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
                          width, height)


def back_project(depth: np.ndarray, mask: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Depth map + pixel mask -> (N, 3) camera-frame points (x right, y down, z forward)."""
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    return np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)


def fit_plane_height(points: np.ndarray, iterations: int = 3, keep: float = 0.8) -> float | None:
    """Distance from the origin to a least-squares plane through points, trimming the worst residuals.

    Returns None when the points cannot define a plane (too few, or degenerate).
    """
    if len(points) < 20:
        return None
    pts = points
    for _ in range(iterations):
        centre = pts.mean(axis=0)
        _, singular, vt = np.linalg.svd(pts - centre, full_matrices=False)
        if singular[1] < 1e-9:
            return None
        normal = vt[2]
        residual = np.abs((pts - centre) @ normal)
        if len(pts) < 40:
            break
        pts = pts[residual <= np.quantile(residual, keep)]  # drop mislabelled / curb pixels
    return float(abs(centre @ normal))


@dataclass(frozen=True)
class GroundPlaneScaler:
    """Per-frame metric factor from road pixels; falls back to `fallback` when the fit fails."""

    camera_height_m: float = 1.5
    max_fit_depth: float = 40.0   # far road pixels are few and noisy
    min_pixels: int = 200
    fallback: float = 1.0

    def factor(self, rel_depth: np.ndarray, road_mask: np.ndarray, k: Intrinsics) -> tuple[float, bool]:
        """(factor, fitted) such that factor * rel_depth is metric; k at rel_depth's resolution."""
        usable = road_mask & np.isfinite(rel_depth) & (np.arange(rel_depth.shape[0])[:, None] > k.cy)
        if usable.sum() < self.min_pixels:
            return self.fallback, False
        # bound the fit region in the relative depth's own units, by a scale guess from the fallback
        usable &= rel_depth * self.fallback < self.max_fit_depth
        height = fit_plane_height(back_project(rel_depth, usable, k))
        if height is None or height <= 1e-6:
            return self.fallback, False
        return self.camera_height_m / height, True
