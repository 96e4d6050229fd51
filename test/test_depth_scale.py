"""depth/scale.py on hand-worked cases: disparity <-> depth, intrinsics, back-projection, the plane fit and
the ground-plane metric factor. (test_sgdepth.py has the pitched-camera case with noise.) Fast, numpy
only: tools/mutation.sh runs these against the module.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception_nodes.depth.scale import (DEFAULT_HFOV_DEG, MAX_DEPTH, MIN_DEPTH, GroundPlaneScaler, Intrinsics,
                                          back_project, depth_to_disp, disp_to_depth, fit_plane_height)


def test_disp_to_depth_default_and_custom_range() -> None:
    assert (MIN_DEPTH, MAX_DEPTH, DEFAULT_HFOV_DEG) == (0.1, 100.0, 65.0)
    scaled, depth = disp_to_depth(np.array([0.0, 1.0, 0.5]))
    # scaled = 1/100 + (1/0.1 - 1/100) * disp
    assert scaled.tolist() == pytest.approx([0.01, 10.0, 0.01 + 9.99 * 0.5])
    assert depth.tolist() == pytest.approx([100.0, 0.1, 1.0 / 5.005])
    scaled, depth = disp_to_depth(np.array([0.0, 0.5, 1.0]), min_depth=1.0, max_depth=10.0)
    assert scaled.tolist() == pytest.approx([0.1, 0.55, 1.0])     # 0.1 + 0.9 * disp
    assert depth.tolist() == pytest.approx([10.0, 1.0 / 0.55, 1.0])


def test_depth_to_disp_inverts_and_clips() -> None:
    # default range: disp = (1/d - 0.01) / 9.99; 1000 m clips to 100 m (0), 0.01 m to 0.1 m (1)
    disp = depth_to_disp(np.array([1000.0, 100.0, 1.0, 0.1, 0.01]))
    assert disp.tolist() == pytest.approx([0.0, 0.0, 0.99 / 9.99, 1.0, 1.0])
    disp = depth_to_disp(np.array([20.0, 2.0, 0.5]), min_depth=1.0, max_depth=10.0)
    assert disp.tolist() == pytest.approx([0.0, (0.5 - 0.1) / 0.9, 1.0])
    d = np.array([0.5, 3.0, 42.0])
    assert disp_to_depth(depth_to_disp(d))[1].tolist() == pytest.approx(d.tolist())
    assert disp_to_depth(depth_to_disp(d, 0.2, 50.0), 0.2, 50.0)[1].tolist() == pytest.approx(d.tolist())


def test_intrinsics_from_params() -> None:
    k = Intrinsics.from_params(1280, 720, hfov_deg=90.0)        # f = 640 / tan(45 deg) = 640
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == pytest.approx((640.0, 640.0, 640.0, 360.0, 1280, 720))
    k = Intrinsics.from_params(1000, 500)                        # the default 65 deg
    assert k.fx == pytest.approx(500.0 / math.tan(math.radians(32.5)))
    k = Intrinsics.from_params(1280, 720, fx=1000.0)              # fy follows a given fx
    assert (k.fx, k.fy) == (1000.0, 1000.0)
    k = Intrinsics.from_params(1280, 720, fx=1000.0, fy=900.0, cx=600.0, cy=300.0)
    assert (k.fx, k.fy, k.cx, k.cy) == (1000.0, 900.0, 600.0, 300.0)
    k = Intrinsics.from_params(1280, 720, fy=900.0, hfov_deg=90.0)  # fx still from the FOV
    assert (k.fx, k.fy) == pytest.approx((640.0, 900.0))


def test_intrinsics_scaled_keeps_pixel_centres() -> None:
    k = Intrinsics(1000.0, 900.0, 639.5, 359.5, 1280, 720).scaled(320, 240)
    # sx = 1/4, sy = 1/3: c' = (c + 0.5) * s - 0.5
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == pytest.approx((250.0, 300.0, 159.5, 119.5, 320, 240))


def test_back_project_hand_case() -> None:
    k = Intrinsics(2.0, 4.0, 1.0, 1.0, 4, 3)
    depth = np.arange(12, dtype=np.float32).reshape(3, 4) + 1.0     # depth[v, u] = 4 v + u + 1
    mask = np.zeros((3, 4), bool)
    mask[2, 3] = mask[0, 1] = True
    pts = back_project(depth, mask, k)
    # row-major order: (v=0, u=1, z=2) then (v=2, u=3, z=12); x = (u - cx) / fx * z, y = (v - cy) / fy * z
    np.testing.assert_allclose(pts, [[0.0, -0.5, 2.0], [12.0, 3.0, 12.0]])


def ground_grid(height: float, n_x: int = 10, n_z: int = 10) -> np.ndarray:
    """Points of the plane y = height (camera frame, y down), x in [-4.5, 4.5], z in [5, 14]."""
    x, z = np.meshgrid(np.arange(n_x) - (n_x - 1) / 2, np.arange(n_z) + 5.0)
    return np.stack([x.ravel(), np.full(x.size, height), z.ravel()], 1)


def test_fit_plane_height_of_a_plane_and_its_limits() -> None:
    assert fit_plane_height(ground_grid(1.5)) == pytest.approx(1.5)
    assert fit_plane_height(ground_grid(-2.0)) == pytest.approx(2.0)   # a distance: never negative
    assert fit_plane_height(ground_grid(1.5, 4, 5)) == pytest.approx(1.5)   # 20 points: enough
    assert fit_plane_height(ground_grid(1.5, 19, 1)) is None                # 19 points: too few
    line = np.stack([np.arange(30.0), np.full(30, 1.5), np.arange(30.0)], 1)
    assert fit_plane_height(line) is None                                   # collinear: no plane


def test_fit_plane_height_trims_outliers_from_40_points() -> None:
    plane = ground_grid(1.5)                        # 100 points on the plane
    curb = ground_grid(3.0, 5, 2)                   # 10 points 1.5 m off it, spread like the plane
    curb[:, 0] *= 2.0
    # the first pass is pulled towards the curb (mean y 1.64); its residuals are the largest, so the
    # 80 % kept are plane points only and the next pass is exact
    assert fit_plane_height(np.concatenate([plane, curb])) == pytest.approx(1.5, abs=1e-9)
    # one pass only: no trimming, the biased first fit is the answer
    assert fit_plane_height(np.concatenate([plane, curb]), iterations=1) > 1.55
    # keep = 1.0 trims nothing
    assert fit_plane_height(np.concatenate([plane, curb]), keep=1.0) > 1.55
    # under 40 points (27 plane points and 3 curb points) nothing is trimmed: the one-pass answer
    few = np.concatenate([ground_grid(1.5, 9, 3), ground_grid(3.0, 3, 1)])
    assert fit_plane_height(few) == fit_plane_height(few, iterations=1) != pytest.approx(1.5, abs=0.05)


def flat_road(k: Intrinsics, height: float) -> np.ndarray:
    """z-depth of a flat road under a level camera: z = fy * height / (v - cy) below the horizon, inf above."""
    v = np.arange(k.height, dtype=np.float64)[:, None] - k.cy
    with np.errstate(divide="ignore"):
        z = np.where(v > 0, k.fy * height / np.where(v > 0, v, 1.0), np.inf)
    return np.broadcast_to(z, (k.height, k.width)).astype(np.float64).copy()


K = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)


def test_ground_plane_factor_on_a_flat_road() -> None:
    rel = flat_road(K, 1.5) / 3.0                   # right up to a factor 3
    road = np.isfinite(rel)
    factor, fitted = GroundPlaneScaler(camera_height_m=1.5).factor(rel, road, K)
    assert fitted and factor == pytest.approx(3.0, rel=1e-6)
    factor, fitted = GroundPlaneScaler(camera_height_m=1.2).factor(rel, road, K)
    assert fitted and factor == pytest.approx(2.4, rel=1e-6)        # 1.2 / 0.5


def test_ground_plane_uses_only_road_below_the_principal_point() -> None:
    rel = flat_road(K, 1.5) / 3.0
    above = np.zeros(rel.shape, bool)
    above[:30] = True                               # rows 0-29 are at or above cy = 29.5
    rel[:30] = 1.0
    assert GroundPlaneScaler(fallback=5.0).factor(rel, above, K) == (5.0, False)
    # road pixels with NaN depth do not count (and do not break the fit)
    rel = flat_road(K, 1.5) / 3.0
    rel[45:, :] = np.nan
    factor, fitted = GroundPlaneScaler().factor(rel, np.ones(rel.shape, bool), K)
    assert fitted and factor == pytest.approx(3.0, rel=1e-6)


def test_ground_plane_needs_min_pixels() -> None:
    rel = flat_road(K, 1.5) / 3.0
    road = np.zeros(rel.shape, bool)
    road[40:45, :40] = True                         # 200 usable pixels: exactly enough
    factor, fitted = GroundPlaneScaler(min_pixels=200).factor(rel, road, K)
    assert fitted and factor == pytest.approx(3.0, rel=1e-6)
    road[40, 0] = False                              # 199
    assert GroundPlaneScaler(min_pixels=200, fallback=4.0).factor(rel, road, K) == (4.0, False)
    assert GroundPlaneScaler().min_pixels == 200
    assert GroundPlaneScaler(fallback=4.0).factor(rel, road, K) == (4.0, False)


def test_ground_plane_fit_region_is_bounded_by_the_fallback_scale() -> None:
    rel = flat_road(K, 1.5) / 3.0                   # rel = 0.5 * 100 / (v - 29.5)
    road = np.ones(rel.shape, bool)
    bogus = rel.copy()
    bogus[30:42] = 5.0                              # wrong depths near the horizon (true rel 4.2 .. 100)
    # fallback 10: only rel * 10 < 40, i.e. rel < 4 (rows >= 43, rel <= 3.70), is fitted: the bogus rows are out
    factor, fitted = GroundPlaneScaler(fallback=10.0).factor(bogus, road, K)
    assert fitted and factor == pytest.approx(3.0, rel=1e-6)
    factor, fitted = GroundPlaneScaler(fallback=10.0, max_fit_depth=60.0).factor(bogus, road, K)
    assert fitted and abs(factor - 3.0) > 0.05      # rel < 6 lets the bogus 5.0 in
    factor, fitted = GroundPlaneScaler(fallback=1.0).factor(bogus, road, K)
    assert fitted and abs(factor - 3.0) > 0.05      # rel < 40: the bogus rows are fitted too
    assert GroundPlaneScaler().max_fit_depth == 40.0 and GroundPlaneScaler().camera_height_m == 1.5


def test_ground_plane_through_the_camera_falls_back() -> None:
    # one image row at constant (v - cy) / fy = c: every point is on the plane y = c z through the origin
    k = Intrinsics(100.0, 100.0, 199.5, 29.5, 400, 60)
    rel = np.ones((60, 400))
    rel[40] = 5.0 + 0.01 * np.arange(400)
    road = np.zeros(rel.shape, bool)
    road[40] = True
    assert GroundPlaneScaler(fallback=2.5).factor(rel, road, k) == (2.5, False)


def test_fit_plane_height_of_a_small_patch() -> None:
    # 10 x 10 points 1 cm apart (singular values ~0.3): still a plane, 1.5 m below the camera
    patch = ground_grid(1.5)
    patch[:, [0, 2]] *= 0.01
    assert fit_plane_height(patch) == pytest.approx(1.5)
