"""Every step of the hierarchical distance on hand-made arrays, then the whole function."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception_nodes.classes import CAR, ROAD, SKY, TRUCK
from perception_nodes.fusion.distance import (
    DistanceConfig, average_pool, box_depth, contact_depth, crop_depth, exclude_boxes, fit_inverse_depth_rows,
    gaussian_inliers, ground_contact_distance, grouped_average_pool, hierarchical_distance,
    hierarchical_from_crop, invalid_to_nan, mask_by_classes, median_distance, min_pool, nan_free_mean,
    occluders, quantile_distance, scale_box)

NAN = np.nan


def test_scale_box_maps_image_pixels_to_depth_pixels() -> None:
    # 1280x720 image, 320x180 depth: factor 1/4; floor / ceil widen to whole depth pixels
    assert scale_box((400, 200, 801, 403), (1280, 720), (180, 320)) == (100, 50, 201, 101)


def test_scale_box_keeps_a_thin_box_and_clips() -> None:
    assert scale_box((10.2, 10.2, 10.4, 10.4), (100, 100), (10, 10)) == (1, 1, 2, 2)
    assert scale_box((-50, -5, 2000, 30), (100, 100), (10, 10)) == (0, 0, 10, 3)


@pytest.mark.parametrize("box", [(5, 5, 5, 9), (5, 9, 8, 2), (200, 200, 300, 300), (NAN, 0, 1, 1)])
def test_scale_box_rejects_empty_outside_and_nan_boxes(box) -> None:
    assert scale_box(box, (100, 100), (10, 10)) is None
    assert crop_depth(np.ones((10, 10)), None).shape == (0, 0)


def test_invalid_to_nan_replaces_zero_negative_and_inf_only() -> None:
    out = invalid_to_nan(np.array([[0.0, 2.0], [-1.0, np.inf]], np.float32))
    assert np.isnan(out[0, 0]) and out[0, 1] == 2.0 and np.isnan(out[1]).all()


def test_mask_by_classes_keeps_only_vehicle_pixels() -> None:
    crop = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    classes = np.array([[CAR, ROAD], [TRUCK, SKY]], np.uint8)
    out = mask_by_classes(crop, classes, (CAR, TRUCK))
    np.testing.assert_array_equal(np.isnan(out), [[False, True], [False, True]])
    with pytest.raises(ValueError):
        mask_by_classes(crop, classes[:1], (CAR,))


def test_min_pool_takes_the_3x3_minimum_ignoring_nan() -> None:
    a = np.array([[5, 6, 7, 8],
                  [4, NAN, 9, 9],
                  [9, 9, 9, 2]], np.float32)
    out = min_pool(a, 3)
    assert out.shape == a.shape
    # interior pixel (1, 1): its NaN is ignored, minimum of its neighbours is 4
    assert out[1, 1] == 4
    # border pixels see only their in-image neighbours (NaN padding, not zero padding)
    assert out[0, 0] == 4 and out[0, 3] == 7 and out[2, 3] == 2 and out[2, 0] == 4


def test_min_pool_of_all_nan_windows_stays_nan() -> None:
    a = np.full((4, 4), NAN, np.float32)
    a[0, 0] = 3.0
    out = min_pool(a, 3)
    assert out[0, 0] == 3 and out[1, 1] == 3
    assert np.isnan(out[2:, :]).all() and np.isnan(out[:, 2:]).all()


def test_min_pool_on_a_single_pixel_and_empty_crop() -> None:
    assert min_pool(np.array([[7.0]], np.float32)).tolist() == [[7.0]]
    assert min_pool(np.empty((0, 0), np.float32)).shape == (0, 0)


def test_gaussian_inliers_drop_outliers_beyond_two_sigma() -> None:
    values = np.array([10.0] * 20 + [10.5] * 20 + [60.0, NAN], np.float32)
    out = gaussian_inliers(values, 2.0)
    assert np.isnan(out[40]) and np.isnan(out[41])
    assert np.isfinite(out[:40]).all()


def test_gaussian_inliers_keep_constant_values_and_all_nan() -> None:
    np.testing.assert_array_equal(gaussian_inliers(np.full(5, 3.0, np.float32)), np.full(5, 3.0))
    assert np.isnan(gaussian_inliers(np.full(3, NAN, np.float32))).all()


def test_average_pool_sizes_and_partial_groups() -> None:
    a = np.arange(35, dtype=np.float32).reshape(5, 7)
    assert average_pool(a, 2).shape == (3, 4)
    assert average_pool(a, 3).shape == (2, 3)
    assert average_pool(a, 5).shape == (1, 2)
    # bottom-right partial group of the 2x2 pooling holds only the last pixel
    assert average_pool(a, 2)[2, 3] == 34
    assert average_pool(a, 2)[0, 0] == pytest.approx((0 + 1 + 7 + 8) / 4)


def test_average_pool_ignores_nan_and_keeps_empty_groups_nan() -> None:
    a = np.array([[1, NAN, NAN, NAN], [3, NAN, NAN, NAN]], np.float32)
    out = average_pool(a, 2)
    assert out[0, 0] == 2 and np.isnan(out[0, 1])


def test_grouped_average_pool_concatenates_all_kernels() -> None:
    a = np.ones((10, 12), np.float32)
    out = grouped_average_pool(a, (2, 3, 5))
    assert out.shape == (5 * 6 + 4 * 4 + 2 * 3,)
    assert out.shape == (52,)
    assert grouped_average_pool(a, (2,)).shape == (30,)


def test_nan_free_mean() -> None:
    assert nan_free_mean(np.array([1.0, NAN, 3.0])) == 2.0
    assert math.isnan(nan_free_mean(np.array([NAN, NAN])))
    assert math.isnan(nan_free_mean(np.empty(0)))


def _scene_patch() -> tuple[np.ndarray, np.ndarray]:
    """A 100x100 depth map: background at 40 m, a car face at 10 m in rows/cols 30..70, some holes."""
    depth = np.full((100, 100), 40.0, np.float32)
    classes = np.full((100, 100), ROAD, np.uint8)
    depth[30:70, 30:70] = 10.0
    classes[30:70, 30:70] = CAR
    depth[40, 40:45] = 0.0            # holes in the depth (zeros)
    depth[50, 50] = 2.0               # a single noisy near pixel: min-pool spreads it, inliers drop it
    return depth, classes


def test_full_function_on_a_known_patch() -> None:
    depth, classes = _scene_patch()
    box = (30, 30, 70, 70)
    assert hierarchical_distance(depth, box, (100, 100)) == pytest.approx(10.0, abs=1e-4)
    assert median_distance(depth, box, (100, 100)) == pytest.approx(10.0)


def test_box_with_background_is_pulled_to_the_near_face() -> None:
    depth, classes = _scene_patch()
    box = (25, 25, 75, 75)  # 5 px of 40 m background on each side
    unmasked = hierarchical_distance(depth, box, (100, 100))
    masked = hierarchical_distance(depth, box, (100, 100), classes, DistanceConfig(use_mask=True))
    assert masked == pytest.approx(10.0, abs=1e-4)
    # unmasked, the 36 % background survives the 2-sigma test (two modes); the min-pool still pulls
    # the result below the plain mean of the box
    plain_mean = float(np.nanmean(invalid_to_nan(depth[25:75, 25:75])))
    assert 10.0 < unmasked < plain_mean - 1.0


def test_full_function_scales_the_box_to_a_smaller_depth_map() -> None:
    depth, _ = _scene_patch()
    # the same scene as seen by a 400x400 camera: boxes are 4x larger than depth pixels
    assert hierarchical_distance(depth, (120, 120, 280, 280), (400, 400)) == pytest.approx(10.0, abs=1e-4)


def test_empty_and_all_nan_boxes_are_invalid() -> None:
    depth, classes = _scene_patch()
    assert math.isnan(hierarchical_distance(depth, (50, 50, 50, 60), (100, 100)))
    assert math.isnan(hierarchical_distance(depth, (150, 150, 160, 160), (100, 100)))
    holes = np.zeros((100, 100), np.float32)
    assert math.isnan(hierarchical_distance(holes, (10, 10, 40, 40), (100, 100)))
    assert math.isnan(median_distance(holes, (10, 10, 40, 40), (100, 100)))
    # the mask removes every pixel of a box on the road only: invalid, or unmasked with the fallback
    road_box = (0, 80, 20, 100)
    strict = DistanceConfig(use_mask=True, mask_fallback=False)
    assert math.isnan(hierarchical_distance(depth, road_box, (100, 100), classes, strict))
    assert hierarchical_distance(depth, road_box, (100, 100), classes, DistanceConfig(use_mask=True)) == 40.0
    assert math.isnan(hierarchical_from_crop(np.empty((0, 0), np.float32)))


def test_min_valid_pixels_makes_sparse_boxes_invalid() -> None:
    depth = np.zeros((20, 20), np.float32)
    depth[5, 5] = 8.0
    assert hierarchical_distance(depth, (0, 0, 10, 10), (20, 20)) == pytest.approx(8.0)
    assert math.isnan(hierarchical_distance(depth, (0, 0, 10, 10), (20, 20),
                                            config=DistanceConfig(min_valid_pixels=2)))


def test_box_depth_rejects_mismatched_class_map() -> None:
    depth, classes = _scene_patch()
    with pytest.raises(ValueError):
        box_depth(depth, (0, 0, 10, 10), (100, 100), classes[:50], DistanceConfig(use_mask=True))


def test_mask_off_ignores_the_class_map() -> None:
    depth, classes = _scene_patch()
    box = (0, 80, 20, 100)
    assert hierarchical_distance(depth, box, (100, 100), classes) == pytest.approx(40.0)


def test_evaluate_distance_table_on_a_hand_made_frame() -> None:
    from types import SimpleNamespace

    from perception_nodes.classes import CATEGORY_PEDESTRIAN, CATEGORY_VEHICLE
    from perception_nodes.fusion.evaluate import evaluate_distance, ground_truth_source, variants

    depth, classes = _scene_patch()
    big = np.kron(depth, np.ones((8, 8), np.float32))          # 800x800 "camera": boxes of 320x320 px
    ids = np.kron(classes, np.ones((8, 8), np.uint8))
    objects = [SimpleNamespace(box=(200, 200, 600, 600), category=CATEGORY_VEHICLE, distance_m=10.0),
               SimpleNamespace(box=(240, 240, 560, 560), category=CATEGORY_VEHICLE, distance_m=20.0),  # RA 0.5
               SimpleNamespace(box=(0, 0, 50, 50), category=CATEGORY_VEHICLE, distance_m=40.0),       # too small
               SimpleNamespace(box=(0, 0, 400, 400), category=CATEGORY_PEDESTRIAN, distance_m=40.0)]  # not a vehicle
    frame = SimpleNamespace(image=np.zeros((800, 800, 3), np.uint8), objects=objects, depth=big, class_ids=ids)
    table = evaluate_distance([frame], {"gt": ground_truth_source})["gt"]
    assert set(table) == {v[0] for v in variants()} and len(table) == 16
    masked = table["hierarchical mask on"]
    assert masked["count"] == 2 and masked["share_correct"] == 0.5
    assert masked["mean_ra"] == pytest.approx((1.0 + 0.5) / 2, abs=1e-4)


def test_eval_distance_cli_prints_the_table(tmp_path, capsys) -> None:
    import json

    from perception_nodes.cli import main

    out = tmp_path / "d.json"
    assert main(["eval", "distance", "--frames", "2", "--depth", "gt", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "hierarchical" in text and "median" in text and "share RA>0.8" in text
    figures = json.loads(out.read_text())
    assert {"hierarchical mask off", "hierarchical mask on", "median mask off", "median mask on",
            "hierarchical mask on excl. occluders"} <= set(figures["results"]["gt"])



def test_eval_distance_runs_sgdepth_as_the_node_configures_it(tmp_path) -> None:
    """The synthetic eval reads config/sgdepth_node.yaml; --scale-method / --camera-height override it."""
    import json

    from perception_nodes.cli import main
    from perception_nodes.params import load_defaults

    out = tmp_path / "d.json"
    assert main(["eval", "distance", "--frames", "1", "--depth", "sgdepth", "--scale-method", "ground_plane",
                 "--camera-height", "1.4", "--json", str(out)]) == 0
    assert "scale ground_plane, camera height 1.4 m" in json.loads(out.read_text())["sources"]["sgdepth"]
    assert main(["eval", "distance", "--frames", "1", "--depth", "sgdepth", "--json", str(out)]) == 0
    node = load_defaults("sgdepth_node")
    assert (f"scale {node['scale_method']}, camera height {node['camera_height_m']} m"
            in json.loads(out.read_text())["sources"]["sgdepth"])

def test_occluders_are_overlapping_boxes_reaching_lower() -> None:
    target = (100, 100, 200, 180)
    front = (150, 120, 260, 220)      # overlaps, bottom lower: nearer
    behind = (120, 90, 180, 150)      # overlaps, bottom higher: farther
    apart = (300, 100, 400, 300)      # lower but no overlap
    assert occluders(target, [target, front, behind, apart]) == [front]


def test_exclude_boxes_blanks_occluder_pixels_in_depth_resolution() -> None:
    crop = np.ones((10, 10), np.float32)  # depth pixels 10..20 of a 40x40 map = image px 20..40 of 80x80
    out = exclude_boxes(crop, (10, 10, 20, 20), [(30, 30, 80, 80)], (80, 80), (40, 40))
    assert np.isnan(out[5:, 5:]).all() and np.isfinite(out[:5, :]).all() and np.isfinite(out[:, :5]).all()


def test_excluding_an_occluder_recovers_the_far_vehicle() -> None:
    depth = np.full((100, 100), 50.0, np.float32)
    classes = np.full((100, 100), ROAD, np.uint8)
    depth[20:60, 20:60], classes[20:60, 20:60] = 30.0, CAR    # far car
    depth[40:80, 40:80], classes[40:80, 40:80] = 10.0, CAR    # near car in front, covering a quarter
    far, near = (20, 20, 60, 60), (40, 40, 80, 80)
    cfg = DistanceConfig(use_mask=True)
    assert hierarchical_distance(depth, far, (100, 100), classes, cfg) < 25.0   # pulled to the occluder
    fixed = hierarchical_distance(depth, far, (100, 100), classes, cfg, occluders(far, [far, near]))
    assert fixed == pytest.approx(30.0, abs=1e-4)
    # excluding everything would leave nothing: keep the unexcluded crop
    assert math.isfinite(hierarchical_distance(depth, far, (100, 100), classes, cfg, [(0, 0, 100, 100)]))


def test_quantile_distance_takes_the_near_tail() -> None:
    depth = np.full((10, 10), 30.0, np.float32)
    depth[:, :2] = 10.0  # 20 % of the box at 10 m (the object's own surface), the rest bled to 30 m
    assert quantile_distance(depth, (0, 0, 10, 10), (10, 10), config=DistanceConfig(quantile=10)) == 10.0
    assert quantile_distance(depth, (0, 0, 10, 10), (10, 10), config=DistanceConfig(quantile=50)) == 30.0
    assert math.isnan(quantile_distance(np.zeros((10, 10), np.float32), (0, 0, 10, 10), (10, 10)))


def _road_scene(width: int = 200, height: int = 100, horizon: float = 40.0, f_h: float = 600.0):
    """Flat road below the horizon (depth = f * h / (row - horizon), row at pixel centres), sky above."""
    rows = np.arange(height, dtype=np.float64)[:, None] + 0.5
    depth = np.where(rows > horizon + 1, f_h / np.maximum(rows - horizon, 1e-6), 100.0) * np.ones((1, width))
    classes = np.where(rows > horizon + 1, ROAD, SKY) * np.ones((1, width), np.uint8)
    return depth.astype(np.float32), classes.astype(np.uint8)


def test_fit_inverse_depth_rows_recovers_a_plane_and_trims_outliers() -> None:
    rows = np.repeat(np.arange(60, 66) + 0.5, 5)
    depths = 600.0 / (rows - 40.0)
    depths[3] = 500.0                                   # one mislabelled pixel
    a, b = fit_inverse_depth_rows(rows, depths)
    assert a == pytest.approx(1 / 600.0, rel=1e-3) and b == pytest.approx(-40.0 / 600.0, rel=1e-3)
    assert fit_inverse_depth_rows(np.full(5, 60.5), np.ones(5)) is None     # one row defines no slope


def test_contact_depth_reads_the_road_at_the_bottom_edge_sub_pixel() -> None:
    depth, classes = _road_scene()
    box = (80.0, 45.0, 120.0, 60.25)                    # stands on image row 60.25 (same scale as depth)
    depth[45:60, 80:120], classes[45:60, 80:120] = 80.0, CAR   # its own depth bled to the background
    assert contact_depth(depth, box, (200, 100), classes) == pytest.approx(600.0 / 20.25, rel=1e-3)
    # boxes scaled: a 400x200 image over this 200x100 depth map
    doubled = tuple(2 * v for v in box)
    assert contact_depth(depth, doubled, (400, 200), classes) == pytest.approx(600.0 / 20.25, rel=1e-3)


@pytest.mark.parametrize("case", ["no classes", "truncated", "hidden", "no ground", "no rows"])
def test_contact_depth_is_nan_when_the_contact_is_not_seen(case) -> None:
    depth, classes = _road_scene()
    box, exclude, ids, cfg = (80.0, 45.0, 120.0, 60.0), [], classes, DistanceConfig()
    if case == "no classes":
        ids = None
    elif case == "truncated":
        box = (80.0, 60.0, 120.0, 99.0)                 # touches the image bottom
    elif case == "hidden":
        exclude = [(70.0, 50.0, 125.0, 90.0)]          # a nearer object covers the whole bottom edge
    elif case == "no ground":
        ids = np.full_like(classes, CAR)
    else:
        cfg = DistanceConfig(contact_band=1)            # one row cannot define the fit
    assert math.isnan(contact_depth(depth, box, (200, 100), ids, cfg, exclude=exclude))


def test_contact_depth_uses_the_columns_an_occluder_leaves_visible() -> None:
    depth, classes = _road_scene()
    box = (80.0, 45.0, 120.0, 60.0)
    front = (60.0, 50.0, 95.0, 90.0)                    # hides the left 40 % of the bottom edge
    depth[60:90, 60:95], classes[60:90, 60:95] = 5.0, CAR
    assert contact_depth(depth, box, (200, 100), classes, exclude=[front]) == pytest.approx(30.0, rel=1e-3)
    assert math.isnan(contact_depth(depth, box, (200, 100), classes, DistanceConfig(contact_min_visible=0.7),
                                    exclude=[front]))


def test_ground_contact_distance_falls_back_to_the_in_box_quantile() -> None:
    depth, classes = _road_scene()
    far = (80.0, 45.0, 120.0, 60.0)
    depth[45:60, 80:120], classes[45:60, 80:120] = 80.0, CAR
    assert ground_contact_distance(depth, far, (200, 100), classes) == pytest.approx(30.0, rel=1e-3)
    assert ground_contact_distance(depth, far, (200, 100), None) == pytest.approx(80.0)   # no classes
    near = (40.0, 50.0, 160.0, 99.5)                    # truncated at the bottom: quantile
    depth[50:, 40:160] = 4.0
    assert ground_contact_distance(depth, near, (200, 100), classes) == pytest.approx(4.0)
    # nearer than contact_near_m by its own depths: the quantile, even with the ground visible
    depth[45:60, 80:120] = 6.0
    assert ground_contact_distance(depth, far, (200, 100), classes) == pytest.approx(6.0)
