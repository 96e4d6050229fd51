"""Camera over a flat ground plane: pinhole, roll, radial lens distortion, the ego vehicle's hood.

World (ego) frame: X to the right, Y up (ground at Y = 0), Z forward; the camera sits at
(0, height_m, 0), looking along +Z, pitched down by pitch_deg, then rolled about its optical axis by
roll_deg (positive: the camera turned clockwise as seen from behind it, so the horizon rises to the
right of the image). Camera frame: x right, y down, z forward (OpenCV). Pixel (col j, row i) has its
centre at (u, v) = (j, i).

Lens distortion is OpenCV's radial model on normalised coordinates: a camera ray (x, y, 1) with
r^2 = x^2 + y^2 lands at (x, y) * (1 + k1 r^2 + k2 r^4), then u = cx + fx x_d, v = cy + fy y_d. The
renderer draws a pinhole image (render_camera(): the same rays, no distortion, large enough to cover
the distorted frame) and remaps every buffer onto the distorted one (synth/lens.py).

The hood (hood_height > 0) is the ego vehicle's bonnet / dashboard across the bottom of the frame:
its edge is the row hood_top() per column (highest at the principal point, dropping by hood_curve of
the image height at the left / right borders, tilted with the roll); a pixel is on the hood when its
centre lies on or below that edge (core/ego_mask.py's rule; ego_mask_spec() is that polygon).

random_camera(seed) samples all of it (module constants below give the ranges); CameraModel() is the
fixed camera every table uses: 1280x720, no roll, no distortion, no hood.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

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
    roll_deg: float = 0.0
    k1: float = 0.0                          # radial distortion (OpenCV), normalised coordinates
    k2: float = 0.0
    hood_height: float = 0.0                 # share of the image height under the hood's edge at cx; 0 = no hood
    hood_curve: float = 0.0                  # the edge drops this share of the height at the left / right border
    hood_color: tuple[int, int, int] = (0, 0, 0)   # BGR in daylight
    hood_gloss: float = 0.0                  # 0 matte (dashboard) .. 1 glossy paint reflecting the sky at its edge

    def __post_init__(self) -> None:
        # a camera read back from JSON (synth/dataset.py) has a list here: keep the camera hashable
        object.__setattr__(self, "hood_color", tuple(int(c) for c in self.hood_color))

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

    @property
    def roll(self) -> float:
        return math.radians(self.roll_deg)

    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    @property
    def has_hood(self) -> bool:
        return self.hood_height > 0.0

    @property
    def plain(self) -> bool:
        """A pinhole without hood: the renderer draws straight into the frame."""
        return not self.distorted and not self.has_hood

    def world_to_cam(self, pts: np.ndarray) -> np.ndarray:
        """(N,3) world X,Y,Z -> (N,3) camera x,y,z."""
        pts = np.asarray(pts, np.float64)
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        dy = pts[..., 1] - self.height_m
        out = np.empty(pts.shape, np.float64)
        out[..., 0] = pts[..., 0]
        out[..., 1] = -dy * c - pts[..., 2] * s
        out[..., 2] = -dy * s + pts[..., 2] * c
        if self.roll_deg:
            cr, sr = math.cos(self.roll), math.sin(self.roll)
            x, y = out[..., 0].copy(), out[..., 1].copy()
            out[..., 0] = x * cr + y * sr
            out[..., 1] = -x * sr + y * cr
        return out

    def project(self, cam_pts: np.ndarray) -> np.ndarray:
        """(N,3) camera points (z > 0) -> (N,2) pixel u, v (through the lens: NaN for rays outside its model)."""
        cam_pts = np.asarray(cam_pts, np.float64)
        z = cam_pts[..., 2]
        out = np.empty(cam_pts.shape[:-1] + (2,))
        if self.distorted:
            xd, yd = self.distort_normalized(cam_pts[..., 0] / z, cam_pts[..., 1] / z)
            out[..., 0] = self.cx + self.fx * xd
            out[..., 1] = self.cy + self.fy * yd
            return out
        out[..., 0] = self.cx + self.fx * cam_pts[..., 0] / z
        out[..., 1] = self.cy + self.fy * cam_pts[..., 1] / z
        return out

    def project_world(self, pts: np.ndarray) -> np.ndarray:
        return self.project(self.world_to_cam(pts))

    # -- lens -----------------------------------------------------------------------------
    def max_radius(self) -> float:
        """Largest undistorted radius the lens model maps one-to-one (where r (1 + k1 r^2 + k2 r^4) stops
        growing); inf without distortion or where it never stops."""
        return _max_radius(self.k1, self.k2)

    def distort_normalized(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised (x, y) -> distorted; NaN beyond max_radius()."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        r2 = x * x + y * y
        f = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        f = np.where(r2 <= self.max_radius() ** 2, f, np.nan)
        return x * f, y * f

    def undistort_normalized(self, xd: np.ndarray, yd: np.ndarray, iterations: int = 12
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Distorted normalised (x, y) -> undistorted (Newton on the radius; NaN past the model's reach)."""
        xd, yd = np.asarray(xd, np.float64), np.asarray(yd, np.float64)
        rd = np.hypot(xd, yd)
        if not self.distorted:
            return xd.copy(), yd.copy()
        k1, k2, rmax = self.k1, self.k2, self.max_radius()
        r = rd.copy()
        for _ in range(iterations):
            r2 = r * r
            g = r * (1 + k1 * r2 + k2 * r2 * r2) - rd
            dg = np.maximum(1 + 3 * k1 * r2 + 5 * k2 * r2 * r2, 0.05)
            r = np.clip(r - g / dg, 0.0, rmax if math.isfinite(rmax) else None)
        r2 = r * r
        reach = np.abs(r * (1 + k1 * r2 + k2 * r2 * r2) - rd) <= 1e-6 * np.maximum(rd, 1.0)
        scale = np.where(rd > 1e-12, r / np.maximum(rd, 1e-12), 1.0)
        scale = np.where(reach, scale, np.nan)
        return xd * scale, yd * scale

    def render_camera(self) -> "CameraModel":
        """The pinhole camera the renderer draws with: this camera without hood and, when distorted, without
        distortion and large enough (same fx, fy, shifted principal point) to hold every ray of the frame."""
        if self.plain:
            return self
        bare = replace(self, k1=0.0, k2=0.0, hood_height=0.0, hood_curve=0.0, hood_color=(0, 0, 0), hood_gloss=0.0)
        if not self.distorted:
            return bare
        u, v = self.undistorted_border()
        u0, v0 = math.floor(float(u.min())) - 2, math.floor(float(v.min())) - 2
        u1, v1 = math.ceil(float(u.max())) + 2, math.ceil(float(v.max())) + 2
        return replace(bare, width=u1 - u0 + 1, height=v1 - v0 + 1, cx=self.cx - u0, cy=self.cy - v0)

    def undistorted_border(self, step: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
        """The frame's outline (pixel edges, clockwise) in undistorted pixel coordinates of this camera."""
        w, h = self.width, self.height
        nx, ny = max(int(w / step), 2), max(int(h / step), 2)
        xs, ys = np.linspace(-0.5, w - 0.5, nx + 1), np.linspace(-0.5, h - 0.5, ny + 1)
        u = np.concatenate([xs, np.full(ny, w - 0.5), xs[::-1][1:], np.full(ny - 1, -0.5)])
        v = np.concatenate([np.full(nx + 1, -0.5), ys[1:], np.full(nx, h - 0.5), ys[::-1][1:-1]])
        xu, yu = self.undistort_normalized((u - self.cx) / self.fx, (v - self.cy) / self.fy)
        return self.cx + self.fx * xu, self.cy + self.fy * yu

    # -- horizon and ground ----------------------------------------------------------------
    def horizon_v(self) -> float:
        """Image row of the horizon (ground at infinity) at the principal point's column (pinhole)."""
        if self.roll_deg:
            return self.cy - self.fy * math.tan(self.pitch) / math.cos(self.roll)
        return self.cy - self.fy * math.tan(self.pitch)

    def horizon_rows(self) -> np.ndarray:
        """(W,) row of the horizon in each column (pinhole; tilted by the roll)."""
        xn = (np.arange(self.width, dtype=np.float64) - self.cx) / self.fx
        return self.cy + self.fy * (-math.tan(self.pitch) - xn * math.sin(self.roll)) / math.cos(self.roll)

    def ground_descent(self) -> np.ndarray:
        """(H,W) world downward component of each pixel's pinhole ray (x_n, y_n, 1): > 0 below the horizon."""
        xn = ((np.arange(self.width, dtype=np.float64) - self.cx) / self.fx)[None, :]
        yn = ((np.arange(self.height, dtype=np.float64) - self.cy) / self.fy)[:, None]
        y_unrolled = xn * math.sin(self.roll) + yn * math.cos(self.roll)
        return y_unrolled * math.cos(self.pitch) + math.sin(self.pitch)

    def ground_depth_rows(self, y_plane: float = 0.0) -> np.ndarray:
        """(H,) z-depth of the horizontal plane Y = y_plane seen in each row (inf above the horizon); no roll."""
        yn = (np.arange(self.height, dtype=np.float64) - self.cy) / self.fy
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        denom = yn * c + s  # ray's downward component per unit z
        h = self.height_m - y_plane
        with np.errstate(divide="ignore"):
            depth = np.where(denom > 1e-9, h / np.maximum(denom, 1e-12), np.inf)
        return depth.astype(np.float32)

    def ground_depth_map(self, y_plane: float = 0.0) -> np.ndarray:
        """(H,W) float32 z-depth of the plane Y = y_plane in each pixel of the pinhole image (inf above the horizon)."""
        if not self.roll_deg:
            return np.repeat(self.ground_depth_rows(y_plane)[:, None], self.width, axis=1)
        denom = self.ground_descent()
        with np.errstate(divide="ignore"):
            depth = np.where(denom > 1e-9, (self.height_m - y_plane) / np.maximum(denom, 1e-12), np.inf)
        return depth.astype(np.float32)

    # -- the ego vehicle's hood ----------------------------------------------------------------
    def hood_top(self) -> np.ndarray:
        """(W,) float row of the hood's edge per column (height when there is no hood)."""
        w, h = self.width, self.height
        if not self.has_hood:
            return np.full(w, float(h))
        x = (np.arange(w, dtype=np.float64) - self.cx) / (w / 2.0)
        tilt = -(np.arange(w) - self.cx) * math.tan(self.roll) * self.fy / self.fx   # as the horizon
        return h * (1.0 - self.hood_height) + self.hood_curve * h * x * x + tilt

    def hood_first_rows(self) -> np.ndarray:
        """(W,) int: the first row on the hood in each column (height where the column has none)."""
        return np.clip(np.ceil(self.hood_top()), 0, self.height).astype(np.int64)

    def hood_mask(self) -> np.ndarray:
        """(H,W) bool: pixels whose centre lies on or below the hood's edge."""
        return np.arange(self.height)[:, None] >= self.hood_first_rows()[None, :]

    def ego_mask_spec(self, points: int = 33) -> str:
        """The hood as core/ego_mask.py's "polygon:..." spec (fractions of the frame); "" without a hood."""
        if not self.has_hood:
            return ""
        from perception_nodes.core.ego_mask import polygon_spec

        top = self.hood_top()
        cols = np.linspace(0, self.width - 1, points)
        rows = np.interp(cols, np.arange(self.width), top)
        # pixel j spans [j - 0.5, j + 0.5]: as a fraction, x = (u + 0.5) / W (the core's pixel centres)
        xs = np.concatenate([[0.0], (cols[1:-1] + 0.5) / self.width, [1.0]])
        ys = np.clip((rows + 0.5) / self.height, 0.0, 1.0)
        return polygon_spec([*zip(xs.tolist(), ys.tolist()), (1.0, 1.0), (0.0, 1.0)])


@lru_cache(maxsize=64)
def _max_radius(k1: float, k2: float) -> float:
    """Smallest r > 0 where d/dr [r (1 + k1 r^2 + k2 r^4)] = 1 + 3 k1 s + 5 k2 s^2 = 0 (s = r^2)."""
    roots = [s.real for s in np.roots([5 * k2, 3 * k1, 1.0]) if abs(s.imag) < 1e-12 and s.real > 0] \
        if k2 else ([-1.0 / (3 * k1)] if k1 < 0 else [])
    return math.sqrt(min(roots)) if roots else math.inf


# ---------------------------------------------------------------------------------------
# the camera sampler
# ---------------------------------------------------------------------------------------
HFOV_DEG = (40.0, 100.0)            # horizontal field of view, edge to edge through the principal point
ASPECTS = (4 / 3, 16 / 10, 16 / 9, 2.0, 1242 / 375)   # common frames (CamVid, ..., KITTI's 3.3:1)
ASPECT_RANGE = (4 / 3, 1242 / 375)  # or log-uniform in between (40 % of cameras)
HEIGHT_M = (1.2, 2.0)               # mounting height
PITCH_DEG = (-2.0, 6.0)             # pitch (down), then clipped so that ...
HORIZON_SHARE = (0.2, 0.6)          # ... the horizon's row at cx lies in this share of the height
ROLL_SD_DEG, ROLL_MAX_DEG = 1.2, 4.0
PRINCIPAL_SD = (0.01, 0.02)         # principal point offset from the centre [share of width, height]
DISTORTED_SHARE = 0.5               # cameras with radial distortion:
K1_RANGE = (-0.30, 0.05)            #   k1 (barrel < 0; its magnitude grows with the field of view)
K2_SHARE = (0.0, 0.4)               #   k2 = this share of |k1| (barrel), so the edges stay plausible
MAX_CANVAS = 1.6                    #   the undistorted corners at most this far out (else |k| shrinks)
HOOD_SHARE = 0.5                    # cameras that see the ego vehicle's hood / dashboard:
HOOD_HEIGHT = (0.05, 0.28)          #   hood_height
HOOD_CURVE = (0.0, 0.10)            #   hood_curve (dashboards: flat, up to 0.02)
DASHBOARD_SHARE = 0.3               #   of the hoods, a dark matte dashboard
HOOD_PAINTS = [(200, 200, 200), (30, 30, 30), (90, 90, 95), (150, 150, 155), (40, 40, 160), (150, 70, 20),
               (40, 90, 40), (230, 230, 235), (40, 140, 200), (70, 50, 120), (20, 60, 110), (25, 25, 110)]


def _generator(rng: Any, salt: int) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    seed = [int(v) for v in rng] if isinstance(rng, (list, tuple)) else [int(rng)]
    return np.random.default_rng(seed + [salt])


CAMERA_SALT = 71   # random_camera(seed) draws from default_rng([seed, CAMERA_SALT])


def random_camera(rng: Any, width: int = 1280, min_height: int = 0) -> CameraModel:
    """A random camera (ranges: the module constants above), deterministic in rng (a numpy Generator, or a seed /
    list of seeds, salted). The frame is `width` wide at the sampled aspect (height = width / aspect), enlarged to
    be at least min_height tall. Square pixels; fx follows from the field of view through the lens."""
    g = _generator(rng, CAMERA_SALT)
    hfov = math.radians(g.uniform(*HFOV_DEG))
    aspect = float(g.choice(ASPECTS)) if g.random() < 0.6 else \
        math.exp(g.uniform(math.log(ASPECT_RANGE[0]), math.log(ASPECT_RANGE[1])))
    height_m = float(g.uniform(*HEIGHT_M))
    pitch = float(g.uniform(*PITCH_DEG))
    roll = float(np.clip(g.normal(0.0, ROLL_SD_DEG), -ROLL_MAX_DEG, ROLL_MAX_DEG))
    off_x, off_y = g.normal(0.0, PRINCIPAL_SD[0]), g.normal(0.0, PRINCIPAL_SD[1])
    distorted = g.random() < DISTORTED_SHARE
    k1_u, k2_u = g.random(), g.uniform(*K2_SHARE)
    hood, dashboard = g.random() < HOOD_SHARE, g.random() < DASHBOARD_SHARE
    hood_h, hood_c = g.uniform(*HOOD_HEIGHT), g.uniform(*HOOD_CURVE)
    paint = HOOD_PAINTS[int(g.integers(len(HOOD_PAINTS)))]
    jitter, gloss = g.normal(0.0, 8.0, 3), g.uniform(0.3, 1.0)
    grey = g.uniform(18, 50)

    w = int(width)
    h = max(int(round(w / aspect)), 2)
    if min_height and h < min_height:
        w, h = int(math.ceil(min_height * aspect)), int(min_height)
    k1 = k2 = 0.0
    if distorted:   # barrel grows with the field of view; narrow lenses may show a little pincushion
        wide = (math.degrees(hfov) - HFOV_DEG[0]) / (HFOV_DEG[1] - HFOV_DEG[0])
        if k1_u < 0.15 and wide < 0.4:
            k1 = K1_RANGE[1] * k1_u / 0.15
        else:
            k1 = K1_RANGE[0] * k1_u * (0.3 + 0.7 * wide)
            k2 = k2_u * abs(k1)
    cx, cy = w / 2.0 + off_x * w, h / 2.0 + off_y * h
    r_edge = math.tan(hfov / 2)
    for _ in range(12):   # shrink the distortion until the frame's corners are inside the lens model
        factor = 1 + k1 * r_edge ** 2 + k2 * r_edge ** 4
        if factor > 0.3 and r_edge < _max_radius(k1, k2):
            fx = (w / 2.0) / (r_edge * factor)
            cam = CameraModel(w, h, fx, fx, cx, cy, height_m, 0.0, roll, k1, k2)
            if not cam.distorted or _lens_ok(cam):
                break
        k1, k2 = k1 * 0.7, k2 * 0.7
    else:
        k1 = k2 = 0.0
        fx = (w / 2.0) / r_edge
    lo, hi = (math.degrees(math.atan((cy - share * h) / fx)) for share in HORIZON_SHARE[::-1])
    pitch = float(np.clip(pitch, lo, hi))
    cam = CameraModel(w, h, fx, fx, cx, cy, height_m, pitch, roll, k1, k2)
    if hood:
        # the hood's edge stays well below the horizon (its lowest row across the frame)
        room = 1.0 - (float(cam.horizon_rows().max()) / h) - 0.12
        hood_h = float(min(hood_h, max(room, 0.03)))
        color = (int(grey),) * 3 if dashboard else tuple(int(np.clip(c + j, 0, 255)) for c, j in zip(paint, jitter))
        cam = replace(cam, hood_height=hood_h, hood_curve=float(hood_c * (0.2 if dashboard else 1.0)),
                      hood_color=color, hood_gloss=0.05 if dashboard else float(gloss))
    return cam


def _lens_ok(cam: CameraModel) -> bool:
    """Every corner of the frame undistorts inside the model's one-to-one range, not too far out."""
    corners_u = np.array([-0.5, cam.width - 0.5, cam.width - 0.5, -0.5])
    corners_v = np.array([-0.5, -0.5, cam.height - 0.5, cam.height - 0.5])
    xd, yd = (corners_u - cam.cx) / cam.fx, (corners_v - cam.cy) / cam.fy
    xu, yu = cam.undistort_normalized(xd, yd)
    if not np.isfinite(xu).all():
        return False
    ru, rd = np.hypot(xu, yu), np.hypot(xd, yd)
    slope = 1 + 3 * cam.k1 * ru ** 2 + 5 * cam.k2 * ru ** 4
    return bool((ru <= MAX_CANVAS * rd).all() and (slope >= 0.3).all() and (ru * 1.05 <= cam.max_radius()).all())
