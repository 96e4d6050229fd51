"""Ground-truth consistency of the synthetic world (depth, class ids, boxes, lanes, determinism)."""
import numpy as np
import pytest

from perception_nodes import classes as C
from perception_nodes.synth import DEFAULT_TEST_SEED, SPLITS, CameraModel, Drive, render_scene
from perception_nodes.synth.camera_source import SyntheticFrameSource
from perception_nodes.synth.dataset import SynthDataset, export
from perception_nodes.synth.render import render_world
from perception_nodes.synth.world import World

CAM = CameraModel().scaled(640, 360)
SEEDS = range(DEFAULT_TEST_SEED, DEFAULT_TEST_SEED + 12)
VEHICLE_IDS = {"car": C.CAR, "bus": C.BUS, "truck": C.TRUCK}


@pytest.fixture(scope="module")
def frames():
    return [render_scene(s, CAM) for s in SEEDS]


def test_api_shapes_and_types(frames):
    f = frames[0]
    assert f.image.shape == (360, 640, 3) and f.image.dtype == np.uint8
    assert f.depth.shape == (360, 640) and f.depth.dtype == np.float32
    assert f.class_ids.shape == (360, 640) and f.class_ids.dtype == np.uint8
    assert f.camera == CAM and CAM.fx == pytest.approx(500.0) and CAM.cx == pytest.approx(320.0)
    assert SPLITS["test"].start == DEFAULT_TEST_SEED
    for f in frames:
        sky = f.class_ids == C.SKY
        assert np.isinf(f.depth[sky]).all() and np.isfinite(f.depth[~sky]).all()
        assert (f.depth[~sky] > 0).all()
        assert f.ego_lane_polygon.ndim == 2 and f.ego_lane_polygon.shape[1] == 2
        for o in f.objects:
            x0, y0, x1, y1 = o.box
            assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 360
            assert 0.0 <= o.occlusion <= 1.0 and o.distance_m > 0
            assert o.label in C.ALL_CLASSES and C.category_of_class(o.label) == o.category
            assert (o.sign_type != 0) == (o.kind == "sign") and (o.light_state != 0) == (o.kind == "traffic_light")


def test_same_seed_same_bytes():
    a, b = render_scene(DEFAULT_TEST_SEED + 3, CAM), render_scene(DEFAULT_TEST_SEED + 3, CAM)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes() and a.class_ids.tobytes() == b.class_ids.tobytes()
    assert [o.box for o in a.objects] == [o.box for o in b.objects]
    c = render_scene(DEFAULT_TEST_SEED + 4, CAM)
    assert a.image.tobytes() != c.image.tobytes()


def test_drive_frames_independent_of_order():
    d1, d2 = Drive(5, CAM), Drive(5, CAM)
    seq = [f.image for f in d1.frames(3)]
    assert d2.frame(2).image.tobytes() == seq[2].tobytes()
    assert seq[0].tobytes() != seq[2].tobytes()   # ego moves


def test_vehicle_depth_matches_distance(frames):
    checked = 0
    for f in frames:
        for o in f.objects:
            if o.category != C.CATEGORY_VEHICLE or o.occlusion > 0.2 or o.box[3] - o.box[1] < 15:
                continue
            if o.box[0] <= 0 or o.box[2] >= CAM.width:   # truncated: its near face may be off-image
                continue
            x0, y0, x1, y1 = (int(v) for v in o.box)
            region = f.class_ids[y0:y1, x0:x1] == VEHICLE_IDS[o.kind]
            d = f.depth[y0:y1, x0:x1]
            # the near face (at distance_m) fills a large part of the box ...
            on_face = region & (np.abs(d - o.distance_m) < 0.05 * o.distance_m + 0.15)
            assert on_face.mean() > 0.2, (o, on_face.mean())
            # ... and the unoccluded vehicle has no surface of its class much nearer than it
            if o.occlusion < 0.01:
                assert np.percentile(d[region], 2) > 0.95 * o.distance_m - 0.15, o
            checked += 1
    assert checked >= 3


def test_class_pixels_agree_with_boxes(frames):
    kinds = {C.CAR: "vehicle", C.BUS: "vehicle", C.TRUCK: "vehicle", C.PERSON: "pedestrian",
             C.TRAFFIC_LIGHT_ID: "traffic_light", C.TRAFFIC_SIGN_ID: "sign"}
    for f in frames:
        for cid, cat in kinds.items():
            pix = f.class_ids == cid
            if pix.sum() < 50:
                continue
            inside = np.zeros_like(pix)
            for o in f.objects:
                if (cat == "sign" and o.kind == "sign") or o.label == cat:
                    x0, y0, x1, y1 = (int(v) for v in o.box)
                    inside[y0:y1, x0:x1] = True
            # objects under 4 visible px / 2 px high are not listed: allow a few stray pixels
            assert (pix & ~inside).sum() <= max(0.02 * pix.sum(), 12), (f.meta["seed"], cid)
        for o in f.objects:   # each visible object's box holds pixels of its class
            if o.occlusion > 0.5:
                continue
            want = VEHICLE_IDS.get(o.kind) or {"person": C.PERSON, "traffic_light": C.TRAFFIC_LIGHT_ID,
                                                "sign": C.TRAFFIC_SIGN_ID}[o.kind]
            x0, y0, x1, y1 = (int(v) for v in o.box)
            share = (f.class_ids[y0:y1, x0:x1] == want).mean()
            assert share > 0.15, (o, share)


def test_lane_polylines_on_painted_markings():
    cam = CameraModel().scaled(960, 540)
    checked_solid = 0
    for seed in range(DEFAULT_TEST_SEED, DEFAULT_TEST_SEED + 25):
        world = World(seed)
        if world.cfg.unmarked:
            continue
        # geometry check: daylight, fresh paint, little noise (the scene layout is unchanged)
        world.cfg.time_of_day, world.cfg.ambient, world.cfg.wear = "day", 1.0, 0.0
        world.cfg.noise, world.cfg.blur, world.cfg.fog_dist = 1.0, 0.0, 1e6
        f = render_world(world, 0.0, cam)
        grey = f.image.astype(np.float32).mean(axis=2)
        asphalt = np.median(grey[f.class_ids == C.ROAD])
        for lane in f.lanes:
            bright = []
            period = world.cfg.dash_len + world.cfg.dash_gap
            for (x, y), (_, z_m) in zip(lane.points_px, lane.points_ground_m):
                if lane.marking == "dashed":   # only points well inside a painted dash
                    phase = (z_m + 0.0) % period
                    if not 0.3 < phase < world.cfg.dash_len - 0.3:
                        continue
                u, v = int(round(x)), int(round(y))
                z = f.depth[v, u]
                width_px = 0.15 * cam.fx / z
                if width_px < 5 or not (3 <= u < cam.width - 3) or f.class_ids[v, u] != C.ROAD:
                    continue
                row = slice(max(u - 80, 0), u + 80)
                road = grey[v, row][f.class_ids[v, row] == C.ROAD]
                if len(road) < 20:
                    continue
                # asphalt = dark end of the row's road pixels; rows inside a zebra crossing are skipped
                ref = np.percentile(road, 20)
                if ref > asphalt + 20:
                    continue
                bright.append(grey[v, u] > ref + 20)
            if len(bright) < (4 if lane.marking == "solid" else 2):
                continue
            assert np.mean(bright) > 0.9, (seed, lane.marking, lane.position, np.mean(bright))
            checked_solid += lane.marking == "solid"
    assert checked_solid >= 5


def test_unmarked_share_and_variety():
    cfgs = [World(s).cfg for s in range(1000)]
    unmarked = np.mean([c.unmarked for c in cfgs])
    assert unmarked >= 0.15
    assert {c.n_lanes for c in cfgs} == {1, 2, 3, 4}
    assert {c.time_of_day for c in cfgs} == {"day", "dusk", "night"}
    f = next(render_scene(s, CAM.scaled(320, 180)) for s in range(100) if World(s).cfg.unmarked)
    assert f.meta["unmarked"] and f.lanes == [] and f.ego_lane_polygon.shape == (0, 2)


def test_the_wide_world_changes_only_the_road_and_its_paint():
    seeds = range(300)
    wide = [World(s, wide=True).cfg for s in seeds]
    base = [World(s).cfg for s in seeds]
    assert 0.22 < np.mean([c.surface == "concrete" for c in wide]) < 0.38
    assert all(b.surface == "asphalt" and b.left_edge_color is None and not b.double_centre for b in base)
    assert any(c.left_edge_color is not None for c in wide) and any(c.double_centre for c in wide)
    kept = ("n_lanes", "lane_w", "ego_lane", "unmarked", "time_of_day", "ego_speed", "k0", "sidewalk_l", "urban")
    assert all(getattr(w, k) == getattr(b, k) for w, b in zip(wide, base) for k in kept)
    concrete = [c for c in wide if c.surface == "concrete"]
    assert min(np.mean(c.road_color) for c in concrete) > max(np.mean(b.road_color) for b in base)
    seed = next(s for s, c in zip(seeds, wide) if c.double_centre)
    a, b = render_scene(seed, CAM, wide=True), render_scene(seed, CAM)
    assert (a.image != b.image).any() and (a.class_ids == b.class_ids).all()   # the paint, not the layout
    assert [lane.position for lane in a.lanes] == [lane.position for lane in b.lanes]
    np.testing.assert_array_equal(render_scene(seed, CAM, wide=True).image, a.image)  # deterministic


def test_a_double_centre_line_leaves_the_boundary_itself_unpainted():
    """The boundary's ground-truth polyline runs between the two lines of a double centre line: there the
    double version shows the road where the single version shows paint; every other line is unchanged."""
    cam = CameraModel().scaled(960, 540)

    def render(seed: int, double: bool):
        world = World(seed, wide=True)
        world.cfg.wear, world.cfg.noise, world.cfg.blur, world.cfg.double_centre = 0.0, 0.0, 0.0, double
        frame = render_world(world, 0.0, cam)
        return frame, frame.image.astype(np.float32).mean(axis=2)

    seeds = (s for s in range(300) if World(s, wide=True).cfg.double_centre and World(s).cfg.time_of_day == "day")
    seed = next(s for s in seeds if len(render(s, False)[0].lanes) >= 3)
    (single, grey_single), (_, grey_double) = render(seed, False), render(seed, True)
    drops = []
    for lane in single.lanes:
        near = lane.points_px[lane.points_ground_m[:, 1] < 15.0].round().astype(int)
        drops.append(float(np.mean(grey_single[near[:, 1], near[:, 0]] - grey_double[near[:, 1], near[:, 0]]))
                     if len(near) else 0.0)
    assert sorted(drops)[-1] > 20 and sorted(drops)[-2] < 2, drops   # one line: the centre


def test_drive_lead_vehicle_approaches():
    cam = CameraModel().scaled(320, 180)
    for seed in range(50):
        d = Drive(seed, cam, fps=5.0)
        lead = next((v for v in d.world.vehicles if v.lead), None)
        if lead is None:
            continue
        dists = []
        for f in d.frames(12):
            o = next((o for o in f.objects if o.track_id == lead.track_id), None)
            dists.append(np.nan if o is None else o.distance_m)
        dists = np.array(dists)
        ok = np.isfinite(dists)
        if ok.sum() >= 6 and np.all(np.diff(dists[ok]) < 0):
            return
    pytest.fail("no drive with a lead vehicle closing in")


def test_export_and_load_roundtrip(tmp_path):
    cam = CameraModel().scaled(160, 90)
    frames = [render_scene(s, cam) for s in (7, 8)]
    export(tmp_path, iter(frames), {"split": "train", "seed": 7, "drive": False}, cam)
    ds = SynthDataset(tmp_path)
    assert len(ds) == 2 and ds.camera == cam
    g = ds[1]
    assert np.array_equal(g.image, frames[1].image) and np.array_equal(g.class_ids, frames[1].class_ids)
    fin = np.isfinite(frames[1].depth)
    assert np.array_equal(np.isfinite(g.depth), fin)
    near = fin & (frames[1].depth < 655.0)
    assert np.abs(g.depth[near] - frames[1].depth[near]).max() <= 0.0051
    assert np.allclose(g.depth[fin & ~near], 655.34)
    assert [o.box for o in g.objects] == [o.box for o in frames[1].objects]
    assert len(g.lanes) == len(frames[1].lanes)


def test_synthetic_frame_source_reads_drive_in_order():
    src = SyntheticFrameSource(3, 160, 90, 10.0)
    a, b = src.read(), src.read()
    assert a.shape == (90, 160, 3) and a.dtype == np.uint8
    assert b.tobytes() == Drive(3, CameraModel().scaled(160, 90), 10.0).frame(1).image.tobytes()
    src.close()
    assert src.read() is None


def test_lights_cycle_and_drive_reports_state():
    from perception_nodes.synth.render import light_state
    from perception_nodes.synth.world import Prop

    p = Prop("light", 0.0, 0.0, {"off": False, "phase": 0.0})
    states = [light_state(p, t) for t in np.arange(0.0, 20.0, 0.5)]
    assert states[0] == C.LIGHT_GREEN and C.LIGHT_YELLOW in states and C.LIGHT_RED in states
    assert light_state(p, 3.0) == light_state(p, 23.0)   # periodic
    assert light_state(Prop("light", 0.0, 0.0, {"off": True, "phase": 0.0}), 5.0) == C.LIGHT_OFF
    cam = CameraModel().scaled(320, 180)
    for seed in range(40):   # a drive frame reports the light's state at that instant
        d = Drive(seed, cam, fps=2.0)
        lights = {p.track_id: p for idx in range(0, 6) for p in d.world.chunk(idx) if p.kind == "light"}
        if not lights:
            continue
        checked = 0
        for i in (0, 3):
            for o in d.frame(i).objects:
                if o.kind == "traffic_light":
                    cut = o.box[0] <= 0 or o.box[1] <= 0 or o.box[2] >= cam.width or o.box[3] >= cam.height
                    assert o.light_state == light_state(lights[o.track_id], i / 2.0) or (
                        cut and o.light_state == C.LIGHT_UNKNOWN)
                    checked += 1
        if checked:
            return
    pytest.fail("no drive with a traffic light")


def test_a_light_whose_lit_lamp_is_out_of_frame_has_no_colour_label():
    """Val scene 1,000,250: a light cut by the top edge shows its housing but not its lit lamp."""
    lights = [o for o in render_scene(1_000_250).objects if o.kind == "traffic_light"]
    cut = [o for o in lights if o.box[1] <= 0]
    assert len(cut) == 1 and cut[0].light_state == C.LIGHT_UNKNOWN and cut[0].box[3] - cut[0].box[1] > 40
    assert all(o.light_state != C.LIGHT_UNKNOWN for o in lights if o.box[1] > 0)


def test_truncation_is_the_share_of_the_object_outside_the_image():
    from perception_nodes.synth.raster import Canvas, Face

    cam = CameraModel()
    canvas = Canvas(cam)
    # 2 m x 2 m squares 10 m ahead (200 x 200 px): one centred, one with its left half beyond x = 0
    for inst, x_px in ((0, 640.0), (1, 0.0)):
        x = (x_px - cam.cx) / cam.fx * 10.0
        outline = np.array([[x - 1, -1, 10], [x + 1, -1, 10], [x + 1, 1, 10], [x - 1, 1, 10]], np.float64)
        canvas.draw(Face(outline, (0, 0, 255), C.CAR, inst))
    assert canvas.truncation(0) == 0.0
    assert canvas.truncation(1) == pytest.approx(0.5, abs=0.01)
    assert canvas.truncation(7) == 0.0     # never drawn


def test_objects_cut_by_the_frame_report_their_truncation():
    """Val scene 1,000,019: a person at the right edge, 1 px of him in the image."""
    objects = render_scene(1_000_019).objects
    edge = [o for o in objects if o.kind == "person" and o.box[2] >= 1280 and o.box[2] - o.box[0] <= 2]
    assert len(edge) == 1 and edge[0].truncation > 0.8
    inside = [o for o in objects if 0 < o.box[0] and o.box[2] < 1280 and 0 < o.box[1] and o.box[3] < 720]
    assert inside and all(o.truncation == 0.0 for o in inside)


def test_ego_stops_at_red_lights_and_moves_on():
    from perception_nodes.synth.render import light_state

    stopped_at_red = False
    for seed in range(10):
        w = Drive(seed).world
        speeds = []
        for t in np.arange(0.0, 60.0, 0.5):
            s, v, _ = w.ego_state(float(t))
            speeds.append(v)
            stop = w._next_stop(s)
            if v < 0.05 and stop is not None and stop[0] < 5.0:
                # (a light that just turned green: the ego needs a moment to start)
                assert light_state(stop[1], float(t) - 0.2) in (C.LIGHT_RED, C.LIGHT_YELLOW)
                stopped_at_red = True
        assert max(speeds) <= w.cfg.ego_speed + 1e-6 and min(speeds) >= 0.0
        assert w.ego_state(59.0)[0] > w.ego_state(1.0)[0]   # the drive goes on
    assert stopped_at_red
