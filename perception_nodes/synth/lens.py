"""The camera's optics after the pinhole render: radial lens distortion and the ego vehicle's hood.

The renderer draws every frame through a pinhole (CameraModel.render_camera()). For a distorted camera,
DistortedCanvas remaps that canvas onto the frame with one grid (remap_grid: for each frame pixel the pinhole
pixel its ray went through): the image bilinearly, depth and the packed class / instance ids by nearest
neighbour, and each object's unoccluded silhouette with the same grid, so boxes, occlusion and masks describe
the distorted image. Points (lanes, the ego-lane polygon) go through to_frame, the same lens model. Truncation
is measured in the pinhole image against the frame's outline there (the share of an object's extent outside
what the frame sees).

draw_hood paints the hood (CameraModel.hood_*) over the frame, labels its pixels 255 (unlabelled, as the ego
vehicle is in Cityscapes) and gives them the depth of a surface HOOD_EDGE_DEPTH m away at its edge, nearer
below; hood_stats is an object's box / shares with the hood treated as the frame's border (core/ego_mask.py:
an object ahead is hidden below the hood's edge, so its box ends there).
"""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .camera import CameraModel
from .raster import Canvas, clip_polygon

HOOD_EDGE_DEPTH = 1.8    # z-depth of the hood's edge [m]


@lru_cache(maxsize=8)
def remap_grid(cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y) float32 HxW: the render_camera() pixel seen by each pixel of the distorted frame."""
    rc = cam.render_camera()
    xd = ((np.arange(cam.width, dtype=np.float64) - cam.cx) / cam.fx)[None, :]
    yd = ((np.arange(cam.height, dtype=np.float64) - cam.cy) / cam.fy)[:, None]
    xu, yu = cam.undistort_normalized(*np.broadcast_arrays(xd, yd))
    map_x = np.nan_to_num(rc.cx + rc.fx * xu, nan=-1e4).astype(np.float32)
    map_y = np.nan_to_num(rc.cy + rc.fy * yu, nan=-1e4).astype(np.float32)
    for m in (map_x, map_y):
        m.setflags(write=False)
    return map_x, map_y


def to_frame(cam: CameraModel, uv: np.ndarray) -> np.ndarray:
    """(N,2) pixels of cam.render_camera() -> (N,2) pixels of the frame (NaN outside the lens model)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    if not cam.distorted:
        return uv.copy()
    rc = cam.render_camera()
    xd, yd = cam.distort_normalized((uv[:, 0] - rc.cx) / rc.fx, (uv[:, 1] - rc.cy) / rc.fy)
    return np.stack([cam.cx + cam.fx * xd, cam.cy + cam.fy * yd], 1)


def frame_outline(cam: CameraModel) -> np.ndarray:
    """(N,2) the frame's outline in render_camera() pixels."""
    rc = cam.render_camera()
    u, v = cam.undistorted_border()
    return np.stack([u + (rc.cx - cam.cx), v + (rc.cy - cam.cy)], 1)


def _area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def share_outside(extent: list[float] | None, outline: np.ndarray) -> float:
    """Share of the box extent [x0, y0, x1, y1] outside the polygon outline (0 when extent is None)."""
    if extent is None:
        return 0.0
    lx, ly, hx, hy = extent
    area = max(hx - lx, 1e-9) * max(hy - ly, 1e-9)
    poly = outline
    for axis, value, greater in ((0, lx, True), (0, hx, False), (1, ly, True), (1, hy, False)):
        poly = clip_polygon(poly, axis, value, greater)
    return float(min(max(1.0 - _area(poly) / area, 0.0), 1.0))


class DistortedCanvas(Canvas):
    """A pinhole Canvas remapped onto the distorted frame of cam (see the module docstring)."""

    def __init__(self, pinhole: Canvas, cam: CameraModel) -> None:   # its buffers come from the remap, not Canvas's
        self.cam = cam
        map_x, map_y = remap_grid(cam)
        self.image = cv2.remap(pinhole.image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        self.depth = cv2.remap(pinhole.depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=float("inf"))
        self.label = cv2.remap(pinhole.label, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=255)
        self.silhouettes: dict[int, list[tuple[int, int, np.ndarray]]] = {}
        self.extents: dict[int, list[float]] = {}
        outline = frame_outline(cam)
        self._truncation = {}
        for inst in pinhole.silhouettes:
            self._truncation[inst] = share_outside(pinhole.extents.get(inst), outline)
            bx0, by0, union = pinhole.silhouette(inst)
            roi = self._frame_roi(bx0, by0, union.shape)
            if roi is None:
                continue
            x0, y0, x1, y1 = roi
            m = cv2.remap(union.view(np.uint8), map_x[y0:y1, x0:x1] - np.float32(bx0),
                          map_y[y0:y1, x0:x1] - np.float32(by0), cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            if m.any():
                self.silhouettes[inst] = [(x0, y0, m.view(bool))]

    def _frame_roi(self, bx0: int, by0: int, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        """The frame region a pinhole region maps into (its border through the lens; the lens is radial and
        monotonic, so the border's image bounds the region's), one pixel of margin, inside the frame."""
        h, w = shape
        us, vs = np.linspace(bx0 - 0.5, bx0 + w - 0.5, 9), np.linspace(by0 - 0.5, by0 + h - 0.5, 9)
        border = np.concatenate([np.stack([us, np.full(9, vs[0])], 1), np.stack([us, np.full(9, vs[-1])], 1),
                                 np.stack([np.full(9, us[0]), vs], 1), np.stack([np.full(9, us[-1]), vs], 1)])
        uv = to_frame(self.cam, border)
        uv = uv[np.isfinite(uv).all(1)]
        if not len(uv):
            return None
        x0 = max(math.floor(float(uv[:, 0].min())) - 1, 0)
        y0 = max(math.floor(float(uv[:, 1].min())) - 1, 0)
        x1 = min(math.ceil(float(uv[:, 0].max())) + 2, self.cam.width)
        y1 = min(math.ceil(float(uv[:, 1].max())) + 2, self.cam.height)
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def truncation(self, inst: int) -> float:
        return self._truncation.get(inst, 0.0)


def draw_hood(canvas: Canvas, cam: CameraModel, light: tuple[float, float, float],
              sky: tuple[float, float, float]) -> None:
    """Paint the hood over the frame (its edge anti-aliased), label it 255 and give it its depth.

    light: the scene's (B, G, R) light gain; sky: the colour the glossy paint reflects at the edge."""
    h = cam.height
    first, top = cam.hood_first_rows(), cam.hood_top()
    r0 = int(first.min())
    if r0 >= h:
        return
    rows = np.arange(r0, h, dtype=np.float64)[:, None]
    cover = np.clip(rows + 0.5 - top[None, :], 0.0, 1.0)[..., None]
    t = np.clip((rows - top[None, :]) / max(h - float(top.min()), 1.0), 0.0, 1.0)
    base = np.asarray(cam.hood_color, np.float64) * np.asarray(light, np.float64)
    refl = (cam.hood_gloss * 0.55 * np.exp(-t / 0.15))[..., None]
    colour = base * (1.08 - 0.4 * t)[..., None] * (1 - refl) + np.asarray(sky, np.float64) * refl
    region = canvas.image[r0:]
    region[:] = np.clip(region * (1 - cover) + colour * cover, 0, 255).astype(np.uint8)
    on = rows >= first[None, :]
    canvas.label[r0:][on] = 255
    descent = cam.ground_descent()[r0:]
    col = int(np.clip(round(cam.cx), 0, cam.width - 1))
    edge = max(float(cam.ground_descent()[min(int(first[col]), h - 1), col]), 0.05)
    depth = (HOOD_EDGE_DEPTH * edge / np.maximum(descent, edge)).astype(np.float32)
    canvas.depth[r0:][on] = depth[on]


def hood_stats(canvas: Canvas, inst: int, first: np.ndarray
               ) -> tuple[tuple[float, float, float, float], float, int, float] | None:
    """An object's (box, occlusion, visible pixels, share of its silhouette under the hood) with the hood as the
    frame's border: the silhouette's pixels on the hood are dropped and the box ends above the hood's edge in
    every column it spans (no box pixel lies on the hood). first: cam.hood_first_rows()."""
    sil = canvas.silhouette(inst)
    if sil is None:
        return None
    bx0, by0, union = sil
    total = int(union.sum())
    if total == 0:
        return None
    rows = np.arange(by0, by0 + union.shape[0])[:, None]
    kept = union & (rows < first[bx0:bx0 + union.shape[1]][None, :])
    if not kept.any():
        return None
    cols = np.flatnonzero(kept.any(axis=0))
    bottom = int(first[bx0 + cols[0]:bx0 + cols[-1] + 1].min())
    kept[max(bottom - by0, 0):] = False
    if not kept.any():
        return None
    rs, cs = np.flatnonzero(kept.any(axis=1)), np.flatnonzero(kept.any(axis=0))
    box = (float(bx0 + cs[0]), float(by0 + rs[0]), float(bx0 + cs[-1] + 1), float(by0 + rs[-1] + 1))
    n_kept = int(kept.sum())
    label = canvas.label[by0:by0 + union.shape[0], bx0:bx0 + union.shape[1]]
    visible = int(((label >> 8) == inst + 1)[kept].sum())
    return box, 1.0 - visible / n_kept, visible, 1.0 - n_kept / total
