"""Z-buffered rasteriser of planar polygons (image, depth, class ids, instance ids at once).

Every primitive is a planar 3D polygon in camera coordinates: OpenCV fills its projected
outline inside a bounding ROI, the plane equation gives the exact z-depth of every ROI pixel
(z = d / (n . (xn, yn, 1))), and a depth test decides visibility. Only ROI-sized numpy
operations, no per-pixel Python.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import math

import cv2
import numpy as np

from .camera import CameraModel

NEAR_Z = 0.3
SPLIT_AREA = 120_000            # faces with a bigger ROI are drawn in column strips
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
    opaque_texture: bool = False   # texture alpha is all 255: coverage = outline, warp only visible part
    batches: list[tuple[np.ndarray, tuple[int, int, int]]] = field(default_factory=list)  # (K,4,3) quads, colour


class Canvas:
    """Frame buffers plus the per-object silhouette bookkeeping needed for occlusion shares.

    `label` packs class id (low byte) and instance id + 1 (high byte) so one write per face
    updates both; `cls` / `inst` unpack it at the end.
    """

    def __init__(self, cam: CameraModel) -> None:
        self.cam = cam
        h, w = cam.height, cam.width
        self.image = np.zeros((h, w, 3), np.uint8)
        self.depth = np.full((h, w), np.inf, np.float32)
        self.label = np.full((h, w), 255, np.uint16)
        self.xn = ((np.arange(w) - cam.cx) / cam.fx).astype(np.float32)
        self.yn = ((np.arange(h) - cam.cy) / cam.fy).astype(np.float32)
        self.silhouettes: dict[int, list[tuple[int, int, np.ndarray]]] = {}
        # per instance: projected extent of every face drawn, before clipping to the image (truncation)
        self.extents: dict[int, list[float]] = {}

    @property
    def cls(self) -> np.ndarray:
        return (self.label & 255).astype(np.uint8)

    @property
    def inst(self) -> np.ndarray:
        return (self.label >> 8).astype(np.int32) - 1

    # -- helpers -------------------------------------------------------------------------
    def _project(self, poly: np.ndarray) -> np.ndarray:
        if poly[:, 2].min() < NEAR_Z:
            poly = clip_polygon(poly, 2, NEAR_Z)
            if len(poly) < 3:
                return np.zeros((0, 2))
        cam = self.cam
        out = np.empty((len(poly), 2))
        out[:, 0] = cam.cx + cam.fx * poly[:, 0] / poly[:, 2]
        out[:, 1] = cam.cy + cam.fy * poly[:, 1] / poly[:, 2]
        return out

    def _roi(self, uv: np.ndarray) -> tuple[int, int, int, int] | None:
        lx, ly = uv.min(axis=0).tolist()
        hx, hy = uv.max(axis=0).tolist()
        x0 = max(math.floor(lx), 0)
        x1 = min(math.ceil(hx) + 1, self.cam.width)
        y0 = max(math.floor(ly), 0)
        y1 = min(math.ceil(hy) + 1, self.cam.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    @staticmethod
    def _fill(canvas: np.ndarray, uv: np.ndarray, x0: int, y0: int, value) -> None:
        # vertices are in front of the near plane, so |uv| stays far inside int32 after the shift
        pts = np.rint(uv * SCALE - (x0 * SCALE, y0 * SCALE)).astype(np.int32)
        cv2.fillPoly(canvas, [pts], value, lineType=cv2.LINE_8, shift=SHIFT)

    def _fill_batch(self, canvas: np.ndarray, quads: np.ndarray, x0: int, y0: int, value) -> None:
        quads = quads[quads[:, :, 2].min(axis=1) > NEAR_Z]
        if len(quads) == 0:
            return
        cam = self.cam
        u = cam.cx + cam.fx * quads[:, :, 0] / quads[:, :, 2]
        v = cam.cy + cam.fy * quads[:, :, 1] / quads[:, :, 2]
        pts = np.rint(np.stack([(u - x0) * SCALE, (v - y0) * SCALE], axis=-1)).astype(np.int32)
        cv2.fillPoly(canvas, list(pts), value, lineType=cv2.LINE_8, shift=SHIFT)

    def _plane_depth(self, poly: np.ndarray, roi: tuple[int, int, int, int]) -> np.ndarray | None:
        n = _normal(poly)
        if n is None:
            return None
        n0, n1, n2 = n.tolist()
        p0 = poly[0].tolist()
        d = n0 * p0[0] + n1 * p0[1] + n2 * p0[2]
        x0, y0, x1, y1 = roi
        denom = np.add.outer(np.float32(n1) * self.yn[y0:y1] + np.float32(n2), np.float32(n0) * self.xn[x0:x1])
        # denom is linear in (xn, yn): its sign over the ROI is known from the corners
        safe = all(c * d > 0 for c in (float(denom[0, 0]), float(denom[0, -1]), float(denom[-1, 0]), float(denom[-1, -1])))
        d = np.float32(d)
        if safe:   # denominator has one sign over the ROI: no zero, no warnings to silence
            z = np.divide(d, denom, out=denom)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.divide(d, denom, out=denom)
            z[~(z > NEAR_Z)] = np.inf
        # rasterised edge pixels can lie just outside the polygon, where the plane extrapolates
        # wildly at grazing angles: the depth over a convex polygon stays within its vertices' range
        zs = poly[:, 2].tolist()
        np.clip(z, np.float32(min(zs)), np.float32(max(zs)), out=z)
        return z

    # -- drawing -------------------------------------------------------------------------
    def draw(self, face: Face) -> None:
        outline = np.asarray(face.outline, np.float64)
        uv = self._project(outline)
        if len(uv) < 3:
            return
        if face.inst >= 0:
            self._extend(face.inst, uv)
        roi = self._roi(uv)
        if roi is None:
            return
        x0, y0, x1, y1 = roi
        strips = 1
        if face.texture is None and (x1 - x0) * (y1 - y0) > SPLIT_AREA:
            strips = min(4, 1 + (x1 - x0) * (y1 - y0) // SPLIT_AREA)
        if strips == 1:
            self._draw_region(face, outline, uv, roi)
            return
        # big slanted faces (facades, near vehicles): column strips with tight ROIs waste fewer pixels
        edges = np.linspace(x0, x1, strips + 1).round().astype(int).tolist()
        for a, b in zip(edges[:-1], edges[1:]):
            part = clip_polygon(clip_polygon(uv, 0, a - 0.5, True), 0, b - 0.5, False)
            if len(part) < 3:
                continue
            sub = self._roi(part)
            if sub is not None:
                sub = (max(sub[0], a), sub[1], min(sub[2], b), sub[3])
                if sub[2] > sub[0]:
                    self._draw_region(face, outline, part, sub)

    def _draw_region(self, face: Face, outline: np.ndarray, uv: np.ndarray, roi: tuple[int, int, int, int]) -> None:
        """Rasterise the face inside one ROI: coverage, plane depth, depth test, then writes."""
        x0, y0, x1, y1 = roi
        h, w = y1 - y0, x1 - x0
        tex_rgb = None
        layer_uv = []
        if face.texture is not None and not face.opaque_texture:
            mask, tex_rgb = self._warp_texture(face, outline, roi, roi)
            if mask is None:
                return
        else:
            mask = np.zeros((h, w), np.uint8)
            layer_uv = [(self._project(np.asarray(poly, np.float64)), color) for poly, color in face.layers]
            if face.mask_layers:
                for luv, _ in layer_uv:
                    if len(luv) >= 3:
                        self._fill(mask, luv, x0, y0, 1)
            else:
                self._fill(mask, uv, x0, y0, 1)
        z = self._plane_depth(outline, roi)
        if z is None:
            return
        if face.inst >= 0:
            self.silhouettes.setdefault(face.inst, []).append((x0, y0, mask.view(bool)))
        depth_roi = self.depth[y0:y1, x0:x1]
        vis = np.less(z, depth_roi).view(np.uint8)
        vis &= mask
        if not vis.any():
            return
        if face.texture is not None and face.opaque_texture:
            rows = np.flatnonzero(vis.any(axis=1))
            cols = np.flatnonzero(vis.any(axis=0))
            sub = (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]) + 1, y0 + int(rows[-1]) + 1)
            _, rgb = self._warp_texture(face, outline, roi, sub)
            if rgb is None:
                return
            tex_rgb = np.zeros((h, w, 3), np.uint8)
            tex_rgb[sub[1] - y0:sub[3] - y0, sub[0] - x0:sub[2] - x0] = rgb
        elif tex_rgb is None:
            tex_rgb = np.empty((h, w, 3), np.uint8)
            if face.mask_layers:
                for luv, color in layer_uv:
                    if len(luv) >= 3:
                        self._fill(tex_rgb, luv, x0, y0, color)
            else:
                self._fill(tex_rgb, uv, x0, y0, face.color)
                for luv, color in layer_uv:
                    if len(luv) >= 3:
                        self._fill(tex_rgb, luv, x0, y0, color)
            for quads, color in face.batches:   # many small same-coloured quads in one OpenCV call
                self._fill_batch(tex_rgb, quads, x0, y0, color)
        visb = vis.view(bool)
        if h * w < 4096:   # numpy is quicker on small regions, OpenCV on large ones
            np.copyto(depth_roi, z, where=visb)
            np.copyto(self.image[y0:y1, x0:x1], tex_rgb, where=visb[..., None])
        else:
            cv2.copyTo(z, vis, depth_roi)
            cv2.copyTo(tex_rgb, vis, self.image[y0:y1, x0:x1])
        np.copyto(self.label[y0:y1, x0:x1], np.uint16(face.cls | ((face.inst + 1) << 8)), where=visb)

    def _warp_texture(self, face: Face, outline: np.ndarray, roi, sub) -> tuple:
        """Warp the face's texture onto its projected quad, over the region `sub` of the image.

        texture = (bgr, alpha) or (bgra, None): the 4-channel form needs one warp, not two."""
        if len(outline) != 4 or (outline[:, 2] <= NEAR_Z).any():
            return None, None
        sx0, sy0, sx1, sy1 = sub
        uv = self._project(outline)
        tex, alpha = face.texture
        size = max(uv[:, 0].max() - uv[:, 0].min(), uv[:, 1].max() - uv[:, 1].min())
        tex, alpha = _mip(tex, alpha, size)
        th, tw = tex.shape[:2]
        src = np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float64) - 0.5
        hmat = _homography(src, uv - (sx0, sy0))
        dsize = (sx1 - sx0, sy1 - sy0)
        if face.opaque_texture:   # facades / lamp housings: speed over finesse
            return None, cv2.warpPerspective(tex, hmat, dsize, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        if alpha is None:
            out = cv2.warpPerspective(tex, hmat, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
            rgb, a = np.ascontiguousarray(out[..., :3]), out[..., 3]
        else:
            rgb = cv2.warpPerspective(tex, hmat, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
            a = cv2.warpPerspective(alpha, hmat, dsize, flags=cv2.INTER_LINEAR, borderValue=0)
        mask = (a > 127).view(np.uint8)
        if not mask.any():
            return None, None
        return mask, rgb

    def _extend(self, inst: int, uv: np.ndarray) -> None:
        lx, ly = uv.min(axis=0).tolist()
        hx, hy = uv.max(axis=0).tolist()
        e = self.extents.get(inst)
        self.extents[inst] = [lx, ly, hx, hy] if e is None else [min(e[0], lx), min(e[1], ly), max(e[2], hx), max(e[3], hy)]

    def truncation(self, inst: int) -> float:
        """Share of the object's projected extent outside the image (KITTI's truncation; 0 = all inside).

        The extent is the box around every face outline drawn for it, so it is larger than the silhouette
        where a face's texture is transparent at its edges; as a share of that box the cut part is right
        for an object cut by the frame and 0 for one inside it."""
        e = self.extents.get(inst)
        if e is None:
            return 0.0
        lx, ly, hx, hy = e
        area = max(hx - lx, 1e-9) * max(hy - ly, 1e-9)
        w, h = self.cam.width, self.cam.height
        inside = max(min(hx, w) - max(lx, 0.0), 0.0) * max(min(hy, h) - max(ly, 0.0), 0.0)
        return float(min(max(1.0 - inside / area, 0.0), 1.0))

    def silhouette(self, inst: int) -> tuple[int, int, np.ndarray] | None:
        """The object's unoccluded silhouette in the image: (x0, y0, bool mask of its bounding region)."""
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
        return bx0, by0, union

    def object_stats(self, inst: int) -> tuple[tuple[float, float, float, float], float, int] | None:
        """Tight box of the unoccluded silhouette (in image), occlusion share, visible pixels."""
        sil = self.silhouette(inst)
        if sil is None:
            return None
        bx0, by0, union = sil
        by1, bx1 = by0 + union.shape[0], bx0 + union.shape[1]
        total = int(union.sum())
        if total == 0:
            return None
        rows = np.flatnonzero(union.any(axis=1))
        cols = np.flatnonzero(union.any(axis=0))
        box = (float(bx0 + cols[0]), float(by0 + rows[0]), float(bx0 + cols[-1] + 1), float(by0 + rows[-1] + 1))
        visible = int(((self.label[by0:by1, bx0:bx1] >> 8) == inst + 1)[union].sum())
        return box, 1.0 - visible / total, visible


def _normal(poly: np.ndarray) -> np.ndarray | None:
    """Unit normal of a planar polygon: cross product of the diagonals for quads, Newell otherwise."""
    if len(poly) == 4:
        ax, ay, az = (poly[2] - poly[0]).tolist()
        bx, by, bz = (poly[3] - poly[1]).tolist()
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        return np.array((nx / norm, ny / norm, nz / norm)) if norm > 1e-12 else None
    else:
        x, y, z = poly[:, 0], poly[:, 1], poly[:, 2]
        nxt = np.r_[1:len(poly), 0]
        x2, y2, z2 = x[nxt], y[nxt], z[nxt]
        n = np.array([((y - y2) * (z + z2)).sum(), ((z - z2) * (x + x2)).sum(), ((x - x2) * (y + y2)).sum()])
    norm = math.sqrt(float(n @ n))
    return n / norm if norm > 1e-12 else None


def _homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """3x3 homography mapping 4 src points onto 4 dst points (direct linear solve)."""
    a = np.zeros((8, 8))
    b = dst.reshape(8).astype(np.float64)
    for i in range(4):
        x, y = src[i]
        u, v = dst[i]
        a[2 * i] = (x, y, 1, 0, 0, 0, -u * x, -u * y)
        a[2 * i + 1] = (0, 0, 0, x, y, 1, -v * x, -v * y)
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


_MIP_CACHE: dict[int, list] = {}


def _mip(tex: np.ndarray, alpha: np.ndarray | None, size: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Pick a pre-shrunk copy of the texture near the projected size (avoids aliasing when tiny)."""
    key = id(tex)
    levels = _MIP_CACHE.get(key)
    if levels is None or levels[0][0] is not tex:
        levels = [(tex, alpha)]
        t, a = tex, alpha
        while min(t.shape[:2]) > 8:
            nh, nw = t.shape[0] // 2, t.shape[1] // 2
            t = cv2.resize(t, (nw, nh), interpolation=cv2.INTER_AREA)
            a = None if a is None else cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
            levels.append((t, a))
        _MIP_CACHE[key] = levels
    for t, a in levels[::-1]:
        if max(t.shape[:2]) >= size * 1.5:
            return t, a
    return levels[0]
