"""Z-buffered rasteriser of planar polygons (image, depth, class ids, instance ids at once).

Every primitive is a planar 3D polygon in camera coordinates: OpenCV fills its projected
outline inside a bounding ROI, the plane equation gives the exact z-depth of every ROI pixel
(z = d / (n . (xn, yn, 1))), and a depth test decides visibility. Only ROI-sized numpy
operations, no per-pixel Python.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import CameraModel

NEAR_Z = 0.3
SHIFT = 3                      # fillPoly sub-pixel bits
SCALE = float(1 << SHIFT)


def clip_polygon(poly: np.ndarray, axis: int, value: float, keep_greater: bool = True) -> np.ndarray:
    """Sutherland-Hodgman clip of an (N,D) polygon against one axis-aligned half-space."""
    if len(poly) == 0:
        return poly
    coord = poly[:, axis] - value
    inside = coord >= 0 if keep_greater else coord <= 0
    if inside.all():
        return poly
    if not inside.any():
        return poly[:0]
    out = []
    n = len(poly)
    for i in range(n):  # loop over vertices (a handful), never pixels
        j = (i + 1) % n
        if inside[i]:
            out.append(poly[i])
        if inside[i] != inside[j]:
            t = coord[i] / (coord[i] - coord[j])
            out.append(poly[i] + t * (poly[j] - poly[i]))
    return np.array(out, poly.dtype)


@dataclass
class Face:
    """A planar polygon: outline plus coloured layers painted on it (all camera coords)."""
    outline: np.ndarray                        # (N,3)
    color: tuple[int, int, int]                # lit BGR base colour
    cls: int
    inst: int = -1
    layers: list[tuple[np.ndarray, tuple[int, int, int]]] = field(default_factory=list)
    texture: tuple[np.ndarray, np.ndarray] | None = None   # (bgr, alpha) mapped onto the outline's 4 corners
    mask_layers: bool = False      # coverage = union of the layers (billboards: people, tree crowns)


class Canvas:
    """Frame buffers plus the per-object silhouette bookkeeping needed for occlusion shares."""

    def __init__(self, cam: CameraModel) -> None:
        self.cam = cam
        h, w = cam.height, cam.width
        self.image = np.zeros((h, w, 3), np.uint8)
        self.depth = np.full((h, w), np.inf, np.float32)
        self.cls = np.full((h, w), 255, np.uint8)
        self.inst = np.full((h, w), -1, np.int32)
        self.xn = ((np.arange(w) - cam.cx) / cam.fx).astype(np.float32)
        self.yn = ((np.arange(h) - cam.cy) / cam.fy).astype(np.float32)
        self.silhouettes: dict[int, list[tuple[int, int, np.ndarray]]] = {}

    # -- helpers -------------------------------------------------------------------------
    def _project(self, poly: np.ndarray) -> np.ndarray:
        poly = clip_polygon(poly, 2, NEAR_Z)
        if len(poly) < 3:
            return np.zeros((0, 2))
        return self.cam.project(poly)

    def _roi(self, uv: np.ndarray) -> tuple[int, int, int, int] | None:
        x0 = max(int(np.floor(uv[:, 0].min())), 0)
        x1 = min(int(np.ceil(uv[:, 0].max())) + 1, self.cam.width)
        y0 = max(int(np.floor(uv[:, 1].min())), 0)
        y1 = min(int(np.ceil(uv[:, 1].max())) + 1, self.cam.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    @staticmethod
    def _fill(canvas: np.ndarray, uv: np.ndarray, x0: int, y0: int, value) -> None:
        pts = np.round((uv - (x0, y0)) * SCALE).astype(np.int32)
        pts = np.clip(pts, -(1 << 26), 1 << 26)  # keep far-off-screen vertices in int range
        cv2.fillPoly(canvas, [pts], value, lineType=cv2.LINE_8, shift=SHIFT)

    def _plane_depth(self, poly: np.ndarray, roi: tuple[int, int, int, int]) -> np.ndarray | None:
        c = poly.mean(axis=0)
        n = np.zeros(3)
        for i in range(len(poly)):  # Newell normal: robust for any planar polygon
            a, b = poly[i], poly[(i + 1) % len(poly)]
            n += np.cross(a - c, b - c)
        if np.linalg.norm(n) < 1e-12:
            return None
        d = float(n @ c)
        x0, y0, x1, y1 = roi
        denom = (n[0] * self.xn[x0:x1])[None, :] + (n[1] * self.yn[y0:y1])[:, None] + np.float32(n[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(d) / denom
        z[~(z > NEAR_Z)] = np.inf
        return z.astype(np.float32, copy=False)

    # -- drawing -------------------------------------------------------------------------
    def draw(self, face: Face) -> None:
        outline = np.asarray(face.outline, np.float64)
        uv = self._project(outline)
        if len(uv) < 3:
            return
        roi = self._roi(uv)
        if roi is None:
            return
        x0, y0, x1, y1 = roi
        h, w = y1 - y0, x1 - x0
        tex_rgb = None
        if face.texture is not None:
            mask, tex_rgb = self._warp_texture(face, outline, roi)
            if mask is None:
                return
        else:
            mask = np.zeros((h, w), np.uint8)
            if face.mask_layers:
                for poly, _ in face.layers:
                    luv = self._project(np.asarray(poly, np.float64))
                    if len(luv) >= 3:
                        self._fill(mask, luv, x0, y0, 1)
            else:
                self._fill(mask, uv, x0, y0, 1)
        z = self._plane_depth(outline, roi)
        if z is None:
            return
        drawn = mask.astype(bool)
        if face.inst >= 0:
            self.silhouettes.setdefault(face.inst, []).append((x0, y0, drawn))
        depth_roi = self.depth[y0:y1, x0:x1]
        vis = drawn & (z < depth_roi)
        if not vis.any():
            return
        if tex_rgb is None:
            tex_rgb = np.empty((h, w, 3), np.uint8)
            tex_rgb[:] = face.color
            for poly, color in face.layers:
                luv = self._project(np.asarray(poly, np.float64))
                if len(luv) >= 3:
                    self._fill(tex_rgb, luv, x0, y0, color)
        np.copyto(depth_roi, z, where=vis)
        np.copyto(self.cls[y0:y1, x0:x1], np.uint8(face.cls), where=vis)
        np.copyto(self.inst[y0:y1, x0:x1], np.int32(face.inst), where=vis)
        np.copyto(self.image[y0:y1, x0:x1], tex_rgb, where=vis[..., None])

    def _warp_texture(self, face: Face, outline: np.ndarray, roi) -> tuple:
        if len(outline) != 4 or (outline[:, 2] <= NEAR_Z).any():
            return None, None
        x0, y0, x1, y1 = roi
        uv = self.cam.project(outline) - (x0, y0)
        bgr, alpha = face.texture
        size = max(uv[:, 0].max() - uv[:, 0].min(), uv[:, 1].max() - uv[:, 1].min())
        bgr, alpha = _mip(bgr, alpha, size)
        th, tw = alpha.shape
        src = np.float32([[0, 0], [tw, 0], [tw, th], [0, th]]) - 0.5
        hmat = cv2.getPerspectiveTransform(src, uv.astype(np.float32))
        dsize = (x1 - x0, y1 - y0)
        a = cv2.warpPerspective(alpha, hmat, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
        rgb = cv2.warpPerspective(bgr, hmat, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
        mask = (a > 127).astype(np.uint8)
        if not mask.any():
            return None, None
        return mask, rgb

    def object_stats(self, inst: int) -> tuple[tuple[float, float, float, float], float, int] | None:
        """Tight box of the unoccluded silhouette (in image), occlusion share, visible pixels."""
        parts = self.silhouettes.get(inst)
        if not parts:
            return None
        bx0 = min(p[0] for p in parts)
        by0 = min(p[1] for p in parts)
        bx1 = max(p[0] + p[2].shape[1] for p in parts)
        by1 = max(p[1] + p[2].shape[0] for p in parts)
        union = np.zeros((by1 - by0, bx1 - bx0), bool)
        for px, py, m in parts:
            union[py - by0:py - by0 + m.shape[0], px - bx0:px - bx0 + m.shape[1]] |= m
        total = int(union.sum())
        if total == 0:
            return None
        rows = np.flatnonzero(union.any(axis=1))
        cols = np.flatnonzero(union.any(axis=0))
        box = (float(bx0 + cols[0]), float(by0 + rows[0]), float(bx0 + cols[-1] + 1), float(by0 + rows[-1] + 1))
        visible = int((self.inst[by0:by1, bx0:bx1][union] == inst).sum())
        return box, 1.0 - visible / total, visible


_MIP_CACHE: dict[int, list] = {}


def _mip(bgr: np.ndarray, alpha: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Pick a pre-shrunk copy of the texture near the projected size (avoids aliasing when tiny)."""
    key = id(bgr)
    levels = _MIP_CACHE.get(key)
    if levels is None or levels[0][0] is not bgr:
        levels = [(bgr, alpha)]
        b, a = bgr, alpha
        while min(a.shape) > 8:
            nh, nw = a.shape[0] // 2, a.shape[1] // 2
            b = cv2.resize(b, (nw, nh), interpolation=cv2.INTER_AREA)
            a = cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
            levels.append((b, a))
        _MIP_CACHE[key] = levels
    for b, a in levels[::-1]:
        if max(a.shape) >= size * 1.5:
            return b, a
    return levels[0]
