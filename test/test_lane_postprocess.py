"""lanes/postprocess.py on hand-worked grids: decoding, clustering, lanes in image pixels, the smooth
polyline. (test_pinet.py has the original code's conventions; these add the boundaries and the
parameters.) numpy only: tools/mutation.sh runs these against the module.
"""
from __future__ import annotations

import numpy as np
import pytest

from perception_nodes.lanes.postprocess import (GRID_STRIDE, MAX_LANES, MIN_POINTS, THRESHOLD_INSTANCE,
                                                THRESHOLD_POINT, cluster_points, decode_points, fit_polyline,
                                                postprocess)


def test_constants_of_the_original() -> None:
    assert (THRESHOLD_POINT, THRESHOLD_INSTANCE, MAX_LANES, MIN_POINTS, GRID_STRIDE) == (0.96, 0.08, 12, 6, 8)


def decode_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3 x 4 grid, stride 8: the input is 32 x 24, points with x <= 32 and y <= 24 are inside."""
    conf = np.zeros((3, 4), np.float32)
    off = np.zeros((2, 3, 4), np.float32)
    inst = np.stack(np.mgrid[0:3, 0:4]).astype(np.float32) + 0.5   # instance (row + .5, col + .5)
    cells = {  # (row, col): (confidence, offset x, offset y)
        (0, 0): (0.97, 0.5, 0.25),   # x = 4, y = 2
        (0, 3): (0.99, 1.0, 0.0),    # x = 32 on the bound: kept
        (1, 0): (0.99, -0.2, 0.0),   # x = trunc(-1.6) = -1: out
        (1, 1): (0.99, 0.0, -1.2),   # y = trunc(-1.6) = -1: out
        (1, 2): (0.96, 0.0, 0.0),    # not over the threshold
        (1, 3): (0.99, 1.2, 0.0),    # x = trunc(33.6) = 33: out
        (2, 1): (1.5, 0.0, 1.0),     # y = 24 on the bound: kept (raw confidences over 1 count)
        (2, 2): (0.98, 0.0, 1.2),    # y = trunc(25.6) = 25: out
    }
    for (r, c), (p, ox, oy) in cells.items():
        conf[r, c], off[0, r, c], off[1, r, c] = p, ox, oy
    return conf, off, inst


def test_decode_points_threshold_truncation_and_inclusive_bounds() -> None:
    conf, off, inst = decode_grid()
    points, feats, confs = decode_points(conf[None], off, inst)   # 1 x H x W is taken too
    assert points.tolist() == [[4, 2], [32, 0], [8, 24]]          # raster order
    assert points.dtype == np.int64
    assert feats.tolist() == [[0.5, 0.5], [0.5, 3.5], [2.5, 1.5]] and feats.dtype == np.float32
    assert confs.tolist() == pytest.approx([0.97, 0.99, 1.5])
    same = decode_points(conf, off, inst)
    assert same[0].tolist() == points.tolist()


def test_decode_points_threshold_and_stride_parameters() -> None:
    conf, off, inst = decode_grid()
    points, _, confs = decode_points(conf, off, inst, threshold=0.98)
    assert points.tolist() == [[32, 0], [8, 24]] and confs.tolist() == pytest.approx([0.99, 1.5])
    # stride 4: bounds 16 x 12; (1, 0) -> x = trunc(-0.8) = 0 is kept now, (1, 1) -> y = trunc(-0.8) = 0 too,
    # (1, 3) -> x = trunc(16.8) = 16 kept, (2, 2) -> y = trunc(12.8) = 12 kept
    points, _, _ = decode_points(conf, off, inst, stride=4)
    assert points.tolist() == [[2, 1], [16, 0], [0, 4], [4, 0], [16, 4], [4, 12], [8, 12]]


def test_cluster_distance_threshold_is_inclusive() -> None:
    pts = np.array([[0, 0], [1, 1]])
    feats = np.array([[0.0, 0.0], [0.5, 0.0]], np.float32)          # sqrt(0.5^4) = 0.25 exactly
    assert [len(c[0]) for c in cluster_points(pts, feats, np.ones(2), threshold=0.25)] == [2]
    assert [len(c[0]) for c in cluster_points(pts, feats, np.ones(2), threshold=0.2499)] == [1, 1]


def test_cluster_joins_the_nearest_and_keeps_confidences() -> None:
    pts = np.arange(8).reshape(4, 2)
    feats = np.array([[0.0], [1.0], [0.8], [0.1]], np.float32)
    clusters = cluster_points(pts, feats, np.array([0.9, 0.8, 0.7, 0.6]), threshold=0.1)
    # 0.8 is 0.04 from 1.0 and 0.64 from 0.0; 0.1 is 0.01 from 0.0
    assert [[p.tolist() for p in c[0]] for c in clusters] == [[[0, 1], [6, 7]], [[2, 3], [4, 5]]]
    assert [c[1] for c in clusters] == [pytest.approx([0.9, 0.6]), pytest.approx([0.8, 0.7])]
    assert all(isinstance(v, float) for c in clusters for v in c[1])


def test_cluster_mean_is_the_running_average() -> None:
    # 0 -> mean 0; 0.2 (dist 0.04) joins: mean 0.1; 0.4 (0.09 from 0.1, 0.16 from the first point) joins:
    # mean (0.1 * 2 + 0.4) / 3 = 0.2; 0.5 (0.09 from 0.2) joins; with a wrong mean (e.g. 0.4, the last point)
    # 0.05 would not join: dist 0.1225
    feats = np.array([[0.0], [0.2], [0.4], [0.5], [0.05]], np.float32)
    clusters = cluster_points(np.zeros((5, 2)), feats, np.ones(5), threshold=0.1)
    assert [len(c[0]) for c in clusters] == [5]
    # the mean after [0, 0.2, 0.4, 0.5] is 0.275: -0.05 is 0.1056 away -> a second cluster
    feats[4] = -0.05
    assert [len(c[0]) for c in cluster_points(np.zeros((5, 2)), feats, np.ones(5), threshold=0.1)] == [4, 1]


def test_cluster_cap_drops_new_lanes_but_still_grows_old_ones() -> None:
    feats = np.array([[0.0], [1.0], [2.0], [1.05], [3.0]], np.float32)
    clusters = cluster_points(np.arange(10).reshape(5, 2), feats, np.ones(5), max_lanes=2)
    assert [[p.tolist() for p in c[0]] for c in clusters] == [[[0, 1]], [[2, 3], [6, 7]]]
    assert len(cluster_points(np.zeros((13, 2)), np.arange(13, dtype=np.float32)[:, None], np.ones(13))) == 12
    assert cluster_points(np.zeros((0, 2)), np.zeros((0, 1), np.float32), np.zeros(0)) == []


def lane_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """4 x 8 grid (input 64 x 32): lane A, 7 cells down column 1 and (3, 2); lane B, 5 cells."""
    conf = np.zeros((1, 4, 8), np.float32)
    off = np.zeros((2, 4, 8), np.float32)
    inst = np.zeros((1, 4, 8), np.float32)
    conf[0, :, 1] = 0.99
    conf[0, 0:3, 2] = 0.99
    conf[0, 3, 2] = 0.98
    conf[0, 0:4, 6] = conf[0, 0, 7] = 0.99
    inst[0, :, 6:] = 1.0
    return conf, off, inst


def test_postprocess_min_points_order_and_scale() -> None:
    conf, off, inst = lane_grid()
    # image 128 x 96: x * 128 / 64 = 2 x, y * 96 / 32 = 3 y. Lane A: 8 points; B: 5 (dropped)
    (lane,) = postprocess(conf, off, inst, image_size=(128, 96))
    # y descending; equal y keep raster order (column 1 before column 2)
    assert lane.points.tolist() == [[16, 72], [32, 72], [16, 48], [32, 48], [16, 24], [32, 24], [16, 0], [32, 0]]
    assert lane.points.dtype == np.float32 and lane.confidence.dtype == np.float32
    assert lane.confidence.tolist() == pytest.approx([0.99, 0.98, 0.99, 0.99, 0.99, 0.99, 0.99, 0.99])
    lanes = postprocess(conf, off, inst, image_size=(128, 96), min_points=5)
    assert [len(x.points) for x in lanes] == [8, 5]
    assert postprocess(conf, off, inst, image_size=(128, 96), min_points=9) == []


def test_postprocess_passes_its_thresholds_and_cap_on() -> None:
    conf, off, inst = lane_grid()
    (lane,) = postprocess(conf, off, inst, image_size=(64, 32), threshold=0.985)   # (3, 2) is 0.98: out
    assert len(lane.points) == 7 and lane.points[0].tolist() == [8, 24]
    both = postprocess(conf, off, inst, image_size=(64, 32), instance_threshold=1.0, min_points=1)
    assert [len(x.points) for x in both] == [13]                                   # 1.0 apart joins at 1.0
    capped = postprocess(conf, off, inst, image_size=(64, 32), max_lanes=1, min_points=1)
    assert [len(x.points) for x in capped] == [8]


def test_fit_polyline_line_sampling_and_no_extension_at_the_bottom() -> None:
    ys = np.arange(300.0, 199.0, -20.0)
    pts = np.stack([100 + 0.5 * (300 - ys), ys], 1)
    line = fit_polyline(pts, image_h=301, step_px=10)            # bottom point on the last row: no extension
    assert line.dtype == np.float32
    np.testing.assert_allclose(line[:, 1], np.arange(300.0, 199.0, -10.0))
    np.testing.assert_allclose(line[:, 0], 100 + 0.5 * (300 - line[:, 1]), atol=1e-3)
    line = fit_polyline(pts, image_h=301, step_px=30)            # 300, 270, 240, 210 and the top row 200
    np.testing.assert_allclose(line[:, 1], [300, 270, 240, 210, 200])
    line = fit_polyline(pts, image_h=400, step_px=10, extend_to_bottom=False)
    assert line[0, 1] == 300


def test_fit_polyline_extends_linearly_to_the_image_bottom() -> None:
    ys = np.arange(300.0, 199.0, -20.0)
    pts = np.stack([100 + 0.5 * (300 - ys), ys], 1)
    line = fit_polyline(pts, image_h=400, step_px=10)
    # below 300: 399, 389, ..., 309 along the slope dx/dy = -0.5 of the two lowest samples
    assert line[:10, 1].tolist() == pytest.approx(list(np.arange(399.0, 300.0, -10.0)))
    np.testing.assert_allclose(line[:10, 0], 100 - 0.5 * (line[:10, 1] - 300), atol=1e-3)
    assert line[10, 1] == 300 and len(line) == 10 + 11


def test_fit_polyline_degree_capped_by_distinct_rows() -> None:
    quad = np.array([[0.001 * (y - 200) ** 2 + 50, y] for y in np.arange(300.0, 99.0, -25.0)])
    line = fit_polyline(quad, image_h=301, step_px=25)
    np.testing.assert_allclose(line[:, 0], quad[:, 0], atol=1e-3)                 # degree 2: exact
    line1 = fit_polyline(quad, image_h=301, step_px=25, degree=1)
    assert np.abs(line1[:, 0] - quad[:, 0]).max() > 1.0                            # a line cannot follow it
    two_rows = np.array([[10.0, 100.0], [20.0, 100.0], [30.0, 110.0], [40.0, 110.0]])
    line = fit_polyline(two_rows, image_h=111, step_px=5)                          # two rows: a line
    np.testing.assert_allclose(line, [[35.0, 110.0], [25.0, 105.0], [15.0, 100.0]], atol=1e-3)
    one_row = np.array([[10.0, 100.0], [20.0, 100.0]])
    np.testing.assert_allclose(fit_polyline(one_row, image_h=720), [[15.0, 100.0]])  # the mean, no extension


def test_fit_polyline_drops_an_outlier_and_refits() -> None:
    ys = np.arange(400.0, 199.0, -20.0)
    xs = 100 + 0.5 * (400 - ys)
    xs[4] += 60                                                  # residual far over 3 x median + 2
    line = fit_polyline(np.stack([xs, ys], 1), image_h=401, step_px=20)
    np.testing.assert_allclose(line[:, 0], 100 + 0.5 * (400 - line[:, 1]), atol=1e-3)   # exact without it


def test_decode_points_returns_float32_confidences_for_any_input() -> None:
    conf, off, inst = decode_grid()
    _, _, confs = decode_points(conf.astype(np.float64), off, inst)
    assert confs.dtype == np.float32


def test_a_short_first_cluster_does_not_end_the_lanes() -> None:
    conf = np.zeros((1, 8, 8), np.float32)
    off = np.zeros((2, 8, 8), np.float32)
    inst = np.zeros((1, 8, 8), np.float32)
    conf[0, 0:5, 0] = 0.99          # 5 points, first in raster order, instance 1: too short
    inst[0, :, 0] = 1.0
    conf[0, :, 5] = 0.99            # 8 points, instance 0
    lanes = postprocess(conf, off, inst, image_size=(64, 64))
    assert [len(x.points) for x in lanes] == [8] and (lanes[0].points[:, 0] == 40).all()


def test_the_extension_follows_the_two_lowest_samples_of_a_curve() -> None:
    quad = np.array([[0.002 * (y - 100) ** 2 + 50, y] for y in np.arange(300.0, 99.0, -25.0)])
    line = fit_polyline(quad, image_h=400, step_px=25)
    bare = fit_polyline(quad, image_h=400, step_px=25, extend_to_bottom=False)
    (x0, y0), (x1, y1) = bare[0], bare[1]
    n = len(line) - len(bare)
    assert n == 4 and line[n:].tolist() == bare.tolist()                       # 399, 374, 349, 324 below 300
    np.testing.assert_allclose(line[:n, 1], [399, 374, 349, 324])
    np.testing.assert_allclose(line[:n, 0], x0 + (x0 - x1) / (y0 - y1) * (line[:n, 1] - y0), rtol=1e-5)


def test_fit_polyline_defaults_step_10_px_and_degree_2() -> None:
    ys = np.arange(300.0, 199.0, -20.0)
    line = fit_polyline(np.stack([100 + 0.5 * (300 - ys), ys], 1), image_h=301)
    np.testing.assert_allclose(line[:, 1], np.arange(300.0, 199.0, -10.0))          # every 10 px by default
    cubic = np.array([[1e-4 * (y - 250) ** 3 + 50, y] for y in np.arange(300.0, 199.0, -10.0)])
    assert np.abs(fit_polyline(cubic, image_h=301)[:, 0] - cubic[:, 0]).max() > 0.5   # degree 2: not exact
    np.testing.assert_allclose(fit_polyline(cubic, image_h=301, degree=3)[:, 0], cubic[:, 0], atol=1e-3)


def test_fit_polyline_sample_rows_end_exactly_at_the_top_point() -> None:
    ys = np.arange(300.0, 199.0, -20.0)
    pts = np.stack([100 + 0.5 * (300 - ys), ys], 1)
    # step 9.95: the 10th sample is 200.5, half a pixel above the top point (200): the top row is still added
    line = fit_polyline(pts, image_h=301, step_px=9.95)
    assert len(line) == 12 and line[-2, 1] == pytest.approx(200.5) and line[-1, 1] == 200.0
    # step 10.05: the 10th sample would be 199.5, past the top point: not drawn, the top row ends the line
    line = fit_polyline(pts, image_h=301, step_px=10.05)
    assert line[:, 1].min() == 200.0 and line[-1, 1] == 200.0 and len(line) == 11


def test_fit_polyline_extension_edges() -> None:
    ys = np.arange(298.5, 199.0, -20.0)
    pts = np.stack([100 + 0.5 * (298.5 - ys), ys], 1)
    line = fit_polyline(pts, image_h=300, step_px=10)          # lowest point 1.5 rows above the last row
    assert line[0, 1] == 299.0 and line[1, 1] == 298.5
    short = np.array([[100.0, 290.0], [105.0, 280.0]])          # two samples (290, 280): still extended
    line = fit_polyline(short, image_h=300, step_px=10)
    np.testing.assert_allclose(line, [[95.5, 299.0], [100.0, 290.0], [105.0, 280.0]], atol=1e-3)  # 100 - 0.5 x 9
