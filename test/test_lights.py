"""Traffic-light colour classifier, its pre-processing, hysteresis, data split and CLI."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from perception_nodes import classes, cli
from perception_nodes.detection.lights import (DEFAULT_WEIGHTS, LightStateHysteresis, LightTracks,
                                               TrafficLightClassifier, crop_box, crops_to_tensor)
from perception_nodes.models.regnety import extract_state_dict
from perception_nodes.training import train_lights as tl

torch.set_num_threads(1)
RED, YELLOW, GREEN, OFF, UNKNOWN = (classes.LIGHT_RED, classes.LIGHT_YELLOW, classes.LIGHT_GREEN,
                                    classes.LIGHT_OFF, classes.LIGHT_UNKNOWN)


@pytest.fixture(scope="module")
def classifier() -> TrafficLightClassifier:
    return TrafficLightClassifier()  # the bundled weights


def _draw_light(image: np.ndarray, x: int, y: int, lit: int | None, scale: int = 1) -> tuple[int, int, int, int]:
    """A hand-drawn vertical light (dark housing, 3 lamps, lamp `lit` 0/1/2 on, None = off); its box."""
    w, h = 20 * scale, 48 * scale
    cv2.rectangle(image, (x, y), (x + w, y + h), (25, 25, 25), -1)
    lit_bgr = {0: (40, 40, 255), 1: (20, 200, 255), 2: (160, 255, 40)}
    for lamp in range(3):
        centre = (x + w // 2, y + int(h * (lamp + 0.5) / 3))
        colour = lit_bgr[lamp] if lamp == lit else (45, 45, 45)
        cv2.circle(image, centre, 6 * scale, colour, -1, cv2.LINE_AA)
    return x, y, x + w, y + h


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    image = np.full((240, 320, 3), (150, 130, 110), np.uint8)  # an overcast sky
    boxes, expected = [], []
    for i, (lit, state) in enumerate([(0, RED), (1, YELLOW), (2, GREEN), (None, OFF)]):
        boxes.append(_draw_light(image, 20 + 75 * i, 30, lit, scale=1 + i % 2))
        expected.append(state)
    return image, np.array(boxes, np.float32), np.array(expected)


def test_bundled_weights_exist() -> None:
    assert DEFAULT_WEIGHTS.is_file(), f"bundled weights missing: {DEFAULT_WEIGHTS}"


def test_classify_hand_drawn_lights(classifier: TrafficLightClassifier) -> None:
    image, boxes, expected = _scene()
    states, confidences = classifier.classify(image, boxes)
    assert states.dtype == np.int64 and confidences.dtype == np.float32
    np.testing.assert_array_equal(states, expected)
    assert (confidences > 0.5).all() and (confidences <= 1.0).all()


def test_classify_bright_red_top_lamp_at_night(classifier: TrafficLightClassifier) -> None:
    image = np.full((100, 100, 3), 8, np.uint8)
    box = _draw_light(image, 40, 20, lit=0)
    states, _ = classifier.classify(image, np.array([box]))
    assert states.tolist() == [RED]


def test_classify_edge_cases(classifier: TrafficLightClassifier) -> None:
    image, boxes, expected = _scene()
    states, conf = classifier.classify(image, np.zeros((0, 4)))
    assert states.shape == (0,) and conf.shape == (0,)
    odd = np.array([[400, 10, 450, 60],     # outside the image
                    [30, 30, 30, 80],       # zero width
                    [np.nan, 0, 10, 10]])   # not finite
    states, conf = classifier.classify(image, odd)
    assert states.tolist() == [UNKNOWN] * 3 and conf.tolist() == [0.0] * 3
    corner = np.full((80, 80, 3), 120, np.uint8)
    x0, y0, x1, y1 = _draw_light(corner, 0, 0, lit=0)
    states, _ = classifier.classify(corner, np.array([[x0 - 3, y0 - 4, x1, y1]]))  # sticks out: clipped
    assert states.tolist() == [RED]
    with pytest.raises(ValueError, match="uint8 BGR"):
        classifier.classify(image[..., 0], boxes)


def test_crop_box_pads_and_clips() -> None:
    image = np.arange(100 * 50 * 3, dtype=np.uint8).reshape(100, 50, 3)
    assert crop_box(image, (10, 20, 20, 40), pad=0.1).shape == (24, 12, 3)  # 1 px / 2 px each side
    assert crop_box(image, (-10, 90, 60, 130), pad=0.0).shape == (10, 50, 3)
    assert crop_box(image, (60, 0, 70, 10), pad=0.0) is None


def test_preprocessing_is_rgb_imagenet_normalised() -> None:
    crop = np.zeros((1, 56, 28, 3), np.uint8)
    crop[..., 2] = 255  # pure red in BGR
    x = crops_to_tensor(crop)
    assert x.shape == (1, 3, 56, 28)
    assert x[0, 0, 0, 0].item() == pytest.approx((1 - 0.485) / 0.229, abs=1e-5)
    assert x[0, 2, 0, 0].item() == pytest.approx((0 - 0.406) / 0.225, abs=1e-5)


# -------------------------------------------------------------------------------------- hysteresis
def test_hysteresis_a_new_light_reports_its_first_reading() -> None:
    hyst = LightStateHysteresis(frames=3)
    assert [hyst.update(["a"], [s])[0] for s in (RED, GREEN, RED)] == [RED, RED, RED]


def test_hysteresis_ignores_flicker_and_switches_after_n() -> None:
    hyst = LightStateHysteresis(frames=3)
    observed = [RED, RED, RED, GREEN, RED, GREEN, GREEN, YELLOW, GREEN, GREEN, GREEN]
    reported = [int(hyst.update([7], [s])[0]) for s in observed]
    assert reported == [RED] * 10 + [GREEN]


def test_hysteresis_frames_one_is_immediate_and_keys_are_independent() -> None:
    hyst = LightStateHysteresis(frames=1)
    assert hyst.update(["a", "b"], [RED, GREEN]).tolist() == [RED, GREEN]
    assert hyst.update(["a", "b"], [YELLOW, GREEN]).tolist() == [YELLOW, GREEN]
    with pytest.raises(ValueError):
        LightStateHysteresis(frames=0)
    with pytest.raises(ValueError):
        hyst.update(["a"], [RED, GREEN])


def test_hysteresis_forgets_lights_not_seen() -> None:
    hyst = LightStateHysteresis(frames=2, max_missed=2)
    hyst.update(["a"], [RED])
    hyst.update(["a"], [RED])
    for _ in range(3):
        hyst.update(["b"], [GREEN])
    assert hyst.update(["a"], [GREEN])[0] == GREEN  # forgotten: a new light, not a change from red


def test_light_tracks_follow_a_light_across_the_image() -> None:
    tracks = LightTracks(reach=1.5, min_reach_px=8.0, max_missed=2)
    a, b = tracks.keys(np.array([[100, 100, 110, 120], [300, 100, 310, 120]]))
    # both drift outwards (ego approaching) by more than a 32 px grid cell over three frames
    for dx in (12, 24, 36):
        assert tracks.keys(np.array([[300 + dx, 96, 311 + dx, 118], [100 - dx, 96, 111 - dx, 118]])) == [b, a]
    (c,) = tracks.keys(np.array([[600, 100, 610, 120]]))   # far from both: a new light
    assert c not in (a, b)
    for _ in range(3):
        tracks.keys(np.zeros((0, 4)))
    assert tracks.keys(np.array([[600, 100, 610, 120]])) != [c]   # not seen for 3 frames: forgotten


# ------------------------------------------------------------------------------- data and training
def test_labels_encoding() -> None:
    assert tl.labels_to_indices(np.array(["red", "yellow", "green", "off"])).tolist() == [0, 1, 2, 3]
    assert tl.labels_to_indices(np.array([RED, YELLOW, GREEN, OFF])).tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError):
        tl.labels_to_indices(np.array(["blue"]))


def test_split_is_stratified_disjoint_and_fixed() -> None:
    targets = np.repeat(np.arange(4), [50, 10, 30, 5])
    train, val = tl.split_indices(targets)
    assert len(np.intersect1d(train, val)) == 0 and len(train) + len(val) == len(targets)
    assert np.bincount(targets[val]).tolist() == [10, 2, 6, 1]
    np.testing.assert_array_equal(val, tl.split_indices(targets)[1])


def test_cross_validation_folds_partition_the_training_split_only() -> None:
    targets = np.repeat(np.arange(4), [50, 10, 30, 5])
    train, val = tl.split_indices(targets)
    folds = [tl.fold_indices(train, targets, 3, k) for k in range(3)]
    held = [f[1] for f in folds]
    np.testing.assert_array_equal(np.sort(np.concatenate(held)), train)   # each training crop held out once
    for rest, fold in folds:
        assert len(np.intersect1d(rest, fold)) == 0 and len(np.intersect1d(fold, val)) == 0
        np.testing.assert_array_equal(np.union1d(rest, fold), train)
        assert all(abs(c - n / 3) <= 1 for c, n in zip(np.bincount(targets[fold], minlength=4),
                                                       np.bincount(targets[train], minlength=4)))
    with pytest.raises(ValueError, match="--fold 3"):
        tl.fold_indices(train, targets, 3, 3)


def test_synthetic_crops_deterministic_and_augment_shape() -> None:
    a = tl.render_light_crop(np.random.default_rng(3), 0)
    b = tl.render_light_crop(np.random.default_rng(3), 0)
    np.testing.assert_array_equal(a, b)
    out = tl.augment(a, np.random.default_rng(0))
    assert out.shape == (56, 28, 3) and out.dtype == np.uint8


def test_augment_and_classifier_follow_the_input_size_of_the_weight_file(tmp_path) -> None:
    out = tl.augment(tl.render_light_crop(np.random.default_rng(3), 0), np.random.default_rng(0), (112, 56))
    assert out.shape == (112, 56, 3)
    model = tl.RegNetY(num_classes=4)
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    torch.save({"state_dict": state, "input_hw": [112, 56]}, tmp_path / "big.pt")
    big = TrafficLightClassifier(tmp_path / "big.pt")
    assert big.model.input_hw == (112, 56)
    seen = []
    big.model.register_forward_pre_hook(lambda _m, inputs: seen.append(tuple(inputs[0].shape[-2:])))
    image = np.zeros((200, 200, 3), np.uint8)
    states, _ = big.classify(image, np.array([[10, 10, 30, 60]]))
    assert seen == [(112, 56)] and states[0] in (RED, YELLOW, GREEN, OFF)
    assert tl.predict(big.model, image[None, :32, :32]).shape == (1, 4) and seen[-1] == (112, 56)
    for bad in ([112], [8, 8]):
        torch.save({"state_dict": state, "input_hw": bad}, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match="input_hw must be"):
            TrafficLightClassifier(tmp_path / "bad.pt")


def test_export_writes_fp16_with_the_input_size_and_scores_the_reloaded_file(tmp_path) -> None:
    model = tl.RegNetY(num_classes=4).eval()
    model.input_hw = (64, 32)
    figures = tl.export_fp16(model, tmp_path / "w.pt", {"synth": tl.synthetic_set(4, 7)})
    saved = torch.load(tmp_path / "w.pt")
    assert saved["input_hw"] == [64, 32]
    assert all(v.dtype == torch.float16 for v in saved["state_dict"].values() if v.is_floating_point())
    assert figures["fp16"]["synth"]["n"] == 16 and figures["fp32"]["synth"]["n"] == 16


def test_train_lights_refuses_a_too_small_input_size(capsys) -> None:
    with pytest.raises(SystemExit):
        tl.main(["--input-hw", "8", "8", "--steps", "1"])
    assert "--input-hw 8 8: each side must be at least 16 px" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tl.main(["--suspect-confidence", "1.5", "--steps", "1"])
    assert "--suspect-confidence 1.5: expected a probability in [0, 1]" in capsys.readouterr().err


@pytest.fixture(scope="module")
def fold_runs(tmp_path_factory) -> tuple:
    """40 rendered crops in the real-crops format, and folds 0 and 1 of a --folds 2 cross-validation on
    them (2 steps each, exported): (npz, images, targets, run dirs)."""
    tmp = tmp_path_factory.mktemp("folds")
    images, targets = tl.synthetic_set(10, 11)
    npz = tmp / "crops.npz"
    np.savez(npz, images_bgr=images, labels=np.array([tl.CLASS_NAMES[t] for t in targets]))
    runs = []
    for fold in (0, 1):
        out = tmp / f"fold{fold}"
        assert tl.main(["--npz", str(npz), "--folds", "2", "--fold", str(fold), "--steps", "2", "--scenes", "0",
                        "--batch", "8", "--seed", str(fold), "--out", str(out),
                        "--export", str(out / "w.pt")]) == 0
        runs.append(out)
    return npz, images, targets, runs


def test_drop_suspects_leaves_out_what_the_held_out_model_calls_another_colour(tmp_path, fold_runs) -> None:
    npz, images, targets, runs = fold_runs
    split_idx, _ = tl.split_indices(targets)
    probs = tl.out_of_fold_probabilities(runs, images, targets, split_idx)
    for fold, run in enumerate(runs):  # each crop is scored by the one model that never trained on it
        _, held = tl.fold_indices(split_idx, targets, 2, fold)
        rows = np.searchsorted(split_idx, held)
        np.testing.assert_allclose(probs[rows], tl.predict(tl.load_classifier(run / "w.pt"), images[held]))
    wrong = split_idx[probs.argmax(1) != targets[split_idx]]
    assert 0 < len(wrong) < len(split_idx)  # two steps of training: some right, some wrong
    out = tmp_path / "cleaned"  # fold 1 again, trained without the suspects; its held-out fold keeps them all
    tl.main(["--npz", str(npz), "--folds", "2", "--fold", "1", "--steps", "1", "--scenes", "0", "--batch", "8",
             "--out", str(out), "--export", str(out / "w.pt"),
             "--drop-suspects", *map(str, runs), "--suspect-confidence", "0"])
    summary = json.loads((out / "summary.json").read_text())
    assert [d["index"] for d in summary["dropped_real"]] == wrong.tolist()
    rest, held = tl.fold_indices(split_idx, targets, 2, 1)
    assert summary["n_train_real"] == len(np.setdiff1d(rest, wrong))
    assert summary["export"]["fp32"]["real_fold"]["n"] == len(held)
    with pytest.raises(ValueError, match="itself trained with --drop-suspects"):
        tl.out_of_fold_probabilities([runs[0], out], images, targets, split_idx)
    assert tl.confident_mislabels(np.array([[0.9, 0.1], [0.6, 0.4], [0.2, 0.8]]), np.array([1, 1, 1]),
                                  0.8).tolist() == [True, False, False]


def test_drop_suspects_refuses_an_incomplete_or_foreign_cross_validation(tmp_path, fold_runs) -> None:
    _, images, targets, runs = fold_runs
    split_idx, _ = tl.split_indices(targets)
    cases = {"need folds 0 .. K-1 of one --folds K cross-validation, got fold 0 of 2": [runs[0]],
             "fold 0 is given twice": [runs[0], runs[0]],
             "no summary.json": [runs[0], tmp_path]}
    for message, dirs in cases.items():
        with pytest.raises(ValueError, match=message):
            tl.out_of_fold_probabilities(dirs, images, targets, split_idx)
    more, more_targets = tl.synthetic_set(12, 11)
    with pytest.raises(ValueError, match="trained on 16 real crops, fold 0 of 2 .* has 20 .another file"):
        tl.out_of_fold_probabilities(runs, more, more_targets, tl.split_indices(more_targets)[0])


def test_synthetic_test_crops_accuracy(classifier: TrafficLightClassifier) -> None:
    images, targets = tl.synthetic_set(25, tl.SYNTH_TEST_SEED + 500)
    predicted = tl.predict(classifier.model, images).argmax(1)
    assert tl.accuracy(targets, predicted) >= 0.95


def _eval_real_val(tmp_path) -> dict:
    npz = tl.default_real_npz()
    if not npz.is_file():
        pytest.skip(f"{npz} absent (../shared not mounted): cannot evaluate on real crops")
    out = tmp_path / "lights.json"
    assert cli.main(["eval", "lights", "--split", "val", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["n"] == 165 and sum(map(sum, figures["confusion"])) == 165
    return figures


def test_real_validation_split_reaches_target(tmp_path) -> None:
    assert _eval_real_val(tmp_path)["accuracy"] >= 0.95  # the bundled weights measure 0.952 (157 of 165)


# ------------------------------------------------------------------------------------------- CLI
def test_weights_check_runs_raw_network(tmp_path, classifier: TrafficLightClassifier, capsys) -> None:
    x = torch.randn(2, 3, 56, 28, generator=torch.Generator().manual_seed(0))
    torch.save(x, tmp_path / "in.pt")
    args = ["weights", "check", "regnety", str(DEFAULT_WEIGHTS), "--input", str(tmp_path / "in.pt"),
            "--save-outputs", str(tmp_path / "out.pt")]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "strict load: OK" in out and "resizes crops to 56x28" in out
    logits = torch.load(tmp_path / "out.pt")["logits"]
    with torch.inference_mode():
        torch.testing.assert_close(logits, classifier.model(x))


def test_weights_check_reports_bad_checkpoint(tmp_path, capsys) -> None:
    state = extract_state_dict(torch.load(DEFAULT_WEIGHTS))
    del state["stem.conv.weight"]
    torch.save(state, tmp_path / "bad.pt")
    assert cli.main(["weights", "check", "regnety", str(tmp_path / "bad.pt")]) == 1
    out = capsys.readouterr().out
    assert "1 key(s) missing" in out and "stem.conv.weight" in out and "FAILED" in out


def test_the_drive_eval_holds_a_flickering_colour_with_the_node_hysteresis() -> None:
    """A fake detector that reports every labelled light of a val drive, one frame with a wrong colour:
    counted once (FP + FN) without hysteresis, not at all with the node's 3 frames."""
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import drive_frames, evaluate_detection

    frames = [f for _, f in drive_frames(1_000_000, 1, 3)]
    calls = iter(range(len(frames)))

    def fake_pipeline(image: np.ndarray) -> Detections:
        k = next(calls)
        lights = [o for o in frames[k].objects if o.kind == "traffic_light" and o.light_state != UNKNOWN]
        states = [o.light_state for o in lights]
        if k == 1 and lights:   # one misread frame
            states[0] = RED if states[0] != RED else GREEN
        return Detections(np.array([o.box for o in lights], np.float32).reshape(-1, 4),
                          np.ones(len(lights), np.float32), ["traffic_light"] * len(lights),
                          np.zeros(len(lights), np.int64), np.array(states, np.int64))

    plain = evaluate_detection(fake_pipeline, 1_000_000, 3, drives=1, hysteresis_frames=1)["per_class"]["lights"]
    calls = iter(range(len(frames)))
    held = evaluate_detection(fake_pipeline, 1_000_000, 3, drives=1, hysteresis_frames=3)["per_class"]["lights"]
    assert plain["tp"] > 0 and (plain["fp"], held["fp"]) == (1, 0) and held["tp"] == plain["tp"] + 1


# ------------------------------------------------------------------ --extra-crops (class-per-folder crops)
def _write_crop_tree(root, counts: dict[str, int], size_hw=(40, 20), suffix=".png") -> None:
    """root/<class>/<i><suffix>: crops filled with a colour unique to (class, i) (blue channel 200 + i)."""
    for c, (name, n) in enumerate(counts.items()):
        (root / name).mkdir(parents=True)
        for i in range(n):
            crop = np.full((*size_hw, 3), (200 + i, 10 * c, 50), np.uint8)
            assert cv2.imwrite(str(root / name / f"{i:03d}{suffix}"), crop)


def test_crop_folders_are_read_resized_and_labelled_by_folder(tmp_path) -> None:
    _write_crop_tree(tmp_path, {"red": 2, "green": 3})
    (tmp_path / ".DS_Store").write_bytes(b"\0")  # hidden files are skipped
    (tmp_path / "red" / ".DS_Store").write_bytes(b"\0")
    images, targets, counts = tl.load_crop_folders(tmp_path, (32, 32))
    assert images.shape == (5, 32, 32, 3) and images.dtype == np.uint8
    assert [tl.CLASS_NAMES[t] for t in targets] == ["green"] * 3 + ["red"] * 2  # sorted folder, then file order
    assert counts == {"green": 3, "red": 2}
    assert images[3, 16, 16].tolist() == [200, 0, 50] and images[1, 0, 0].tolist() == [201, 10, 50]
    _write_crop_tree(tmp_path / "more", {"yellow": 1, "off": 1}, suffix=".jpg")
    images, targets, record = tl.load_extra_crops(f"{tmp_path / 'more'}, {tmp_path / 'more'}", (56, 28))
    assert images.shape == (4, 56, 28, 3) and [tl.CLASS_NAMES[t] for t in targets] == ["off", "yellow"] * 2
    assert record[0] == {"path": str((tmp_path / "more").resolve()), "n": 2, "per_class": {"off": 1, "yellow": 1}}


def test_crop_folders_refuse_a_bad_tree_naming_the_path(tmp_path) -> None:
    def refused(root, message: str) -> None:
        with pytest.raises(tl.DatasetError, match=message) as caught:
            tl.load_crop_folders(root, (32, 32))
        assert "red / yellow / green / off" in str(caught.value) or "PNG / JPEG" in str(caught.value)
    refused(tmp_path / "absent", f"{tmp_path / 'absent'}: does not exist")
    (tmp_path / "file.png").write_bytes(b"x")
    refused(tmp_path / "file.png", "file.png: is not a folder")
    refused(tmp_path, "file.png: a file beside the class folders")
    (tmp_path / "file.png").unlink()
    refused(tmp_path, f"{tmp_path}: holds no crops")
    _write_crop_tree(tmp_path, {"red": 1, "blue": 1})
    refused(tmp_path, "blue: unknown class folder 'blue' .expected a folder of class folders named red / yellow")
    for path in (tmp_path / "blue").iterdir():
        path.unlink()
    (tmp_path / "blue").rmdir()
    (tmp_path / "green").mkdir()
    refused(tmp_path, "green: class folder holds no images")
    (tmp_path / "green" / "broken.jpg").write_bytes(b"not a jpeg")
    refused(tmp_path, "broken.jpg: not a readable image")
    (tmp_path / "green" / "broken.jpg").unlink()
    (tmp_path / "green" / "notes.txt").write_text("hello")
    refused(tmp_path, "notes.txt: not a PNG / JPEG crop")
    with pytest.raises(ValueError, match="an empty item"):
        tl.load_extra_crops(f"{tmp_path},", (32, 32))
    validation = tmp_path / "realdata" / "validation" / "crops"
    _write_crop_tree(validation, {"red": 1})
    with pytest.raises(ValueError, match="never train on its frames"):
        tl.load_crop_folders(validation, (32, 32))


def test_extra_crop_weight_sets_their_share_within_each_class_only() -> None:
    targets = np.array([0, 0, 2, 2, 2, 3, 0, 0, 0, 0, 2])  # the last five are extra crops
    weights = np.array([1.0] * 6 + [0.5] * 5)
    prior = tl.class_prior(targets[:6], 1.0)
    _, _, probs = tl.make_pool(np.zeros((11, 1)), targets, prior, weights)
    assert np.bincount(targets, weights=probs, minlength=4) == pytest.approx(prior)  # class shares: the npz's
    assert probs[6:10].sum() / probs[targets == 0].sum() == pytest.approx(4 * 0.5 / (2 + 4 * 0.5))
    _, _, plain = tl.make_pool(np.zeros((6, 1)), targets[:6], prior)
    np.testing.assert_array_equal(tl.make_pool(np.zeros((6, 1)), targets[:6], prior, np.ones(6))[2], plain)


@pytest.mark.parametrize("folds", [0, 2])
def test_extra_crops_join_the_training_part_only(tmp_path, monkeypatch, folds: int) -> None:
    images, targets = tl.synthetic_set(10, 11)  # 40 crops of 64x32
    npz = tmp_path / "crops.npz"
    np.savez(npz, images_bgr=images, labels=np.array([tl.CLASS_NAMES[t] for t in targets]))
    _write_crop_tree(tmp_path / "extra", {"red": 3, "green": 2})
    extra, extra_targets, _ = tl.load_crop_folders(tmp_path / "extra", images.shape[1:3])
    pools, evaluated = [], []
    make_pool, evaluate_sets = tl.make_pool, tl.evaluate_sets
    monkeypatch.setattr(tl, "make_pool", lambda *a, **k: pools.append(make_pool(*a, **k)) or pools[-1])
    monkeypatch.setattr(tl, "evaluate_sets", lambda model, sets: evaluated.append(sets) or evaluate_sets(model, sets))
    out = tmp_path / "run"
    fold_args = ["--folds", "2", "--fold", "1"] if folds else []
    assert tl.main(["--npz", str(npz), "--steps", "2", "--scenes", "0", "--batch", "8", "--eval-every", "1",
                    "--out", str(out), "--export", str(out / "w.pt"), *fold_args,
                    "--extra-crops", str(tmp_path / "extra"), "--extra-weight", "2"]) == 0
    split_idx, val_idx = tl.split_indices(targets)
    train_idx, held_idx = tl.fold_indices(split_idx, targets, 2, 1) if folds else (split_idx, val_idx)
    name = "real_fold" if folds else "real_val"
    assert len(evaluated) == 4  # steps 1 and 2, then the export's fp32 and fp16 figures
    for sets in evaluated:  # the held-out real set is the npz's own crops, no extra crop among them
        np.testing.assert_array_equal(sets[name][0], images[held_idx])
        np.testing.assert_array_equal(sets[name][1], targets[held_idx])
        assert not any((set_images[:, None] == extra[None]).all(axis=(2, 3, 4)).any()
                       for set_images, _ in sets.values())
    pool_images, pool_targets, probs = pools[0]  # the real pool: npz training crops, then the extra crops
    np.testing.assert_array_equal(pool_images, np.concatenate([images[train_idx], extra]))
    np.testing.assert_array_equal(pool_targets, np.concatenate([targets[train_idx], extra_targets]))
    assert probs[len(train_idx):].min() == pytest.approx(2 * probs[:len(train_idx)][targets[train_idx] == 0].max())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_train_real"] == len(train_idx) and summary["n_train_extra"] == 5
    assert summary["extra_crops"][0]["per_class"] == {"green": 2, "red": 3}
    assert summary["export"]["fp32"][name]["n"] == len(held_idx)
    meta = torch.load(out / "w.pt")["meta"]
    assert meta["n_train_extra"] == 5 and meta["args"]["extra_crops"] == str(tmp_path / "extra")
    assert meta["args"]["extra_weight"] == 2.0 and meta["extra_crops"] == summary["extra_crops"]
    with pytest.raises(ValueError, match="resume with the run's own --extra-crops"):  # same --out, other data
        tl.main(["--npz", str(npz), "--steps", "3", "--scenes", "0", "--batch", "8", "--out", str(out), *fold_args])


def test_the_mit_crop_folders_read_with_their_documented_counts() -> None:
    root = tl.shared_dir() / "realdata" / "training" / "mit_traffic_light_crops" / "traffic_light_images"
    if not root.is_dir():
        pytest.skip(f"{root} absent (../shared not mounted): cannot read the MIT crops")
    images, targets, record = tl.load_extra_crops(f"{root / 'training'},{root / 'test'}", (32, 32))
    assert images.shape == (1484, 32, 32, 3)
    assert [r["per_class"] for r in record] == [{"green": 429, "red": 723, "yellow": 35},
                                                {"green": 107, "red": 181, "yellow": 9}]
