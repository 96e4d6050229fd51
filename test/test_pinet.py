"""PINet: strict loading of the published CULane layout; post-processing, ROI and ego lane on hand-made data."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from perception_nodes.lanes import ego as ego_mod
from perception_nodes.lanes.evaluate import mask_iou, polygon_mask
from perception_nodes.lanes.pipeline import LaneConfig, lanes_from_outputs, preprocess
from perception_nodes.lanes.postprocess import cluster_points, decode_points, fit_polyline, postprocess
from perception_nodes.lanes.roi import road_roi, static_trapezoid
from perception_nodes.models.pinet import PINet, build_from_checkpoint, check_state_dict, load_pinet_state_dict
from perception_nodes.paths import shared_dir

torch.set_num_threads(1)
MANIFEST = shared_dir() / "compat" / "pinet_culane_state_dict_manifest.json"
DTYPES = {"float32": torch.float32, "int64": torch.int64}


def manifest_state_dict() -> dict[str, torch.Tensor]:
    if not MANIFEST.exists():
        pytest.skip(f"{MANIFEST} is absent (../shared not checked out beside the repo)")
    entries = json.loads(MANIFEST.read_text())["entries"]
    gen = torch.Generator().manual_seed(0)
    state = {}
    for key, shape, dtype in entries:
        if DTYPES[dtype] is torch.int64:
            state[key] = torch.zeros(shape, dtype=torch.int64)
        else:
            state[key] = torch.rand(shape, generator=gen) * 0.1 + (1.0 if key.endswith("running_var") else 0.0)
    return state


# ---------------------------------------------------------------- model

def test_manifest_layout_loads_strictly_and_runs():
    state = manifest_state_dict()
    model = PINet()
    assert list(model.state_dict()) == list(state)  # same keys in the same order
    assert load_pinet_state_dict(model, state) == []
    assert torch.equal(model.state_dict()["layer4.out_instance.conv3.cbr_unit.weight"],
                       state["layer4.out_instance.conv3.cbr_unit.weight"])
    assert sum(p.numel() for p in model.parameters()) == 4_056_849
    results, features = model.eval()(torch.rand(1, 3, 256, 512))
    assert len(results) == 4 and len(features) == 4
    conf, off, inst = results[-1]
    assert conf.shape == (1, 1, 32, 64) and off.shape == (1, 2, 32, 64) and inst.shape == (1, 4, 32, 64)
    assert features[-1].shape == (1, 128, 2, 4)


def test_cut_network_takes_the_full_checkpoint(tmp_path):
    state = manifest_state_dict()
    path = tmp_path / "296_tensor(1.6947)_lane_detection_network.pkl"
    torch.save(state, path)
    model, config = build_from_checkpoint(str(path), n_blocks=2)
    assert config["n_blocks"] == 2 and config["width"] == 128 and not model.training
    assert not any(k.startswith("layer3.") for k in model.state_dict())


def test_mismatched_checkpoint_is_named_in_plain_words():
    state = manifest_state_dict()
    state.pop("layer2.re2.bias")
    state["layer1.re3.weight"] = torch.zeros(64, 1, 1, 1)
    state["extra.weight"] = torch.zeros(1)
    problems = check_state_dict(PINet(), state)
    text = "; ".join(problems)
    assert "1 key(s) missing from the checkpoint: layer2.re2.bias" in text
    assert "1 unexpected key(s), in the checkpoint but not in the network: extra.weight" in text
    assert "wrong shape for layer1.re3.weight: checkpoint has [64, 1, 1, 1], network needs [128, 1, 1, 1]" in text
    with pytest.raises(ValueError, match="missing"):
        load_pinet_state_dict(PINet(), state)


def test_small_width_model_shapes():
    model = PINet(n_blocks=1, width=32).eval()
    results, _ = model(torch.rand(2, 3, 128, 256))
    assert [t.shape[1:] for t in results[0]] == [(1, 16, 32), (2, 16, 32), (4, 16, 32)]
    with pytest.raises(ValueError):
        model(torch.rand(1, 3, 100, 256))


# ---------------------------------------------------------------- post-processing

def grid(h: int = 4, w: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((1, h, w), np.float32), np.zeros((2, h, w), np.float32), np.zeros((4, h, w), np.float32)


def test_threshold_is_strict_on_raw_confidence():
    conf, off, inst = grid()
    conf[0, 0, 0], conf[0, 0, 1], conf[0, 0, 2] = 0.96, 0.9601, 1.7  # raw regression: values > 1 kept too
    points, _, confs = decode_points(conf, off, inst)
    assert points.tolist() == [[8, 0], [16, 0]]
    assert confs.tolist() == pytest.approx([0.9601, 1.7])


def test_grid_to_pixels_truncates_toward_zero_and_bounds():
    conf, off, inst = grid()
    conf[0, 0, 0] = conf[0, 1, 1] = conf[0, 2, 3] = conf[0, 3, 7] = 1.0
    off[:, 0, 0] = (-0.9, -0.5)     # (-7.2, -4.0) -> truncated to (0, -4): y < 0, dropped
    off[:, 1, 1] = (-0.05, 0.99)    # (7.6, 15.92) -> (7, 15)
    off[:, 2, 3] = (0.37, -0.1)     # (26.96, 15.2) -> (26, 15)
    off[:, 3, 7] = (1.0, 1.0)       # (64, 32): exactly on the bound -> kept
    points, _, _ = decode_points(conf, off, inst)
    assert points.tolist() == [[7, 15], [26, 15], [64, 32]]
    off[:, 0, 0] = (-0.1, -0.12)    # (-0.8, -0.96) -> (0, 0): truncation keeps it
    points, _, _ = decode_points(conf, off, inst)
    assert points[0].tolist() == [0, 0]


def test_clustering_distance_is_sqrt_sum_fourth_powers():
    pts = np.array([[0, 0], [1, 0], [2, 0]])
    # d = (0.28, 0.28, 0, 0): sqrt(2 * 0.28^4) = 0.1109 > 0.08 although the L2 would be 0.396
    # d = (0.3, 0, 0, 0): 0.09 > 0.08 -> new; d = (0.28, 0, 0, 0): 0.0784 <= 0.08 -> joins
    feats = np.array([[0, 0, 0, 0], [0.28, 0.28, 0, 0], [0.28, 0, 0, 0]], np.float32)
    clusters = cluster_points(pts, feats, np.ones(3))
    assert [len(c[0]) for c in clusters] == [2, 1]
    assert [p.tolist() for p in clusters[0][0]] == [[0, 0], [2, 0]]


def test_clustering_running_mean_raster_order_and_cap():
    pts = np.arange(3 * 2).reshape(3, 2)
    # 2nd point: d^2 = 0.07 -> joins; the mean moves to 0.1323, so the 3rd (d^2 = 0.11 from the
    # first point, a new cluster without the running mean) is d^2 = 0.04 away and joins too
    feats = np.array([[0, 0, 0, 0], [0.2646, 0, 0, 0], [0.3317, 0, 0, 0]], np.float32)
    clusters = cluster_points(pts, feats, np.ones(3))
    assert len(clusters) == 1
    many = np.eye(4, dtype=np.float32).repeat(4, axis=0)[:14] * np.arange(1, 15)[:, None]
    capped = cluster_points(np.zeros((14, 2)), many, np.ones(14))
    assert len(capped) == 12  # the 13th and 14th far points are dropped, not merged


def test_min_points_sort_and_scale_back():
    conf, off, inst = grid(8, 8)
    conf[0, :, 1] = 1.0              # lane A: 8 points in column 1
    conf[0, 2:7, 6] = 1.0            # lane B: only 5 points -> dropped
    inst[0, :, 6] = 1.0
    lanes = postprocess(conf, off, inst, image_size=(128, 128))  # input is 64x64: scale x2
    assert len(lanes) == 1
    ys = lanes[0].points[:, 1]
    assert np.all(np.diff(ys) < 0) and ys[0] == 7 * 8 * 2
    assert np.all(lanes[0].points[:, 0] == 16)
    conf[0, 1, 6] = 1.0              # 6 points -> kept
    assert len(postprocess(conf, off, inst, image_size=(128, 128))) == 2


def test_fit_polyline_smooths_and_extends_to_bottom():
    rng = np.random.default_rng(0)
    ys = np.arange(600, 379, -20.0)
    xs = 300 + 0.5 * (600 - ys) + rng.normal(0, 2, len(ys))
    xs[3] += 60  # one outlier
    line = fit_polyline(np.stack([xs, ys], 1), image_h=720, step_px=10)
    assert line[0, 1] == pytest.approx(719) and line[-1, 1] == pytest.approx(380)
    true_x = 300 + 0.5 * (600 - line[:, 1])
    assert np.abs(line[:, 0] - true_x).max() < 6


# ---------------------------------------------------------------- ROI and ego lane

def test_dynamic_roi_from_hand_made_road_mask():
    ids = np.full((90, 160), 10, np.uint8)                  # sky everywhere, quarter-size map
    for y in range(45, 90):                                 # road: a trapezoid widening downwards
        half = (y - 45) * 80 // 45 + 5
        ids[y, max(80 - half, 0):min(80 + half, 160)] = 0
    ids[60:70, 75:85] = 13                                  # a car on the road: the hull fills it
    ids[5:8, 5:8] = 0                                       # a tiny road-coloured blob: dropped
    roi = road_roi(ids, (640, 360), dilate_px=6, erode_px=2)
    assert roi is not None and roi.dynamic
    assert roi.contains(np.array([[320, 260], [320, 350], [40, 350]])).all()   # incl. under the car
    assert not roi.contains(np.array([[320, 100], [26, 26], [20, 200]])).any()
    assert road_roi(np.full((9, 16), 10, np.uint8), (640, 360)) is None


def test_static_trapezoid():
    roi = static_trapezoid(1280, 720, top_y=0.5, top_left=0.4, top_right=0.6)
    assert not roi.dynamic and roi.polygon.shape == (4, 2)
    assert roi.contains(np.array([[640, 700], [10, 715], [640, 400]])).all()
    assert not roi.contains(np.array([[640, 300], [100, 400], [2000, 700]])).any()


def test_ego_lane_positions_polygon_area_offset():
    w, h = 200, 100
    roi = static_trapezoid(w, h, top_y=0.0, top_left=0.0, top_right=1.0)  # the whole image
    ys = np.arange(h - 1, 39, -10.0)
    lines = [np.stack([np.full_like(ys, x), ys], 1) for x in (10.0, 59.0, 159.0, 190.0)]
    ego = ego_mod.ego_lane(lines, roi)
    assert ego.positions == [-2, -1, 1, 2]
    assert (ego.left, ego.right) == (1, 2)
    assert ego.area_px == pytest.approx(100 * (h - 1 - ys.min()), rel=0.05)
    # camera centre x = 99.5, lane centre 109 -> 9.5 px left of centre of a 50 px half-width
    assert ego.offset == pytest.approx((99.5 - 109) / 50)
    strict = ego_mod.ego_lane(lines[:2], roi, road_edge=False)
    assert strict.positions == [-2, -1] and strict.mask is None and np.isnan(strict.offset)
    # an unmarked right edge: the right boundary is the ROI edge, capped at the left lane's width
    capped = ego_mod.ego_lane(lines[:2], roi)
    assert capped.polygon[:, 0].max() == pytest.approx(59 + 49, abs=1)
    edge_roi = static_trapezoid(w, h, top_y=0.0, top_left=0.0, top_right=0.8, bottom_right=0.8)
    to_edge = ego_mod.ego_lane([lines[1]], edge_roi, width_ratio=None)
    assert to_edge.polygon[:, 0].max() == pytest.approx(0.8 * (w - 1), abs=1)
    # no neighbour: the flat-road prior width_ratio * (y - ROI top) = 1.0 * 99 px at the bottom row
    prior = ego_mod.ego_lane([lines[1]], edge_roi, width_ratio=1.0)
    assert prior.polygon[:, 0].max() == pytest.approx(59 + 99, abs=1)
    assert ego_mod.ego_lane([], roi).mask is None


def test_lanes_from_outputs_clips_to_roi():
    conf, off, inst = grid(32, 64)
    conf[0, 16:, 20] = 1.0                 # left line in column 20 -> x = 160 at 512 input
    conf[0, 16:, 44] = 1.0                 # right line -> x = 352
    inst[0, :, 44] = 1.0
    roi = static_trapezoid(512, 256, top_y=0.75, top_left=0.1, top_right=0.9)
    lines, ego = lanes_from_outputs(conf, off, inst, roi, LaneConfig())
    assert [line.position for line in lines] == [-1, 1]
    assert all(roi.contains(line.points).all() for line in lines)
    assert lines[0].points[:, 1].min() >= 0.75 * 255 - 1
    assert ego.area_px > 0 and abs(ego.offset) < 0.05


def test_a_weak_lone_line_is_dropped_but_not_a_weak_line_beside_another():
    conf, off, inst = grid(32, 64)
    conf[0, 16:, 20] = 0.97                # one line, mean key-point confidence 0.97
    roi = static_trapezoid(512, 256, top_y=0.5, top_left=0.0, top_right=1.0)
    cfg = LaneConfig(lone_line_min_confidence=0.98)
    lines, ego = lanes_from_outputs(conf, off, inst, roi, cfg)
    assert lines == [] and ego.mask is None
    kept, ego_kept = lanes_from_outputs(conf, off, inst, roi, LaneConfig(lone_line_min_confidence=0.97))
    assert len(kept) == 1 and ego_kept.mask is not None  # not below the bar: kept
    conf[0, 16:, 44] = 1.0                 # a second, sure line: the weak one is no longer alone
    inst[0, :, 44] = 1.0
    pair, _ = lanes_from_outputs(conf, off, inst, roi, cfg)
    assert len(pair) == 2


def test_exported_post_processing_constants_come_back_with_the_weights(tmp_path):
    from perception_nodes.lanes.pipeline import LaneDetector
    from perception_nodes.training.train_pinet import export_weights

    model = PINet(n_blocks=1, width=16)
    torch.save({"state_dict": model.state_dict(), "step": 7, "trained_s": 60.0,
                "config": {"n_blocks": 1, "width": 16, "input_hw": [64, 128], "resize": "area"},
                "meta": {"scenes_rendered": 3, "seed": 0}}, tmp_path / "last.pt")
    export_weights(tmp_path / "last.pt", tmp_path / "w.pt", threshold_point=0.95, min_points=4,
                   lone_line_min_confidence=0.99)
    detector = LaneDetector.from_weights(str(tmp_path / "w.pt"))
    cfg = detector.cfg
    assert (cfg.threshold_point, cfg.min_points, cfg.lone_line_min_confidence) == (0.95, 4, 0.99)
    assert detector.weights_defaults["lone_line_min_confidence"] == 0.99 and detector.input_hw == (64, 128)


def test_mask_iou_convention_for_empty_frames():
    assert mask_iou(None, None) == 1.0
    full = polygon_mask(np.array([[0, 0], [9, 0], [9, 9], [0, 9]]), 10, 10)
    assert mask_iou(full, None) == 0.0 and mask_iou(None, full) == 0.0
    half = np.zeros((10, 10), np.uint8)
    half[:, :5] = 1
    assert mask_iou(half, full) == pytest.approx(0.5)


def test_preprocess_is_bgr_over_255_and_rejects_bad_images():
    img = np.zeros((720, 1280, 3), np.uint8)
    img[..., 0] = 255  # blue channel first: BGR kept
    t = preprocess(img, (256, 512))
    assert t.shape == (1, 3, 256, 512) and float(t[0, 0].min()) == 1.0 and float(t[0, 2].max()) == 0.0
    with pytest.raises(ValueError, match="too small"):
        preprocess(np.zeros((1, 1, 3), np.uint8), (256, 512))
    with pytest.raises(ValueError, match="HxWx3"):
        preprocess(np.zeros((10, 10), np.uint8), (256, 512))


# ---------------------------------------------------------------- CLI

def test_weights_check_cli_runs_the_network_and_saves_every_block(tmp_path, capsys):
    from perception_nodes.cli import main

    model = PINet(n_blocks=2, width=16)
    ckpt, inp, out = tmp_path / "1_tensor(0.5)_lane_detection_network.pkl", tmp_path / "x.pt", tmp_path / "o.pt"
    torch.save(model.state_dict(), ckpt)
    x = torch.rand(1, 3, 128, 256)
    torch.save(x, inp)
    assert main(["weights", "check", "pinet", str(ckpt), "--input", str(inp), "--save-outputs", str(out)]) == 0
    assert "loads strictly" in capsys.readouterr().out
    saved = torch.load(out, weights_only=True)
    with torch.no_grad():
        results, features = model.eval()(x)
    assert sorted(saved) == sorted(["confidence", "offset", "instance", "resizing"]
                                   + [f"block{i}.{k}" for i in (1, 2)
                                      for k in ("confidence", "offset", "instance", "feature")])
    for name, last, first in zip(("confidence", "offset", "instance"), results[-1], results[0]):
        assert torch.allclose(saved[name], last, atol=1e-6)
        assert torch.allclose(saved[f"block2.{name}"], last, atol=1e-6)
        assert torch.allclose(saved[f"block1.{name}"], first, atol=1e-6)
    assert torch.allclose(saved["block1.feature"], features[0], atol=1e-6)
    bad = {k: v for k, v in model.state_dict().items() if "re3" not in k}
    torch.save(bad, ckpt)
    assert main(["weights", "check", "pinet", str(ckpt)]) == 1
    assert "missing from the checkpoint: layer1.re3.weight" in capsys.readouterr().out


# ---------------------------------------------------------------- the original's forward pass

REFERENCE = shared_dir() / "compat" / "reference" / "pinet"


def reference_files() -> tuple[str, str, str]:
    files = [REFERENCE / name for name in ("pinet_culane_random.pkl", "pinet_input.pt", "pinet_outputs.pt")]
    absent = [str(f) for f in files if not f.is_file()]
    if absent:
        pytest.skip(f"PINet reference fixtures absent ({', '.join(absent)}): ../shared not beside the repo")
    return tuple(str(f) for f in files)


def test_forward_pass_reproduces_the_original_code_on_every_key(capsys):
    from perception_nodes.cli import main

    ckpt, inp, ref = reference_files()
    assert main(["weights", "check", "pinet", ckpt, "--input", inp, "--reference", ref]) == 0
    out = capsys.readouterr().out
    assert "reference check: 20 of 20 key(s) within atol=0.0001, rtol=0.0001" in out
    assert "FAIL" not in out


def test_cut_network_keeps_the_original_semantics_of_its_blocks():
    from perception_nodes.models.pinet import named_outputs
    from perception_nodes.models.reference import compare_outputs

    ckpt, inp, ref = reference_files()
    model, _ = build_from_checkpoint(ckpt, n_blocks=2)
    reference = torch.load(ref, weights_only=True)
    kept = {k: v for k, v in reference.items() if k.startswith(("block1.", "block2.", "resizing"))}
    with torch.no_grad():
        rows = compare_outputs(named_outputs(model, torch.load(inp, weights_only=True)), kept, 1e-4, 1e-4)
    assert len(rows) == 9 and all(r.ok for r in rows), [r for r in rows if not r.ok]


def test_reference_check_fails_when_a_block1_batchnorm_variance_is_off(tmp_path, capsys):
    """So that the check can fail: one BatchNorm's running variance in block 1 scaled by 1.1."""
    from perception_nodes.cli import main

    ckpt, inp, ref = reference_files()
    state = torch.load(ckpt, weights_only=True)
    key = "layer1.layer1.down2.conv2.cbr_unit.1.running_var"
    state[key] = state[key] * 1.1
    bad = tmp_path / "perturbed.pkl"
    torch.save(state, bad)
    assert main(["weights", "check", "pinet", str(bad), "--input", inp, "--reference", ref]) == 1
    lines = capsys.readouterr().out.splitlines()
    failed = {line.split()[0] for line in lines if "FAIL (over tolerance)" in line}
    assert {"block1.confidence", "block1.feature", "confidence"} <= failed
    assert "resizing" not in failed  # the stem comes before the perturbed layer
    assert any("FAILED" in line for line in lines)


def test_bundled_weights_reach_the_lane_target_on_a_test_slice():
    """The README's claim (lane IoU >= 0.90 on the test split) for the bundled weights, on 30 frames of the
    harder test seed (the full slices are in the README, measured by `perception eval lane`)."""
    from perception_nodes.lanes.evaluate import evaluate_lanes
    from perception_nodes.lanes.pipeline import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"{DEFAULT_WEIGHTS} not trained yet")
    result = evaluate_lanes(2_500_000, 30)
    assert result["lane_frames"] == 30
    assert result["lane_iou"] >= 0.90, result["lane_iou"]
