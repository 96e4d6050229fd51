"""Pinhole camera over a flat ground plane.

World (ego) frame: X to the right, Y up (ground at Y = 0), Z forward; the camera sits at
(0, height_m, 0), looking along +Z, pitched down by pitch_deg. Camera frame: x right, y down,
z forward (OpenCV). Pixel (col j, row i) has its centre at (u, v) = (j, i).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    width: int = 1280
    height: int = 720
    fx: float = 1000.0
    fy: float = 1000.0
    cx: float = 640.0
    cy: float = 360.0
    height_m: float = 1.5
    pitch_deg: float = 2.0

    def scaled(self, width: int, height: int) -> "CameraModel":
        """Same geometry at another resolution (intrinsics scaled per axis)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=int(width), height=int(height), fx=self.fx * sx,
                       fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def pitch(self) -> float:
        return math.radians(self.pitch_deg)

    def world_to_cam(self, pts: np.ndarray) -> np.ndarray:
        """(N,3) world X,Y,Z -> (N,3) camera x,y,z."""
        pts = np.asarray(pts, np.float64)
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        dy = pts[..., 1] - self.height_m
        out = np.empty(pts.shape, np.float64)
        out[..., 0] = pts[..., 0]
        out[..., 1] = -dy * c - pts[..., 2] * s
        out[..., 2] = -dy * s + pts[..., 2] * c
        return out

    def project(self, cam_pts: np.ndarray) -> np.ndarray:
        """(N,3) camera points (z > 0) -> (N,2) pixel u, v."""
        cam_pts = np.asarray(cam_pts, np.float64)
        z = cam_pts[..., 2]
        out = np.empty(cam_pts.shape[:-1] + (2,))
        out[..., 0] = self.cx + self.fx * cam_pts[..., 0] / z
        out[..., 1] = self.cy + self.fy * cam_pts[..., 1] / z
        return out

    def project_world(self, pts: np.ndarray) -> np.ndarray:
        return self.project(self.world_to_cam(pts))

    def horizon_v(self) -> float:
        """Image row of the horizon (ground at infinity)."""
        return self.cy - self.fy * math.tan(self.pitch)

    def ground_depth_rows(self, y_plane: float = 0.0) -> np.ndarray:
        """(H,) z-depth of the horizontal plane Y = y_plane seen in each row (inf above the horizon)."""
        yn = (np.arange(self.height, dtype=np.float64) - self.cy) / self.fy
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        denom = yn * c + s  # ray's downward component per unit z
        h = self.height_m - y_plane
        with np.errstate(divide="ignore"):
            depth = np.where(denom > 1e-9, h / np.maximum(denom, 1e-12), np.inf)
        return depth.astype(np.float32)
