"""--data / --real-share: real labelled frames mixed into the three trainers' batches (training/real_data.py).

The tiny runs read the real training folders of ../shared when they are there, small fixtures written
here otherwise; the lanes path always uses a CULane fixture (there are no real lane labels).
"""
from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from perception_nodes import classes
from perception_nodes.datasets import OTHER_CLASS, DatasetError, LabelledFrame
from perception_nodes.paths import shared_dir
from perception_nodes.training import real_data as rd

REAL_TRAINING = shared_dir() / "realdata" / "training"
REAL_KITTI = REAL_TRAINING / "kitti_tiny_mmdet" / "training"
REAL_CAMVID = REAL_TRAINING / "camvid_segnet" / "CamVid"


# ----------------------------------------------------------------------------- fixtures
def write_kitti(root: Path, size_wh: tuple[int, int] = (1242, 375)) -> Path:
    """A KITTI object root of two frames: a car, a 1 px wide pedestrian, a cyclist and a DontCare region."""
    rng = np.random.default_rng(0)
    (root / "image_2").mkdir(parents=True)
    (root / "label_2").mkdir()
    lines = ["Car 0.00 0 -1.58 587.01 173.33 694.12 260.12 1.65 1.67 3.64 -0.65 1.71 16.70 -1.59",
             "Pedestrian 0.00 1 0.2 700.0 150.0 701.0 190.0 1.7 0.6 0.8 2.0 1.6 20.0 0.1",
             "Cyclist 0.10 0 0.3 100.0 160.0 140.0 230.0 1.7 0.6 1.8 -6.0 1.6 14.0 0.2",
             "DontCare -1 -1 -10 900.0 150.0 950.0 180.0 -1 -1 -1 -1000 -1000 -1000 -10"]
    for name in ("000000", "000001"):
        image = rng.integers(0, 255, (size_wh[1], size_wh[0], 3), dtype=np.uint8)
        cv2.imwrite(str(root / "image_2" / f"{name}.png"), image)
        (root / "label_2" / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return root


def write_camvid(root: Path) -> Path:
    """A CamVid (SegNet) root of two 160x120 frames: road below, sky above, a strip of void."""
    (root / "train").mkdir(parents=True)
    (root / "trainannot").mkdir()
    rng = np.random.default_rng(1)
    for name in ("a", "b"):
        cv2.imwrite(str(root / "train" / f"{name}.png"), rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
        mask = np.full((120, 160), 3, np.uint8)  # Road
        mask[:50] = 0                             # Sky
        mask[50:55] = 11                          # Unlabelled
        cv2.imwrite(str(root / "trainannot" / f"{name}.png"), mask)
    return root


def write_culane(root: Path) -> Path:
    """A CULane root of two 820x295 frames, each with a vertical lane at x = 410 and a slanted one."""
    clip = root / "driver_00_30frame" / "clip.MP4"
    clip.mkdir(parents=True)
    rng = np.random.default_rng(2)
    for name in ("00000", "00030"):
        cv2.imwrite(str(clip / f"{name}.jpg"), rng.integers(0, 255, (295, 820, 3), dtype=np.uint8))
        (clip / f"{name}.lines.txt").write_text("410 290 410 150 410 100\n100 290 300 150\n")
    return root


def kitti_root(tmp_path: Path) -> Path:
    return REAL_KITTI if REAL_KITTI.is_dir() else write_kitti(tmp_path / "kitti")


def camvid_root(tmp_path: Path) -> Path:
    return REAL_CAMVID if REAL_CAMVID.is_dir() else write_camvid(tmp_path / "camvid")


# ----------------------------------------------------------------------------- the spec and the guard
def test_a_spec_lists_formats_and_absolute_paths(tmp_path: Path, monkeypatch) -> None:
    kitti, lanes = write_kitti(tmp_path / "k"), write_culane(tmp_path / "c")
    monkeypatch.chdir(tmp_path)
    assert rd.parse_data_spec("kitti:k, culane:c") == [("kitti", kitti), ("culane", lanes)]
    assert rd.format_spec(rd.parse_data_spec(f"culane:{lanes}")) == f"culane:{lanes}"


@pytest.mark.parametrize("text, message", [
    ("", "--data is empty"), ("   ", "--data is empty"),
    ("kitti", "expected FORMAT:PATH"), ("kitti:", "expected FORMAT:PATH"), ("kitti:/a,,camvid:/b", "expected"),
    ("nope:/tmp", "unknown format 'nope' (known: kitti, kitti-raw, bdd100k, bdd100k-drivable, coco, yolo"),
    ("kitti:/no/such/folder", "/no/such/folder does not exist (expected a kitti dataset)"),
])
def test_a_bad_spec_is_refused_clearly(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        rd.parse_data_spec(text)


def test_the_validation_frames_are_never_trained_on(tmp_path: Path) -> None:
    validation = write_culane(tmp_path / "realdata" / "validation" / "lanes")
    training = write_culane(tmp_path / "realdata" / "training" / "lanes")
    for path in (validation, validation.parent, validation / "driver_00_30frame"):
        with pytest.raises(ValueError, match="validation is for measuring and choosing recipes; never train"):
            rd.parse_data_spec(f"culane:{path}")
    (tmp_path / "alias").symlink_to(validation)  # a link does not get around the rule
    with pytest.raises(ValueError, match="never train on its frames"):
        rd.parse_data_spec(f"culane:{tmp_path / 'alias'}")
    assert rd.parse_data_spec(f"culane:{training}") == [("culane", training)]
    # the realdata root itself is no validation folder, but a reader walking it reaches the validation frames
    with pytest.raises(ValueError, match="never train on its frames"):
        rd.load_real(rd.parse_data_spec(f"culane:{tmp_path / 'realdata'}"), "lanes")
    assert rd.in_validation(shared_dir() / "realdata" / "validation" / "kitti" / "image_2" / "000000.png")
    assert not rd.in_validation(REAL_KITTI)


def test_a_dataset_labelling_nothing_for_the_task_is_refused(tmp_path: Path) -> None:
    specs = rd.parse_data_spec(f"culane:{write_culane(tmp_path / 'c')},kitti:{write_kitti(tmp_path / 'k')}")
    frames, sources = rd.load_real(specs[:1], "lanes")
    assert len(frames) == 2 and sources[0]["frames"] == 2
    with pytest.raises(ValueError, match=r"culane:.* labels no frames for segmentation: it labels lanes \(2 frames"):
        rd.load_real(specs, "segmentation")
    with pytest.raises(ValueError, match=r"kitti:.* labels no frames for lanes: it labels detection, distance "
                                         r"\(pedestrian, vehicle\)"):
        rd.load_real_frames(specs[1:], "lanes")


def test_the_real_training_folders_read_for_their_tasks() -> None:
    if not REAL_TRAINING.is_dir():
        pytest.skip(f"{REAL_TRAINING} is absent (no ../shared beside the checkout): the real folders are not here")
    frames, sources = rd.load_real(rd.parse_data_spec(f"kitti:{REAL_KITTI}"), "detection")
    assert sources[0]["frames"] == len(frames) > 0
    image, boxes, labels = rd.detection_sample(frames[0], classes.CLASS_SETS["all"])
    assert image.shape[2] == 3 and len(boxes) == len(labels) and set(labels.tolist()) <= {0, 1}
    seg = rd.load_real_frames(rd.parse_data_spec(f"camvid:{REAL_CAMVID}"), "segmentation")
    image, ids = rd.segmentation_sample(seg[0])
    assert ids.shape == image.shape[:2] and ids.dtype == np.uint8 and ids.max() <= 255


# ----------------------------------------------------------------------------- samples
def test_detection_targets_skip_dont_care_unmapped_and_tiny_boxes(tmp_path: Path) -> None:
    frame = rd.load_real_frames(rd.parse_data_spec(f"kitti:{write_kitti(tmp_path / 'k')}"), "detection")[0]
    image, boxes, labels = rd.detection_sample(frame, classes.CLASS_SETS["objects"])
    assert image.shape == (375, 1242, 3) and boxes.dtype == np.float32
    np.testing.assert_allclose(boxes, [[587.01, 173.33, 694.12, 260.12]], rtol=1e-6)  # the car only
    assert labels.tolist() == [classes.OBJECT_CLASSES.index("vehicle")]
    assert rd.detection_targets(frame, classes.SIGN_CLASSES)[0].shape == (0, 4)  # no class of that set


def test_dont_care_regions_are_painted_over_and_scaled_frames_enlarged(tmp_path: Path) -> None:
    frame = rd.load_real_frames(rd.parse_data_spec(f"kitti:{write_kitti(tmp_path / 'k')}"), "detection")[0]
    raw = frame.image()
    image, _, _ = rd.detection_sample(frame, classes.CLASS_SETS["objects"])
    region = image[150:180, 900:950].reshape(-1, 3)  # the DontCare box: one colour, its own mean
    assert (region == region[0]).all()
    np.testing.assert_allclose(region[0], raw[150:180, 900:950].reshape(-1, 3).mean(0), atol=1)
    cyclist = raw[160:230, 100:140]  # don't care too (KITTI's Cyclist maps to it)
    assert (image[160:230, 100:140] != cyclist).any()
    np.testing.assert_array_equal(image[173:260, 587:694], raw[173:260, 587:694])  # the car untouched
    assert (frame.image() == raw).all()  # the file is not changed, nor a cached copy reused by the next read
    frame.meta["detection_scale"] = 2.0
    cache = rd.ArrayCache()
    big, boxes, _ = rd.detection_sample(frame, classes.CLASS_SETS["objects"], cache)
    assert big.shape == (750, 2484, 3)
    np.testing.assert_allclose(boxes, [[1174.02, 346.66, 1388.24, 520.24]], rtol=1e-6)
    assert rd.detection_sample(frame, classes.CLASS_SETS["objects"], cache)[0] is big  # decoded once


def test_segmentation_samples_make_other_class_void(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "f.png"), np.zeros((4, 6, 3), np.uint8))
    ids = np.array([[0, 1, OTHER_CLASS, 255, 13, 2]] * 4, np.uint8)
    frame = LabelledFrame("f", tmp_path / "f.png", class_ids_reader=lambda: ids)
    image, out = rd.segmentation_sample(frame)
    assert out[0].tolist() == [0, 1, 255, 255, 13, 2] and ids[0, 2] == OTHER_CLASS  # the reader's array untouched
    wrong = LabelledFrame("g", tmp_path / "f.png", class_ids_reader=lambda: ids[:, :5])
    with pytest.raises(DatasetError, match="its mask is 5x4, the image 6x4"):
        rd.segmentation_sample(wrong)


def test_lane_samples_are_in_image_pixels(tmp_path: Path) -> None:
    frame = rd.load_real_frames(rd.parse_data_spec(f"culane:{write_culane(tmp_path / 'c')}"), "lanes")[0]
    image, lanes = rd.lane_sample(frame)
    assert image.shape == (295, 820, 3) and len(lanes) == 2
    np.testing.assert_array_equal(lanes[0], [[410, 290], [410, 150], [410, 100]])


def test_the_image_cache_stays_within_its_bytes_and_pickles_empty() -> None:
    cache = rd.ArrayCache(max_bytes=2000)
    made = []
    for key in (1, 2, 1, 3):  # 1 is used again before 3 comes: 2 is the least recently used
        cache.get(key, lambda key=key: made.append(key) or np.zeros(1000, np.uint8))
    assert made == [1, 2, 3] and len(cache) == 2
    cache.get(1, lambda: made.append("again"))
    assert made == [1, 2, 3]
    assert len(pickle.loads(pickle.dumps(cache))) == 0


def test_real_frame_sizes_go_through_every_crop_of_make_sample() -> None:
    from perception_nodes.training.train_detector import make_sample

    image = np.random.default_rng(0).integers(0, 255, (375, 1242, 3), dtype=np.uint8)  # KITTI
    boxes = np.array([[587, 173, 694, 260], [20, 300, 60, 374], [1200, 150, 1241, 200]], np.float32)
    labels = np.array([0, 1, 0])
    for input_hw in ((256, 448), (384, 640), (736, 1280)):  # the last two are taller than the image
        for seed in range(12):
            out, targets = make_sample(image, boxes, labels, input_hw, classes.OBJECT_CLASSES,
                                       np.random.default_rng(seed), zoom_share=0.5)
            assert out.shape == (*input_hw, 3) and out.dtype == np.uint8
            assert ((targets[:, 1:] >= 0) & (targets[:, 1:] <= 1)).all()


# ----------------------------------------------------------------------------- detector
DETECTOR_RUN = ["--class-set", "objects", "--width", "0.125", "--input-w", "128", "--input-h", "96", "--batch", "2",
                "--train-scenes", "2", "--render-workers", "0", "--threads", "1", "--save-every-min", "100"]


def fake_synthetic_frames(folder: Path) -> None:
    """Stand-ins for rendered frames 0 and 1 (the trainer renders only missing ones): saves the render time."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    for seed in (0, 1):
        np.savez(folder / f"{seed}.npz", image=rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8),
                 boxes=np.array([[600, 300, 700, 380]], np.float32), labels=np.array([0], np.int64))


def test_mixed_detector_batches_depend_only_on_seed_and_step(tmp_path: Path) -> None:
    from perception_nodes.training.train_detector import FrameStore, StepBatches, batches

    fake_synthetic_frames(tmp_path / "frames")
    store = FrameStore(tmp_path / "frames", classes.OBJECT_CLASSES)
    real = rd.load_real_frames(rd.parse_data_spec(f"kitti:{kitti_root(tmp_path)}"), "detection")
    args = (store, [0, 1], 4, 3, (96, 128), 7)
    own = [next(it) for it in [batches(*args, real=real, real_share=0.5)] for _ in range(2)]
    again = batches(*args, real=real, real_share=0.5)
    loaded = batches(*args, workers=1, real=real, real_share=0.5)
    for images, targets in own:
        for other in (next(again), next(loaded)):
            assert torch.equal(images, other[0]) and torch.equal(targets, other[1])
    assert not torch.equal(own[0][0], next(batches(*args))[0])  # the real frames are in the mix
    only_real = StepBatches(store, [], 3, (96, 128), 7, real=real, real_share=1.0)[0]  # no synthetic frame needed
    assert only_real[0].shape == (3, 3, 96, 128)


def test_a_detector_run_on_real_and_synthetic_resumes_exports_and_refuses_other_data(tmp_path: Path) -> None:
    from perception_nodes.detection.detector import load_yolov5
    from perception_nodes.training.train_detector import main

    kitti, out = kitti_root(tmp_path), tmp_path / "run"
    fake_synthetic_frames(out / "frames")
    data = ["--data", f"kitti:{kitti}", "--real-share", "0.5"]
    assert main(DETECTOR_RUN + data + ["--out", str(out), "--steps", "2"]) == 0
    ck = torch.load(out / "last.pt", weights_only=True)
    assert ck["step"] == 2 and ck["real_data"]["datasets"][0]["path"] == str(kitti)
    assert main(DETECTOR_RUN + data + ["--out", str(out), "--steps", "3", "--export", str(tmp_path / "w.pt")]) == 0
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r.get("resumed")] == [2]
    _, weights = load_yolov5(tmp_path / "w.pt")
    train = weights["meta"]["train"]
    assert train["steps"] == 3 and train["real_data"]["real_share"] == 0.5
    assert train["real_data"]["datasets"][0]["format"] == "kitti" and train["real_data"]["datasets"][0]["frames"] > 0
    for other in (["--data", f"kitti:{kitti}", "--real-share", "0.25"], []):
        with pytest.raises(ValueError, match=r"was trained with --data kitti:.* --real-share 0.5, not "):
            main(DETECTOR_RUN + other + ["--out", str(out), "--steps", "4"])

    tuned = tmp_path / "tuned"  # fine-tuning: a new run from the exported bundle
    fake_synthetic_frames(tuned / "frames")
    init = ["--init-weights", str(tmp_path / "w.pt"), "--export", str(tmp_path / "t.pt")]
    assert main(DETECTOR_RUN + data + init + ["--out", str(tuned), "--steps", "1", "--lr", "0"]) == 0
    _, tuned_weights = load_yolov5(tmp_path / "t.pt")
    assert tuned_weights["meta"]["train"]["init"]["from"] == str(tmp_path / "w.pt")
    assert tuned_weights["meta"]["train"]["init"]["train"]["steps"] == 3
    with pytest.raises(ValueError, match="are not those of --class-set signs"):
        main(DETECTOR_RUN[2:] + ["--class-set", "signs", "--out", str(tmp_path / "x"), "--steps", "1",
                                 "--init-weights", str(tmp_path / "w.pt")])
    with pytest.raises(ValueError, match="does not fit this network"):
        main([a if a != "0.125" else "0.25" for a in DETECTOR_RUN]
             + ["--out", str(tmp_path / "y"), "--steps", "1", "--init-weights", str(tmp_path / "w.pt")])


# ----------------------------------------------------------------------------- PINet
PINET_RUN = ["--n-blocks", "1", "--width", "16", "--input-h", "128", "--input-w", "128", "--render-w", "160",
             "--render-h", "90", "--render-per-step", "1", "--batch", "2", "--pool-init", "2", "--ckpt-every", "2"]


def test_real_lane_frames_are_resized_with_their_lanes(tmp_path: Path) -> None:
    from perception_nodes.training.train_pinet import ScenePool, build_parser

    args = build_parser().parse_args(PINET_RUN + ["--data", f"culane:{write_culane(tmp_path / 'c')}",
                                                  "--real-share", "1"])
    pool = ScenePool(args, 0, rd.real_data_from_args(args, "lanes"))  # share 1: no synthetic scene needed
    images, conf, _, ids = pool.batch(np.random.default_rng(0), 4)
    assert images.shape == (4, 3, 128, 128) and len(pool.real_items) == 2
    # x = 410 of 820 px -> 64 of 128 (grid column 8), or 127 - 64 = 63 (column 7) when flipped; rows 100..290 of 295
    vertical = ids == 1
    assert vertical.any(dim=(1, 2)).all()
    columns = vertical.nonzero()[:, 2].unique().tolist()
    assert set(columns) <= {7, 8} and (conf > 0).sum() > vertical.sum()


def test_a_pinet_run_on_real_and_synthetic_resumes_exports_and_refuses_other_data(tmp_path: Path) -> None:
    from perception_nodes.training import train_pinet

    lanes, out = write_culane(tmp_path / "c"), tmp_path / "run"
    data = ["--data", f"culane:{lanes}", "--out", str(out)]
    assert train_pinet.main(PINET_RUN + data + ["--max-steps", "2"]) == 0
    first = torch.load(out / "last.pt", weights_only=False)
    assert first["step"] == 2 and first["meta"]["real_data"] == {
        "datasets": [{"format": "culane", "path": str(lanes), "frames": 2, "labels": "lanes"}], "real_share": 0.5}
    assert train_pinet.main(PINET_RUN + data + ["--max-steps", "3", "--export", str(tmp_path / "w.pt")]) == 0
    assert torch.load(out / "last.pt", weights_only=False)["step"] == 3
    assert torch.load(tmp_path / "w.pt", weights_only=True)["meta"]["real_data"]["datasets"][0]["frames"] == 2
    with pytest.raises(ValueError, match=r"was trained with --data culane:.* --real-share 0.5, not no --data"):
        train_pinet.main(PINET_RUN + ["--out", str(out), "--max-steps", "4"])
    with pytest.raises(ValueError, match="--real-share needs --data"):
        train_pinet.main(PINET_RUN + ["--out", str(tmp_path / "x"), "--real-share", "0.3"])
    with pytest.raises(ValueError, match="expected a share between 0 and 1"):
        train_pinet.main(PINET_RUN + data + ["--real-share", "1.5"])


# ----------------------------------------------------------------------------- SGDepth
SGDEPTH_RUN = ["--width", "8", "--input-size", "128x64", "--batch", "2", "--cache-frames", "4",
               "--render-per-step", "1", "--val-frames", "1", "--calibrate-frames", "0", "--threads", "1"]


def test_real_samples_carry_no_depth_loss() -> None:
    from perception_nodes.training.train_sgdepth import depth_loss

    torch.manual_seed(0)
    outputs = {f"disp_{r}": torch.rand(2, 1, 8 // 2 ** r, 16 // 2 ** r) for r in range(4)}
    gt, ids = torch.rand(2, 8, 16) * 30 + 1, torch.randint(0, 19, (2, 8, 16))
    masked = depth_loss(outputs, gt, ids, 3.0, has_depth=torch.tensor([True, False]))
    alone = depth_loss({k: v[:1] for k, v in outputs.items()}, gt[:1], ids[:1], 3.0)
    torch.testing.assert_close(masked, alone)
    assert float(depth_loss(outputs, gt, ids, 3.0, has_depth=torch.tensor([False, False]))) == 0.0


def test_mixed_sgdepth_batches_take_real_frames_at_the_input_size(tmp_path: Path) -> None:
    from perception_nodes.training.train_sgdepth import FrameCache, RealSegFrames, mixed_batch

    cache = FrameCache(tmp_path / "cache", 2, (128, 64), 0)
    cache.render_more(2)
    real = RealSegFrames(rd.RealData([], 1.0, *rd.load_real(rd.parse_data_spec(
        f"camvid:{write_camvid(tmp_path / 'v')}"), "segmentation")), (128, 64))
    images, depth, ids, has_depth = mixed_batch(cache, real, 3, 1.0, np.random.default_rng(0))
    assert images.shape == (3, 64, 128, 3) and not has_depth.any() and (depth == 1.0).all()
    assert ids[0, 0, 0] == classes.SKY and ids[0, -1, 0] == classes.ROAD and (ids[:, 28] == 255).all()
    _, _, ids, has_depth = mixed_batch(cache, real, 3, 0.0, np.random.default_rng(0))
    assert has_depth.all() and (ids == cache.ids[0]).all(axis=(1, 2)).sum() + (ids == cache.ids[1]).all(
        axis=(1, 2)).sum() == 3


def test_an_sgdepth_run_on_real_and_synthetic_resumes_exports_and_refuses_other_data(tmp_path: Path) -> None:
    from perception_nodes.training.train_sgdepth import main

    camvid, out = camvid_root(tmp_path), tmp_path / "run"
    data = ["--data", f"camvid:{camvid}", "--out", str(out)]
    assert main(SGDEPTH_RUN + data + ["--steps", "2"]) == 0
    first = torch.load(out / "last.pt", weights_only=False)
    assert first["step"] == 2 and first["real_data"]["datasets"][0]["format"] == "camvid"
    assert main(SGDEPTH_RUN + data + ["--steps", "3", "--export", str(tmp_path / "w.pt")]) == 0
    assert "resumed at step 2" in (out / "train.log").read_text()
    meta = torch.load(tmp_path / "w.pt", weights_only=False)["meta"]
    assert meta["steps"] == 3 and meta["real_data"]["real_share"] == 0.5
    assert meta["real_data"]["datasets"][0] == {"format": "camvid", "path": str(camvid), "labels": "segmentation",
                                                "frames": first["real_data"]["datasets"][0]["frames"]}
    with pytest.raises(ValueError, match=r"was trained with --data camvid:.* --real-share 0.5, not .*--real-share 0.9"):
        main(SGDEPTH_RUN + data + ["--steps", "4", "--real-share", "0.9"])
