"""Box refiners (second stage): box coding, sub-pixel crops, pipeline plumbing, loading, training."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from perception_nodes import classes
from perception_nodes.detection import refiner as P
from perception_nodes.models.box_refiner import RefinerNet

PED_HW = P.CROP_HW["pedestrian"]


def test_deltas_round_trip_and_clamp() -> None:
    rng = np.random.default_rng(0)
    boxes = np.array([[100, 50, 106, 65], [10, 10, 40, 90], [500, 300, 520, 350]], np.float32)
    targets = boxes + rng.uniform(-3, 3, boxes.shape).astype(np.float32)
    deltas = P.encode_deltas(boxes, targets)
    assert np.allclose(P.decode_deltas(boxes, deltas), targets, atol=1e-3)
    assert np.allclose(deltas[:, 0], ((targets[:, 0] + targets[:, 2]) - (boxes[:, 0] + boxes[:, 2])) / 2
                       / (boxes[:, 3] - boxes[:, 1]), atol=1e-6)  # shifts in box heights
    huge = P.decode_deltas(boxes[:1], np.array([[0, 0, 5.0, -5.0]], np.float32))[0]
    assert np.isclose(huge[2] - huge[0], 6 * np.e, rtol=1e-4) and np.isclose(huge[3] - huge[1], 15 / np.e, rtol=1e-4)


def _bar_image() -> np.ndarray:
    image = np.zeros((120, 200, 3), np.uint8)
    image[50:65, 100:106] = 255  # a 6 x 15 px "pedestrian": pixels 100..105, 50..64
    return image


def test_crop_keeps_the_sub_pixel_position_of_small_boxes() -> None:
    image = _bar_image()
    crop = P.crop_candidate(image, (100, 50, 106, 65), PED_HW).mean(2)
    assert crop.shape == PED_HW
    # window: 22.5 px tall from y 46.25, 11.25 px wide from x 97.19; 64 / 22.5 = 2.84 px per px
    rows = np.flatnonzero(crop[:, 16] > 128)
    cols = np.flatnonzero(crop[32] > 128)
    assert abs(rows[0] - 10.7) <= 1 and abs(rows[-1] - 52.6) <= 1
    assert abs(cols[0] - 8.0) <= 1 and abs(cols[-1] - 24.0) <= 1
    shifted = P.crop_candidate(image, (100.5, 50, 106.5, 65), PED_HW).mean(2)
    assert abs(np.flatnonzero(shifted[32] > 128)[0] - (cols[0] - 1.4)) <= 1  # half a pixel moves it 1.4 px
    wider = P.crop_candidate(image, (100, 50, 106, 65), PED_HW, window_heights=2.0).mean(2)
    wide_rows = np.flatnonzero(wider[:, 16] > 128)
    assert abs((wide_rows[-1] - wide_rows[0]) / (rows[-1] - rows[0]) - 1.5 / 2.0) < 0.06  # a larger window
    outside = P.crop_candidate(image, (-30, -40, -20, -10), PED_HW)
    assert (outside == 114).all()  # grey off the image, as at the image border
    large = P.crop_candidate(np.full((720, 1280, 3), 60, np.uint8), (400, 100, 480, 400), PED_HW)
    assert large.shape[:2] == PED_HW and (large == 60).all()


def test_pipeline_hands_a_categorys_candidates_to_its_refiner() -> None:
    from perception_nodes.detection.detector import DetectionPipeline, Detections

    boxes = np.array([[10, 10, 16, 25], [11, 10, 17, 25], [50, 50, 56, 65], [100, 100, 150, 150]], np.float32)

    class FakeDetector:
        input_hw, names = (64, 64), list(classes.ALL_CLASSES)

        def __call__(self, image):
            return Detections(boxes.copy(), np.array([0.3, 0.2, 0.1, 0.9], np.float32),
                              ["pedestrian", "pedestrian", "pedestrian", "vehicle"], np.array([1, 1, 1, 0]))

    class FakeRefiner:
        def refine(self, image, b, s):
            assert len(b) == 3 and np.allclose(s, [0.3, 0.2, 0.1])
            # keeps candidates 0 and 2 (1 merged into 0), moves them a pixel, scores 0.8 and 0.4
            return np.array([0, 2]), b[[0, 2]] + 1.0, np.array([0.8, 0.4], np.float32)

    out = DetectionPipeline([FakeDetector()], refiners={"pedestrian": (FakeRefiner(), 0.5)})(
        np.zeros((200, 200, 3), np.uint8))
    assert out.labels == ["vehicle", "pedestrian"]
    assert np.allclose(out.boxes[1], boxes[0] + 1.0) and np.isclose(out.scores[1], 0.8)
    assert np.allclose(out.boxes[0], boxes[3]) and "refiners" in out.timings_ms


def test_refiner_bundle_loads_and_refines(tmp_path: Path) -> None:
    torch.manual_seed(0)
    path = tmp_path / "refiner.pt"
    P.save_refiner(path, RefinerNet(8, PED_HW), "pedestrian", {"score_power": 0.5})
    refiner = P.BoxRefiner(path)
    assert refiner.score_power == 0.5 and refiner.category == "pedestrian" and refiner.model.crop_hw == PED_HW
    image = _bar_image()
    cands = np.array([[100, 50, 106, 65], [100.5, 50, 106.5, 65], [20, 20, 26, 35]], np.float32)
    kept, boxes, scores = refiner.refine(image, cands, np.array([0.9, 0.8, 0.2], np.float32))
    assert len(kept) == len(boxes) == len(scores) and 1 <= len(kept) <= 3
    assert ((scores >= 0) & (scores <= 1)).all() and (np.diff(scores) <= 0).all()  # best first
    empty = refiner.refine(image, np.zeros((0, 4), np.float32), np.zeros(0, np.float32))
    assert all(len(a) == 0 for a in empty)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        P.BoxRefiner(tmp_path / "missing.pt")
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a box refiner bundle"):
        P.BoxRefiner(tmp_path / "other.pt")
    P.save_refiner(tmp_path / "wide.pt", RefinerNet(8, PED_HW, window_heights=2.0), "pedestrian")
    assert P.BoxRefiner(tmp_path / "wide.pt").model.window_heights == 2.0
    sign_path = tmp_path / "sign.pt"
    P.save_refiner(sign_path, RefinerNet(8, P.CROP_HW["sign"]), "sign")
    _, sign_boxes, _ = P.BoxRefiner(sign_path).refine(image, cands, np.ones(3, np.float32))
    assert sign_boxes.shape[1] == 4


def test_refiners_take_over_the_thresholds_or_warn_and_leave_them(tmp_path: Path) -> None:
    from perception_nodes.detection.detector import ModelSpec, build_pipeline, save_bundle, set_thresholds
    from perception_nodes.models.yolov5 import YOLOv5

    weights = tmp_path / "tiny.pt"
    save_bundle(weights, YOLOv5(nc=len(classes.ALL_CLASSES), size="n", width_multiple=0.125),
                classes.ALL_CLASSES, "all", (64, 96))
    spec = ModelSpec(weights, "all", 0.4, sign_conf=0.6, class_conf={"pedestrian": 0.5})
    conf_of = lambda pipeline, name: float(pipeline.detectors[0].conf[classes.ALL_CLASSES.index(name)])  # noqa: E731
    pipeline, warnings = build_pipeline([spec], (64, 96), lights=False, signs=False,
                                        refiners=[("pedestrian", tmp_path / "none.pt", 0.05, 0.55)])
    assert not pipeline.refiners and any("none.pt" in w for w in warnings)
    assert np.isclose(conf_of(pipeline, "pedestrian"), 0.5)   # no refiner: the detector's own threshold
    P.save_refiner(tmp_path / "ped.pt", RefinerNet(8, PED_HW), "pedestrian")
    P.save_refiner(tmp_path / "sign.pt", RefinerNet(8, P.CROP_HW["sign"]), "sign")
    pipeline, warnings = build_pipeline([spec], (64, 96), lights=False, signs=False,
                                        refiners=[("pedestrian", tmp_path / "ped.pt", 0.05, 0.55),
                                                  ("sign", tmp_path / "sign.pt", 0.2, 0.65)])
    assert not warnings and pipeline.refiners["pedestrian"][1] == 0.55 and pipeline.refiners["sign"][1] == 0.65
    assert np.isclose(conf_of(pipeline, "pedestrian"), 0.05) and np.isclose(conf_of(pipeline, "stop"), 0.2)
    assert np.isclose(conf_of(pipeline, "vehicle"), 0.4) and pipeline.detectors[0].merge_signs
    # new thresholds on the built pipeline (as the node sets them at run time)
    set_thresholds(pipeline, [ModelSpec(weights, "all", 0.3, iou=0.5, sign_conf=0.7, class_conf={"pedestrian": 0.6})],
                   {"pedestrian": 0.4, "sign": 0.8}, {"pedestrian": 0.1, "sign": 0.25})
    assert pipeline.refiners["pedestrian"][1] == 0.4 and pipeline.refiners["sign"][1] == 0.8
    assert np.isclose(conf_of(pipeline, "pedestrian"), 0.1) and np.isclose(conf_of(pipeline, "stop"), 0.25)
    assert np.isclose(conf_of(pipeline, "vehicle"), 0.3) and pipeline.detectors[0].iou == 0.5
    with pytest.raises(ValueError, match="2 model specs for 1 detectors"):
        set_thresholds(pipeline, [spec, spec], {"pedestrian": 0.4, "sign": 0.8}, {"pedestrian": 0.1, "sign": 0.25})
    _, warnings = build_pipeline([spec], (64, 96), lights=False, signs=False,
                                 refiners=[("sign", tmp_path / "ped.pt", 0.2, 0.65)])
    assert any("refines pedestrian boxes" in w for w in warnings)  # a pedestrian refiner is no sign refiner


def test_a_refiner_switched_off_gives_its_category_back_to_the_detector_threshold() -> None:
    from perception_nodes.detection.detector import pipeline_from_params
    from perception_nodes.params import load_defaults

    p = {**load_defaults("detection_node"), "light_classifier": False, "sign_classifier": False}
    names = classes.CLASS_SETS[p["class_set"]]
    on, _ = pipeline_from_params(p)
    off, _ = pipeline_from_params({**p, "pedestrian_refiner": False})
    ped = names.index("pedestrian")
    assert on.refiners["pedestrian"][1] == p["pedestrian_refiner_conf"]
    assert np.isclose(float(on.detectors[0].conf[ped]), p["pedestrian_candidate_conf"])
    assert "pedestrian" not in off.refiners and np.isclose(float(off.detectors[0].conf[ped]), p["conf_pedestrians"])


def test_training_collects_candidates_resumes_and_exports(tmp_path: Path) -> None:
    from perception_nodes.training import train_refiner as T

    out = tmp_path / "run"
    args = ["--out", str(out), "--scenes", "2", "--val-scenes", "1", "--batch", "8", "--width", "8",
            "--threads", "1", "--seed", "3"]
    T.main(args + ["--steps", "2", "--category", "sign"])
    assert sorted(p.name for p in (out / "candidates").iterdir()) == ["0.npz", "1.npz", "1000000.npz"]
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 2
    T.main(args + ["--steps", "4", "--category", "sign", "--export", str(tmp_path / "r.pt")])
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 4  # resumed at 2, not restarted
    assert '"resumed": true' in (out / "log.jsonl").read_text()
    bundle = torch.load(tmp_path / "r.pt", weights_only=True)
    assert bundle["train"]["step"] == 4 and bundle["train"]["seed"] == 3
    assert P.BoxRefiner(tmp_path / "r.pt").category == "sign"


def test_batches_and_the_iou_target_of_the_score() -> None:
    from perception_nodes.training.train_refiner import frame_items, loss_of, make_batch, paired_iou

    image = _bar_image()
    gt = np.array([[100, 50, 106, 65]], np.float32)
    cands = np.array([[100, 50, 106, 65], [20, 20, 26, 35]], np.float32)
    items = frame_items(image, gt, cands, np.array([0.4, 0.3], np.float32), PED_HW)
    assert [i["score"] for i in items] == pytest.approx([0.4, 0.3, -1.0])
    assert np.allclose(items[0]["box"], items[0]["target"])  # in patch coordinates, same shift
    assert np.isclose(paired_iou(items[1]["box"][None], items[1]["target"][None])[0], 0.0)
    crops, boxes, targets = make_batch(items[:2], items[2:], 32, np.random.default_rng(0), PED_HW)
    assert crops.shape == (32, 3, *PED_HW) and boxes.shape == targets.shape == (32, 4)
    # a network that leaves boxes where they are: the score's target is each box's own IoU
    out = torch.zeros(32, 5, requires_grad=True)
    loss, cls, box = loss_of(out, boxes, targets, 0.2, 2.0)
    loss.backward()
    iou = paired_iou(boxes, targets)
    assert np.allclose(out.grad[:, 0].numpy() * 32, 0.5 - iou, atol=1e-5)  # d BCE / d logit = p - target
    fit = iou >= 0.2
    assert fit.any() and (~fit).any() and (out.grad[~fit, 1:] == 0).all() and box > 0


@pytest.mark.parametrize("command, script_doc", [("detector", "Train YOLOv5"), ("refiner", "Train a box refiner")])
def test_train_commands_pass_help_through_to_their_script(command: str, script_doc: str,
                                                          capsys: pytest.CaptureFixture) -> None:
    from perception_nodes.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["train", command, "--help"])
    assert stop.value.code == 0 and script_doc in capsys.readouterr().out


def test_bundled_refiners_against_the_detector_alone_on_a_val_slice() -> None:
    """The bundled pedestrian and sign refiners against the detector alone on 30 val scenes
    (1,000,240..269, used for no choice), each at its tuned thresholds (config/, yolov5_synth.md).
    Measured (refined / alone): signs 0.971 / 0.956, pedestrians 0.926 / 0.896 (the first pedestrian
    refiner gained less here: 0.881 / 0.885 and 0.901 / 0.904 on two halves). On 30 scenes a gain is
    near the noise, so pedestrians must merely not lose (a broken refiner loses far more)."""
    from perception_nodes.detection.detector import pipeline_from_params
    from perception_nodes.detection.evaluate import evaluate_detection
    from perception_nodes.params import load_defaults

    torch.set_num_threads(1)
    p = {**load_defaults("detection_node"), "light_classifier": False, "traffic_light_refiner": False}
    with_refiners, _ = pipeline_from_params(p)
    assert {"pedestrian", "sign"} <= set(with_refiners.refiners)
    alone, _ = pipeline_from_params({**p, "pedestrian_refiner": False, "sign_refiner": False})
    scores = {name: evaluate_detection(pipe, 1_000_240, 30)["per_class"]
              for name, pipe in (("refined", with_refiners), ("alone", alone))}
    assert scores["refined"]["signs"]["f1"] > scores["alone"]["signs"]["f1"] + 0.005, scores
    assert scores["refined"]["pedestrians"]["f1"] > scores["alone"]["pedestrians"]["f1"] - 0.02, scores
    assert scores["refined"]["vehicles"] == scores["alone"]["vehicles"]  # other categories untouched
