"""SGDepth: strict loading of the published layout, forward shapes, depth / scale / seg post-processing."""
from __future__ import annotations

import dataclasses
import json
import logging

import cv2
import numpy as np
import pytest
import torch

from perception_nodes.classes import ROAD, SIDEWALK, SKY
from perception_nodes.depth.preprocess import IMAGENET_MEAN, IMAGENET_STD, preprocess
from perception_nodes.depth.scale import (GroundPlaneScaler, Intrinsics, depth_to_disp, disp_to_depth,
                                          fit_plane_height)
from perception_nodes.depth.segpost import postprocess_class_ids
from perception_nodes.models.sgdepth import (CheckpointMismatchError, SGDepth, SGDepthConfig, load_sgdepth,
                                             load_state_dict_strict, save_checkpoint)
from perception_nodes.paths import shared_dir

torch.set_num_threads(1)
MANIFEST = shared_dir() / "compat" / "sgdepth_state_dict_manifest.json"


@pytest.fixture(scope="module")
def manifest() -> dict:
    if not MANIFEST.exists():
        pytest.skip(f"{MANIFEST} is absent (../shared not checked out beside the repo)")
    return json.loads(MANIFEST.read_text())


def state_dict_from_manifest(manifest: dict) -> dict[str, torch.Tensor]:
    """A published-layout model.pth in memory: exactly the manifest's keys, shapes and dtypes, random values."""
    gen = torch.Generator().manual_seed(0)
    out = {}
    for key, shape, dtype in manifest["entries"]:
        if dtype == "int64":
            out[key] = torch.tensor(7, dtype=torch.int64).reshape(shape)
        else:
            out[key] = torch.randn(shape, generator=gen) * 0.05
            if key.endswith("running_var"):
                out[key] = out[key].abs() + 0.5
    return out


@pytest.fixture(scope="module")
def published(manifest: dict) -> dict[str, torch.Tensor]:
    return state_dict_from_manifest(manifest)


def test_manifest_layout_loads_strictly_and_pose_is_skipped_with_one_line(published, manifest, caplog):
    assert len(published) == manifest["num_entries"] == 296
    model = SGDepth()
    with caplog.at_level(logging.INFO, logger="perception_nodes.models.sgdepth"):
        report = load_state_dict_strict(model, published, source="model.pth")
    pose = [k for k in published if k.startswith("pose.")]
    assert len(pose) == 128 and sorted(report.skipped) == sorted(pose)
    assert report.loaded == 296 - 128 and report.ok
    assert len([r for r in caplog.records if "pose" in r.getMessage()]) == 1
    loaded = model.state_dict()
    key = "seg.multires.convs.0.weight"
    assert torch.equal(loaded[key], published[key])
    assert torch.equal(loaded["common.encoder.encoder.layer4.1.bn2.running_var"],
                       published["common.encoder.encoder.layer4.1.bn2.running_var"])


def test_inference_keys_of_manifest_are_exactly_ours(manifest):
    ours = SGDepth().state_dict()
    roles = manifest["keys_by_role"]
    expected = set(roles["inference"]) | set(roles["lowres_disp_only"])
    assert set(ours) == expected
    shapes = {k: s for k, s, _ in manifest["entries"]}
    assert all(list(v.shape) == shapes[k] for k, v in ours.items())


def test_with_pose_model_has_the_full_published_layout_in_order(manifest):
    keys = list(SGDepth(SGDepthConfig(with_pose=True)).state_dict())
    assert keys == [k for k, _, _ in manifest["entries"]]


def test_missing_key_is_reported_in_plain_words(published):
    broken = dict(published)
    del broken["depth.decoder.blocks.step_4.conv.bias"]
    with pytest.raises(CheckpointMismatchError, match=r"1 key\(s\) missing from the checkpoint: "
                                                       r"depth\.decoder\.blocks\.step_4\.conv\.bias"):
        load_state_dict_strict(SGDepth(), broken, source="model.pth")


def test_misshaped_and_unexpected_keys_are_reported(published):
    broken = dict(published)
    broken["seg.multires.convs.0.weight"] = torch.zeros(19, 16, 3, 3)
    broken["depth.extra.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointMismatchError) as info:
        load_state_dict_strict(SGDepth(), broken, source="model.pth")
    text = str(info.value)
    assert "wrong shape for seg.multires.convs.0.weight: checkpoint has [19, 16, 3, 3], network needs [20, 16, 3, 3]" in text
    assert "in the checkpoint but not in the network: depth.extra.weight" in text
    assert text.startswith("model.pth does not fit")


def test_published_file_loads_from_disk_and_slim_file_is_refused_by_published_net(published, tmp_path):
    path = tmp_path / "model.pth"
    torch.save(published, path)
    model, report = load_sgdepth(path)
    assert report.ok and model.config.base_width == 64
    slim = tmp_path / "slim.pt"
    save_checkpoint(SGDepth(SGDepthConfig.slim(16)), slim)
    model16, _ = load_sgdepth(slim)  # our format carries its own widths
    assert model16.config.base_width == 16
    with pytest.raises(CheckpointMismatchError, match="wrong shape"):
        load_sgdepth(slim, SGDepthConfig())
    with pytest.raises(FileNotFoundError, match="nothere.pt"):
        load_sgdepth(tmp_path / "nothere.pt")
    from perception_nodes.depth.pipeline import DepthSegPipeline
    from perception_nodes.depth.preprocess import PUBLISHED_INPUT_SIZE
    assert DepthSegPipeline.from_weights(path).input_size == PUBLISHED_INPUT_SIZE  # stores no size: the release's


def test_forward_shapes_and_ranges():
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, 64, 96))
    assert out["disp_0"].shape == (2, 1, 64, 96)
    assert out["disp_1"].shape == (2, 1, 32, 48)
    assert out["disp_2"].shape == (2, 1, 16, 24)
    assert out["disp_3"].shape == (2, 1, 8, 12)
    assert out["segmentation_logits_0"].shape == (2, 20, 64, 96)
    assert all(float(out[f"disp_{r}"].min()) > 0 and float(out[f"disp_{r}"].max()) < 1 for r in range(4))


def test_fp16_checkpoint_round_trip_gives_nearly_the_same_outputs(tmp_path):
    torch.manual_seed(0)
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    save_checkpoint(model, tmp_path / "w.pt", half=True, meta={"input_size": [96, 64]})
    again, report = load_sgdepth(tmp_path / "w.pt")
    assert report.meta == {"input_size": [96, 64]}  # read with the weights, in one pass over the file
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        a, b = model(x)["disp_0"], again(x)["disp_0"]
    assert torch.allclose(a, b, atol=2e-3)


def test_preprocess_is_rgb_imagenet_normalised():
    bgr = np.zeros((720, 1280, 3), np.uint8)
    bgr[..., 2] = 255  # pure red in BGR
    x = preprocess(bgr, (320, 192))
    assert x.shape == (1, 3, 192, 320)
    expect = (np.array([1.0, 0.0, 0.0]) - IMAGENET_MEAN) / IMAGENET_STD
    assert np.allclose(x[0, :, 100, 100].numpy(), expect, atol=1e-5)
    with pytest.raises(ValueError, match="multiples of 32"):
        preprocess(bgr, (320, 180))
    with pytest.raises(ValueError, match="too small"):
        preprocess(np.zeros((1, 1, 3), np.uint8))


def test_disp_to_depth_as_the_original():
    scaled, depth = disp_to_depth(np.array([0.0, 1.0, 0.5]))
    assert np.allclose(scaled[:2], [0.01, 10.0]) and np.allclose(depth[:2], [100.0, 0.1])
    assert np.isclose(depth[2], 1.0 / (0.01 + 0.5 * 9.99))
    d = np.array([0.5, 3.0, 42.0])
    assert np.allclose(disp_to_depth(depth_to_disp(d))[1], d)


def flat_road_depth(k: Intrinsics, height_m: float, pitch_deg: float) -> np.ndarray:
    """True z-depth of a flat ground plane seen by a camera pitched down; inf above the horizon."""
    v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    p = np.radians(pitch_deg)
    up = np.array([0.0, -np.cos(p), -np.sin(p)])  # world up in a camera pitched down by p
    denom = rays @ -up
    with np.errstate(divide="ignore"):
        depth = np.where(denom > 1e-6, height_m / denom, np.inf)
    return depth.astype(np.float32)


def test_intrinsics_from_hfov_and_scaling():
    k = Intrinsics.from_params(1280, 720)
    assert np.isclose(k.fx, 640 / np.tan(np.radians(32.5))) and k.fy == k.fx and (k.cx, k.cy) == (640, 360)
    s = k.scaled(320, 180)
    assert np.isclose(s.fx, k.fx / 4) and np.isclose(s.cx, 159.625)
    assert Intrinsics.from_params(1280, 720, fx=1000.0).fy == 1000.0


@pytest.mark.parametrize("pitch", [0.0, 3.0])
def test_ground_plane_recovers_the_metric_scale(pitch):
    k = Intrinsics.from_params(1280, 720, fx=1000.0).scaled(320, 180)
    depth = flat_road_depth(k, 1.5, pitch)
    road = np.isfinite(depth) & (depth < 60)
    road[:, :40] = False  # the road is not the whole ground
    rng = np.random.default_rng(0)
    relative = depth / 7.3 * rng.normal(1.0, 0.02, depth.shape)  # right up to a factor, 2 % noise
    factor, fitted = GroundPlaneScaler(1.5, fallback=7.0).factor(relative.astype(np.float32), road, k)
    assert fitted and abs(factor - 7.3) / 7.3 < 0.03


def test_ground_plane_falls_back_without_road():
    k = Intrinsics.from_params(320, 180)
    factor, fitted = GroundPlaneScaler(1.5, fallback=2.0).factor(np.ones((180, 320), np.float32),
                                                                np.zeros((180, 320), bool), k)
    assert (factor, fitted) == (2.0, False)
    assert fit_plane_height(np.zeros((5, 3))) is None


def test_seg_postprocessing_on_hand_made_masks():
    ids = np.full((90, 160), SKY, np.uint8)
    ids[50:, :] = ROAD
    ids[60:, 0:30] = SIDEWALK            # big sidewalk with a hole (a pole)
    ids[70:74, 10:13] = 5
    ids[60:, 140:160] = SIDEWALK         # second, smaller sidewalk
    ids[20:22, 80:82] = SIDEWALK         # speck: dropped as too small
    ids[30:32, 100:103] = ROAD           # road speck: removed from the clean road
    res = postprocess_class_ids(ids, (1280, 720))
    assert len(res.sidewalk_polygons) == 2
    areas = [cv2.contourArea(p.astype(np.float32)) for p in res.sidewalk_polygons]
    assert areas[0] > areas[1]  # largest first
    assert res.sidewalk_mask[72, 11]  # the hole is closed
    assert not res.sidewalk_mask[21, 81]
    xs, ys = res.sidewalk_polygons[0][:, 0], res.sidewalk_polygons[0][:, 1]
    assert xs.min() < 5 and 225 < xs.max() < 240 and 475 < ys.min() < 485 and ys.max() > 710  # source px
    assert not res.road_mask[31, 101] and res.road_mask[55, 80]
    assert res.road_polygon.shape[1] == 2 and res.road_polygon[:, 1].min() > 395


def test_seg_postprocessing_without_road_or_sidewalk():
    res = postprocess_class_ids(np.full((40, 60), SKY, np.uint8), (640, 480))
    assert res.road_polygon.shape == (0, 2) and res.sidewalk_polygons == [] and not res.road_mask.any()


def test_photometric_warp_with_identity_pose_returns_the_source():
    from perception_nodes.training.train_sgdepth import photometric_error, pose_matrix, warp

    torch.manual_seed(0)
    image = torch.rand(1, 3, 24, 40)
    K = torch.tensor([[30.0, 0, 20], [0, 30.0, 12], [0, 0, 1]])
    T = pose_matrix(torch.zeros(1, 3), torch.zeros(1, 3), invert=False)
    warped = warp(image, torch.full((1, 1, 24, 40), 5.0), T, K)
    assert torch.allclose(warped, image, atol=1e-4)
    assert float(photometric_error(warped, image).max()) < 1e-3
    assert float(photometric_error(image.roll(3, dims=3), image).mean()) > 0.05
    moved = pose_matrix(torch.zeros(1, 3), torch.tensor([[0.5, 0.0, 0.0]]), invert=True)
    assert torch.allclose(moved[0, :3, 3], torch.tensor([-0.5, 0.0, 0.0]))


def test_joined_sidewalk_strips_keep_their_contour_instead_of_a_hull_over_the_road():
    ids = np.full((90, 160), ROAD, np.uint8)
    # a "V": left and right strips meeting at the top, like sidewalks at the vanishing point
    left = np.array([[0, 89], [12, 89], [80, 30], [76, 30]], np.int32)
    right = np.array([[148, 89], [159, 89], [84, 30], [80, 30]], np.int32)
    sw = np.zeros_like(ids)
    cv2.fillPoly(sw, [left, right], 1)
    ids[sw > 0] = SIDEWALK
    res = postprocess_class_ids(ids, (160, 90))
    assert len(res.sidewalk_polygons) == 1
    assert not res.sidewalk_mask[80, 80]  # the road between the strips is not sidewalk
    truth = ids == SIDEWALK
    iou = (res.sidewalk_mask & truth).sum() / (res.sidewalk_mask | truth).sum()
    assert iou > 0.85


def test_sidewalk_bias_moves_pixels_out_of_and_into_the_sidewalk_class():
    from perception_nodes.depth.pipeline import DepthSegPipeline, PipelineConfig, pipeline_config
    from perception_nodes.params import load_defaults

    torch.manual_seed(0)
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    image = np.random.default_rng(0).integers(0, 255, (90, 160, 3), dtype=np.uint8)
    counts = {}
    for bias in (0.0, 100.0, -100.0):
        out = DepthSegPipeline(model, PipelineConfig(input_size=(96, 64), sidewalk_bias=bias))(image)
        counts[bias] = int((out.class_ids == SIDEWALK).sum())
    assert counts[100.0] == 0 and counts[-100.0] == out.class_ids.size and 0 <= counts[0.0] < out.class_ids.size
    assert out.seg.sidewalk_mask.all()                 # the masks follow the biased logits too
    cfg = pipeline_config(load_defaults("sgdepth_node"), scale_method="relative")
    assert cfg.scale_method == "relative" and cfg.input_size == (0, 0)  # 0: the size stored with the weights


def test_eval_segmentation_cli_writes_the_figures_and_takes_the_sidewalk_bias(tmp_path, capsys):
    import json

    from perception_nodes.cli import main

    torch.manual_seed(0)
    weights = tmp_path / "tiny.pt"
    save_checkpoint(SGDepth(SGDepthConfig.slim(8)), weights)
    out = tmp_path / "seg.json"
    seed = 2_000_003  # a test scene with a sidewalk
    assert main(["eval", "segmentation", "--seed", str(seed), "--frames", "1", "--weights", str(weights),
                 "--no-lanes", "--threads", "1", "--sidewalk-bias", "10", "--json", str(out)]) == 0
    assert "sidewalk (paper: closed, hulls)" in capsys.readouterr().out
    figures = json.loads(out.read_text())
    assert figures["sidewalk_frames"] == 1
    assert figures["sidewalk_iou"] == 0.0 and figures["sidewalk_mask_iou"] == 0.0  # the bias left no sidewalk
    # random weights: no calibrated factor, no road, so the ground-plane fit falls back to the fixed factor
    # and both scale methods give the same figures; the net's depths are far too near (no pixel within 25 %),
    # which puts AbsRel = mean |p - g| / g just under 1
    assert figures["fixed_factor"] == 1.0 and figures["ground_plane_fitted_share"] == 0.0
    assert figures["road_iou"] == 0.0 and figures["vehicles_scored"] == 2
    for key in ("absrel", "delta", "vehicle_absrel", "vehicle_median_err", "vehicles_within_10pct"):
        assert figures[f"depth_ground_plane_{key}"] == figures[f"depth_fixed_{key}"], key
    assert figures["depth_fixed_delta"] == 0.0 and 0.9 < figures["depth_fixed_absrel"] < 1.0


def test_flip_average_makes_the_outputs_mirror_with_the_input():
    from perception_nodes.depth.pipeline import DepthSegPipeline, PipelineConfig

    torch.manual_seed(0)
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    image = np.random.default_rng(1).integers(0, 255, (64, 96, 3), dtype=np.uint8)
    for flip, mirrored in ((False, False), (True, True)):
        pipe = DepthSegPipeline(model, PipelineConfig(input_size=(96, 64), scale_method="relative", flip_average=flip))
        a, b = pipe(image), pipe(np.ascontiguousarray(image[:, ::-1]))
        assert np.allclose(a.depth[:, ::-1], b.depth, rtol=1e-4) == mirrored


def test_training_frame_cache_grows_on_resume_and_keeps_its_frames(tmp_path):
    from perception_nodes.training.train_sgdepth import FrameCache

    cache = FrameCache(tmp_path, 3, (32, 16), 0)
    cache.render_more(3)
    cache.save()
    first = cache.images.copy()
    del cache
    grown = FrameCache(tmp_path, 5, (32, 16), 0)  # a resumed run asking for more frames
    assert grown.filled == 3 and grown.images.shape == (5, 16, 32, 3)
    np.testing.assert_array_equal(grown.images[:3], first)
    grown.render_more(5)
    assert grown.filled == 5
    grown.save()
    del grown
    assert FrameCache(tmp_path / "b", 2, (32, 16), 0, wide=True).filled == 0
    wide = FrameCache(tmp_path, 5, (32, 16), 0, wide=True)
    assert wide.filled == 0  # the wide world's frames are not the base world's
    wide.render_more(1)
    wide.save()
    del wide
    assert FrameCache(tmp_path, 5, (32, 16), 0, wide=True).filled == 1
    assert FrameCache(tmp_path, 5, (32, 18), 0).filled == 0  # another frame size starts afresh


def test_published_polygons_are_drawn_sub_pixel_exact_at_source_size():
    from perception_nodes.metrics import polygons_mask

    square = np.array([[10.25, 10.25], [20.25, 10.25], [20.25, 20.25], [10.25, 20.25]], np.float32)
    mask = polygons_mask([square, square + [15.0, 0.0]], (30, 40))
    assert mask.shape == (30, 40) and 200 <= mask.sum() <= 242  # two squares, pixel centres 11..20 (+ edges)
    assert not mask[:10].any() and not mask[:, 37:].any()
    assert not polygons_mask([], (30, 40)).any()


def test_mask_width_sets_the_polygon_masks_and_the_ground_fit_keeps_the_depth_size():
    from perception_nodes.depth.pipeline import DepthSegPipeline, PipelineConfig

    torch.manual_seed(0)
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    image = np.random.default_rng(1).integers(0, 255, (90, 160, 3), dtype=np.uint8)
    out = DepthSegPipeline(model, PipelineConfig(input_size=(96, 64), mask_width=160, sidewalk_bias=-100.0))(image)
    assert out.depth.shape == out.fit_road.shape == (54, 96)
    assert out.seg.sidewalk_mask.shape == out.seg.road_mask.shape == (90, 160)
    assert out.seg.sidewalk_polygons and out.seg.sidewalk_polygons[0].max(0)[0] > 150  # source px


def test_sidewalk_min_area_and_solidity_come_from_the_node_defaults_and_drop_small_regions():
    from perception_nodes.depth.pipeline import DepthSegPipeline, pipeline_config
    from perception_nodes.depth.segpost import SegPostConfig, sidewalk_hulls
    from perception_nodes.params import load_defaults

    patch = np.zeros((100, 200), bool)
    patch[50:56, 100:107] = True                    # contour area 30 px: 0.15 % of the image
    assert len(sidewalk_hulls(patch, SegPostConfig(min_area_frac=0.001))) == 1
    assert sidewalk_hulls(patch, SegPostConfig(min_area_frac=0.002)) == []
    cfg = pipeline_config(load_defaults("sgdepth_node"))
    assert (cfg.sidewalk_min_area, cfg.sidewalk_min_solidity) == (0.001, 0.95)
    pipe = DepthSegPipeline(SGDepth(SGDepthConfig.slim(8)), dataclasses.replace(cfg, input_size=(96, 64)))
    assert (pipe.seg_cfg.min_area_frac, pipe.seg_cfg.min_solidity) == (0.001, 0.95)


def test_training_init_takes_the_weights_of_a_bundle_and_refuses_another_width(tmp_path):
    from perception_nodes.training.train_sgdepth import initial_weights

    torch.manual_seed(0)
    model = SGDepth(SGDepthConfig.slim(16)).eval()
    save_checkpoint(model, tmp_path / "b.pt", half=True, meta={})
    weights = initial_weights(tmp_path / "b.pt", SGDepthConfig.slim(16))
    fresh = SGDepth(SGDepthConfig.slim(16))
    fresh.load_state_dict(weights)  # strict: every key of the network, fp32 again
    assert all(v.dtype == torch.float32 for v in weights.values() if v.is_floating_point())
    for name, value in model.state_dict().items():
        torch.testing.assert_close(fresh.state_dict()[name], value.half().to(value.dtype))
    with pytest.raises(SystemExit, match="check --width"):
        initial_weights(tmp_path / "b.pt", SGDepthConfig.slim(32))
    with pytest.raises(SystemExit, match="no such file"):
        initial_weights(tmp_path / "missing.pt", SGDepthConfig.slim(16))


def test_input_size_zero_takes_the_size_stored_with_the_weights(tmp_path):
    from perception_nodes.depth.pipeline import DepthSegPipeline, PipelineConfig
    from perception_nodes.depth.preprocess import DEFAULT_INPUT_SIZE

    model = SGDepth(SGDepthConfig.slim(16))
    save_checkpoint(model, tmp_path / "sized.pt", meta={"input_size": [96, 64]})
    save_checkpoint(model, tmp_path / "plain.pt")
    assert DepthSegPipeline.from_weights(tmp_path / "sized.pt", PipelineConfig()).input_size == (96, 64)
    assert DepthSegPipeline.from_weights(tmp_path / "sized.pt", PipelineConfig(input_size=(128, 64))).input_size == (128, 64)
    assert DepthSegPipeline.from_weights(tmp_path / "plain.pt", PipelineConfig()).input_size == DEFAULT_INPUT_SIZE
