"""Tracker (ids, smoothing, range rate, TTC) and the scene summary (lane, lights, signs, warnings)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception_nodes.classes import (CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_TRAFFIC_SIGN,
                                      CATEGORY_VEHICLE, LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN, SIGN_NAMES)
from perception_nodes.fusion.engine import (DISTANCE_NO_DEPTH, DISTANCE_NO_PIXELS, DISTANCE_NOT_MEASURED,
                                            DISTANCE_VALID, FusionConfig, FusionEngine)
from perception_nodes.fusion.scene import (WARN_FORWARD_COLLISION, WARN_LANE_DEPARTURE_LEFT,
                                           WARN_LANE_DEPARTURE_RIGHT, WARN_PARTIAL, WARN_PEDESTRIAN_AHEAD,
                                           WARN_RED_LIGHT, FusedObject, LaneInfo, SceneConfig,
                                           bottom_edge_overlap, default_corridor, light_name, relevant_light,
                                           sign_name, signs_ahead, summarise)
from perception_nodes.fusion.tracking import (DistanceFilter, Track, Tracker, TrackerConfig, centre_distance,
                                              greedy_match, iou, time_to_collision)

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
    # 12 px to the right: IoU 160 / 640 = 0.25 (under 0.3), centres 12 / 28.28 = 0.42 diagonals apart (<= 0.5)
    start, moved = (100, 100, 120, 120), (112, 100, 132, 120)
    assert iou(start, moved) == pytest.approx(0.25)
    assert centre_distance(start, moved) == pytest.approx(12 / math.hypot(20, 20))
    tracker = Tracker()
    assert tracker.update(0.0, [start], [V], [50.0])[0].track_id == 1
    assert tracker.update(0.1, [moved], [V], [50.0])[0].track_id == 1      # the fallback keeps the track
    # 22 px more: no overlap, 0.78 diagonals: too far even for the fallback -> a new track
    far = (134, 100, 154, 120)
    assert iou(moved, far) == 0.0 and centre_distance(moved, far) == pytest.approx(22 / math.hypot(20, 20))
    assert tracker.update(0.2, [far], [V], [50.0])[0].track_id == 2
    # the same jump with a looser centre threshold is the same object
    loose = Tracker(TrackerConfig(centre_threshold=0.8))
    loose.update(0.0, [moved], [V], [50.0])
    assert loose.update(0.1, [far], [V], [50.0])[0].track_id == 1


def test_centre_distance_and_iou_on_boxes_that_are_neither_square_nor_at_the_origin() -> None:
    a, b = (10, 40, 30, 50), (40, 60, 80, 80)            # 20 x 10 and 40 x 20
    # centres (20, 45) and (60, 70); mean diagonal (hypot(20, 10) + hypot(40, 20)) / 2
    assert centre_distance(a, b) == pytest.approx(math.hypot(40, 25) / ((math.hypot(20, 10) + math.hypot(40, 20)) / 2))
    assert centre_distance(b, a) == pytest.approx(centre_distance(a, b))
    tiny_a, tiny_b = (0, 0, 0.1, 0.1), (0.1, 0, 0.2, 0.1)   # diagonals under 1 px are not clamped up
    assert centre_distance(tiny_a, tiny_b) == pytest.approx(0.1 / math.hypot(0.1, 0.1))
    assert centre_distance((5, 5, 5, 5), (5, 5, 5, 5)) == 0.0
    # IoU: 10 x 20 and 10 x 20 boxes offset by 5 in x and 10 in y: inter 5 x 10 = 50, union 400 - 50
    assert iou((10, 20, 20, 40), (15, 30, 25, 50)) == pytest.approx(50 / 350)
    assert iou((15, 30, 25, 50), (10, 20, 20, 40)) == pytest.approx(50 / 350)
    assert iou((0, 0, 10, 10), (20, 0, 30, 10)) == 0.0      # apart in x, level in y
    assert iou((0, 0, 10, 10), (0, 20, 10, 30)) == 0.0      # apart in y
    assert iou((0, 0, 0.5, 0.5), (0, 0, 0.5, 0.5)) == pytest.approx(1.0)   # union under 1 px^2
    assert iou((3, 3, 3, 3), (3, 3, 3, 3)) == 0.0           # no area: 0, not a division by zero


def test_greedy_match_prefers_iou_pairs_then_the_nearest_centre() -> None:
    cfg = TrackerConfig()
    det = [(0, 0, 100, 100)]
    overlap = Track(1, V, (0, 0, 100, 35), 0.0)      # IoU 0.35: an IoU pair
    centred = Track(2, V, (45, 45, 55, 55), 0.0)     # same centre (distance 0), IoU 0.01: a centre pair
    assert greedy_match([centred, overlap], det, cfg) == {0: 1}
    # among centre pairs the nearer wins: 12 px (0.42 diagonals, IoU 0.25) before 14 px (0.49, IoU 0.18)
    det = [(0, 100, 20, 120)]
    near, farther = Track(1, V, (12, 100, 32, 120), 0.0), Track(2, V, (-14, 100, 6, 120), 0.0)
    assert iou(near.box, det[0]) < 0.3 and iou(farther.box, det[0]) < 0.3
    assert centre_distance(farther.box, det[0]) <= 0.5
    assert greedy_match([farther, near], det, cfg) == {0: 1}
    assert greedy_match([near, farther], det, cfg) == {0: 0}
    assert greedy_match([], det, cfg) == {} and greedy_match([near], [], cfg) == {}


def test_greedy_match_threshold_edges_are_inclusive() -> None:
    # IoU exactly 0.5 with the IoU threshold 0.5 (centre fallback off)
    cfg = TrackerConfig(iou_threshold=0.5, centre_threshold=0.0)
    track = Track(1, V, (0, 0, 10, 10), 0.0)
    assert greedy_match([track], [(0, 0, 10, 20)], cfg) == {0: 0}
    assert greedy_match([track], [(0, 0, 10, 21)], cfg) == {}
    # centres exactly 1.0 mean diagonal apart (30-40-50 boxes touching at a corner): score 0, still a match
    cfg = TrackerConfig(centre_threshold=1.0)
    assert greedy_match([Track(1, V, (0, 0, 30, 40), 0.0)], [(30, 40, 60, 80)], cfg) == {0: 0}
    assert greedy_match([Track(1, V, (0, 0, 30, 40), 0.0)], [(31, 40, 61, 80)], cfg) == {}


def test_greedy_match_gives_each_track_once_and_goes_on_after_a_conflict() -> None:
    cfg = TrackerConfig()
    t0, t1 = Track(1, V, (0, 0, 100, 100), 0.0), Track(2, V, (60, 0, 160, 100), 0.0)
    # d0 = t0 exactly (IoU 1); d1 overlaps t0 (IoU 0.82) more than t1 (IoU 0.54): t0 is taken, d1 gets t1
    d0, d1 = (0, 0, 100, 100), (10, 0, 110, 100)
    assert greedy_match([t0, t1], [d1, d0], cfg) == {1: 0, 0: 1}
    # two detections, one track: only one gets it
    assert greedy_match([t0], [d0, d1], cfg) == {0: 0}
    tracker = Tracker()
    tracker.update(0.0, [(0, 0, 100, 100)], [V], [20.0])
    ids = [o.track_id for o in tracker.update(0.1, [(10, 0, 110, 100), (0, 0, 100, 100)], [V, V], [20.0, 20.0])]
    assert ids == [2, 1]


def test_a_far_detection_starts_a_new_track() -> None:
    tracker = Tracker()
    tracker.update(0.0, [(0, 0, 50, 50)], [V], [10.0])
    assert tracker.update(0.1, [(500, 500, 550, 550)], [V], [10.0])[0].track_id == 2
    assert [t.track_id for t in tracker.tracks] == [1, 2]


def test_same_stamp_frame_counts_as_in_order_and_age_limit_is_inclusive() -> None:
    tracker = Tracker(TrackerConfig(max_age_s=0.5))
    tracker.update(1.0, [(0, 0, 50, 50)], [V], [10.0])
    second = tracker.update(1.0, [(500, 0, 550, 50)], [V], [12.0])      # same stamp: may start a track
    assert second[0].track_id == 2
    assert tracker.update(1.5, [(0, 0, 50, 50)], [V], [10.0])[0].track_id == 1   # unseen exactly 0.5 s: kept
    assert tracker.update(2.0 + 1e-6, [(500, 0, 550, 50)], [V], [12.0])[0].track_id == 3  # 1.000001 s: dropped


def test_out_of_order_unmatched_detections_report_nothing_and_the_rest_goes_on() -> None:
    tracker = Tracker()
    for i in range(3):
        tracker.update(1.0 + 0.1 * i, [(100, 100, 200, 200)], [V], [20.0 - i])
    late = tracker.update(0.5, [(600, 100, 700, 200), (100, 100, 200, 200)], [V, V], [30.0, 25.0])
    assert len(late) == 2
    assert late[0].track_id == 0 and all(math.isnan(v) for v in (late[0].smoothed_distance_m,
                                                                 late[0].range_rate_mps, late[0].ttc_s))
    assert late[1].track_id == 1
    assert tracker.tracks[0].filter.updates == 3 and tracker.tracks[0].last_seen == pytest.approx(1.2)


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
    assert time_to_collision(6.0, -0.25, 0.25) == 24.0        # closing at exactly the minimum counts
    assert time_to_collision(0.5, -1.0, 0.3) == 0.5 and time_to_collision(-2.0, -1.0, 0.3) == 0.0


def test_filter_prediction_and_duplicate_stamps() -> None:
    f = DistanceFilter()
    assert math.isnan(f.predict(0.0, 1.0))
    f.update(20.0, 1.0, 0.5, 0.1)
    assert f.predict(1.5, 0.5) == 20.0                        # one measurement: a prediction at rate 0
    f.update(19.0, 1.0, 0.5, 0.1)                             # the same stamp again: ignored, no division by 0
    assert (f.updates, f.distance, f.rate) == (1, 20.0, 0.0)
    f.update(19.0, 1.5, 0.5, 0.1)
    # predicted 20, residual -1: distance 19.5, rate 0.1 * -1 / 0.5 = -0.2
    assert f.distance == pytest.approx(19.5) and f.rate == pytest.approx(-0.2) and f.updates == 2
    assert f.predict(2.0, 0.5) == pytest.approx(19.4)         # coasting exactly max_coast_s: still reported
    assert math.isnan(f.predict(2.0 + 1e-6, 0.5))
    assert f.predict(1.0, 0.5) == pytest.approx(19.5)         # before the last measurement: no extrapolation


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


# ---------------------------------------------------------------- scene: exact texts, edges, parameters
def _light_at(cx: float, cy: float, area: float, state: int = LIGHT_GREEN, score: float = 0.9) -> FusedObject:
    half = math.sqrt(area) / 2
    return _light((cx - half, cy - half, cx + half, cy + half), state, score)


def test_relevant_light_trades_size_against_distance_from_the_centre_top() -> None:
    # A: area 100 at (w/2, 0), factor 1. B: half a diagonal away (600 left, 423.3 down), factor 1 - 0.5 * 0.5
    half_diag = math.hypot(*SIZE) / 2
    down = math.sqrt(half_diag ** 2 - 600 ** 2)
    a = _light_at(640, 0, 100.0)
    bigger = _light_at(40, down, 138.0)     # 138 x 0.75 = 103.5 > 100: B
    smaller = _light_at(40, down, 125.0)    # 125 x 0.75 = 93.75 < 100: A
    assert relevant_light([a, bigger], SIZE) is bigger
    assert relevant_light([a, smaller], SIZE) is a
    assert relevant_light([smaller, a], SIZE) is a
    # the same on the right of the centre, and nearer the top at the same distance
    right = _light_at(1240, down, 138.0)
    assert relevant_light([a, right], SIZE) is right


def test_relevant_light_ties_edges_and_other_objects() -> None:
    left, right = _light_at(540, 50, 100.0), _light_at(740, 50, 100.0)   # mirror images: the first stays
    assert relevant_light([left, right], SIZE) is left and relevant_light([right, left], SIZE) is right
    tiny = _light_at(640, 10, 0.25)                                      # a score under 1 still counts
    assert relevant_light([tiny], SIZE) is tiny
    sign = FusedObject(box=(600, 0, 700, 100), category=CATEGORY_TRAFFIC_SIGN, sign_type=1)
    assert relevant_light([sign, tiny], SIZE) is tiny                    # other objects are skipped, not the end
    edge = _light_at(640, 10, 100.0, score=0.3)                          # score == light_min_score: counts
    assert relevant_light([edge], SIZE) is edge
    assert relevant_light([edge], SIZE, SceneConfig(light_min_score=0.31)) is None
    assert relevant_light([], SIZE) is None


def test_signs_ahead_area_score_and_category() -> None:
    def sign(box, t, score=1.0, category=CATEGORY_TRAFFIC_SIGN):
        return FusedObject(box=box, category=category, sign_type=t, score=score)

    # a 0.5 px wide sign has area 20 (not 40): the 5 x 5 one (25) is larger
    assert signs_ahead([sign((0, 0, 0.5, 40), 3), sign((0, 0, 5, 5), 4)]) == [4, 3]
    assert signs_ahead([sign((0, 0, 40, 0.5), 3), sign((0, 0, 5, 5), 4)]) == [4, 3]
    assert signs_ahead([sign((0, 0, 10, 10), 2, score=0.3)]) == [2]             # == sign_min_score counts
    assert signs_ahead([sign((0, 0, 10, 10), 2, score=0.3)], SceneConfig(sign_min_score=0.31)) == []
    assert signs_ahead([sign((0, 0, 10, 10), 2, category=V), sign((0, 0, 10, 10), 0)]) == []  # not signs


def test_bottom_edge_overlap_samples_and_polygon_size() -> None:
    left_part = np.array([[0, 0], [3, 0], [3, 100], [0, 100]], np.float32)
    # 11 samples at x = 0, 1, ..., 10 on y = 50: 0..3 are inside or on the edge -> 4 / 11
    assert bottom_edge_overlap((0, 10, 10, 50), left_part) == pytest.approx(4 / 11)
    assert bottom_edge_overlap((0, 10, 10, 50), left_part, samples=3) == pytest.approx(1 / 3)   # x = 0, 5, 10
    triangle = np.array([[0, 100], [50, 0], [100, 100]], np.float32)
    assert bottom_edge_overlap((40, 10, 60, 90), triangle) == 1.0
    assert bottom_edge_overlap((40, 10, 60, 90), triangle[:2]) == 0.0
    assert bottom_edge_overlap((40, 10, 60, 90), np.empty((0, 2), np.float32)) == 0.0


def test_ego_lane_membership_threshold_and_categories() -> None:
    lane = LaneInfo(ego_polygon=np.array([[0, 0], [3, 0], [3, 100], [0, 100]], np.float32))
    cfg = SceneConfig(ego_overlap=4 / 11)
    at_edge, walker = _vehicle((0, 10, 10, 50)), FusedObject(box=(0, 10, 10, 50), category=P)
    light = _light((0, 10, 10, 50), LIGHT_RED)
    summarise([at_edge, walker, light], lane, (100, 100), config=cfg)
    assert at_edge.in_ego_lane and walker.in_ego_lane and not light.in_ego_lane   # 4/11 >= 4/11
    summarise([at_edge], lane, (100, 100), config=SceneConfig(ego_overlap=0.5))
    assert not at_edge.in_ego_lane
    summarise([at_edge], lane, (100, 100))                                          # default 0.3
    assert at_edge.in_ego_lane


def test_default_corridor_coordinates_and_when_it_is_used() -> None:
    cfg = SceneConfig(corridor_bottom_width=0.4, corridor_top_width=0.1, corridor_top_y=0.6)
    corridor = default_corridor((1000, 500), cfg)
    assert corridor.dtype == np.float32
    assert corridor.tolist() == [[300, 500], [450, 300], [550, 300], [700, 500]]
    assert default_corridor((1000, 500)).tolist() == [[250, 500], [470, 275], [530, 275], [750, 500]]
    # a lane polygon of 3 points is used; of 2 it is not (the corridor of the config is)
    tri = LaneInfo(ego_polygon=np.array([[0, 500], [100, 0], [200, 500]]))
    inside_tri, inside_corridor = _vehicle((90, 400, 110, 480)), _vehicle((480, 400, 520, 480))
    summarise([inside_tri, inside_corridor], tri, (1000, 500), config=cfg)
    assert inside_tri.in_ego_lane and not inside_corridor.in_ego_lane
    line = LaneInfo(ego_polygon=np.array([[0, 500], [100, 0]]))
    summarise([inside_tri, inside_corridor], line, (1000, 500), config=cfg)
    assert not inside_tri.in_ego_lane and inside_corridor.in_ego_lane
    narrow = SceneConfig(corridor_bottom_width=0.02, corridor_top_width=0.01)
    wide = _vehicle((400, 400, 600, 480))
    summarise([wide], None, (1000, 500), config=cfg)
    assert wide.in_ego_lane
    summarise([wide], None, (1000, 500), config=narrow)
    assert not wide.in_ego_lane                            # the config's corridor, not the default one


def test_forward_collision_texts_lead_and_edges() -> None:
    ahead = (600, 400, 680, 460)
    cfg = SceneConfig(fcw_ttc_s=2.5)
    scene = summarise([_vehicle(ahead, d=30.0, ttc=5.0), _vehicle(ahead, d=8.0, ttc=1.5)], None, SIZE, config=cfg)
    assert scene.warning_texts == ["FORWARD COLLISION: vehicle 8.0 m ahead, TTC 1.5 s"]
    assert scene.warnings == WARN_FORWARD_COLLISION
    # the lead is the nearest in-lane vehicle: its TTC (not the farther one's) decides
    assert summarise([_vehicle(ahead, d=30.0, ttc=1.0), _vehicle(ahead, d=8.0, ttc=5.0)], None, SIZE).warnings == 0
    assert summarise([_vehicle(ahead, d=8.0, ttc=2.5)], None, SIZE, config=cfg).warnings == 0   # 2.5 is not < 2.5
    near = SceneConfig(fcw_distance_m=10.0)
    scene = summarise([_vehicle(ahead, d=8.0)], None, SIZE, config=near)   # no TTC, closer than 10 m
    assert scene.warning_texts == ["FORWARD COLLISION: vehicle 8.0 m ahead, TTC n/a"]
    assert summarise([_vehicle(ahead, d=10.0)], None, SIZE, config=near).warnings == 0          # 10 is not < 10
    assert summarise([_vehicle(ahead, d=8.0)], None, SIZE).warnings == 0                        # off by default


def test_nearest_vehicle_ignores_other_categories_and_unknown_distances() -> None:
    walker = FusedObject(box=(0, 400, 40, 460), category=P, distance_m=3.0)
    unknown = _vehicle((0, 400, 100, 460), d=float("nan"))
    far = _vehicle((0, 400, 100, 460), d=40.0, track_id=7, ttc=9.0)
    scene = summarise([walker, unknown, far], None, SIZE)
    assert (scene.vehicle_ahead, scene.nearest_track_id, scene.nearest_distance_m, scene.nearest_ttc_s) == (
        True, 7, 40.0, 9.0)
    scene = summarise([walker, unknown], None, SIZE)
    assert not scene.vehicle_ahead and scene.nearest_track_id == 0 and math.isnan(scene.nearest_distance_m)


def test_scene_texts_in_order_and_warning_edges() -> None:
    red = _light((625, 20, 655, 100), LIGHT_RED)
    walker = FusedObject(box=(620, 420, 660, 500), category=P, distance_m=12.0)
    sign = FusedObject(box=(10, 10, 50, 50), category=CATEGORY_TRAFFIC_SIGN, sign_type=5)
    scene = summarise([red, walker, sign], LaneInfo(ego_offset=-0.9), SIZE, missing=["depth_seg", "lanes"])
    assert scene.warning_texts == ["RED LIGHT: stop", "LANE DEPARTURE LEFT (offset -0.90)", "PEDESTRIAN AHEAD",
                                   "PARTIAL: no depth_seg, lanes for this frame"]
    assert scene.warnings == WARN_RED_LIGHT | WARN_LANE_DEPARTURE_LEFT | WARN_PEDESTRIAN_AHEAD | WARN_PARTIAL
    assert scene.signs_ahead == [5] and scene.light_state == LIGHT_RED and scene.light_confidence == 0.8
    right = summarise([], LaneInfo(ego_offset=0.95), SIZE)
    assert right.warning_texts == ["LANE DEPARTURE RIGHT (offset +0.95)"]
    assert summarise([], LaneInfo(ego_offset=-0.8), SIZE).warnings == 0       # exactly the limit: no warning
    assert summarise([], LaneInfo(ego_offset=0.8), SIZE).warnings == 0
    at_limit = FusedObject(box=(620, 420, 660, 500), category=P, distance_m=25.0)
    assert summarise([at_limit], None, SIZE).warnings == 0                     # 25 m is not closer than 25 m
    unknown = FusedObject(box=(620, 420, 660, 500), category=P)
    assert summarise([unknown], None, SIZE).warnings == WARN_PEDESTRIAN_AHEAD  # unknown distance warns


def test_summarise_passes_its_config_on() -> None:
    light = _light((625, 20, 655, 100), LIGHT_RED, score=0.5)
    sign = FusedObject(box=(10, 10, 50, 50), category=CATEGORY_TRAFFIC_SIGN, sign_type=5, score=0.5)
    strict = SceneConfig(light_min_score=0.6, sign_min_score=0.6)
    scene = summarise([light, sign], None, SIZE, config=strict)
    assert scene.light_state == LIGHT_UNKNOWN and scene.signs_ahead == [] and scene.warnings == 0


def test_light_and_sign_names() -> None:
    assert [light_name(s) for s in range(5)] == ["unknown", "red", "yellow", "green", "off"]
    assert light_name(5) == light_name(-1) == "unknown"
    assert sign_name(1) == "stop" and sign_name(0) == "none"
    assert sign_name(len(SIGN_NAMES)) == sign_name(-1) == "none"
