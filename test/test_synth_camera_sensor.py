"""Random cameras (roll, lens distortion, hood), sensor effects, parked cars and the trainers' scene options."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from perception_nodes import classes as C
from perception_nodes.core.ego_mask import EgoMask, EgoMaskEstimator, parse_ego_mask
from perception_nodes.synth import CameraModel, Drive, render_scene
from perception_nodes.synth import camera as cam_mod
from perception_nodes.synth import sensor
from perception_nodes.synth.camera import random_camera
from perception_nodes.synth.lens import HOOD_EDGE_DEPTH, remap_grid, to_frame
from perception_nodes.synth.variety import SceneVariety, fit_frame
from perception_nodes.synth.world import World

VEHICLE_IDS = (C.CAR, C.BUS, C.TRUCK)


# ------------------------------------------------------------------------- defaults: as before
def _digest(f) -> str:
    h = hashlib.sha256()
    h.update(f.image.tobytes())
    h.update(f.depth.tobytes())
    h.update(f.class_ids.tobytes())
    for o in f.objects:
        h.update(np.array(o.box + (o.occlusion, o.distance_m, o.truncation), np.float64).tobytes())
    for lane in f.lanes:
        h.update(lane.points_px.tobytes())
    h.update(f.ego_lane_polygon.tobytes())
    return h.hexdigest()[:16]


# Digests of the frames HEAD 0049020 rendered before cameras had roll / lens / hood and worlds parked cars,
# made with this file's _digest at that commit (small = CameraModel().scaled(320, 180)):
#   for seed in (0, 7, 2_000_003):
#       print(_digest(render_scene(seed, small)), _digest(render_scene(seed, small, wide=True)))
#   print(_digest(render_scene(2_000_000)), _digest(Drive(5, small).frame(3)))
BEFORE = {("scene", 0): "f2caf1fb653893c7", ("wide", 0): "0259d7d056be56cd",
          ("scene", 7): "4f9f64f637b19c3a", ("wide", 7): "bdd3db808b957148",
          ("scene", 2_000_003): "4e4b5ea1c820b9c2", ("wide", 2_000_003): "312c977234dc2e9e"}


def test_default_camera_and_worlds_render_byte_identical_to_before() -> None:
    small = CameraModel().scaled(320, 180)
    for (kind, seed), digest in BEFORE.items():
        assert _digest(render_scene(seed, small, wide=kind == "wide")) == digest, (kind, seed)
    assert _digest(render_scene(2_000_000)) == "1e986d202c303e75"
    assert _digest(Drive(5, small).frame(3)) == "0dd32e5674f20eab"
    # the trainers' scene options all off: render_scene itself
    assert _digest(SceneVariety().render(7, small)) == BEFORE[("scene", 7)]
    assert CameraModel().render_camera() is not None and CameraModel().plain


# ------------------------------------------------------------------------- the camera sampler
def _true_hfov(cam: CameraModel) -> float:
    xu, _ = cam.undistort_normalized(np.array([cam.width / 2 / cam.fx]), np.array([0.0]))
    return 2 * math.degrees(math.atan(float(xu[0])))


def test_random_camera_is_deterministic_and_in_its_ranges() -> None:
    cams = [random_camera(seed) for seed in range(150)]
    assert random_camera(3) == cams[3] and random_camera(4) != cams[3]
    assert random_camera(np.random.default_rng([3, cam_mod.CAMERA_SALT])) == cams[3]
    for cam in cams:
        assert cam.width == 1280 and cam.fx == cam.fy
        assert 4 / 3 - 0.01 <= cam.width / cam.height <= 1242 / 375 + 0.01
        assert 39.5 <= _true_hfov(cam) <= 100.5
        assert 1.2 <= cam.height_m <= 2.0
        assert -2.0 <= cam.pitch_deg <= 6.0 and abs(cam.roll_deg) <= 4.0
        assert 0.2 * cam.height - 1 <= cam.cy - cam.fy * math.tan(cam.pitch) <= 0.6 * cam.height + 1
        assert -0.3 <= cam.k1 <= 0.05 and cam.k2 >= 0
        assert cam.hood_height == 0 or 0.03 <= cam.hood_height <= 0.28
        if cam.has_hood:   # the hood's edge lies below the horizon everywhere
            assert cam.hood_top().min() > cam.horizon_rows().max()
    assert 0.3 < np.mean([c.distorted for c in cams]) < 0.7
    assert 0.3 < np.mean([c.has_hood for c in cams]) < 0.7
    aspects = np.array([c.width / c.height for c in cams])
    assert (abs(aspects - 4 / 3) < 0.01).sum() >= 10 and (abs(aspects - 1242 / 375) < 0.02).sum() >= 10
    assert ((aspects > 1.4) & (aspects < 3.2)).sum() >= 50   # and everything in between
    assert random_camera(5, width=288, min_height=160).height >= 160
    # JSON (synth export) round trip: still hashable (the renderer caches by camera)
    cam = next(c for c in cams if c.has_hood)
    back = CameraModel(**json.loads(json.dumps(dataclasses.asdict(cam))))
    assert back == cam and hash(back) == hash(cam)


def test_lens_model_round_trip_and_render_grid() -> None:
    cam = replace(CameraModel().scaled(320, 180), k1=-0.25, k2=0.05)
    xd = np.linspace(-0.3, 0.3, 41)
    xu, yu = cam.undistort_normalized(xd, xd * 0.5)
    back = cam.distort_normalized(xu, yu)
    np.testing.assert_allclose(back[0], xd, atol=1e-9)
    np.testing.assert_allclose(back[1], xd * 0.5, atol=1e-9)
    assert (np.abs(xu) >= np.abs(xd) - 1e-12).all()   # barrel: the rays lie further out than their pixels
    # a world point: project() through the lens = the frame pixel whose grid entry is its pinhole pixel
    rc = cam.render_camera()
    assert rc.width > cam.width and not rc.distorted and rc.fx == cam.fx
    p = cam.world_to_cam(np.array([[3.0, 0.0, 8.0]]))
    u, v = cam.project(p)[0]
    map_x, map_y = remap_grid(cam)
    pin = rc.project(p)[0]
    j, i = int(round(u)), int(round(v))
    assert abs(map_x[i, j] - pin[0]) < 1.5 and abs(map_y[i, j] - pin[1]) < 1.5
    np.testing.assert_allclose(to_frame(cam, pin[None])[0], (u, v), atol=1e-6)


# ------------------------------------------------------------------------- GT consistent with the pixels
def _check_vehicles(frame) -> int:
    """Every vehicle pixel lies in some vehicle box; every unoccluded vehicle box is tight on vehicle pixels and its
    depth there agrees with its distance. Returns the number of boxes checked for tightness."""
    veh = np.isin(frame.class_ids, VEHICLE_IDS)
    boxes = [o for o in frame.objects if o.category == C.CATEGORY_VEHICLE]
    cover = np.zeros_like(veh)
    for o in boxes:
        x0, y0, x1, y1 = (int(round(v)) for v in o.box)
        cover[max(y0 - 2, 0):y1 + 2, max(x0 - 2, 0):x1 + 2] = True
    assert (veh & ~cover).sum() <= 12, "vehicle pixels outside every vehicle box"
    checked = 0
    h, w = veh.shape
    for o in boxes:
        x0, y0, x1, y1 = (int(round(v)) for v in o.box)
        if o.occlusion > 0 or o.truncation > 0 or x1 - x0 < 8 or y1 - y0 < 8:
            continue
        inside = veh[y0:y1, x0:x1]
        rows, cols = np.flatnonzero(inside.any(1)), np.flatnonzero(inside.any(0))
        assert rows[0] <= 2 and rows[-1] >= y1 - y0 - 3 and cols[0] <= 2 and cols[-1] >= x1 - x0 - 3, o.box
        d = frame.depth[y0:y1, x0:x1][inside]
        assert abs(np.percentile(d, 5) - o.distance_m) < 0.15 * o.distance_m + 0.5, (o.box, o.distance_m)
        checked += 1
    return checked


def _check_lanes(frame) -> int:
    """Lane points not hidden by something nearer (the depth there is the ground point's, through the lens) lie on
    road pixels. Returns how many points were seen."""
    road = cv2.dilate((frame.class_ids == C.ROAD).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    cam, n_seen = frame.camera, 0
    for lane in frame.lanes:
        pts = np.round(lane.points_px).astype(int)
        ground = np.stack([lane.points_ground_m[:, 0], np.zeros(len(pts)), lane.points_ground_m[:, 1]], 1)
        z = cam.world_to_cam(ground)[:, 2]
        seen = frame.depth[pts[:, 1], pts[:, 0]] >= 0.9 * z
        assert road[pts[seen, 1], pts[seen, 0]].mean() >= 0.95, (lane.position, road[pts[seen, 1], pts[seen, 0]].mean())
        n_seen += int(seen.sum())
    return n_seen


def _paint_offsets(cam: CameraModel, seeds: range) -> np.ndarray:
    """Per solid-line GT point (in daylight, on the road, the line >= 3 px wide): how far [px] the point lies from
    the centre of the bright paint run nearest to it in its row (within 12 px)."""
    from perception_nodes.synth.render import render_world

    offsets = []
    daylight = dict(time_of_day="day", ambient=1.0, wear=0.0, noise=1.0, blur=0.0, fog_dist=1e6)
    for world in (World(seed) for seed in seeds):
        world.cfg = replace(world.cfg, **daylight)   # the same layout, plainly lit
        f = render_world(world, 0.0, cam)
        grey = f.image.astype(np.float32).mean(axis=2)
        for lane in (lane for lane in f.lanes if lane.marking == "solid"):
            for x, y in lane.points_px:
                u, v = int(round(x)), int(round(y))
                if 0.15 * cam.fx / f.depth[v, u] < 3 or not 14 <= u < cam.width - 14:
                    continue
                row, cls = grey[v, u - 13:u + 14], f.class_ids[v, u - 13:u + 14]
                if (cls == C.ROAD).sum() < 10:
                    continue
                paint = row > np.percentile(row[cls == C.ROAD], 10) + 25
                runs = np.flatnonzero(np.diff(np.r_[0, paint.astype(int), 0]))
                centres = [(a + b - 1) / 2 - 13 for a, b in zip(runs[::2], runs[1::2])]
                offsets.append(min([abs(c - (x - u)) for c in centres] + [13.0]))   # 13: no paint near it
    return np.array(offsets)


def test_lane_points_lie_on_the_distorted_rolled_paint() -> None:
    cam = replace(CameraModel().scaled(640, 360), fx=380.0, fy=380.0, roll_deg=-2.5, k1=-0.25, k2=0.05)
    good = _paint_offsets(cam, range(2_000_000, 2_000_010))
    assert len(good) >= 60 and np.mean(good < 2.0) > 0.9, (len(good), np.mean(good < 2.0))
    # the check sees a wrong lens: the same points through no distortion miss the paint
    from perception_nodes.synth import render as R

    real = R.lens.to_frame
    try:
        R.lens.to_frame = lambda c, uv: real(replace(c, k1=0.0, k2=0.0), uv) + (c.cx - c.render_camera().cx,
                                                                                 c.cy - c.render_camera().cy)
        wrong = _paint_offsets(cam, range(2_000_000, 2_000_010))
    finally:
        R.lens.to_frame = real
    assert np.mean(wrong < 2.0) < np.mean(good < 2.0) - 0.2, (np.mean(wrong < 2.0), np.mean(good < 2.0))


@pytest.mark.parametrize("roll,k1,k2", [(3.0, 0.0, 0.0), (-2.5, -0.25, 0.05), (0.0, 0.04, 0.0)])
def test_roll_and_distortion_keep_boxes_lanes_and_depth_on_the_pixels(roll, k1, k2) -> None:
    cam = replace(CameraModel().scaled(320, 180), roll_deg=roll, k1=k1, k2=k2)
    checked = seen = 0
    for seed in range(2_000_014, 2_000_022):
        frame = render_scene(seed, cam)
        assert frame.image.shape == (180, 320, 3) and frame.depth.shape == frame.class_ids.shape == (180, 320)
        checked += _check_vehicles(frame)
        seen += _check_lanes(frame)
        for o in frame.objects:
            x0, y0, x1, y1 = o.box
            assert 0 <= x0 < x1 <= 320 and 0 <= y0 < y1 <= 180
    assert checked >= 3 and seen >= 200


def test_roll_tilts_the_horizon_and_the_ground_depth() -> None:
    cam = replace(CameraModel().scaled(320, 180), roll_deg=4.0)
    rows = cam.horizon_rows()
    assert rows[-1] < rows[0]                       # positive roll: the horizon rises to the right
    frame = render_scene(2_000_000, cam)
    sky_left = (frame.class_ids[:, :20] == C.SKY).sum(0).mean()
    sky_right = (frame.class_ids[:, -20:] == C.SKY).sum(0).mean()
    assert sky_right < sky_left                     # less sky where the horizon is higher
    depth = cam.ground_depth_map(0.0)
    assert np.isinf(depth[0, 0]) and np.isfinite(depth[-1, -1])
    flat = CameraModel().scaled(320, 180)
    np.testing.assert_array_equal(flat.ground_depth_map(0.0)[:, 7], flat.ground_depth_rows(0.0))


# ------------------------------------------------------------------------- the hood
HOOD = dict(hood_height=0.2, hood_curve=0.06, hood_color=(40, 40, 160), hood_gloss=0.7)


@pytest.mark.parametrize("extra", [{}, {"roll_deg": 2.0, "k1": -0.2, "k2": 0.03}])
def test_hood_pixels_are_ego_and_no_box_or_lane_point_lies_on_them(extra) -> None:
    cam = replace(CameraModel().scaled(320, 180), **HOOD, **extra)
    hood = cam.hood_mask()
    assert hood[-1, 160] and not hood[100, 160] and hood.sum() > 0.1 * hood.size
    spec_mask = EgoMask(parse_ego_mask(render_scene(0, cam).meta["ego_mask"]).polygon).mask(320, 180)
    assert (spec_mask & hood).sum() / (spec_mask | hood).sum() > 0.97   # meta's spec is this mask (core's rule)
    cut = 0
    for seed in (2_000_000, 2_000_001, 2_000_004, 2_000_008):
        frame = render_scene(seed, cam)
        assert (frame.class_ids[hood] == 255).all()
        assert np.isfinite(frame.depth[hood]).all() and frame.depth[hood].max() <= HOOD_EDGE_DEPTH + 1e-3
        boxes = np.array([o.box for o in frame.objects]).reshape(-1, 4)
        for x0, y0, x1, y1 in boxes.astype(int):
            assert not hood[y0:y1, x0:x1].any()
        if len(boxes):   # the core's box rule keeps every real object
            assert EgoMask(parse_ego_mask(frame.meta["ego_mask"]).polygon).keep_off_ego(boxes, 320, 180).all()
        for lane in frame.lanes:
            pts = np.floor(lane.points_px + 0.5).astype(int)
            assert not hood[np.clip(pts[:, 1], 0, 179), np.clip(pts[:, 0], 0, 319)].any()
        if len(frame.ego_lane_polygon):
            assert frame.ego_lane_polygon[:, 1].max() <= cam.hood_first_rows().min()
        cut += sum(o.truncation > 0 and o.box[3] >= cam.hood_top().min() - 2 for o in frame.objects)
        _check_vehicles(frame)
    plain = render_scene(2_000_000, CameraModel().scaled(320, 180))
    assert "ego_mask" not in plain.meta


def test_the_ego_mask_estimator_finds_the_rendered_dashboard() -> None:
    cam = replace(CameraModel().scaled(320, 180), hood_height=0.12, hood_color=(30, 30, 30), hood_gloss=0.05)
    drive, est = Drive(1, cam), EgoMaskEstimator(30)
    for i in range(30):
        result = est.add(drive.frame(2 * i).image)
    assert result is not None and result.mask is not None, result
    found, truth = result.mask.mask(320, 180), cam.hood_mask()
    assert (found & truth).sum() / (found | truth).sum() > 0.9


# ------------------------------------------------------------------------- sensor effects
def _scene() -> np.ndarray:
    return render_scene(2_000_003, CameraModel().scaled(160, 90)).image


def test_sensor_effects_deterministic_shape_dtype_and_off_at_zero() -> None:
    img = _scene()
    a, b = sensor.sensor_effects(img, 11, 1.0), sensor.sensor_effects(img, 11, 1.0)
    assert a.shape == img.shape and a.dtype == np.uint8 and np.array_equal(a, b)
    assert any(not np.array_equal(sensor.sensor_effects(img, s, 1.0), a) for s in range(12, 16))
    assert np.array_equal(sensor.sensor_effects(img, 11, 0.0), img)
    assert sensor.plan_effects(11, 0.0, img.shape) == []
    with pytest.raises(ValueError):
        sensor.sensor_effects(img, 0, 1.5)
    with pytest.raises(ValueError):
        sensor.sensor_effects(img[..., 0], 0, 0.5)


def test_sensor_effect_plans_follow_the_documented_probabilities_and_ranges() -> None:
    shape = (90, 160, 3)
    plans = [dict(sensor.plan_effects(seed, 1.0, shape)) for seed in range(1500)]
    for name, p in sensor.PROBABILITY.items():
        assert abs(np.mean([name in plan for plan in plans]) - p) < 0.05, name
    for plan in plans:
        if "glare" in plan:
            g = plan["glare"]
            assert 0 <= g["y"] <= 0.6 * 90 and 0.05 * 160 <= g["radius"] <= 0.25 * 160 and 60 <= g["peak"] <= 200
        if "vignetting" in plan:
            assert 0.1 <= plan["vignetting"]["amount"] <= 0.45
        if "motion_blur" in plan:
            assert 2 * 160 / 1280 <= plan["motion_blur"]["length"] <= 12 * 160 / 1280
        if "exposure" in plan:
            assert 2 ** -0.8 <= plan["exposure"]["gain"] <= 2 ** 0.8
        if "white_balance" in plan:
            b, g, r = plan["white_balance"]["gains"]
            assert g == 1.0 and 0.85 <= b <= 1.15 and 0.85 <= r <= 1.15
        if "noise" in plan:
            assert 1 <= plan["noise"]["sigma"] <= 8 and 1.5 <= plan["noise"]["photons"] <= 10
        if "jpeg" in plan:
            assert 30 <= plan["jpeg"]["quality"] <= 95
    half = [dict(sensor.plan_effects(seed, 0.5, shape)) for seed in range(400)]
    assert abs(np.mean(["exposure" in p for p in half]) - 0.25) < 0.07
    assert max(p["exposure"]["gain"] for p in half if "exposure" in p) <= 2 ** 0.4 + 1e-9
    assert min(p["jpeg"]["quality"] for p in half if "jpeg" in p) >= 62


def test_each_sensor_effect_changes_the_image_within_its_bounds() -> None:
    img = _scene()
    f = img.astype(np.float64)
    h, w = img.shape[:2]
    out = sensor.glare(img, x=80.0, y=30.0, radius=20.0, peak=150.0)
    assert (out >= img).all() and (out.astype(int) - img).max() <= 1.15 * 150 + 1
    assert out[30, 80].astype(int).sum() > img[30, 80].astype(int).sum() + 100
    out = sensor.vignetting(img, amount=0.4)
    assert (out <= img).all() and np.abs(out[h // 2, w // 2].astype(int) - img[h // 2, w // 2]).max() <= 1
    assert np.abs(out[0, 0] - f[0, 0] * 0.6).max() <= 0.05 * f[0, 0].max() + 2
    out = sensor.motion_blur(img, length=9.0, angle=0.0)
    assert abs(out.mean() - f.mean()) < 1.0 and out.min() >= img.min() and out.max() <= img.max()
    assert not np.array_equal(out, img) and np.array_equal(out[:, :, 0], sensor.motion_blur(img, 9.0, 180.0)[:, :, 0])
    out = sensor.exposure(img, 1.5)
    assert np.abs(out - np.clip(f * 1.5, 0, 255)).max() <= 0.5
    out = sensor.white_balance(img, (1.1, 1.0, 0.9))
    assert np.array_equal(out[..., 1], img[..., 1]) and np.abs(out[..., 2] - f[..., 2] * 0.9).max() <= 0.5
    grey = np.full((90, 160, 3), 120, np.uint8)
    diff = sensor.noise(grey, poisson=False, sigma=5.0, photons=1.0, seed=1).astype(float) - 120
    assert abs(diff.mean()) < 0.3 and abs(diff.std() - 5.0) < 0.4
    diff = sensor.noise(grey, poisson=True, sigma=0.0, photons=4.0, seed=1).astype(float) - 120
    assert abs(diff.mean()) < 0.3 and abs(diff.std() - math.sqrt(120 / 4.0)) < 0.6
    err = [np.abs(sensor.jpeg(img, q).astype(float) - f).mean() for q in (95, 30)]
    assert 0 < err[0] < err[1] < 12


# ------------------------------------------------------------------------- parked cars
def test_parked_cars_stand_at_the_kerb_and_keep_the_base_world() -> None:
    seen = 0
    for seed in range(2_000_000, 2_000_040):
        base, parked = World(seed), World(seed, parked=True)
        kerb = [v for v in parked.vehicles if v.kerb]
        assert [(v.track_id, v.lat, v.ds0) for v in parked.vehicles if not v.kerb] == \
            [(v.track_id, v.lat, v.ds0) for v in base.vehicles]
        cfg = parked.cfg
        assert (cfg.parking_l and not base.cfg.parking_l) or not kerb or cfg.parking_r
        for v in kerb:
            assert v.parked and v.kind == "car" and v.v_rel == -cfg.ego_speed   # stationary in the world
            if v.lat > 0:
                assert cfg.parking_r and parked.lane_boundary(cfg.n_lanes) < v.lat < parked.road_right
            else:
                assert cfg.parking_l and parked.road_left < v.lat < parked.lane_boundary(0)
        seen += len(kerb)
    assert seen > 40
    assert not World(2_000_000, parked=False).cfg.parking_l


def test_parked_cars_are_labelled_vehicles_in_the_frames() -> None:
    cam = CameraModel().scaled(320, 180)
    more = 0
    for seed in range(2_000_000, 2_000_012):
        world = World(seed, parked=True)
        if not any(v.kerb for v in world.vehicles):
            continue
        frame = render_scene(seed, cam, parked=True)
        _check_vehicles(frame)
        base = render_scene(seed, cam)
        more += sum(o.category == C.CATEGORY_VEHICLE for o in frame.objects) - \
            sum(o.category == C.CATEGORY_VEHICLE for o in base.objects)
    assert more > 5
    night = next(s for s in range(2_000_000, 2_000_200) if World(s).cfg.time_of_day == "night"
                 and any(v.kerb for v in World(s, parked=True).vehicles))
    assert render_scene(night, cam, parked=True).image.shape == (180, 320, 3)


# ------------------------------------------------------------------------- the trainers' scene options
def test_scene_variety_renders_and_fits_any_aspect() -> None:
    v = SceneVariety(parked=True, random_camera=True, sensor_strength=0.6)
    assert v.tag == "parked-rcam-sensor0.6" and SceneVariety().tag == ""
    small = CameraModel().scaled(288, 160)
    a, b = v.render(12, small, min_height=160), v.render(12, small, min_height=160)
    assert np.array_equal(a.image, b.image) and a.image.shape[0] >= 160
    assert a.camera == random_camera(12, width=288, min_height=160)
    image, depth, ids, scale = fit_frame(a, (288, 160))
    assert image.shape == (160, 288, 3) and depth.shape == ids.shape == (160, 288)
    assert set(np.unique(ids)) <= set(np.unique(a.class_ids))
    np.testing.assert_allclose(scale, (288 / a.image.shape[1], 160 / a.image.shape[0]))
    with pytest.raises(ValueError):
        SceneVariety(sensor_strength=2.0)
