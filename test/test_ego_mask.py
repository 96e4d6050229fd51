"""Ego-vehicle mask (core.ego_mask): specs, masks, box and point rules, the estimator, where the nodes apply it."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from perception_nodes.core.ego_mask import (
    EgoMask,
    EgoMaskEstimator,
    EgoMaskSource,
    is_auto,
    parse_ego_mask,
    polygon_spec,
)

HOOD = ((0.0, 0.86), (0.25, 0.82), (0.5, 0.80), (0.75, 0.82), (1.0, 0.86), (1.0, 1.0), (0.0, 1.0))


def synthetic_drive(frames: int = 30, width: int = 640, height: int = 360, moving: bool = True,
                    hood: tuple | None = HOOD, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    """Grey frames of a textured scene scrolling down (driving forward) above a still, darker hood with its own
    texture; sensor noise on both. Returns the frames and the true hood mask."""
    rng = np.random.default_rng(seed)
    world = cv2.GaussianBlur(rng.normal(0, 1, (height + 8 * frames, width)).astype(np.float32), (0, 0), 4)
    world = 120 + 35 * world / world.std()
    paint = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), 2)
    truth = EgoMask(hood).mask(width, height) if hood else np.zeros((height, width), bool)
    out = []
    for k in range(frames):
        offset = 8 * (frames - k) if moving else 0
        image = world[offset: offset + height].copy()
        image[truth] = 55 + 6 * paint[truth]
        image += rng.normal(0, 1.5, image.shape)
        out.append(np.clip(image, 0, 255).astype(np.uint8))
    return out, truth


def estimate(frames: list[np.ndarray]):
    estimator = EgoMaskEstimator(len(frames))
    results = [estimator.add(f) for f in frames]
    assert all(r is None for r in results[:-1])
    return results[-1]


# ---------------------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("spec", ["", "none", " NONE ", "None"])
def test_off_specs_give_no_mask(spec: str) -> None:
    assert parse_ego_mask(spec) is None


def test_band_and_polygon_specs() -> None:
    band = parse_ego_mask("band:0.1")
    assert band.spec == "band:0.1" and band.polygon == ((0.0, 0.9), (1.0, 0.9), (1.0, 1.0), (0.0, 1.0))
    assert parse_ego_mask(" Band: 0.25 ").spec == "band:0.25"
    poly = parse_ego_mask("polygon:0,0.9, 0.5,0.8, 1,0.9, 1,1, 0,1")
    assert poly.polygon == ((0.0, 0.9), (0.5, 0.8), (1.0, 0.9), (1.0, 1.0), (0.0, 1.0))
    assert parse_ego_mask(polygon_spec(poly.polygon)).polygon == poly.polygon  # the logged spec pastes back
    assert is_auto("auto") and is_auto(" AUTO ") and not is_auto("band:0.1")


@pytest.mark.parametrize("spec, message", [
    ("hood:0.1", "unknown form 'hood'; expected"),
    ("band:", "band fraction '' is not a number"),
    ("band:abc", "band fraction 'abc' is not a number"),
    ("band:0", r"band fraction 0 must be in \(0, 1\)"),
    ("band:1", r"band fraction 1 must be in \(0, 1\)"),
    ("band:-0.2", r"band fraction -0.2 must be in \(0, 1\)"),
    ("band:nan", r"band fraction nan must be in \(0, 1\)"),
    ("polygon:0,0.9,1", "polygon needs x,y pairs, got 3 numbers"),
    ("polygon:0,0.9,1,0.9", r"polygon needs at least 3 points \(6 numbers\), got 2"),
    ("polygon:0,0.9,1,0.9,x,1", "polygon value 5 'x' is not a number"),
    ("polygon:0,0.9,1.5,0.9,1,1", r"polygon point 2 \(1.5, 0.9\): x must be in \[0, 1\]"),
    ("polygon:0,0.9,1,-0.1,1,1", r"polygon point 2 \(1, -0.1\): y must be in \[0, 1\]"),
    ("polygon:0,0,0.5,0.5,1,1", "the polygon has zero area"),
    ("auto", "'auto' is estimated from frames"),
    ("calibration", "'calibration' needs the camera's calibration file: give 'calibration:PATH'"),
])
def test_bad_specs_say_what_is_wrong(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_ego_mask(spec)


def test_calibration_file_key(tmp_path: Path) -> None:
    from perception_nodes.core.frame_sources import Intrinsics

    calibration = {"image_width": 640, "image_height": 360,
                   "camera_matrix": {"rows": 3, "cols": 3, "data": [500, 0, 320, 0, 500, 180, 0, 0, 1]},
                   "ego_mask": "polygon:0,0.85,1,0.85,1,1,0,1"}
    path = tmp_path / "cam.yaml"
    path.write_text(yaml.safe_dump(calibration))
    assert Intrinsics.from_file(path).width == 640  # the extra key does not disturb the camera's reading
    expected = ((0.0, 0.85), (1.0, 0.85), (1.0, 1.0), (0.0, 1.0))
    assert parse_ego_mask(f"calibration:{path}").polygon == expected
    assert parse_ego_mask("calibration", calibration_file=path).polygon == expected
    path.write_text(yaml.safe_dump({**calibration, "ego_mask": "band:0.12"}))
    assert parse_ego_mask(f"calibration:{path}").spec == "band:0.12"
    for value, message in (("auto", "must be 'band:F', 'polygon:x1,y1,...' or ''"), (0.1, "must be 'band:F'"),
                           ("band:2", r"calibration file .*band fraction 2 must be in \(0, 1\)")):
        path.write_text(yaml.safe_dump({**calibration, "ego_mask": value}))
        with pytest.raises(ValueError, match=message):
            parse_ego_mask(f"calibration:{path}")
    path.write_text(yaml.safe_dump({k: v for k, v in calibration.items() if k != "ego_mask"}))
    with pytest.raises(ValueError, match="has no 'ego_mask' key"):
        parse_ego_mask(f"calibration:{path}")
    with pytest.raises(FileNotFoundError, match="calibration file .*nope.yaml does not exist"):
        parse_ego_mask(f"calibration:{tmp_path / 'nope.yaml'}")


# ---------------------------------------------------------------------------------------------- masks
def test_band_mask_at_two_resolutions() -> None:
    band = EgoMask.band(0.1)
    for width, height, first in ((1280, 720, 648), (640, 360, 324)):
        mask = band.mask(width, height)
        assert mask.shape == (height, width) and mask.dtype == bool
        rows = np.flatnonzero(mask.all(1))
        assert rows[0] == first and rows[-1] == height - 1 and mask.sum() == (height - first) * width
    assert band.mask(1280, 720) is band.mask(1280, 720)  # cached per size
    with pytest.raises(ValueError):
        band.mask(1280, 720)[0, 0] = True  # the cached mask is read-only


def test_polygon_mask_is_resolution_independent() -> None:
    hood = EgoMask(HOOD)
    pts = np.asarray(HOOD)
    area = 0.5 * abs(np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1)))
    big, small = hood.mask(1280, 720), hood.mask(640, 360)
    assert abs(big.mean() - area) < 0.002 and abs(small.mean() - area) < 0.003
    down = cv2.resize(big.astype(np.float32), (640, 360), interpolation=cv2.INTER_AREA) > 0.5
    assert (down != small).mean() < 0.002
    assert big[719, 640] and big[600, 640] and not big[560, 640]  # the middle column's top at 0.80 * 720 = 576
    assert not big[600, 0] and big[625, 0]                        # the sides' top at 0.86 * 720 = 619


# ---------------------------------------------------------------------------------------------- boxes, points
def test_box_rule_drops_the_hood_and_keeps_a_car_ahead() -> None:
    band = EgoMask.band(0.08)  # rows from 662 of 720
    hood_box = (0, 600, 1280, 720)      # the hood (and some road) across the frame: 48% of it in the band
    car_ahead = (500, 480, 700, 665)    # its bottom edge 3 px into the band
    assert band.box_on_ego(*hood_box, 1280, 720)
    assert not band.box_on_ego(*car_ahead, 1280, 720)
    assert band.box_on_ego(900, 680, 960, 715, 1280, 720)       # wholly on the hood
    assert not band.box_on_ego(100, 300, 200, 400, 1280, 720)   # nowhere near it
    boxes = np.array([hood_box, car_ahead, (900, 680, 960, 715), (100, 300, 200, 400), (0, 0, 0, 0)], np.float32)
    assert band.keep_off_ego(boxes, 1280, 720).tolist() == [False, True, False, True, True]
    assert band.keep_off_ego(np.zeros((0, 4)), 1280, 720).shape == (0,)
    # the same boxes in fractions give the same answers at another resolution
    assert band.keep_off_ego(boxes / 2, 640, 360).tolist() == [False, True, False, True, True]
    # a hood that covers only the right half: a car's box reaching the bottom on the left is not the hood's
    right = parse_ego_mask("polygon:0.5,0.85,1,0.85,1,1,0.5,1")
    assert right.keep_off_ego(np.array([[100, 500, 300, 720], [700, 630, 1200, 720]]), 1280, 720).tolist() \
        == [True, False]


def test_points_off_ego() -> None:
    band = EgoMask.band(0.1)
    points = np.array([[640, 700], [640, 600], [640, 647.9], [640, 648.0], [-5, 700], [640, 800], [1279.9, 719.9]])
    assert band.points_off_ego(points, 1280, 720).tolist() == [False, True, True, False, True, True, False]
    assert band.points_off_ego(np.zeros((0, 2)), 1280, 720).shape == (0,)


# ---------------------------------------------------------------------------------------------- estimator
def test_estimator_finds_a_still_hood_under_a_moving_scene() -> None:
    frames, truth = synthetic_drive()
    result = estimate(frames)
    assert result.mask is not None, result.reason
    mask = result.mask.mask(640, 360)
    assert (mask & truth).sum() >= 0.9 * truth.sum()      # covers the hood
    assert (mask & ~truth).sum() <= 0.05 * truth.sum()    # and little else
    assert result.mask.spec.startswith("polygon:")
    assert parse_ego_mask(result.mask.spec).mask(640, 360).tolist() == mask.tolist()  # pastes back as a parameter
    assert estimate(synthetic_drive()[0]).mask.spec == result.mask.spec                # deterministic
    # BGR and another resolution give the same polygon up to the 160-px working grid
    frames_bgr, truth_big = synthetic_drive(width=1280, height=720)
    big = estimate([cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in frames_bgr]).mask.mask(1280, 720)
    assert (big & truth_big).sum() >= 0.9 * truth_big.sum() and (big & ~truth_big).sum() <= 0.05 * truth_big.sum()


def test_estimator_gives_no_mask_with_a_reason() -> None:
    parked = estimate(synthetic_drive(moving=False)[0])
    assert parked.mask is None and parked.retry and "does not move enough" in parked.reason
    no_hood = estimate(synthetic_drive(hood=None)[0])
    assert no_hood.mask is None and not no_hood.retry and "still" in no_hood.reason
    # a road whose texture fades out towards the bottom is as still there as a hood, but has no steady outline
    frames, _ = synthetic_drive(hood=None)
    fade = np.clip((300 - np.arange(360)) / 60.0, 0.0, 1.0)[:, None]
    flat_road = estimate([(90 + (f.astype(np.float32) - 90) * fade).astype(np.uint8) for f in frames])
    assert flat_road.mask is None and "steady edge" in flat_road.reason, flat_road.reason


def test_source_logs_each_event_once_and_retries_a_parked_start() -> None:
    parked, _ = synthetic_drive(moving=False, frames=4)
    driving, truth = synthetic_drive(frames=4)
    source = EgoMaskSource("auto", frames=4)
    assert source.estimating and source.mask is None and "auto" in source.describe()
    lines = [source.update(f) for f in parked + parked + driving]
    assert "estimating from the first 4 frames" in lines[0] and lines[1:3] == [None, None]
    assert "none yet, the scene does not move enough" in lines[3] and lines[4:7] == [None] * 3 and lines[7] is None
    assert lines[-1].startswith("ego mask estimated") and "polygon:" in lines[-1]
    assert not source.estimating and source.mask is not None and source.update(driving[0]) is None
    fixed = EgoMaskSource("band:0.1")
    assert not fixed.estimating and fixed.mask.spec == "band:0.1" and fixed.update(driving[0]) is None
    assert EgoMaskSource("").mask is None and EgoMaskSource("").describe() == "ego mask off"
    with pytest.raises(ValueError, match="band fraction"):
        EgoMaskSource("band:2")


# ---------------------------------------------------------------------------------------------- where it applies
def test_detection_pipeline_drops_the_hood_box() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import DetectionPipeline, Detections

    boxes = np.array([[0, 600, 1280, 720], [500, 480, 700, 665], [40, 300, 60, 340]], np.float32)

    class FakeDetector:
        input_hw, names = (64, 64), list(classes.ALL_CLASSES)

        def __call__(self, image):
            return Detections(boxes.copy(), np.array([0.9, 0.8, 0.7], np.float32),
                              ["vehicle", "vehicle", "pedestrian"], np.array([0, 0, 1]))

    image = np.zeros((720, 1280, 3), np.uint8)
    assert len(DetectionPipeline([FakeDetector()])(image)) == 3
    out = DetectionPipeline([FakeDetector()], ego_mask=EgoMask.band(0.08))(image)
    assert out.labels == ["vehicle", "pedestrian"] and np.allclose(out.boxes, boxes[1:])
    assert np.allclose(out.scores, [0.8, 0.7]) and "lights" in out.timings_ms


def test_lane_roi_leaves_out_the_ego_mask() -> None:
    from perception_nodes.lanes.pipeline import LaneConfig, make_roi

    plain = make_roi(None, (1280, 720), LaneConfig())
    masked = make_roi(None, (1280, 720), LaneConfig(ego_mask=EgoMask.band(0.1)))
    assert plain.mask[648:].any() and not masked.mask[648:].any()
    assert (masked.mask[:648] == plain.mask[:648]).all()
    assert masked.contains(np.array([[640, 600], [640, 700]])).tolist() == [True, False]


def test_hud_outlines_the_mask_and_fills_no_ego_lane_in_it() -> None:
    from perception_nodes.hud.render import HudLanes, render_hud

    frame = np.full((360, 640, 3), 40, np.uint8)
    band = EgoMask.band(0.2)  # rows from 288
    lanes = HudLanes(lines=[], ego_polygon=np.array([[200, 359], [300, 200], [340, 200], [440, 359]], np.float32))
    plain = render_hud(frame, lanes=lanes)
    hud = render_hud(frame, lanes=lanes, ego_outline=band.pixel_polygon(640, 360))
    assert (plain[300:350, 300:340] != 40).any()              # the ego-lane fill ...
    assert (hud[300:350, 300:340] == 40).all()                # ... not on the hood
    assert (hud[250:280, 300:340] == plain[250:280, 300:340]).all()
    assert (hud[286:291, 100] != 40).any() and (hud[286:291, 100] < 120).all()  # the faint outline


def test_every_node_that_reads_images_or_boxes_declares_the_one_ego_mask_param() -> None:
    """(test_params checks every config/<node>.yaml against its schema.)"""
    from perception_nodes.params import load_defaults, node_params
    from perception_nodes.params.schema import EGO_MASK_FRAMES_PARAM, EGO_MASK_PARAM

    for name, frames in (("detection_node", True), ("lane_node", True), ("gui_node", True), ("distance_node", False)):
        params = node_params(name)
        assert EGO_MASK_PARAM in params and (EGO_MASK_FRAMES_PARAM in params) == frames, name
        defaults = load_defaults(name)
        assert defaults["ego_mask"] == "auto" and (not frames or defaults["ego_mask_frames"] >= 2), name


def test_gui_draws_no_object_or_lane_point_on_the_mask() -> None:
    pytest.importorskip("rclpy")
    from perception_nodes.fusion.scene import FusedObject
    from perception_nodes.hud.render import HudLanes
    from perception_nodes.nodes.gui_node import off_ego

    objects = [FusedObject(box=(0, 600, 1280, 720), category=0, label="vehicle", score=0.9),
               FusedObject(box=(500, 480, 700, 665), category=0, label="vehicle", score=0.8)]
    line = np.array([[600, 719], [610, 690], [620, 660], [630, 630]], np.float32)
    kept, lanes = off_ego(EgoMask.band(0.08), objects, HudLanes(lines=[(line, 1)]), 1280, 720)
    assert kept == objects[1:] and lanes.lines[0][0].tolist() == line[2:].tolist()


def test_detection_node_publishes_no_box_on_the_ego_mask(probe, ros_graph, tmp_path: Path) -> None:
    """The node with ego_mask publishes exactly the boxes of the same pipeline that are off the mask."""
    pytest.importorskip("rclpy")
    import torch
    from perception_msgs.msg import DetectionArray
    from sensor_msgs.msg import Image
    from test_detection_node import detection_graph, frame, summary

    from perception_nodes import classes
    from perception_nodes.core.image_codec import image_to_bgr
    from perception_nodes.detection.detector import pipeline_from_params, save_bundle
    from perception_nodes.models.yolov5 import YOLOv5
    from perception_nodes.params import load_defaults

    torch.manual_seed(0)
    weights = tmp_path / "tiny_all.pt"
    save_bundle(weights, YOLOv5(nc=len(classes.ALL_CLASSES), size="n", width_multiple=0.125), classes.ALL_CLASSES,
                "all", (192, 320))
    graph = detection_graph(weights=str(weights), ego_mask="band:0.4", max_det=60)
    parameters = graph["nodes"][0]["parameters"]
    torch.set_num_threads(1)
    unmasked, _ = pipeline_from_params({**load_defaults("detection_node"), **parameters, "ego_mask": ""})
    msg = frame(3, 1_000)
    dets = unmasked(image_to_bgr(msg))
    keep = EgoMask.band(0.4).keep_off_ego(dets.boxes, 640, 360)
    assert (~keep).sum() >= 3 and keep.sum() >= 3, f"{len(keep)} boxes, {keep.sum()} off the mask"
    results = probe.subscribe("/perception/detections", DetectionArray, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph(graph)
    assert launcher.wait_for_log("detection", "detecting with", timeout=60), launcher.logs("detection")
    assert any("ego mask band:0.4" in line for line in launcher.logs("detection")), launcher.logs("detection")
    probe.wait_for_subscribers(pub, timeout=20)
    pub.publish(msg)
    boxes = np.array([b[:4] for b in results.wait_for(1, timeout=60)[0][4]], np.float64).reshape(-1, 4)
    assert len(boxes) == keep.sum(), (len(boxes), keep.sum(), len(keep))
    assert np.allclose(np.sort(boxes, axis=0), np.sort(dets.boxes[keep], axis=0), atol=0.5)


def test_the_estimator_skips_frames_too_small_to_show_a_hood() -> None:
    estimator = EgoMaskEstimator(frames=2)
    assert estimator.add(np.zeros((1, 1, 3), np.uint8)) is None
    assert estimator._stack == []
