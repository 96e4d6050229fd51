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


# ---------------------------------------------------------------- boundaries, dtypes, parameters (issue 30)
def test_scale_box_edges() -> None:
    assert scale_box((0, 0, 1, 1), (1, 1), (10, 10)) == (0, 0, 10, 10)        # a 1 px image is an image
    assert scale_box((0, 0, 1, 1), (0, 10), (10, 10)) is None                  # no width
    assert scale_box((0, 0, 1, 1), (10, 0), (10, 10)) is None                  # no height
    assert scale_box((5, 5, 9, 5), (100, 100), (10, 10)) is None               # no height of the box
    assert scale_box((200, 0, 300, 5), (100, 100), (10, 10)) is None           # outside in x only
    assert scale_box((0, 200, 5, 300), (100, 100), (10, 10)) is None           # outside in y only
    assert scale_box((100, 0, 150, 5), (100, 100), (10, 10)) is None           # starts on the right edge
    assert scale_box((0, 100, 5, 150), (100, 100), (10, 10)) is None           # starts on the bottom edge


def test_crops_are_float32_copies() -> None:
    depth = np.arange(16, dtype=np.float32).reshape(4, 4)
    crop = crop_depth(depth, (1, 1, 3, 3))
    crop[:] = -1.0
    assert depth[1, 1] == 5.0                                                   # a copy, not a view
    assert crop_depth(depth.astype(np.float64), (1, 1, 3, 3)).dtype == np.float32
    assert crop_depth(depth, None).dtype == np.float32
    out = invalid_to_nan(np.array([[0.5, 1.0], [0.0, 3.0]]))                   # float64 in
    assert out.dtype == np.float32 and out[0, 0] == 0.5 and out[0, 1] == 1.0 and np.isnan(out[1, 0])
    masked = mask_by_classes(np.ones((2, 2)), np.array([[CAR, ROAD], [ROAD, ROAD]]), [CAR])
    assert masked.dtype == np.float32 and masked[0, 0] == 1.0 and np.isnan(masked[1]).all()
    with pytest.raises(ValueError, match=r"depth crop \(2, 2\) and class crop \(1, 2\) differ in shape"):
        mask_by_classes(np.ones((2, 2)), np.ones((1, 2)), [CAR])


def test_min_pool_sizes_and_dtypes() -> None:
    crop = np.array([[5.0, 1.0, 7.0], [3.0, 9.0, 2.0], [8.0, 6.0, 4.0]])       # float64 in
    # size 2: window rows i-1..i, columns j-1..j (pad 1 before, 0 after)
    two = min_pool(crop, 2)
    assert two.dtype == np.float32 and two.tolist() == [[5, 1, 1], [3, 1, 1], [3, 3, 2]]
    one = min_pool(crop, 1)
    assert one.dtype == np.float32 and one.tolist() == crop.tolist()
    assert min_pool(crop, 3).dtype == np.float32
    big = np.arange(25, dtype=np.float32).reshape(5, 5)
    five = min_pool(big, 5)                                                     # pad 2 each side
    assert five[0, 0] == 0 and five[2, 2] == 0 and five[4, 4] == 12 and five[4, 2] == 10 and five[2, 4] == 2


def test_gaussian_inliers_keep_the_float32_contract() -> None:
    out = gaussian_inliers(np.array([1.0, 1.0, 1.0, 1.0, 9.0]), 1.0)            # mean 2.6, std 3.2
    assert out.dtype == np.float32 and np.isnan(out[4]) and (out[:4] == 1.0).all()


def test_average_pool_edges() -> None:
    assert average_pool(np.array([[5.0]]), 2).tolist() == [[5.0]]              # a single pixel is a group
    empty = average_pool(np.empty((0, 0)), 2)
    assert empty.shape == (0, 0) and empty.dtype == np.float32
    assert average_pool(np.ones((3, 3)), 2).dtype == np.float32
    assert grouped_average_pool(np.ones((2, 2)), ()).shape == (0,)
    assert grouped_average_pool(np.ones((2, 2)), ()).dtype == np.float32


def test_hierarchical_from_crop_uses_its_config() -> None:
    assert hierarchical_from_crop(np.array([[7.0]], np.float32)) == 7.0
    crop = np.array([[10.0, 20.0], [20.0, 20.0]], np.float32)
    assert hierarchical_from_crop(crop) == pytest.approx(10.0)                  # min-pool: all 10
    assert hierarchical_from_crop(crop, DistanceConfig(min_pool_size=1)) == pytest.approx(17.5)
    # inliers: mean 17.5, std 4.33; sigmas 1 drops the 10 (7.5 away), not the 20s (2.5); sigmas 2 keeps it
    assert hierarchical_from_crop(crop, DistanceConfig(min_pool_size=1, inlier_sigmas=1.0)) == pytest.approx(20.0)
    # kernels (2, 3, 5) pool [10, 10 | 10, 30], [10, 10, 10 | 30], [all]: mean of 10, 20, 10, 30, 15 = 17;
    # kernels (1,): the mean of the pixels, 15
    row = np.array([[10.0, 10.0, 10.0, 30.0]], np.float32)
    cfg = DistanceConfig(min_pool_size=1, inlier_sigmas=10.0)
    assert hierarchical_from_crop(row, cfg) == pytest.approx(17.0)
    assert hierarchical_from_crop(row, DistanceConfig(min_pool_size=1, inlier_sigmas=10.0,
                                                      pool_kernels=(1,))) == pytest.approx(15.0)


def test_box_depth_mask_and_exclusion_edges() -> None:
    depth = np.full((10, 10), 20.0, np.float32)
    depth[0, 0] = 5.0
    classes = np.full((10, 10), ROAD, np.uint8)
    classes[0, 0] = CAR                                                          # one vehicle pixel
    masked = DistanceConfig(use_mask=True)
    # exactly min_valid_pixels (1) left by the mask: the mask is used
    assert median_distance(depth, (0, 0, 10, 10), (10, 10), classes, masked) == 5.0
    assert quantile_distance(depth, (0, 0, 10, 10), (10, 10), classes, masked) == 5.0
    assert hierarchical_distance(depth, (0, 0, 10, 10), (10, 10), classes, masked) == 5.0
    # mask off: the class map is ignored
    assert median_distance(depth, (0, 0, 10, 10), (10, 10), classes, DistanceConfig()) == 20.0
    with pytest.raises(ValueError, match=r"class ids \(5, 5\) and depth \(10, 10\) differ in size"):
        box_depth(depth, (0, 0, 10, 10), (10, 10), np.zeros((5, 5), np.uint8), masked)
    # exclusion leaving exactly one pixel is used; a box outside the image with exclusions is just empty
    cover = [(1, 0, 10, 10), (0, 1, 1, 10)]                                     # all but pixel (0, 0)
    assert median_distance(depth, (0, 0, 10, 10), (10, 10), exclude=cover) == 5.0
    assert box_depth(depth, (0, 0, 10, 10), (10, 10), exclude=cover).valid_pixels == 1
    assert math.isnan(hierarchical_distance(depth, (50, 50, 60, 60), (10, 10), exclude=cover))
    assert math.isnan(median_distance(depth, (50, 50, 60, 60), (10, 10), exclude=cover))


def test_min_valid_pixels_is_inclusive() -> None:
    depth = np.zeros((4, 4), np.float32)
    depth[0, :3] = 9.0                                                           # 3 valid pixels
    for fn in (median_distance, quantile_distance):
        assert fn(depth, (0, 0, 4, 4), (4, 4), config=DistanceConfig(min_valid_pixels=3)) == 9.0
        assert math.isnan(fn(depth, (0, 0, 4, 4), (4, 4), config=DistanceConfig(min_valid_pixels=4)))
    one = np.zeros((4, 4), np.float32)
    one[1, 1] = 4.0
    assert median_distance(one, (0, 0, 4, 4), (4, 4)) == 4.0                    # the default: 1 pixel is enough


def test_exclude_boxes_with_an_offset_crop() -> None:
    # crop of depth rows 20..30, columns 10..20 of a 40 x 40 map (image 80 x 80: factor 1/2)
    crop = np.ones((10, 10), np.float32)
    bounds = (10, 20, 20, 30)
    out = exclude_boxes(crop, bounds, [(20, 40, 30, 50)], (80, 80), (40, 40))   # depth cols 10..15, rows 20..25
    assert np.isnan(out[0:5, 0:5]).all() and np.isfinite(out[5:, :]).all() and np.isfinite(out[:, 5:]).all()
    out = exclude_boxes(crop, bounds, [(30, 20, 34, 40)], (80, 80), (40, 40))   # ends exactly at the crop top
    assert np.isfinite(out).all()
    out = exclude_boxes(crop, bounds, [(0, 44, 30, 48)], (80, 80), (40, 40))    # starts left of the crop
    assert np.isnan(out[2:4, 0:5]).all() and np.isfinite(out[:2]).all() and np.isfinite(out[4:]).all()
    assert np.isfinite(out[2:4, 5:]).all()
    out = exclude_boxes(crop, bounds, [(24, 0, 28, 80)], (80, 80), (40, 40))    # a column band, all rows
    assert np.isnan(out[:, 2:4]).all() and np.isfinite(out[:, :2]).all() and np.isfinite(out[:, 4:]).all()


def test_occluders_edges() -> None:
    target = (100, 100, 200, 180)                                               # not square, not at 0
    assert occluders(target, [(199.5, 150, 300, 190)]) == [(199.5, 150, 300, 190)]   # overlap 0.5 px in x
    assert occluders(target, [(200, 150, 300, 190)]) == []                      # touching in x
    assert occluders(target, [(150, 179.5, 250, 190)]) == [(150, 179.5, 250, 190)]   # overlap 0.5 px in y
    assert occluders(target, [(150, 180, 250, 190)]) == []                      # touching in y
    assert occluders(target, [(150, 120, 250, 182)]) == []                      # bottom exactly 2 px lower
    assert occluders(target, [(150, 120, 250, 183)]) == [(150, 120, 250, 183)]
    assert occluders(target, [(150, 120, 250, 181)]) == []                      # 1 px lower: not in front
    assert occluders(target, [(150, 120, 250, 183)], margin_px=5.0) == []
    # a box right of x = 180 (box[3]) but left of x = 200 (box[2]) overlaps
    assert occluders(target, [(185, 120, 250, 190)]) == [(185, 120, 250, 190)]
    tall = (100, 300, 120, 400)                                                  # x 100..120, y 300..400
    assert occluders(tall, [(110, 350, 130, 420)]) == [(110, 350, 130, 420)]
    assert occluders(tall, [(90, 350, 105, 420)]) == [(90, 350, 105, 420)]


def test_visible_columns_scale_and_margin() -> None:
    from perception_nodes.fusion.distance import _visible_columns

    # depth columns 10..29; an object at image x 30..40 with sx 0.5 -> depth 15..20, 1 px margin: 14..20 hidden
    visible = _visible_columns(10, 30, [(30, 0, 40, 0)], 0.5)
    assert visible.tolist() == [True] * 4 + [False] * 7 + [True] * 9
    assert _visible_columns(10, 30, [(100, 0, 120, 0)], 0.5).all()               # right of the band
    assert not _visible_columns(10, 30, [(0, 0, 100, 0)], 0.5).any()             # covers it all


def test_fit_inverse_depth_rows_two_rows_and_iterations() -> None:
    rows = np.array([60.5, 60.5, 61.5, 61.5])
    a, b = fit_inverse_depth_rows(rows, 600.0 / (rows - 40.0))                   # two rows define the line
    assert a == pytest.approx(1 / 600.0) and b == pytest.approx(-40.0 / 600.0)
    a, b = fit_inverse_depth_rows(rows[1:3], 600.0 / (rows[1:3] - 40.0))         # two pixels, two rows
    assert a == pytest.approx(1 / 600.0)
    assert fit_inverse_depth_rows(rows, np.ones(4), iterations=0) == (0.0, 0.0)
    assert fit_inverse_depth_rows(np.array([60.5]), np.ones(1)) is None


def test_contact_depth_edges_of_the_image_and_box() -> None:
    depth, classes = _road_scene()
    expected = 600.0 / 20.25
    box = (80.0, 45.0, 120.0, 60.25)
    assert math.isnan(contact_depth(depth, box, (0, 100), classes))
    assert math.isnan(contact_depth(depth, box, (200, 0), classes))
    with pytest.raises(ValueError, match=r"class ids \(50, 200\) and depth \(100, 200\) differ in size"):
        contact_depth(depth, box, (200, 100), classes[:50])
    # a 1 px wide image over the 200 px depth map (sx = 200)
    assert contact_depth(depth, (0.4, 45.0, 0.6, 60.25), (1, 100), classes) == pytest.approx(expected, rel=1e-3)
    # bottom exactly 2 rows above the image bottom: truncated; 2.5 rows above: measured
    assert math.isnan(contact_depth(depth, (80.0, 45.0, 120.0, 98.0), (200, 100), classes))
    assert math.isfinite(contact_depth(depth, (80.0, 45.0, 120.0, 97.5), (200, 100), classes))
    # a box left of the image centre whose x_max (30) is under its y_min (45)
    assert contact_depth(depth, (10.0, 45.0, 30.0, 60.25), (200, 100), classes) == pytest.approx(expected, rel=1e-3)
    assert math.isnan(contact_depth(depth, (80.5, 45.0, 80.5, 60.25), (200, 100), classes))   # no width


def test_contact_depth_band_pixels_and_visibility_limits() -> None:
    depth, classes = _road_scene()
    expected = 600.0 / 20.25
    box = (80.0, 45.0, 120.0, 60.25)
    assert contact_depth(depth, box, (200, 100), classes, DistanceConfig(contact_band=2)) == pytest.approx(
        expected, rel=1e-3)                                                      # 2 rows are enough
    # a box at the left edge: columns 0..1, 6 rows -> 12 ground pixels
    edge = (0.0, 45.0, 2.0, 60.25)
    assert math.isfinite(contact_depth(depth, edge, (200, 100), classes, DistanceConfig(contact_min_pixels=12)))
    assert math.isnan(contact_depth(depth, edge, (200, 100), classes, DistanceConfig(contact_min_pixels=13)))
    # exactly the share of visible columns asked for (24 of 40 columns: 0.6)
    front = (60.0, 50.0, 95.0, 90.0)
    assert math.isfinite(contact_depth(depth, box, (200, 100), classes, DistanceConfig(contact_min_visible=0.6),
                                       exclude=[front]))


def test_contact_depth_uses_only_positive_finite_ground_in_the_box_columns() -> None:
    depth, classes = _road_scene()
    expected = 600.0 / 20.25
    box = (80.0, 45.0, 120.0, 60.25)
    depth[60, 80:120] = 0.0                                                      # no depth in the first band row
    assert contact_depth(depth, box, (200, 100), classes) == pytest.approx(expected, rel=1e-3)
    depth, classes = _road_scene()
    depth[:, 120:] *= 3.0                                                        # another plane right of the box
    doubled = tuple(2 * v for v in box)                                          # sx = 0.5
    assert contact_depth(depth, doubled, (400, 200), classes) == pytest.approx(expected, rel=1e-3)
    near, near_classes = _road_scene(f_h=15.0)                                   # depths under 1 m are depths
    assert contact_depth(near, box, (200, 100), near_classes) == pytest.approx(15.0 / 20.25, rel=1e-3)


def test_contact_depth_rejects_fits_that_do_not_recede() -> None:
    depth, classes = _road_scene()
    box = (80.0, 45.0, 120.0, 60.25)
    only_first = classes.copy()
    only_first[61:, :] = CAR                                                     # ground in one band row: no fit
    assert math.isnan(contact_depth(depth, box, (200, 100), only_first))
    wall = np.full_like(depth, 12.0)                                             # constant depth: slope 0
    assert math.isnan(contact_depth(wall, box, (200, 100), classes))
    rising = depth.copy()
    rows = np.arange(100, dtype=np.float64)[:, None] + 0.5
    rising[:] = (1.0 / np.maximum(0.01, (110.0 - rows) / 600.0)).astype(np.float32)   # nearer upwards
    assert math.isnan(contact_depth(rising, box, (200, 100), classes))
    # receding, but the fit's inverse depth at the bottom edge (60.25) is negative: horizon at 60.3
    cut = depth.copy()
    cut[60:70] = (600.0 / (rows[60:70] - 60.3)).astype(np.float32)
    assert math.isnan(contact_depth(cut, box, (200, 100), classes))


def test_ground_contact_distance_passes_mask_exclusion_and_near_limit_on() -> None:
    depth, classes = _road_scene()
    far = (80.0, 45.0, 120.0, 60.0)
    depth[45:60, 80:120], classes[45:60, 80:120] = 80.0, CAR
    # in the box: 8 m exactly (== contact_near_m): not nearer, so the ground contact is read
    depth[45:60, 80:120] = 8.0
    assert ground_contact_distance(depth, far, (200, 100), classes) == pytest.approx(30.0, rel=1e-3)
    # the contact hidden by an object in front: the in-box quantile (of the unexcluded pixels)
    front = (70.0, 50.0, 125.0, 90.0)
    assert ground_contact_distance(depth, far, (200, 100), classes, exclude=[front]) == pytest.approx(8.0)
    # with the mask on, the in-box quantile reads only the vehicle pixels
    depth2, classes2 = _road_scene()
    depth2[45:60, 80:120], classes2[45:60, 80:120] = 80.0, CAR
    depth2[45:60, 80:84] = 4.0                                                   # 10 %: not vehicle pixels
    classes2[45:60, 80:84] = ROAD
    cfg = DistanceConfig(use_mask=True, quantile=5.0)
    assert ground_contact_distance(depth2, far, (200, 100), classes2, cfg, exclude=[front]) == pytest.approx(80.0)
