"""Rendering one instant of a World: ground pass, 3D props, lighting, sensor effects, ground truth."""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .. import classes as C
from . import lens
from . import models as M
from . import textures as T
from .camera import CameraModel
from .dice import Dice
from .raster import Canvas, Face, clip_polygon
from .types import LaneGT, ObjectGT, SynthFrame
from .world import CHUNK, GROUND_FAR, SIDE_Y, TERRAIN, VIEW_FAR, Prop, RoadFrame, Vehicle, World, light_state

MAX_OBJECTS = 254          # instance ids live in the high byte of the label buffer
PROP_FAR = 200.0          # roadside props beyond this arc length are not drawn
LANE_FAR = 120.0          # lane ground truth is sampled up to this arc length
MARK_W = 0.15
DOUBLE_GAP = 0.12  # a double centre line: each line this far from the boundary [m]


class Ctx:
    """Everything one frame's drawing functions share."""

    def __init__(self, world: World, t: float, cam: CameraModel) -> None:
        cfg = world.cfg
        self.world, self.cfg, self.t, self.cam = world, cfg, t, cam
        self.out_cam = cam        # the frame's camera (cam is the pinhole it is drawn with: render_camera())
        self.s_ego, self.v_ego, self.tau = world.ego_state(t)
        lateral = cfg.drift_amp * math.sin(2 * math.pi * t / 9.0 + cfg.drift_phase)
        self.road = RoadFrame(cfg, self.s_ego, lateral)
        self.canvas = Canvas(cam)
        self.amb = cfg.ambient
        self.gain = tuple(cfg.ambient * g for g in cfg.tint)
        self.fog_col = np.array(SKY[cfg.time_of_day][1], np.float32) * (0.9 if cfg.time_of_day == "day" else 0.8)
        self.fog = 0.0            # haze share of the object being drawn (set per object)
        self.night = cfg.time_of_day == "night"
        self.dark = cfg.time_of_day != "day"
        self.objects: list[dict] = []
        self.braking: dict[int, bool] = {}   # per-frame brake-light state of vehicles that have one

    def lit(self, color: tuple, shade: float = 1.0) -> tuple[int, int, int]:
        """Colour under the scene's light (ambient, white balance) and haze of the current object."""
        g, k, fc = self.gain, 1.0 - self.fog, self.fog_col
        return (int(min(255, color[0] * g[0] * shade * k + fc[0] * self.fog)),
                int(min(255, color[1] * g[1] * shade * k + fc[1] * self.fog)),
                int(min(255, color[2] * g[2] * shade * k + fc[2] * self.fog)))

    def set_fog(self, distance: float) -> None:
        self.fog = 1.0 - math.exp(-max(distance, 0.0) / self.cfg.fog_dist)

    def to_cam(self, pts: np.ndarray) -> np.ndarray:
        return self.cam.world_to_cam(pts)

    def add_object(self, **info) -> int:
        """Register an object's ground truth; its instance id (-1 once the 8-bit id space is full)."""
        if len(self.objects) >= MAX_OBJECTS:
            return -1
        self.objects.append(info)
        return len(self.objects) - 1


# ---------------------------------------------------------------------------------------
# sky and ground
# ---------------------------------------------------------------------------------------
SKY = {"day": ((235, 185, 130), (240, 225, 210)), "dusk": ((110, 70, 80), (90, 150, 235)),
       "night": ((28, 14, 8), (55, 42, 38))}


@lru_cache(maxsize=48)
def _sky_image(cam: CameraModel, tod: str, variant: int) -> np.ndarray:
    """Sky gradient with soft clouds (7 cached variants per camera and time of day), composed at
    1/8 resolution and upscaled: the sky is smooth, so this costs a few ms once."""
    top, hor = (np.array(c, np.float32) for c in SKY[tod])
    sh, sw = max(cam.height // 8, 8), max(cam.width // 8, 8)
    hv = cam.horizon_v() * sh / cam.height
    if cam.roll_deg:   # the gradient follows the tilted horizon
        hv_cols = np.interp((np.arange(sw) + 0.5) * cam.width / sw - 0.5, np.arange(cam.width),
                            cam.horizon_rows()) * sh / cam.height
        f = np.clip((np.arange(sh)[:, None] - (hv_cols[None, :] - sh * 0.6)) / (sh * 0.6), 0, 1)[..., None]
        hv = float(hv_cols.min())
    else:
        f = np.clip((np.arange(sh) - (hv - sh * 0.6)) / (sh * 0.6), 0, 1)[:, None, None]
    sky = np.broadcast_to(top * (1 - f) + hor * f + (variant - 3) * 4.0, (sh, sw, 3)).copy()
    rng = np.random.default_rng([variant, len(tod)])
    cover = variant / 6.0   # 0 clear .. 1 cloudy
    if cover > 0.1:
        alpha = np.zeros((sh, sw), np.float32)
        for _ in range(int(4 + 30 * cover)):
            cx, cy = rng.uniform(0, sw), rng.uniform(0, max(hv, 2))
            ax, ay = rng.uniform(sw * 0.04, sw * 0.18), rng.uniform(sh * 0.02, sh * 0.06)
            cv2.ellipse(alpha, (int(cx), int(cy)), (int(ax), int(ay)), 0, 0, 360, float(rng.uniform(0.4, 1.0)), -1)
        alpha = np.clip(cv2.GaussianBlur(alpha, (0, 0), max(sw / 60, 1.0)) * cover, 0, 0.85)[..., None]
        cloud = np.array({"day": (245, 245, 245), "dusk": (140, 150, 190), "night": (50, 45, 45)}[tod], np.float32)
        sky = sky * (1 - alpha) + cloud * alpha
    return cv2.resize(sky.clip(0, 255).astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)


def draw_sky(ctx: Ctx) -> None:
    cv = ctx.canvas
    np.copyto(cv.image, _sky_image(ctx.cam, ctx.cfg.time_of_day, ctx.world.seed % 7))
    cv.label.fill(C.SKY)


def _ground_poly(ctx: Ctx, ds: np.ndarray, la, lb, y: float) -> np.ndarray:
    a = ctx.road.point(ds, la, y)
    b = ctx.road.point(ds[::-1], lb if np.isscalar(lb) else lb[::-1], y)
    pts = ctx.to_cam(np.concatenate([a, b]))
    pts = clip_polygon(pts, 2, 0.3)
    return ctx.cam.project(pts) if len(pts) >= 3 else np.zeros((0, 2))


def _fill(img: np.ndarray, uv: np.ndarray, value) -> None:
    if len(uv) >= 3:
        pts = np.clip(np.round(uv * 8), -(1 << 26), 1 << 26).astype(np.int32)
        cv2.fillPoly(img, [pts], value, cv2.LINE_8, shift=3)


@lru_cache(maxsize=8)
def _ground_depth(cam: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Full-frame z-depth of the road plane and of the raised (kerb height) plane."""
    if cam.roll_deg:
        return cam.ground_depth_map(0.0), cam.ground_depth_map(SIDE_Y)
    size = (cam.width, cam.height)
    d0 = cv2.resize(cam.ground_depth_rows(0.0)[:, None], size, interpolation=cv2.INTER_NEAREST)
    d1 = cv2.resize(cam.ground_depth_rows(SIDE_Y)[:, None], size, interpolation=cv2.INTER_NEAREST)
    return d0, d1


def draw_ground(ctx: Ctx) -> None:
    cfg, world, cam, cv = ctx.cfg, ctx.world, ctx.cam, ctx.canvas
    hv = cam.horizon_v()
    first = max(int(math.floor(hv)) + 1, 0)
    ds = np.concatenate([[-2.0], np.geomspace(1.0, GROUND_FAR, 70)])
    below = None   # rolled camera: the pixels below the tilted horizon
    if cam.roll_deg:
        below = np.isfinite(_ground_depth(cam)[0])
        rows_below = np.flatnonzero(below.any(axis=1))
        first = int(rows_below[0]) if len(rows_below) else cam.height
        cv.image[below] = ctx.lit(cfg.terrain_color)
        cv.label[below] = TERRAIN
    elif first < cam.height:
        cv2.rectangle(cv.image, (0, first), (cam.width, cam.height), ctx.lit(cfg.terrain_color), -1)
        cv.label[first:] = TERRAIN
    rl, rr = world.road_left, world.road_right
    for side, width in ((-1, cfg.sidewalk_l), (1, cfg.sidewalk_r)):
        if width > 0:
            inner = rl if side < 0 else rr
            uv = _ground_poly(ctx, ds, inner, inner + side * width, SIDE_Y)
            _fill(cv.image, uv, ctx.lit(cfg.sidewalk_color))
            _fill(cv.label, uv, C.SIDEWALK)
            if cfg.paving:
                _draw_paving(ctx, inner, inner + side * width)
            kerb = _ground_poly(ctx, ds, inner, inner + side * 0.25, SIDE_Y)
            _fill(cv.image, kerb, ctx.lit(cfg.sidewalk_color, 1.2))
    road = _ground_poly(ctx, ds, rl, rr, 0.0)
    _fill(cv.image, road, ctx.lit(cfg.road_color))
    _fill(cv.label, road, C.ROAD)
    if cfg.tracks:   # worn, darker wheel paths in every lane
        ds_t = np.geomspace(1.0, 200.0, 30)
        dark = ctx.lit(cfg.road_color, cfg.track_shade)
        for lane in range(cfg.n_lanes):
            c = world.lane_centre(lane)
            for off in (-0.85, 0.85):
                _fill(cv.image, _ground_poly(ctx, ds_t, c + off - 0.3, c + off + 0.3, 0.0), dark)
    draw_cross_streets(ctx)
    draw_markings(ctx)
    draw_crosswalks(ctx)
    draw_shadows(ctx)
    _ground_haze(ctx, first, below)
    if ctx.night:  # the ego's low beams light the road ahead
        cv2.multiply(cv.image, _headlight_gain(cam), dst=cv.image, scale=1 / 64.0)
    d0, d1 = _ground_depth(cam)
    if below is not None:
        np.copyto(cv.depth, d1, where=below)
        np.copyto(cv.depth, d0, where=below & (cv.label == C.ROAD))
    elif first < cam.height:
        rows = slice(first, cam.height)
        np.copyto(cv.depth[rows], d1[rows])
        np.copyto(cv.depth[rows], d0[rows], where=cv.label[rows] == C.ROAD)


PAVING_FAR = 40.0  # paving joints are drawn up to this distance [m]; beyond they blur into the slab colour


def _draw_paving(ctx: Ctx, lat_a: float, lat_b: float) -> None:
    """Darker joints of square slabs (cfg.paving m) on the sidewalk between lat_a and lat_b, fixed to the ground."""
    cfg, image = ctx.cfg, ctx.canvas.image
    tile, joint = cfg.paving, ctx.lit(cfg.sidewalk_color, 0.8)
    lo, hi = min(lat_a, lat_b), max(lat_a, lat_b)
    ds_along = np.geomspace(1.0, PAVING_FAR, 24)
    segments = [(ds_along, np.full_like(ds_along, lat)) for lat in np.arange(lo + tile, hi, tile)]
    first = math.ceil((ctx.s_ego + 1.0) / tile) * tile - ctx.s_ego
    for d in np.arange(first, PAVING_FAR, tile):
        segments.append((np.full(2, d), np.array([lo, hi])))
    for ds, lat in segments:
        pts = ctx.to_cam(ctx.road.point(ds, lat, SIDE_Y))
        pts = pts[pts[:, 2] > 0.3]
        if len(pts) >= 2:
            uv = np.clip(np.round(ctx.cam.project(pts) * 8), -(1 << 26), 1 << 26).astype(np.int32)
            cv2.polylines(image, [uv], False, joint, 1, cv2.LINE_8, shift=3)


def _ground_haze(ctx: Ctx, first: int, below: np.ndarray | None = None) -> None:
    """Blend the ground towards the haze colour by its per-row distance (rows near the horizon).

    Rows are grouped by their haze share quantised to 1/32, one OpenCV blend per group. A rolled camera
    (below: its ground pixels) blends each pixel by its own distance."""
    cam = ctx.cam
    if first >= cam.height:
        return
    if below is not None:
        d = _ground_depth(cam)[0][first:].astype(np.float64)
        k = np.where(below[first:], np.round((1.0 - np.exp(-d / ctx.cfg.fog_dist)) * 32) / 32.0, 0.0)[..., None]
        img = ctx.canvas.image[first:]
        img[:] = np.clip(img * (1.0 - k) + ctx.fog_col[None, None, :] * k + 0.5, 0, 255).astype(np.uint8)
        return
    d = cam.ground_depth_rows(0.0)[first:].astype(np.float64)
    q = np.round((1.0 - np.exp(-d / ctx.cfg.fog_dist)) * 32).astype(int)
    rows = np.flatnonzero(q > 0)
    if len(rows) == 0:
        return
    fog = _fog_image(cam, tuple(int(c) for c in ctx.fog_col))
    img = ctx.canvas.image
    edges = np.flatnonzero(np.diff(q[:rows[-1] + 1])) + 1   # q falls monotonically away from the horizon
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [rows[-1] + 1]])
    for a, b in zip(starts, ends):
        k = q[a] / 32.0
        if k <= 0:
            continue
        r0, r1 = first + a, first + b
        cv2.addWeighted(img[r0:r1], 1.0 - k, fog[r0:r1], k, 0.0, dst=img[r0:r1])


@lru_cache(maxsize=16)
def _fog_image(cam: CameraModel, color: tuple[int, int, int]) -> np.ndarray:
    img = np.empty((cam.height, cam.width, 3), np.uint8)
    img[:] = color
    return img


def _paint(ctx: Ctx, color: tuple) -> tuple[int, int, int]:
    """Road paint of `color`, faded towards the road surface by the scene's wear, lit."""
    cfg = ctx.cfg
    return ctx.lit(tuple(m * (1 - cfg.wear) + r * cfg.wear for m, r in zip(color, cfg.road_color)))


def draw_markings(ctx: Ctx) -> None:
    cfg, world, cv = ctx.cfg, ctx.world, ctx.canvas
    mark_col = _paint(ctx, cfg.marking_color)
    ds_solid = np.geomspace(1.0, 250.0, 40)
    for j, kind in enumerate(cfg.markings):
        if kind == "none":
            continue
        lat = world.lane_boundary(j)
        centre = cfg.bidirectional and j == cfg.n_lanes // 2
        col = _paint(ctx, cfg.centre_color) if centre else \
            _paint(ctx, cfg.left_edge_color) if j == 0 and cfg.left_edge_color is not None else mark_col
        if kind == "solid":
            offsets = (-DOUBLE_GAP, DOUBLE_GAP) if centre and cfg.double_centre else (0.0,)
            for off in offsets:
                _fill(cv.image, _ground_poly(ctx, ds_solid, lat + off - MARK_W / 2, lat + off + MARK_W / 2, 0.0),
                      col)
            continue
        period = cfg.dash_len + cfg.dash_gap
        k = np.arange(math.floor((ctx.s_ego + 1.0) / period), math.ceil((ctx.s_ego + 160.0) / period))
        a = np.maximum(k * period - ctx.s_ego, 1.0)
        b = k * period - ctx.s_ego + cfg.dash_len
        keep = b > a
        if not keep.any():
            continue
        a, b = a[keep], b[keep]
        # all dashes of the line in one transform: 3 samples along each edge, left then right
        ds = a[:, None] + (b - a)[:, None] * np.array([0.0, 0.5, 1.0])[None, :]
        ds6 = np.concatenate([ds, ds[:, ::-1]], axis=1)
        lat6 = np.array([-1, -1, -1, 1, 1, 1], np.float64) * (MARK_W / 2) + lat
        pts = ctx.to_cam(ctx.road.point(ds6.ravel(), np.tile(lat6, len(a)), 0.0))
        uv = ctx.cam.project(pts).reshape(len(a), 6, 2)
        polys = np.clip(np.round(uv * 8), -(1 << 26), 1 << 26).astype(np.int32)
        cv2.fillPoly(cv.image, list(polys), col, cv2.LINE_8, shift=3)


def draw_crosswalks(ctx: Ctx) -> None:
    world, cv = ctx.world, ctx.canvas
    col = ctx.lit((220, 220, 220))
    for prop in visible_props(ctx, ("crosswalk",)):
        ds0 = prop.s - ctx.s_ego
        if ds0 < -6 or ds0 > 150:
            continue
        ds = np.array([ds0, ds0 + prop.params["width"]])
        lat = world.road_left + 0.3
        while lat < world.road_right - 0.6:
            _fill(cv.image, _ground_poly(ctx, ds, lat, lat + 0.5, 0.0), col)
            lat += 1.0
        stop = np.array([ds0 - 1.5, ds0 - 1.1])
        first = ctx.cfg.n_lanes // 2 if ctx.cfg.bidirectional else 0
        _fill(cv.image, _ground_poly(ctx, stop, world.lane_boundary(first), world.lane_boundary(ctx.cfg.n_lanes), 0.0),
              col)


def draw_shadows(ctx: Ctx) -> None:
    """Dark contact patches under vehicles (so the road under a car is not lit like open road)."""
    for v, ds in ctx.vehicle_poses:
        ds_lo = ds - 0.15
        uv = _ground_poly(ctx, np.array([ds_lo, ds_lo + v.length + 0.3]), v.lat - 1.0, v.lat + 1.0, 0.0)
        _fill(ctx.canvas.image, uv, ctx.lit(ctx.cfg.road_color, 0.45))


# ---------------------------------------------------------------------------------------
# 3D props
# ---------------------------------------------------------------------------------------
def _local_to_world(origin: np.ndarray, yaw: float, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(pts)
    out[..., 0] = origin[0] + pts[..., 0] * c + pts[..., 2] * s
    out[..., 1] = origin[1] + pts[..., 1]
    out[..., 2] = origin[2] - pts[..., 0] * s + pts[..., 2] * c
    return out


FACE_DEF = {   # name -> (corner indices into the 8 box corners, local normal)
    "rear": ((0, 1, 3, 2), (0, 0, -1)), "front": ((4, 5, 7, 6), (0, 0, 1)),
    "left": ((0, 4, 6, 2), (-1, 0, 0)), "right": ((1, 5, 7, 3), (1, 0, 0)),
    "top": ((2, 3, 7, 6), (0, 1, 0)),
}
SHADE = {"rear": 1.0, "front": 1.0, "left": 0.8, "right": 0.8, "top": 1.15}


def _corners(b: M.Box) -> np.ndarray:
    return np.array([[x, y, z] for z in (b.z0, b.z1) for y in (b.y0, b.y1) for x in (b.x0, b.x1)], np.float64)


def _box_geometry(b: M.Box) -> tuple[np.ndarray, dict]:
    """Local points of a box (8 corners, then every layer's 4 corners) and, per face, the index
    range of its layers in that array; cached on the box (its shape never changes)."""
    geo = getattr(b, "_geo", None)
    if geo is not None:
        return geo
    corners = _corners(b)
    pts = [corners]
    ranges = {}
    n = 8
    for name, (idx, _) in FACE_DEF.items():
        q = corners[list(idx)]
        layers = b.layers.get(name, ())
        for (s0, t0, s1, t1), _, _ in layers:
            pts.append(np.array([q[0] + u * (q[1] - q[0]) + v * (q[3] - q[0])
                                 for u, v in ((s0, t0), (s1, t0), (s1, t1), (s0, t1))]))
        ranges[name] = (n, n + 4 * len(layers))
        n += 4 * len(layers)
    geo = (np.concatenate(pts), ranges)
    b._geo = geo
    return geo


def draw_box(ctx: Ctx, b: M.Box, origin: np.ndarray, yaw: float, cls: int, inst: int,
             textures: dict | None = None, emissive_on: bool = False, detail: bool = True,
             batches: dict | None = None, shop_band: tuple | None = None, tops: bool = True) -> None:
    """Draw the camera-facing faces of a box placed at origin (world) with heading yaw.

    detail=False drops the painted layers, tops=False the top face (far, small objects: a sliver)."""
    local, ranges = _box_geometry(b)
    if not detail:
        local = local[:8]
    world = _local_to_world(origin, yaw, local)
    cam_pts = ctx.to_cam(world)
    cz = cam_pts[:8, 2]
    if cz.max() < 0.3:
        return
    if cz.min() > 0.3:  # whole box in front: cull off-screen and sub-pixel boxes cheaply
        uv = ctx.cam.project(cam_pts[:8])
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        if hi[0] < 0 or hi[1] < 0 or lo[0] > ctx.cam.width or lo[1] > ctx.cam.height:
            return
        if max(hi[0] - lo[0], hi[1] - lo[1]) < 0.7:
            return
    cam_pos = (0.0, ctx.cam.height_m, 0.0)
    c, s = math.cos(yaw), math.sin(yaw)
    corners = world[:8]
    for name, (idx, nrm) in FACE_DEF.items():
        if name == "top" and (not (b.top and tops) or corners[2, 1] >= ctx.cam.height_m):
            continue
        n_w = (nrm[0] * c + nrm[2] * s, nrm[1], -nrm[0] * s + nrm[2] * c)
        p0 = corners[idx[0]]
        p2 = corners[idx[2]]
        mid = (p0 + p2) * 0.5
        if n_w[0] * (cam_pos[0] - mid[0]) + n_w[1] * (cam_pos[1] - mid[1]) + n_w[2] * (cam_pos[2] - mid[2]) <= 0:
            continue
        cam_quad = cam_pts[list(idx)]
        tex = textures.get(name) if textures else None
        layers = []
        if detail:
            r0, _ = ranges[name]
            for k, (_, col, emissive) in enumerate(b.layers.get(name, ())):
                cam_poly = cam_pts[r0 + 4 * k:r0 + 4 * k + 4]
                lit_lamp = emissive and emissive_on
                lcol = shop_band if shop_band is not None else _emit(col) if lit_lamp else ctx.lit(col, SHADE[name])
                layers.append((cam_poly, lcol))
                if lit_lamp and ctx.dark:
                    size = float(np.linalg.norm(cam_poly[1] - cam_poly[0]))
                    ctx.points_glow.append((cam_poly.mean(axis=0), max(0.08, 0.6 * size), _emit(col)))
        if tex is not None:  # texture corners: top-left, top-right, bottom-right, bottom-left
            cam_quad = cam_quad[[3, 2, 1, 0]]
        face_batches = []
        for quads, col in (batches or {}).get(name, ()):
            if len(quads):
                w = _local_to_world(origin, yaw, quads.reshape(-1, 3))
                face_batches.append((ctx.to_cam(w).reshape(-1, 4, 3), col))
        ctx.canvas.draw(Face(cam_quad, ctx.lit(b.color, SHADE[name]), cls, inst, layers, tex, opaque_texture=True,
                             batches=face_batches))


def _emit(col: tuple) -> tuple[int, int, int]:
    """Colour of a lit lamp: saturated and bright regardless of the ambient light."""
    m = max(max(col), 1)
    return tuple(int(min(255, 30 + v * 255 / m)) for v in col)


VEHICLE_CLS = {"car": C.CAR, "bus": C.BUS, "truck": C.TRUCK}


def vehicle_poses(ctx: Ctx) -> list[tuple[Vehicle, float]]:
    """(vehicle, arc length of its rear) at time t, dropping overlaps within a lane."""
    t, cruise = ctx.t, ctx.cfg.ego_speed
    poses = []
    for v in ctx.world.vehicles:
        if v.lead:   # closes in and falls back while the ego rolls; waits with it at red lights
            dmin, dmax = 5.0, 80.0
            u0 = (1 - (v.ds0 - dmin) / (dmax - dmin)) / 2
            u = (ctx.tau / v.lead_period + u0) % 1.0
            near = dmin + (dmax - dmin) * abs(1 - 2 * u)
            # brake lights while it slows down (the ego closes in), and while waiting at a red light
            ctx.braking[v.track_id] = u < 0.25 or ctx.v_ego < 0.5
        else:        # own absolute speed (v_rel is relative to the ego's cruise speed)
            near = (v.ds0 + (v.v_rel + cruise) * t - ctx.s_ego + 40.0) % 200.0 - 40.0
        poses.append((v, near, near))   # near end of the body (front of oncoming vehicles)
    poses.sort(key=lambda p: abs(p[2]))
    kept: list[tuple[Vehicle, float]] = []
    for v, rear, near in poses:
        if any(abs(v.lat - o.lat) < 2.0 and rear < r + o.length + 1.0 and r < rear + v.length + 1.0 for o, r in kept):
            continue
        kept.append((v, rear))
    return kept


def draw_vehicle(ctx: Ctx, v: Vehicle, rear: float) -> None:
    near_ds = rear
    if near_ds > VIEW_FAR or rear + v.length < -5:
        return
    yaw = ctx.road.yaw(rear + v.length / 2) + (math.pi if v.oncoming else 0.0)
    origin = ctx.road.point(rear + v.length if v.oncoming else rear, v.lat, 0.0)[0]
    face_z = v.length if v.oncoming else 0.0   # local z of the face nearest to the ego
    braking = ctx.braking.get(v.track_id, v.braking) and not v.oncoming
    _draw_vehicle_at(ctx, v, origin, yaw, (0.0, v.height / 2, face_z), braking)


def _draw_vehicle_at(ctx: Ctx, v: Vehicle, origin: np.ndarray, yaw: float, near_local: tuple, braking: bool) -> None:
    """Register the vehicle's ground truth (distance: camera z of near_local) and draw its boxes."""
    near_face = ctx.to_cam(_local_to_world(origin, yaw, np.array([near_local], np.float64)))[0]
    inst = ctx.add_object(category=C.CATEGORY_VEHICLE, label="vehicle", kind=v.kind, track_id=v.track_id,
                          distance=float(near_face[2]))
    lights_on = (ctx.dark or braking) and not v.kerb   # cars parked at the kerb: lamps off
    px = ctx.cam.fx * 2.0 / max(near_face[2], 0.3)   # on-screen width of the vehicle [px]
    if px < 16:   # level of detail: one box of the full silhouette with its lamps
        draw_box(ctx, _lod_box(v), origin, yaw, VEHICLE_CLS[v.kind], inst, emissive_on=lights_on, detail=px >= 6)
        return
    for b in v.boxes:
        if px < 24 and b.color == M.TYRE:   # level of detail: no separate axles when small
            continue
        draw_box(ctx, b, origin, yaw, VEHICLE_CLS[v.kind], inst, emissive_on=lights_on, detail=px >= 8,
                 tops=px >= 40)


def draw_cross_vehicle(ctx: Ctx, p: Prop) -> None:
    """Cross traffic at a signalised junction: waits beside the road, crosses while the ego's light
    is red (seen from the side)."""
    ds = p.s - ctx.s_ego
    if ds < 3.0 or ds > VIEW_FAR:
        return
    v, direction = p.params["vehicle"], p.params["dir"]
    cycle = (ctx.t + p.params["phase"]) % 20.0
    run = max(cycle - 12.0, 0.0)   # seconds into the ego's red phase
    x = -38.0 + p.params["offset"] + 9.5 * run          # front position along the cross street
    lat = x * direction
    yaw = ctx.road.yaw(ds) + direction * math.pi / 2
    origin = ctx.road.point(ds, lat - direction * v.length, 0.0)[0]   # rear of the vehicle
    side = v.boxes[0].x1 if direction > 0 else v.boxes[0].x0          # its flank that faces the ego
    _draw_vehicle_at(ctx, v, origin, yaw, (side, v.height / 2, v.length / 2), False)


def draw_cross_streets(ctx: Ctx) -> None:
    """Asphalt of the side streets at junctions (drawn under the main road's markings)."""
    cv = ctx.canvas
    col = ctx.lit(ctx.cfg.road_color)
    for a, b in ctx.cross:
        lo, hi = a - ctx.s_ego, b - ctx.s_ego
        if hi < 1.0 or lo > 250.0:
            continue
        poly = _ground_poly(ctx, np.linspace(max(lo, 1.0), hi, 3), -60.0, 60.0, 0.0)
        _fill(cv.image, poly, col)
        _fill(cv.label, poly, C.ROAD)


def _outside_cross(ctx: Ctx, a: float, b: float) -> list[tuple[float, float]]:
    """Parts of the absolute arc interval [a, b] that do not overlap a side street."""
    parts = [(a, b)]
    for c0, c1 in ctx.cross:
        nxt = []
        for lo, hi in parts:
            if hi <= c0 - 1.0 or lo >= c1 + 1.0:
                nxt.append((lo, hi))
                continue
            if lo < c0 - 1.0:
                nxt.append((lo, c0 - 1.0))
            if hi > c1 + 1.0:
                nxt.append((c1 + 1.0, hi))
        parts = nxt
    return parts


def _lod_box(v: Vehicle) -> M.Box:
    """Single box standing in for a far vehicle (cached on the vehicle)."""
    box = getattr(v, "_lod", None)
    if box is None:
        body = v.boxes[0]
        lamps = {k: [layer for layer in body.layers.get(k, ()) if layer[2]] for k in ("rear", "front")}
        box = M.Box(body.x0, body.x1, 0.15, v.height * 0.92, 0.0, v.length, body.color, lamps)
        v._lod = box
    return box


def visible_props(ctx: Ctx, kinds: tuple[str, ...]) -> list[Prop]:
    # walkers drift up to ~2 m/s from the chunk they were generated in; buildings reach 40 m back
    c0 = int(math.floor((ctx.s_ego - 50.0 - 2.0 * ctx.t) / CHUNK))
    c1 = int(math.floor((ctx.s_ego + PROP_FAR) / CHUNK))
    out = []
    for idx in range(c0, c1 + 1):
        out.extend(p for p in ctx.world.chunk(idx) if p.kind in kinds)
    ctx.world.forget_chunks_before(c0 - 2)   # long drives: keep memory bounded
    return out


def draw_building(ctx: Ctx, p: Prop) -> None:
    for a, b in _outside_cross(ctx, p.s, p.s + p.params["length"]):
        _draw_building_part(ctx, p, a - ctx.s_ego, b - ctx.s_ego)


def _draw_building_part(ctx: Ctx, p: Prop, lo_ds: float, hi_ds: float) -> None:
    """The building's block between arc lengths lo_ds and hi_ds (relative), windows anchored to
    the building's real start."""
    ds0 = p.s - ctx.s_ego
    side = p.params["side"]
    lo, hi = max(lo_ds, 1.0), min(hi_ds, 200.0)
    if hi - lo < 1.0 or ctx.cam.fy * p.params["height"] / lo < 1.0:
        return
    yaw = ctx.road.yaw((lo + hi) / 2)
    origin = ctx.road.point(lo, p.lat, 0.0)[0]
    depth, height, style = p.params["depth"], p.params["height"], p.params["style"]
    x0, x1 = (0.0, depth) if side > 0 else (-depth, 0.0)
    b = M.Box(x0, x1, 0.0, height, 0.0, hi - lo, STYLE_COLORS[style], {
        "left" if side > 0 else "right": [((0.0, 0.0, 1.0, 3.0 / height), STYLE_COLORS[style], False)]})
    fy_px = ctx.cam.fy * 3.2 / max(lo, 1.0)   # on-screen height of a floor at the near end
    batches = {}
    if fy_px > 2.5:   # window grid anchored to the building's real start (no swimming when cut)
        face_x = x0 if side > 0 else x1
        batches["left" if side > 0 else "right"] = _window_batches(ctx, p, ds0 - lo, hi - lo, face_x, "side")
        if abs(lo - lo_ds) < 1e-6 and lo_ds == ds0:
            batches["rear"] = _window_batches(ctx, p, 0.0, depth, x0, "front")
    draw_box(ctx, b, origin, yaw, C.BUILDING, -1, batches=batches, shop_band=ctx.lit(STYLE_COLORS[style], 0.55))


def _window_batches(ctx: Ctx, p: Prop, start: float, extent: float, fixed: float, kind: str
                    ) -> list[tuple[np.ndarray, tuple[int, int, int]]]:
    """Window quads (local box coordinates) of a facade: 'side' runs along z from `start` (the
    building's true start, may be < 0 when cut) and keeps windows inside [0, extent]; 'front' is
    the face across the road at z = 0, x from `fixed`."""
    grid = _window_grid(p, kind)
    if grid is None:
        return []
    quads, lit = grid
    if kind == "side":
        quads = quads + (fixed, 0.0, start)
        z = quads[:, :, 2]
        keep = (z.min(axis=1) >= 0.0) & (z.max(axis=1) <= extent + 1e-6)
        quads, lit = quads[keep], lit[keep]
    else:
        quads = quads + (fixed, 0.0, 0.0)
    style = p.params["style"]
    glass = ctx.lit((70, 60, 50), 1.3 if style % 3 == 0 else 1.0)
    if not ctx.night:
        return [(quads, glass)]
    return [(quads[~lit], glass), (quads[lit], (110, 190, 235))]


def _window_grid(p: Prop, kind: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Window quads of a facade relative to its start / edge, and which are lit at night
    (cached per building: the grid never changes)."""
    key = "_win_" + kind
    if key in p.params:
        return p.params[key]
    height = p.params["height"]
    floors = max(1, int(height / 3.2))
    total = p.params["length"] if kind == "side" else p.params["depth"]
    bays = max(1, int(total / 3.5))
    bw, fh = total / bays, height / floors
    if floors < 2:
        p.params[key] = None
        return None
    A, F = np.meshgrid(np.arange(bays) * bw + 0.2 * bw, np.arange(1, floors))   # ground floor: shop band
    A, F = A.ravel(), F.ravel()
    y0, y1 = F * fh + 0.25 * fh, F * fh + 0.75 * fh
    s0, s1 = A, A + 0.6 * bw
    quads = np.zeros((len(A), 4, 3))
    along = 2 if kind == "side" else 0
    quads[:, :, along] = np.stack([s0, s1, s1, s0], 1)
    quads[:, :, 1] = np.stack([y0, y0, y1, y1], 1)
    lit = (np.arange(len(A)) * 2654435761 + int(p.s * 10) * 97 + p.params["style"]) % 10 < 3
    p.params[key] = (quads, lit)
    return p.params[key]


STYLE_COLORS = [(170, 180, 190), (120, 130, 150), (90, 100, 140), (200, 200, 205), (140, 150, 150), (80, 90, 110),
                (160, 170, 200), (110, 110, 115), (180, 160, 140), (70, 80, 90), (150, 120, 100), (190, 200, 215)]


_BLOB_TABLE = np.random.default_rng(777).uniform(0.75, 1.1, (128, 14))
_BLOB_ANGLES = {n: np.linspace(0, 2 * math.pi, n, endpoint=False) for n in (10, 14)}


def _blob(cx: float, cy: float, r: float, rng, n: int = 14) -> np.ndarray:
    """Irregular round polygon (a tree crown part): radii from a fixed table row chosen by rng."""
    a = _BLOB_ANGLES[n]
    rr = r * _BLOB_TABLE[rng.integers(len(_BLOB_TABLE)), :n]
    return np.stack([cx + rr * np.cos(a), cy + rr * np.sin(a) * 0.9], 1)


def _billboard(ctx: Ctx, ds: float, lat: float, pts2d: list[tuple[np.ndarray, tuple]], width: float, height: float,
               cls: int, inst: int, y0: float = 0.0) -> None:
    """Vertical plane across the road at ds; pts2d are (x right, y up) polygons in metres."""
    origin = ctx.road.point(ds, lat, y0)[0]
    yaw = ctx.road.yaw(ds)
    flat = np.concatenate([p for p, _ in pts2d])
    (x0, y0b), (x1, y1b) = flat.min(axis=0), flat.max(axis=0)   # outline: bounding rectangle of the layers
    outline2 = np.array([[x0, y0b], [x1, y0b], [x1, y1b], [x0, y1b]])
    flat = np.concatenate([outline2, flat])
    local = np.zeros((len(flat), 3))
    local[:, :2] = flat
    cam_pts = ctx.to_cam(_local_to_world(origin, yaw, local))
    layers, k = [], 4
    for p, col in pts2d:  # split the one transformed array back into polygons
        layers.append((cam_pts[k:k + len(p)], col))
        k += len(p)
    ctx.canvas.draw(Face(cam_pts[:4], (0, 0, 0), cls, inst, layers, mask_layers=True))


def _tree_shape(p: Prop) -> list[tuple[np.ndarray, float]]:
    """Trunk and crown blobs of a tree in its billboard plane (cached: fixed per tree)."""
    shape = p.params.get("_shape")
    if shape is None:
        h, r = p.params["height"], p.params["crown"]
        rng = Dice(p.params["seed"])
        trunk = np.array([[-0.13, 0.0], [0.13, 0.0], [0.1, h - r], [-0.1, h - r]])
        shape = [(trunk, -1.0), (_blob(0, h - r, r, rng), 1.0)]
        for _ in range(3):
            shape.append((_blob(rng.uniform(-r / 2, r / 2), h - r + rng.uniform(-r / 2, r / 2), r * 0.45, rng, 10),
                          float(rng.uniform(0.65, 1.25))))
        p.params["_shape"] = shape
    return shape


def draw_tree(ctx: Ctx, p: Prop) -> None:
    ds = p.s - ctx.s_ego
    if ds < 1.5 or ds > 200 or ctx.cam.fx * p.params["crown"] / ds < 0.5:   # sub-pixel: skip
        return
    if any(c0 - 1.0 < p.s < c1 + 1.0 for c0, c1 in ctx.cross):   # not in a side street
        return
    h, r = p.params["height"], p.params["crown"]
    greens = [(40, 110, 60), (30, 90, 45), (50, 130, 80), (35, 100, 90)]
    g = greens[p.params["shade"]]
    shape = _tree_shape(p)
    if ctx.cam.fx * r / ds < 4:   # far: trunk and one crown blob
        shape = shape[:2]
    layers = [(poly, ctx.lit((40, 60, 80)) if shade < 0 else ctx.lit(g, shade)) for poly, shade in shape]
    _billboard(ctx, ds, p.lat, layers, 2 * r + 1, h + r, C.VEGETATION, -1, SIDE_Y)


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def draw_lamp(ctx: Ctx, p: Prop) -> None:
    """Street lamp: pole, arm over the road and lamp head, all in one plane across the road."""
    ds = p.s - ctx.s_ego
    if ds < 1.5 or ds > PROP_FAR:
        return
    h, side = p.params["height"], p.params["side"]
    col = ctx.lit((110, 110, 115))
    arm = _rect(-1.8, h - 0.15, 0.0, h) if side > 0 else _rect(0.0, h - 0.15, 1.8, h)
    hx = -1.8 if side > 0 else 1.4
    lamp_col = _emit((150, 220, 255)) if ctx.dark else ctx.lit((90, 90, 95))
    layers = [(_rect(-0.09, 0.0, 0.09, h), col), (arm, col), (_rect(hx, h - 0.32, hx + 0.4, h - 0.1), lamp_col)]
    _billboard(ctx, ds, p.lat, layers, 0, 0, C.POLE, -1, SIDE_Y)
    if ctx.dark:
        centre = ctx.to_cam(ctx.road.point(ds, p.lat + hx + 0.2, SIDE_Y + h - 0.22))[0]
        ctx.points_glow.append((centre, 0.45, (120, 190, 230)))


def draw_light(ctx: Ctx, p: Prop) -> None:
    ds = p.s - ctx.s_ego
    if ds < 2.0 or ds > PROP_FAR:
        return
    side = p.params["side"]
    origin = ctx.road.point(ds, p.lat, SIDE_Y)[0]
    yaw = ctx.road.yaw(ds)
    overhead = p.params["overhead"]
    pole_h = 6.0 if overhead else p.params["height"] + 1.0
    grey = (70, 72, 70)
    parts = [(_rect(-0.08, 0.0, 0.08, pole_h), ctx.lit(grey))]
    if overhead:
        reach = max(2.0, p.lat - ctx.world.lane_centre(ctx.cfg.ego_lane))
        parts.append((_rect(-reach, pole_h - 0.2, 0.0, pole_h - 0.05), ctx.lit(grey)))
        hx, hy = -reach + 0.3, pole_h - 1.25
    else:
        hx, hy = (-0.2 if side > 0 else 0.2), p.params["height"]
    _billboard(ctx, ds + 0.05, p.lat, parts, 0, 0, C.POLE, -1, SIDE_Y)
    state = light_state(p, ctx.t)
    centre = ctx.to_cam(_local_to_world(origin, yaw, np.array([[hx, hy + 0.5, -0.1]])))[0]
    lamp = None if state == C.LIGHT_OFF else ctx.to_cam(
        _local_to_world(origin, yaw, np.array([[hx, hy + LAMP_HEIGHT[state], -0.3]])))
    # the colour is labelled only where it can be seen: a lit lamp outside the frame (a light cut by
    # the image edge) leaves the state unknown, though the light itself is labelled
    seen = state if lamp is None or _in_image(ctx.out_cam, lamp[0]) else C.LIGHT_UNKNOWN
    inst = ctx.add_object(category=C.CATEGORY_TRAFFIC_LIGHT, label="traffic_light", kind="traffic_light",
                          track_id=p.track_id, light_state=seen, distance=float(centre[2]))
    tex = T.light_texture(state, int(round(ctx.amb * 20)), ctx.night)
    head = M.Box(hx - 0.17, hx + 0.17, hy, hy + 1.0, -0.28, 0.0, (28, 30, 28))
    draw_box(ctx, head, origin, yaw, C.TRAFFIC_LIGHT_ID, inst, {"rear": tex})
    if lamp is not None and ctx.dark:
        col = {C.LIGHT_RED: (60, 60, 255), C.LIGHT_YELLOW: (40, 200, 255), C.LIGHT_GREEN: (160, 255, 80)}[state]
        ctx.points_glow.append((lamp[0], 0.25, col))


LAMP_HEIGHT = {C.LIGHT_RED: 0.83, C.LIGHT_YELLOW: 0.5, C.LIGHT_GREEN: 0.17}  # lamp centres in the 1 m head


def _in_image(cam, point_cam: np.ndarray) -> bool:
    """A camera-frame point in front of the camera that projects inside the image."""
    if point_cam[2] <= 0.1:
        return False
    u, v = cam.project(point_cam[None])[0]
    return 0.0 <= u < cam.width and 0.0 <= v < cam.height


def draw_sign(ctx: Ctx, p: Prop) -> None:
    ds = p.s - ctx.s_ego
    if ds < 2.0 or ds > 160.0 or ctx.cam.fx * p.params["size"] / ds < 1.0:
        return
    size, h = p.params["size"], p.params["height"]
    origin = ctx.road.point(ds, p.lat, SIDE_Y)[0]
    yaw = ctx.road.yaw(ds) + p.params["yaw"]
    _billboard(ctx, ds + 0.03, p.lat, [(_rect(-0.04, 0.0, 0.04, h + size * 0.5), ctx.lit((140, 140, 145)))], 0, 0,
               C.POLE, -1, SIDE_Y)
    sq = np.array([[-size / 2, h + size, 0], [size / 2, h + size, 0], [size / 2, h, 0], [-size / 2, h, 0]])
    centre = ctx.to_cam(_local_to_world(origin, yaw, np.array([[0.0, h + size / 2, 0.0]])))[0]
    st = p.params["type"]
    inst = ctx.add_object(category=C.CATEGORY_TRAFFIC_SIGN, label=C.SIGN_NAMES[st], kind="sign", track_id=p.track_id,
                          sign_type=st, distance=float(centre[2]))
    quad = ctx.to_cam(_local_to_world(origin, yaw, sq))
    lit = _lit_texture(st, int(round(min(1.0, ctx.amb * (1.6 if ctx.dark else 1.0)) * 20)))
    ctx.canvas.draw(Face(quad, (0, 0, 0), C.TRAFFIC_SIGN_ID, inst, texture=(lit, None)))


@lru_cache(maxsize=None)
def _lit_texture(sign_type: int, amb_q: int) -> np.ndarray:
    """BGRA sign texture under ambient light (retro-reflective signs stay brighter at night)."""
    bgr, alpha = T.sign_texture(sign_type)
    lit = (bgr.astype(np.float32) * (amb_q / 20.0)).clip(0, 255).astype(np.uint8)
    return np.dstack([lit, alpha])


_HEAD = np.stack([0.09 * np.cos(np.linspace(0, 2 * np.pi, 12, endpoint=False)),
                  0.115 * np.sin(np.linspace(0, 2 * np.pi, 12, endpoint=False))], 1)


def _limb(x: float, y: float, length: float, w0: float, w1: float, ang: float) -> np.ndarray:
    """Tapered quad hanging from (x, y), rotated by ang (0 = straight down)."""
    d = np.array([math.sin(ang), -math.cos(ang)])
    n = np.array([-d[1], d[0]])
    a = np.array([x, y])
    b = a + d * length
    return np.array([a + n * w0 / 2, b + n * w1 / 2, b - n * w1 / 2, a - n * w0 / 2])


def person_layers(ctx: Ctx, p: Prop, walking_phase: float, profile: bool) -> list:
    """Silhouette polygons (metres, x right / y up) of a person seen from the side (crossing)
    or from the front / back (walking along the sidewalk)."""
    prm = p.params
    h = prm["height"]
    sh, pa, sk = ctx.lit(prm["shirt"]), ctx.lit(prm["pants"]), ctx.lit(prm["skin"])
    hair = ctx.lit((30, 35, 45) if prm["phase"] % 3 > 1 else (40, 70, 110))
    hip, shoulder, neck = 0.53 * h, 0.81 * h, 0.86 * h
    walk = 0.0 if prm["standing"] else math.sin(walking_phase)
    leg, arm = hip - 0.02, 0.36 * h
    if profile:
        torso = np.array([[-0.11, hip - 0.04], [0.11, hip - 0.04], [0.1, shoulder], [-0.1, shoulder]])
        limbs = [(_limb(0, hip, leg, 0.16, 0.1, 0.4 * walk), pa), (_limb(0, hip, leg, 0.16, 0.1, -0.4 * walk), pa),
                 (torso, sh), (_limb(0, shoulder - 0.02, arm, 0.1, 0.07, -0.45 * walk), sh)]
    else:
        stretch = 1.0 - 0.04 * abs(walk)   # legs alternate, seen end-on: barely change
        torso = np.array([[-0.16, hip - 0.04], [0.16, hip - 0.04], [0.21, shoulder], [-0.21, shoulder]])
        limbs = [(_limb(-0.08, hip, leg * stretch, 0.15, 0.11, 0.0), pa), (_limb(0.08, hip, leg, 0.15, 0.11, 0.0), pa),
                 (torso, sh), (_limb(-0.23, shoulder - 0.02, arm, 0.1, 0.07, 0.1), sh),
                 (_limb(0.23, shoulder - 0.02, arm, 0.1, 0.07, -0.1), sh)]
    head = _HEAD + (0.0, h - 0.115)
    return limbs + [(np.array([[-0.045, shoulder - 0.02], [0.045, shoulder - 0.02], [0.045, neck + 0.03],
                               [-0.045, neck + 0.03]]), sk), (head, sk),
                    (np.concatenate([head[:7], head[[6, 0]] * (1.0, 0.2) + (0, (h - 0.115) * 0.8)]) * (1.06, 1.0)
                     + (0, 0.01), hair)]


def draw_person(ctx: Ctx, p: Prop) -> None:
    prm = p.params
    if p.kind == "crossing_person":
        w = ctx.world
        span = w.road_right - w.road_left + 4.0
        speed = prm["speed"]
        x = (prm["phase"] + abs(speed) * ctx.t) % (2 * span)   # walks across, then back (no pop)
        x = x if x < span else 2 * span - x
        lat = w.road_left - 2.0 + (x if speed > 0 else span - x)
        ds = p.s - ctx.s_ego
        walked = prm["phase"] + abs(speed) * ctx.t
        profile = True
    else:
        speed = 0.0 if prm["standing"] else prm["speed"]
        ds = p.s + speed * ctx.t - ctx.s_ego
        lat = p.lat
        walked = prm["phase"] + abs(speed) * ctx.t
        profile = False
    if ds < 1.5 or ds > 150 or ctx.cam.fy * prm["height"] / ds < 2.0:
        return
    y0 = SIDE_Y if (lat < ctx.world.road_left or lat > ctx.world.road_right) else 0.0
    centre = ctx.to_cam(ctx.road.point(ds, lat, y0 + prm["height"] / 2))[0]
    inst = ctx.add_object(category=C.CATEGORY_PEDESTRIAN, label="pedestrian", kind="person", track_id=p.track_id,
                          distance=float(centre[2]))
    layers = person_layers(ctx, p, walked * 2.2, profile)
    _billboard(ctx, ds, lat, layers, 1.4, prm["height"] + 0.1, C.PERSON, inst, y0)


def draw_background(ctx: Ctx) -> None:
    """Far skyline / tree line at 900 m so the ground does not meet the sky in a hard line."""
    rng = np.random.default_rng([ctx.world.seed, 3])
    xs = np.linspace(-3000, 3000, 60)
    tops = rng.uniform(10, 45, 60) if ctx.cfg.urban else rng.uniform(12, 30, 60)
    if ctx.cfg.urban:
        tops = np.repeat(tops[::2], 2)
    pts = np.concatenate([np.stack([xs, tops, np.full(60, 900.0)], 1), [[3000, -1, 900.0], [-3000, -1, 900.0]]])
    haze = np.array(SKY[ctx.cfg.time_of_day][1], np.float32)
    base = np.array((110, 120, 110) if not ctx.cfg.urban else (150, 140, 135), np.float32) * ctx.amb
    col = tuple(int(v) for v in (0.5 * base + 0.5 * haze * min(1.0, ctx.amb + 0.2)))
    ctx.canvas.draw(Face(ctx.to_cam(pts), col, C.BUILDING if ctx.cfg.urban else C.VEGETATION, -1))


# ---------------------------------------------------------------------------------------
# lighting and sensor effects
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=8)
def _headlight_gain(cam: CameraModel) -> np.ndarray:
    """Multiplicative gain (x/64) of the ego's low beams on the scene (night)."""
    if cam.roll_deg:   # each pixel's ground point: its depth and lateral offset (unrolled camera x)
        d = cam.ground_depth_map(0.0)
        d = np.where(np.isfinite(d), d, 1e4)
        xn = ((np.arange(cam.width) - cam.cx) / cam.fx)[None, :]
        yn = ((np.arange(cam.height) - cam.cy) / cam.fy)[:, None]
        x = (xn * math.cos(cam.roll) - yn * math.sin(cam.roll)) * d
    else:
        d = cam.ground_depth_rows(0.0)[:, None].astype(np.float32)
        d = np.where(np.isfinite(d), d, 1e4)
        x = ((np.arange(cam.width) - cam.cx) / cam.fx)[None, :] * d
    cone = np.exp(-(x / (0.35 * d + 1.2)) ** 2) * np.clip(1 - d / 55.0, 0, 1)
    gain = 64 * (1 + 2.2 * cone)
    return np.repeat(gain.clip(0, 255).astype(np.uint8)[..., None], 3, axis=2)


def _draw_halos(ctx: Ctx) -> None:
    img = ctx.canvas.image
    for pt, radius_m, col in ctx.points_glow:
        if pt[2] < 1.0:
            continue
        u, vv = ctx.cam.project(pt[None])[0]
        iu, iv = int(round(u)), int(round(vv))
        if 0 <= iu < ctx.cam.width and 0 <= iv < ctx.cam.height and ctx.canvas.depth[iv, iu] < pt[2] - 0.3:
            continue  # lamp hidden behind something nearer
        r = int(round(radius_m * ctx.cam.fx / pt[2]))
        if r < 1 or not (-2 * r < u < ctx.cam.width + 2 * r and -2 * r < vv < ctx.cam.height + 2 * r):
            continue
        sprite = _glow_sprite(min(r, 60), col)
        k = sprite.shape[0] // 2
        cx, cy = int(round(u)), int(round(vv))
        x0, y0 = max(cx - k, 0), max(cy - k, 0)
        x1, y1 = min(cx + k + 1, ctx.cam.width), min(cy + k + 1, ctx.cam.height)
        if x1 <= x0 or y1 <= y0:
            continue
        roi = img[y0:y1, x0:x1]
        cv2.add(roi, sprite[y0 - cy + k:y1 - cy + k, x0 - cx + k:x1 - cx + k], dst=roi)


@lru_cache(maxsize=512)
def _glow_sprite(r: int, col: tuple) -> np.ndarray:
    """Additive Gaussian halo of radius r px in colour col."""
    k = 2 * r
    g = np.exp(-((np.arange(-k, k + 1) / max(r * 0.8, 0.5)) ** 2) / 2)
    blob = np.outer(g, g)[..., None] * np.array(col, np.float32)[None, None, :] * 0.8
    return blob.clip(0, 255).astype(np.uint8)


NOISE_LEVELS = (1.5, 3.0, 5.0, 8.0)


@lru_cache(maxsize=4)
def _noise_banks(h: int, w: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fixed Gaussian noise at each level, split into positive / negative uint8 parts
    (saturating add then subtract); one normal draw serves every level."""
    n = np.random.default_rng(12345).standard_normal((h + 32, w + 32, 3), np.float32)
    return [(np.clip(n * s, 0, 255).astype(np.uint8), np.clip(-n * s, 0, 255).astype(np.uint8)) for s in NOISE_LEVELS]


def optics(ctx: Ctx) -> None:
    """Light halos and the lens's blur, on the pinhole canvas (before distortion); blur scaled by the frame's width."""
    cv, cfg = ctx.canvas, ctx.cfg
    _draw_halos(ctx)
    if cfg.blur > 0:
        sigma = cfg.blur * ctx.out_cam.width / 1280.0
        if sigma > 0.3:
            k = 3 if sigma < 0.8 else 5
            cv2.GaussianBlur(cv.image, (k, k), sigma, dst=cv.image)


def sensor_noise(ctx: Ctx, rng: np.random.Generator) -> None:
    """The scene's sensor noise on the frame (after distortion and the hood). Stronger, varied sensor effects
    for training: synth/sensor.py."""
    cv, cfg, cam = ctx.canvas, ctx.cfg, ctx.canvas.cam
    level = int(np.argmin([abs(cfg.noise - v) for v in NOISE_LEVELS]))
    pos, neg = _noise_banks(cam.height, cam.width)[level]
    oy, ox = int(rng.integers(0, 32)), int(rng.integers(0, 32))
    cv2.add(cv.image, pos[oy:oy + cam.height, ox:ox + cam.width], dst=cv.image)
    oy, ox = int(rng.integers(0, 32)), int(rng.integers(0, 32))
    cv2.subtract(cv.image, neg[oy:oy + cam.height, ox:ox + cam.width], dst=cv.image)


# ---------------------------------------------------------------------------------------
# ground truth
# ---------------------------------------------------------------------------------------
def lane_gt(ctx: Ctx) -> tuple[list[LaneGT], np.ndarray]:
    """Lane polylines and the ego-lane polygon in the frame: projected through the pinhole, then through the lens
    (to_frame) for a distorted camera; points on the hood are dropped and the polygon ends at the hood's edge."""
    cfg, world, cam, out = ctx.cfg, ctx.world, ctx.cam, ctx.out_cam
    if cfg.unmarked:
        return [], np.zeros((0, 2), np.float32)
    ds = np.geomspace(1.0, LANE_FAR, 80)
    e = cfg.ego_lane
    positions = {e - 1: -2, e: -1, e + 1: 1, e + 2: 2}
    first = out.hood_first_rows() if out.has_hood else None
    lanes = []
    for j, pos in positions.items():
        if not 0 <= j <= cfg.n_lanes or cfg.markings[j] == "none":
            continue
        world_pts = ctx.road.point(ds, world.lane_boundary(j), 0.0)
        uv = cam.project(ctx.to_cam(world_pts))
        if out.distorted:
            uv = _clip_to_canvas(cam, uv)
            uv = lens.to_frame(out, uv)
        with np.errstate(invalid="ignore"):
            keep = (uv[:, 0] >= 0) & (uv[:, 0] <= out.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= out.height - 1)
        if first is not None:
            keep[keep] = uv[keep, 1] < first[np.round(uv[keep, 0]).astype(np.int64)]
        if keep.sum() < 2:
            continue
        lanes.append(LaneGT(uv[keep].astype(np.float32), world_pts[keep][:, [0, 2]].astype(np.float32),
                            cfg.markings[j], pos))
    left = cam.project(ctx.to_cam(ctx.road.point(ds, world.lane_boundary(e), 0.0)))
    right = cam.project(ctx.to_cam(ctx.road.point(ds, world.lane_boundary(e + 1), 0.0)))
    poly = np.concatenate([left, right[::-1]])
    if out.distorted:   # inside the pinhole canvas (where the lens model holds), then through the lens
        for axis, value, greater in ((0, 0.0, True), (0, cam.width - 1.0, False), (1, 0.0, True),
                                     (1, cam.height - 1.0, False)):
            poly = clip_polygon(poly, axis, value, greater)
        poly = lens.to_frame(out, poly)
        poly = poly[np.isfinite(poly).all(axis=1)]
    for axis, value, greater in ((0, 0.0, True), (0, out.width - 1.0, False), (1, 0.0, True),
                                 (1, out.height - 1.0, False)):
        poly = clip_polygon(poly, axis, value, greater)
    if first is not None:   # the hood's highest row: the ego lane lies above it
        poly = clip_polygon(poly, 1, float(first.min()) - 0.5, False)
    return lanes, poly.astype(np.float32).reshape(-1, 2)


def _clip_to_canvas(cam: CameraModel, uv: np.ndarray) -> np.ndarray:
    """Pinhole points outside the canvas (beyond the frame's view, where the lens model may fold) -> NaN."""
    inside = (uv[:, 0] >= -1) & (uv[:, 0] <= cam.width) & (uv[:, 1] >= -1) & (uv[:, 1] <= cam.height)
    return np.where(inside[:, None], uv, np.nan)


def objects_gt(ctx: Ctx) -> list[ObjectGT]:
    out = []
    first = ctx.out_cam.hood_first_rows() if ctx.out_cam.has_hood else None
    for inst, info in enumerate(ctx.objects):
        under_hood = 0.0
        if first is not None:   # the hood is the frame's border: its share is truncation, not occlusion
            stats = lens.hood_stats(ctx.canvas, inst, first)
            if stats is None:
                continue
            box, occ, visible, under_hood = stats
        else:
            stats = ctx.canvas.object_stats(inst)
            if stats is None:
                continue
            box, occ, visible = stats
        if visible < 4 or box[3] - box[1] < 2:
            continue
        dist = info["distance"]
        if dist < 0.5:  # near face behind the camera (vehicle alongside): nearest visible surface
            dist = float(ctx.canvas.depth[(ctx.canvas.label >> 8) == inst + 1].min())
        out.append(ObjectGT(box=box, category=info["category"], label=info["label"], kind=info["kind"],
                            sign_type=info.get("sign_type", 0), light_state=info.get("light_state", 0),
                            occlusion=float(occ), distance_m=float(dist), track_id=int(info["track_id"]),
                            truncation=_combined(ctx.canvas.truncation(inst), under_hood)))
    return out


def _combined(truncation: float, under_hood: float) -> float:
    return truncation if under_hood == 0.0 else float(1.0 - (1.0 - truncation) * (1.0 - under_hood))


# ---------------------------------------------------------------------------------------
def render_world(world: World, t: float, cam: CameraModel, frame_index: int = 0) -> SynthFrame:
    """One instant of world seen by cam: drawn through cam.render_camera() (the pinhole), then the lens
    (lens.DistortedCanvas) and the hood (lens.draw_hood), then the sensor noise, then the ground truth."""
    ctx = Ctx(world, t, cam.render_camera())
    ctx.out_cam = cam
    ctx.points_glow = []
    ctx.vehicle_poses = vehicle_poses(ctx)
    ctx.cross = [(p.s, p.s + p.params["width"]) for p in visible_props(ctx, ("cross_street",))]
    draw_sky(ctx)
    draw_ground(ctx)
    drawers = {"building": draw_building, "tree": draw_tree, "lamp": draw_lamp, "light": draw_light,
               "sign": draw_sign, "person": draw_person, "crossing_person": draw_person,
               "cross_vehicle": draw_cross_vehicle}
    # near to far: hidden faces then fail the depth test early and skip texturing / copying
    items = [(max(p.s - ctx.s_ego, 0.0), 0, i, p) for i, p in enumerate(visible_props(ctx, tuple(drawers)))]
    items += [(max(rear, 0.0), 1, i, (v, rear)) for i, (v, rear) in enumerate(ctx.vehicle_poses)]
    items.sort(key=lambda it: (it[0], it[1], it[2]))
    for ds, is_vehicle, _, item in items:
        ctx.set_fog(ds)
        if is_vehicle:
            draw_vehicle(ctx, *item)
        else:
            drawers[item.kind](ctx, item)
    ctx.set_fog(900.0)
    draw_background(ctx)
    ctx.fog = 0.0
    rng = np.random.default_rng([world.seed, 4, frame_index])
    optics(ctx)
    if cam.distorted:
        ctx.canvas = lens.DistortedCanvas(ctx.canvas, cam)
    if cam.has_hood:
        sky = tuple(c * g for c, g in zip(SKY[ctx.cfg.time_of_day][1], ctx.gain))
        lens.draw_hood(ctx.canvas, cam, ctx.gain, sky)
    sensor_noise(ctx, rng)
    lanes, ego_poly = lane_gt(ctx)
    objects = objects_gt(ctx)
    cfg = world.cfg
    meta = {"seed": world.seed, "time_of_day": cfg.time_of_day, "n_lanes": cfg.n_lanes, "unmarked": cfg.unmarked,
            "curvature": ctx.road.curvature, "ego_lane": cfg.ego_lane, "lane_width": cfg.lane_w,
            "bidirectional": cfg.bidirectional, "urban": cfg.urban, "sidewalk_left": cfg.sidewalk_l > 0,
            "sidewalk_right": cfg.sidewalk_r > 0, "t": float(t), "frame_index": int(frame_index),
            "ego_speed": float(ctx.v_ego), "ego_s": float(ctx.s_ego)}
    if cam.has_hood:
        meta["ego_mask"] = cam.ego_mask_spec()
    return SynthFrame(ctx.canvas.image, ctx.canvas.depth, ctx.canvas.cls, lanes, ego_poly, objects, meta, cam)
