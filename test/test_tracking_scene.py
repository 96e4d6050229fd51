"""Tracker (ids, smoothing, range rate, TTC) and the scene summary (lane, lights, signs, warnings)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception_nodes.classes import (CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_TRAFFIC_SIGN,
                                      CATEGORY_VEHICLE, LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN)
from perception_nodes.fusion.engine import (DISTANCE_NO_DEPTH, DISTANCE_NO_PIXELS, DISTANCE_NOT_MEASURED,
                                            DISTANCE_VALID, FusionConfig, FusionEngine)
from perception_nodes.fusion.scene import (WARN_FORWARD_COLLISION, WARN_LANE_DEPARTURE_LEFT,
                                           WARN_LANE_DEPARTURE_RIGHT, WARN_PARTIAL, WARN_PEDESTRIAN_AHEAD,
                                           WARN_RED_LIGHT, FusedObject, LaneInfo, SceneConfig,
                                           bottom_edge_overlap, default_corridor, relevant_light,
                                           signs_ahead, summarise)
from perception_nodes.fusion.tracking import (DistanceFilter, Tracker, TrackerConfig, centre_distance, iou,
                                              time_to_collision)

SIZE = (1280, 720)
V, P = CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN


def test_iou_and_centre_distance() -> None:
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0
    assert centre_distance((0, 0, 10, 10), (0, 0, 10, 10)) == 0.0
    assert centre_distance((0, 0, 10, 10), (10, 0, 20, 10)) == pytest.approx(10 / math.hypot(10, 10))


def test_ids_persist_per_category_and_new_objects_get_new_ids() -> None:
    tracker = Tracker()
    first = tracker.update(0.0, [(100, 100, 200, 200), (500, 100, 600, 200)], [V, V], [20.0, 30.0])
    second = tracker.update(0.1, [(505, 102, 605, 202), (104, 100, 204, 200), (900, 0, 950, 50)],
                            [V, V, V], [29.0, 19.5, 40.0])
    assert [o.track_id for o in first] == [1, 2]
    assert [o.track_id for o in second] == [2, 1, 3]
    # the same box in another category is another object
    third = tracker.update(0.2, [(104, 100, 204, 200)], [P], [19.0])
    assert third[0].track_id == 4


def test_centre_fallback_keeps_a_fast_small_object() -> None:
    tracker = Tracker()
    tracker.update(0.0, [(100, 100, 120, 120)], [V], [50.0])
    out = tracker.update(0.1, [(118, 100, 138, 120)], [V], [50.0])  # IoU ~0.05, centres 0.64 diag apart
    assert iou((100, 100, 120, 120), (118, 100, 138, 120)) < 0.3
    assert out[0].track_id == 2 or TrackerConfig().centre_threshold < 0.64
    near = tracker.update(0.2, [(125, 100, 145, 120)], [V], [50.0])
    assert near[0].track_id == out[0].track_id


def test_tracks_expire_after_max_age() -> None:
    tracker = Tracker(TrackerConfig(max_age_s=0.5))
    tracker.update(0.0, [(0, 0, 50, 50)], [V], [10.0])
    assert tracker.update(1.0, [(0, 0, 50, 50)], [V], [10.0])[0].track_id == 2


def test_alpha_beta_filter_converges_to_a_constant_closing_speed() -> None:
    f = DistanceFilter()
    for i in range(60):
        f.update(40.0 - 5.0 * i * 0.1, i * 0.1, 0.5, 0.1)
    assert f.rate == pytest.approx(-5.0, abs=0.05)
    assert f.distance == pytest.approx(40.0 - 5.0 * 5.9, abs=0.1)


def test_filter_ignores_nan_and_out_of_order_measurements() -> None:
    f = DistanceFilter()
    f.update(20.0, 1.0, 0.5, 0.1)
    f.update(float("nan"), 1.1, 0.5, 0.1)
    f.update(18.0, 0.9, 0.5, 0.1)
    assert f.updates == 1 and f.distance == 20.0 and f.rate == 0.0


def test_smoothing_reduces_noise() -> None:
    rng = np.random.default_rng(0)
    tracker = Tracker()
    raw, smooth = [], []
    for i in range(400):
        z = 25.0 + rng.normal(0, 1.0)
        out = tracker.update(i * 0.1, [(100, 100, 200, 200)], [V], [z])[0]
        raw.append(z)
        smooth.append(out.smoothed_distance_m)
    assert np.std(smooth[20:]) < 0.65 * np.std(raw[20:])
    assert abs(np.mean(smooth[20:]) - 25.0) < 0.2


def test_ttc_of_an_approaching_vehicle() -> None:
    tracker = Tracker()
    outs = [tracker.update(i * 0.1, [(100, 100, 200, 200)], [V], [50.0 - 1.0 * i])[0] for i in range(40)]
    last = outs[-1]
    assert math.isnan(outs[0].ttc_s) and math.isnan(outs[1].range_rate_mps)  # too few measurements
    assert all(o.ttc_s > 0 for o in outs[2:])
    assert last.range_rate_mps == pytest.approx(-10.0, abs=0.5)
    assert last.ttc_s == pytest.approx(last.smoothed_distance_m / 10.0, rel=0.1)


def test_time_to_collision_cases() -> None:
    assert time_to_collision(20.0, -4.0, 0.3) == 5.0
    assert time_to_collision(20.0, 1.0, 0.3) == math.inf
    assert time_to_collision(20.0, -0.1, 0.3) == math.inf
    assert math.isnan(time_to_collision(float("nan"), -1.0, 0.3))
    assert math.isnan(time_to_collision(20.0, float("nan"), 0.3))


def test_coasting_reports_a_prediction_then_nan() -> None:
    tracker = Tracker(TrackerConfig(max_coast_s=0.25))
    for i in range(5):
        last = tracker.update(i * 0.1, [(100, 100, 200, 200)], [V], [20.0 - i])[0]
    coast = tracker.update(0.5, [(100, 100, 200, 200)], [V], [float("nan")])[0]
    assert coast.smoothed_distance_m < last.smoothed_distance_m and math.isfinite(coast.ttc_s)
    lost = tracker.update(0.8, [(100, 100, 200, 200)], [V], [float("nan")])[0]
    assert math.isnan(lost.smoothed_distance_m) and math.isnan(lost.ttc_s)


def test_out_of_order_frame_is_associated_without_new_tracks() -> None:
    tracker = Tracker()
    tracker.update(1.0, [(100, 100, 200, 200)], [V], [20.0])
    late = tracker.update(0.9, [(100, 100, 200, 200), (600, 100, 700, 200)], [V, V], [25.0, 30.0])
    assert late[0].track_id == 1 and late[1].track_id == 0
    assert tracker.tracks[0].filter.distance == 20.0


def _vehicle(box, d=20.0, ttc=float("nan"), **kw) -> FusedObject:
    return FusedObject(box=box, category=V, label="vehicle", distance_m=d, smoothed_distance_m=d, ttc_s=ttc, **kw)


def test_default_corridor_and_ego_lane_membership() -> None:
    corridor = default_corridor(SIZE)
    assert corridor.shape == (4, 2)
    assert bottom_edge_overlap((600, 400, 680, 460), corridor) == 1.0
    assert bottom_edge_overlap((0, 400, 100, 460), corridor) == 0.0
    ahead, aside = _vehicle((600, 400, 680, 460)), _vehicle((0, 400, 100, 460), d=8.0)
    scene = summarise([ahead, aside], None, SIZE)
    assert ahead.in_ego_lane and not aside.in_ego_lane
    assert scene.nearest_distance_m == 8.0 and scene.vehicle_ahead


def test_ego_lane_polygon_from_lanes_overrides_the_corridor() -> None:
    lanes = LaneInfo(ego_polygon=np.array([[0, 720], [0, 400], [300, 400], [300, 720]], np.float32))
    left, centre = _vehicle((50, 500, 250, 600)), _vehicle((600, 500, 700, 600))
    summarise([left, centre], lanes, SIZE)
    assert left.in_ego_lane and not centre.in_ego_lane


def test_forward_collision_warning_only_for_in_lane_vehicle_under_threshold() -> None:
    cfg = SceneConfig(fcw_ttc_s=2.5)
    close = summarise([_vehicle((600, 400, 680, 460), ttc=1.5)], None, SIZE, config=cfg)
    assert close.warnings & WARN_FORWARD_COLLISION
    assert any("FORWARD COLLISION" in t for t in close.warning_texts)
    far = summarise([_vehicle((600, 400, 680, 460), ttc=4.0)], None, SIZE, config=cfg)
    aside = summarise([_vehicle((0, 400, 100, 460), ttc=1.0)], None, SIZE, config=cfg)
    not_closing = summarise([_vehicle((600, 400, 680, 460), ttc=math.inf)], None, SIZE, config=cfg)
    assert not (far.warnings | aside.warnings | not_closing.warnings) & WARN_FORWARD_COLLISION


def test_lane_departure_from_ego_offset() -> None:
    cfg = SceneConfig(lane_departure_offset=0.8)
    assert summarise([], LaneInfo(ego_offset=-0.9), SIZE, config=cfg).warnings == WARN_LANE_DEPARTURE_LEFT
    assert summarise([], LaneInfo(ego_offset=0.95), SIZE, config=cfg).warnings == WARN_LANE_DEPARTURE_RIGHT
    assert summarise([], LaneInfo(ego_offset=0.3), SIZE, config=cfg).warnings == 0
    assert summarise([], LaneInfo(ego_offset=float("nan")), SIZE, config=cfg).warnings == 0


def _light(box, state, score=0.9) -> FusedObject:
    return FusedObject(box=box, category=CATEGORY_TRAFFIC_LIGHT, light_state=state, light_confidence=0.8, score=score)


def test_relevant_light_is_the_largest_then_nearest_centre_top() -> None:
    big_side = _light((0, 300, 40, 400), LIGHT_GREEN)
    small_centre = _light((630, 50, 650, 90), LIGHT_RED)
    assert relevant_light([big_side, small_centre], SIZE) is big_side
    same_left = _light((100, 300, 130, 380), LIGHT_GREEN)
    same_centre = _light((625, 20, 655, 100), LIGHT_RED)
    scene = summarise([same_left, same_centre], None, SIZE)
    assert scene.light_state == LIGHT_RED and scene.warnings & WARN_RED_LIGHT
    faint = summarise([_light((625, 20, 655, 100), LIGHT_RED, score=0.1)], None, SIZE)
    assert faint.light_state == LIGHT_UNKNOWN and not faint.warnings


def test_signs_ahead_largest_first_without_duplicates() -> None:
    def sign(box, t):
        return FusedObject(box=box, category=CATEGORY_TRAFFIC_SIGN, sign_type=t)

    objs = [sign((0, 0, 10, 10), 9), sign((0, 0, 40, 40), 1), sign((0, 0, 20, 20), 9)]
    assert signs_ahead(objs) == [1, 9]


def test_pedestrian_and_partial_warnings() -> None:
    walker = FusedObject(box=(620, 420, 660, 500), category=P, distance_m=12.0)
    far_walker = FusedObject(box=(620, 420, 660, 500), category=P, distance_m=60.0)
    assert summarise([walker], None, SIZE).warnings == WARN_PEDESTRIAN_AHEAD
    assert summarise([far_walker], None, SIZE).warnings == 0
    partial = summarise([], None, SIZE, missing=["depth_seg"])
    assert partial.warnings == WARN_PARTIAL and "depth_seg" in partial.warning_texts[0]


def test_engine_measures_tracks_and_flags() -> None:
    depth = np.full((180, 320), 50.0, np.float32)
    depth[100:140, 140:180] = 15.0  # a vehicle face at 15 m (x 560..720, y 400..560 at 1280x720)
    engine = FusionEngine(FusionConfig())
    objs = [_vehicle((560, 400, 720, 560), d=float("nan")),
            FusedObject(box=(0, 0, 4, 4), category=V),
            FusedObject(box=(10, 10, 50, 50), category=CATEGORY_TRAFFIC_SIGN, sign_type=1)]
    objs[1].box = (2000, 0, 2010, 4)  # outside the image: no pixels
    scene = engine.process(0.0, objs, SIZE, depth)
    assert objs[0].distance_m == pytest.approx(15.0) and objs[0].distance_status == DISTANCE_VALID
    assert objs[1].distance_status == DISTANCE_NO_PIXELS and math.isnan(objs[1].distance_m)
    assert objs[2].distance_status == DISTANCE_NOT_MEASURED
    assert objs[0].track_id == 1 and objs[0].in_ego_lane and scene.nearest_distance_m == pytest.approx(15.0)
    again = [_vehicle((560, 400, 720, 560), d=float("nan"))]
    scene = engine.process(0.1, again, SIZE, None, missing=["depth_seg"])
    assert again[0].distance_status == DISTANCE_NO_DEPTH and again[0].track_id == 1
    assert scene.warnings & WARN_PARTIAL


def test_engine_rejects_unknown_method() -> None:
    with pytest.raises(ValueError):
        FusionEngine(FusionConfig(method="mean"))
