"""YOLOv5 port: official key layout, decoding, letterbox maths, NMS, checkpoint converter, export."""
from __future__ import annotations

import json
import os
import pickle
import sys
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from perception_nodes.detection import converter
from perception_nodes.detection.decode import box_iou, decode_level, xywh_to_xyxy
from perception_nodes.detection.detector import (
    ModelSpec, WeightsError, YoloDetector, build_detector, load_yolov5, model_specs, save_bundle, strict_load_report)
from perception_nodes.detection.letterbox import boxes_to_input, boxes_to_original, letterbox, letterbox_shape
from perception_nodes.detection.nms import CLASS_OFFSET, nms, non_max_suppression
from perception_nodes.models import yolov5 as Y
from perception_nodes.paths import shared_dir

torch.set_num_threads(1)
COMPAT = shared_dir() / "compat"


def _manifest(size: str) -> dict:
    path = COMPAT / f"yolov5{size}_state_dict_manifest.json"
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared/compat not available)")
    return json.loads(path.read_text())


# ------------------------------------------------------------------ architecture / keys
@pytest.mark.parametrize("size", ["n", "s"])
def test_official_key_layout_loads_strictly(size: str) -> None:
    manifest = _manifest(size)
    model = Y.YOLOv5(nc=80, size=size)
    sd = model.state_dict()
    assert [k for k in sd] == [e[0] for e in manifest["entries"]]
    assert all(list(sd[k].shape) == shape for k, shape, _ in manifest["entries"])
    assert sum(p.numel() for p in model.parameters()) == manifest["num_parameters"]
    # a state dict built only from the manifest (zeros of the listed shapes) loads strictly
    dtypes = {"float32": torch.float32, "int64": torch.int64}
    fake = {k: torch.zeros(shape, dtype=dtypes[dt]) for k, shape, dt in manifest["entries"]}
    assert strict_load_report(model, fake) == []
    model.load_state_dict(fake, strict=True)


def test_anchor_buffer_is_in_grid_units() -> None:
    det = Y.YOLOv5(nc=3).detect
    assert torch.allclose(det.anchors[0, 0], torch.tensor([10 / 8, 13 / 8]))
    assert torch.allclose(det.anchors[2, 2], torch.tensor([373 / 32, 326 / 32]))


def test_eval_output_shape_and_row_order() -> None:
    model = Y.YOLOv5(nc=5, size="n").eval()
    with torch.no_grad():
        pred, raw = model(torch.rand(1, 3, 128, 192))
    assert pred.shape == (1, 3 * (16 * 24 + 8 * 12 + 4 * 6), 10)
    # the first rows are P3 anchor 0, row 0, columns 0.. : centres near (4 + 8 * col, 4)
    ref = decode_level(raw[0], model.detect.anchors[0] * 8, 8.0)
    assert torch.allclose(pred[:, : ref.shape[1]], ref, atol=1e-5)


def test_strict_report_names_problems() -> None:
    model = Y.YOLOv5(nc=3)
    sd = model.state_dict()
    sd.pop("model.0.conv.weight")
    sd["extra.weight"] = torch.zeros(1)
    sd["model.24.m.0.weight"] = torch.zeros(1, 2, 3, 4)
    problems = strict_load_report(model, sd)
    assert any("missing" in p and "model.0.conv.weight" in p for p in problems)
    assert any("unexpected" in p and "extra.weight" in p for p in problems)
    assert any("wrong shape" in p and "model.24.m.0.weight" in p for p in problems)


# ------------------------------------------------------------------ decoding
def test_decode_hand_made_tensor() -> None:
    raw = torch.zeros(1, 1, 2, 3, 7)  # na=1, ny=2, nx=3, 2 classes; sigmoid(0) = 0.5
    raw[0, 0, 1, 2, :4] = torch.tensor([10.0, -10.0, 0.0, 10.0])  # sigmoid ~1, ~0, 0.5, ~1
    raw[0, 0, 1, 2, 4:] = torch.tensor([0.0, 10.0, -10.0])
    out = decode_level(raw, torch.tensor([[20.0, 30.0]]), stride=16.0)
    assert out.shape == (1, 6, 7)
    row = out[0, 1 * 3 + 2]  # (row 1, col 2)
    # xy = (2s - 0.5 + grid) * stride: x = (2 - 0.5 + 2) * 16 = 56, y = (0 - 0.5 + 1) * 16 = 8
    assert row[0].item() == pytest.approx(56.0, abs=5e-3)
    assert row[1].item() == pytest.approx(8.0, abs=5e-3)
    # wh = (2s)^2 * anchor: w = 1 * 20, h = 4 * 30
    assert row[2].item() == pytest.approx(20.0, abs=1e-3)
    assert row[3].item() == pytest.approx(120.0, abs=2e-2)
    assert row[4].item() == pytest.approx(0.5)
    assert row[5].item() == pytest.approx(1.0, abs=1e-4) and row[6].item() == pytest.approx(0.0, abs=1e-4)
    centre = out[0, 0]  # row 0, col 0, all logits 0: x = y = 0.5 * 16, w, h = anchor
    assert centre[:4].tolist() == pytest.approx([8.0, 8.0, 20.0, 30.0])


def test_xywh_to_xyxy() -> None:
    assert xywh_to_xyxy(torch.tensor([[10.0, 20.0, 4.0, 6.0]])).tolist() == [[8.0, 17.0, 12.0, 23.0]]


# ------------------------------------------------------------------ letterbox
def test_letterbox_auto_pads_to_stride_multiple() -> None:
    image = np.zeros((720, 1280, 3), np.uint8)
    out, info = letterbox(image, (640, 640), auto=True)
    assert out.shape == (384, 640, 3)  # 1280x720 -> 640x360, padded 12 + 12 to 384
    assert info.gain == 0.5 and info.pad_x == 0 and info.pad_y == 12
    assert (out[:12] == 114).all() and (out[-12:] == 114).all() and (out[12:-12] == 0).all()
    fixed, finfo = letterbox(image, (640, 640), auto=False)
    assert fixed.shape == (640, 640, 3) and finfo.pad_y == 140


def test_letterbox_odd_padding_goes_bottom_right() -> None:
    gain, (w, h), dw, dh = letterbox_shape((100, 203), (256, 448), auto=False)
    assert (w, h) == (448, int(round(100 * gain)))
    out, info = letterbox(np.zeros((100, 203, 3), np.uint8), (256, 448), auto=False)
    top = int(round(dh - 0.1))
    assert out.shape == (256, 448, 3)
    assert (out[:top] == 114).all() and (out[top:top + h] == 0).all() and (out[top + h:] == 114).all()


def test_boxes_round_trip_original_input() -> None:
    _, info = letterbox(np.zeros((720, 1280, 3), np.uint8), (256, 448), auto=False)
    boxes = np.array([[100.0, 200.0, 300.0, 500.0], [0.0, 0.0, 1280.0, 720.0]], np.float32)
    back = boxes_to_original(torch.from_numpy(boxes_to_input(boxes, info)), info).numpy()
    assert np.allclose(back, boxes, atol=1e-3)
    clipped = boxes_to_original(torch.tensor([[-50.0, -50.0, 5000.0, 5000.0]]), info)
    assert clipped.tolist() == [[0.0, 0.0, 1280.0, 720.0]]


# ------------------------------------------------------------------ NMS
def _brute_nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    keep: list[int] = []
    for i in order:
        ok = True
        for k in keep:
            xa, ya = max(boxes[i, 0], boxes[k, 0]), max(boxes[i, 1], boxes[k, 1])
            xb, yb = min(boxes[i, 2], boxes[k, 2]), min(boxes[i, 3], boxes[k, 3])
            inter = max(0.0, xb - xa) * max(0.0, yb - ya)
            area = lambda b: (b[2] - b[0]) * (b[3] - b[1])  # noqa: E731
            if inter / (area(boxes[i]) + area(boxes[k]) - inter) > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


@pytest.mark.parametrize("seed", range(5))
def test_nms_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 200, (300, 2))
    wh = rng.uniform(5, 80, (300, 2))
    boxes = np.concatenate((xy, xy + wh), 1).astype(np.float32)
    scores = rng.permutation(300).astype(np.float32) / 300  # distinct scores: a unique answer
    for thr in (0.3, 0.5, 0.7):
        got = nms(torch.from_numpy(boxes), torch.from_numpy(scores), thr).tolist()
        ref = _brute_nms(boxes.astype(np.float64), scores, thr)
        assert got == ref
        assert nms(torch.from_numpy(boxes), torch.from_numpy(scores), thr, max_keep=7).tolist() == ref[:7]


def test_class_aware_nms_and_max_det() -> None:
    # two identical boxes of different classes both survive; same class: only the best one
    pred = torch.zeros(1, 4, 5 + 2)
    pred[0, :, :4] = torch.tensor([50.0, 50.0, 20.0, 20.0])
    pred[0, :, 4] = 1.0
    pred[0, 0, 5:] = torch.tensor([0.9, 0.0])
    pred[0, 1, 5:] = torch.tensor([0.8, 0.0])
    pred[0, 2, 5:] = torch.tensor([0.0, 0.7])
    pred[0, 3, 5:] = torch.tensor([0.1, 0.0])  # below conf
    det = non_max_suppression(pred, conf_thres=0.25, iou_thres=0.45)[0]
    assert det[:, 4].tolist() == pytest.approx([0.9, 0.7])
    assert det[:, 5].tolist() == [0.0, 1.0]
    assert det[0, :4].tolist() == [40.0, 40.0, 60.0, 60.0]
    assert len(non_max_suppression(pred, 0.25, 0.45, max_det=1)[0]) == 1
    assert len(non_max_suppression(pred, 0.25, 0.45, agnostic=True)[0]) == 1
    per_class = non_max_suppression(pred, conf_thres=torch.tensor([0.95, 0.5]), iou_thres=0.45)[0]
    assert per_class[:, 5].tolist() == [1.0]
    assert CLASS_OFFSET == 7680.0


def test_score_is_obj_times_cls() -> None:
    pred = torch.tensor([[[10.0, 10.0, 4.0, 4.0, 0.5, 0.6]]])
    assert non_max_suppression(pred, 0.25)[0][0, 4].item() == pytest.approx(0.3)
    assert len(non_max_suppression(pred, 0.35)[0]) == 0


def test_box_iou() -> None:
    a = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    b = torch.tensor([[5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0]])
    assert box_iou(a, b)[0].tolist() == pytest.approx([50 / 150, 0.0])


# ------------------------------------------------------------------ converter
OFFICIAL = {"models.common": ("Conv", "C3", "Bottleneck", "SPPF", "Concat"),
            "models.yolo": ("Detect", "DetectionModel")}


def _save_official_like(path: Path, nc: int = 80) -> dict:
    """torch.save a checkpoint laid out like a stripped yolov5 release, with classes under models.*.

    The stand-in modules exist in sys.modules only while saving, as on a machine with yolov5.
    """
    fakes = {name: types.ModuleType(name) for name in ("models", "models.common", "models.yolo")}
    base = {"DetectionModel": Y.YOLOv5}
    for mod, names in OFFICIAL.items():
        for name in names:
            setattr(fakes[mod], name, type(name, (base.get(name) or getattr(Y, name),), {"__module__": mod}))
    model = Y.YOLOv5(nc=nc, size="n")
    reference = {k: v.clone() for k, v in model.state_dict().items()}
    for m in model.modules():
        cls_name = "DetectionModel" if isinstance(m, Y.YOLOv5) else type(m).__name__
        for mod, names in OFFICIAL.items():
            if cls_name in names:
                m.__class__ = getattr(fakes[mod], cls_name)
    model.names = {i: f"class{i}" for i in range(nc)}
    model.nc = nc
    saved = dict(sys.modules)
    try:
        sys.modules.update(fakes)
        torch.save({"epoch": -1, "best_fitness": None, "model": model.half(), "ema": None,
                    "updates": None, "optimizer": None, "opt": {"imgsz": 640}, "git": {}, "date": "x"}, path)
    finally:
        for name in fakes:
            sys.modules.pop(name, None)
            if name in saved:
                sys.modules[name] = saved[name]
    return reference


def test_converter_reads_official_layout(tmp_path: Path) -> None:
    path = tmp_path / "yolov5n_like.pt"
    reference = _save_official_like(path, nc=80)
    assert "models.yolo" not in sys.modules
    with zipfile.ZipFile(path) as z:  # really pickles the yolov5 class paths
        assert b"models.yolo" in z.read([n for n in z.namelist() if n.endswith("data.pkl")][0])
    out = converter.convert_official(path)
    assert out["class_name"] == "models.yolo.DetectionModel" and out["nc"] == 80
    assert list(out["state_dict"]) == list(reference)
    for k, v in reference.items():
        got = out["state_dict"][k]
        assert got.dtype == (torch.float32 if v.is_floating_point() else v.dtype)
        assert torch.equal(got, v.half().float() if v.is_floating_point() else v), k
    model, info = load_yolov5(path)  # the detector path: strict load through the converter
    assert info["nc"] == 80 and info["names"][3] == "class3"
    assert "models.yolo" not in sys.modules and "models" not in sys.modules


class _Evil:
    def __init__(self, call, arg: str) -> None:
        self.call, self.arg = call, arg

    def __reduce__(self):
        return self.call, (self.arg,)


@pytest.mark.parametrize("kind", ["os.system", "builtins.eval"])
def test_converter_refuses_code_execution(tmp_path: Path, kind: str) -> None:
    marker = tmp_path / "pwned"
    if kind == "os.system":
        payload = _Evil(os.system, f"touch {marker}")
    else:
        payload = _Evil(eval, f"open({str(marker)!r}, 'w').write('x')")
    path = tmp_path / "evil.pt"
    torch.save({"model": payload, "epoch": -1}, path)
    with pytest.raises(converter.UnsafeCheckpointError) as error:
        converter.convert_official(path)
    expected = "builtins.eval" if kind == "builtins.eval" else ".system"  # os.system pickles as posix.system
    assert expected in str(error.value)
    assert "refused" in str(error.value)
    assert not marker.exists()


def test_converter_rejects_non_model(tmp_path: Path) -> None:
    path = tmp_path / "plain.pt"
    torch.save({"model": {"a": torch.zeros(2)}}, path)
    with pytest.raises(ValueError, match="expected a pickled YOLOv5 model"):
        converter.convert_official(path)
    with pytest.raises(FileNotFoundError):
        converter.convert_official(tmp_path / "missing.pt")


def test_restricted_unpickler_direct_refusal() -> None:
    import io

    data = pickle.dumps(_Evil(os.system, "true"), protocol=2)
    with pytest.raises(converter.UnsafeCheckpointError):
        converter.RestrictedUnpickler(io.BytesIO(data)).load()


# ------------------------------------------------------------------ bundle / detector
def test_bundle_round_trip_and_mismatch(tmp_path: Path) -> None:
    from perception_nodes import classes

    names = classes.CLASS_SETS["objects"]
    model = Y.YOLOv5(nc=len(names), size="n", width_multiple=0.125)
    path = tmp_path / "objects.pt"
    save_bundle(path, model, names, "objects", (256, 448))
    det = build_detector(ModelSpec(path, "objects", conf=0.3, iou=0.5), (256, 448))
    assert det.names == list(names) and det.conf.tolist() == pytest.approx([0.3] * 3)
    out = det(np.full((720, 1280, 3), 90, np.uint8))
    assert out.boxes.shape[1] == 4 and set(out.timings_ms) == {"pre", "net", "net_full", "post"}
    with pytest.raises(WeightsError, match=str(path)):
        build_detector(ModelSpec(path, "signs"), (256, 448))
    with pytest.raises(FileNotFoundError, match="nothing.pt"):
        build_detector(ModelSpec(tmp_path / "nothing.pt", "objects"), (256, 448))


def test_per_class_thresholds_from_the_node_parameters(tmp_path: Path) -> None:
    from perception_nodes import classes
    from perception_nodes.params import load_defaults

    names = classes.CLASS_SETS["all"]
    path = tmp_path / "all.pt"
    save_bundle(path, Y.YOLOv5(nc=len(names), size="n", width_multiple=0.125), names, "all", (256, 448))
    p = {**load_defaults("detection_node"), "weights": str(path), "conf_objects": 0.4, "conf_pedestrians": 0.2,
         "conf_lights": 0.3, "conf_signs": 0.6}
    (spec,) = model_specs(p)
    conf = build_detector(spec, (256, 448)).conf.tolist()
    assert conf[names.index("pedestrian")] == pytest.approx(0.2)
    assert conf[names.index("vehicle")] == pytest.approx(0.4)
    assert conf[names.index("traffic_light")] == pytest.approx(0.3)
    assert conf[names.index("stop")] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="signs_weights"):
        model_specs({**p, "mode": "two_models", "objects_weights": str(path), "signs_weights": ""})


def test_detector_maps_boxes_to_original() -> None:
    class FakeModel(torch.nn.Module):
        nc = 1

        def forward(self, x: torch.Tensor):
            assert x.shape == (1, 3, 256, 448)
            # one box at letterboxed centre (224, 126.6), 44.8 x 25.2: pad_y = 2, gain = 0.35
            return torch.tensor([[[224.0, 126.6, 44.8, 25.2, 0.9, 0.9]]]), None

    det = YoloDetector(FakeModel(), ["vehicle"], (256, 448), conf=0.25, auto=False)
    out = det(np.zeros((720, 1280, 3), np.uint8))
    assert out.labels == ["vehicle"]
    assert out.boxes[0].tolist() == pytest.approx([576.0, 320.0, 704.0, 392.0], abs=1e-2)


def test_onnx_export(tmp_path: Path) -> None:
    from perception_nodes.detection.export import export_onnx, onnx_available

    if not onnx_available():
        pytest.skip("the 'onnx' package is not installed (torch.onnx.export needs it); not in the pins yet")
    path = export_onnx(Y.YOLOv5(nc=3, width_multiple=0.125), tmp_path / "m.onnx", (128, 128))
    import onnx

    graph = onnx.load(str(path)).graph
    assert [o.name for o in graph.output] == ["pred"]


def test_two_model_pipeline_and_light_classifier(tmp_path: Path) -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import DetectionPipeline

    specs = []
    for class_set in ("objects", "signs"):
        names = classes.CLASS_SETS[class_set]
        model = Y.YOLOv5(nc=len(names), width_multiple=0.125)
        with torch.no_grad():  # make every cell confident so both models report boxes
            for conv in model.detect.m:
                conv.bias += 8.0
        path = tmp_path / f"{class_set}.pt"
        save_bundle(path, model, names, class_set, (128, 192))
        specs.append(build_detector(ModelSpec(path, class_set, conf=0.5, iou=0.45), (128, 192), max_det=50))

    class FakeLights:
        def classify(self, image, boxes):
            return np.full(len(boxes), classes.LIGHT_GREEN), np.full(len(boxes), 0.9, np.float32)

    out = DetectionPipeline(specs, FakeLights())(np.full((360, 640, 3), 100, np.uint8))
    labels = set(out.labels)
    assert labels & set(classes.OBJECT_CLASSES) and labels & set(classes.SIGN_CLASSES)
    lights = np.array([n == "traffic_light" for n in out.labels])
    assert (out.light_states[lights] == classes.LIGHT_GREEN).all()
    assert (out.light_states[~lights] == classes.LIGHT_UNKNOWN).all()
    assert (out.sign_types[np.isin(out.labels, classes.SIGN_CLASSES)] > 0).all()
    assert set(out.timings_ms) == {"pre", "net", "net_full", "post", "refiners", "signs", "lights"}


def test_eval_ignores_tiny_gt_and_scores_attributes() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import frame_records
    from perception_nodes.metrics import detection_scores
    from perception_nodes.synth import ObjectGT

    gt = [ObjectGT((100, 100, 140, 180), classes.CATEGORY_TRAFFIC_LIGHT, "traffic_light", "traffic_light",
                   light_state=classes.LIGHT_RED),
          ObjectGT((300, 300, 340, 340), classes.CATEGORY_TRAFFIC_SIGN, "stop", "sign", sign_type=1),
          ObjectGT((500, 300, 504, 305), classes.CATEGORY_TRAFFIC_SIGN, "no_entry", "sign", sign_type=6),
          ObjectGT((600, 300, 700, 380), classes.CATEGORY_VEHICLE, "vehicle", "car", occlusion=0.9)]
    dets = Detections(np.array([[100, 100, 140, 180], [300, 300, 340, 340], [500, 300, 504, 305],
                                [600, 300, 700, 380]], np.float32),
                      np.array([0.9, 0.8, 0.7, 0.6], np.float32),
                      ["traffic_light", "give_way", "no_entry", "vehicle"], np.zeros(4, np.int64))
    dets.light_states[0] = classes.LIGHT_GREEN  # wrong colour
    row_gt, row_pred, cls_gt, cls_pred = frame_records(dets, gt, min_height=12, max_occlusion=0.5)
    assert [g.label for g in row_gt] == ["traffic_light", "sign"]  # tiny sign, occluded car ignored
    assert [p.label for p in row_pred] == ["traffic_light", "sign"]  # predictions on them dropped
    scores = detection_scores([(row_gt, row_pred)])
    assert (scores["traffic_light"]["tp"], scores["traffic_light"]["fp"], scores["traffic_light"]["fn"]) == (0, 1, 1)
    assert (scores["sign"]["tp"], scores["sign"]["fp"], scores["sign"]["fn"]) == (0, 1, 1)  # wrong type
    dets.light_states[0] = classes.LIGHT_RED
    dets.labels[1] = "stop"
    row_gt, row_pred, _, _ = frame_records(dets, gt, min_height=0, max_occlusion=1.0)
    scores = detection_scores([(row_gt, row_pred)])
    assert scores["all"]["tp"] == 4 and scores["all"]["fp"] == 0 and scores["all"]["fn"] == 0


def test_eval_box_on_the_visible_part_of_an_ignored_object_is_no_false_positive() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import frame_records
    from perception_nodes.synth import ObjectGT

    # a person 70 % behind a car: the GT box is the whole silhouette, the detector sees the top third
    hidden = ObjectGT((100, 100, 130, 200), classes.CATEGORY_PEDESTRIAN, "pedestrian", "pedestrian", occlusion=0.7)
    dets = Detections(np.array([[100, 100, 130, 135],     # on the visible part: IoU 0.35, all of it inside
                                [115, 100, 145, 135],     # half of it inside the hidden person's box
                                [126, 100, 160, 135]],    # mostly outside: a false positive
                               np.float32),
                      np.array([0.9, 0.8, 0.7], np.float32), ["pedestrian"] * 3, np.zeros(3, np.int64))
    row_gt, row_pred, _, _ = frame_records(dets, [hidden], min_height=12, max_occlusion=0.5)
    assert row_gt == []
    assert [p.box for p in row_pred] == [(126.0, 100.0, 160.0, 135.0)]


def test_eval_ignores_objects_mostly_outside_the_image() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import frame_records
    from perception_nodes.synth import ObjectGT

    cut = ObjectGT((1270, 300, 1280, 380), classes.CATEGORY_PEDESTRIAN, "pedestrian", "person", truncation=0.7)
    half = ObjectGT((0, 300, 20, 380), classes.CATEGORY_PEDESTRIAN, "pedestrian", "person", truncation=0.4)
    dets = Detections(np.array([[1268, 300, 1280, 380]], np.float32), np.array([0.9], np.float32),
                      ["pedestrian"], np.zeros(1, np.int64))
    row_gt, row_pred, _, _ = frame_records(dets, [cut, half], min_height=12, max_occlusion=0.5)
    assert [g.box for g in row_gt] == [half.box] and row_pred == []   # the box on the cut person: no FP
    row_gt, row_pred, _, _ = frame_records(dets, [cut, half], 12, 0.5, max_truncation=1.0)
    assert len(row_gt) == 2 and len(row_pred) == 1


def test_eval_errors_name_what_went_wrong_and_add_up_to_the_table() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import error_counts, frame_errors, frame_records, split_ignored
    from perception_nodes.metrics import detection_scores
    from perception_nodes.synth import ObjectGT

    person = lambda box: ObjectGT(box, classes.CATEGORY_PEDESTRIAN, "pedestrian", "person")  # noqa: E731
    gt = [person((100, 100, 120, 160)), person((300, 100, 320, 160)), person((500, 100, 520, 160)),
          ObjectGT((700, 100, 720, 150), classes.CATEGORY_TRAFFIC_LIGHT, "traffic_light", "traffic_light",
                   light_state=classes.LIGHT_RED)]
    dets = Detections(np.array([[100, 100, 120, 160],    # found
                                [101, 100, 121, 160],    # a second box on the same person
                                [310, 100, 330, 160],    # off the second person (IoU 1/3)
                                [900, 100, 920, 160],    # nobody there
                                [700, 100, 720, 150]],   # the light, wrong colour
                               np.float32), np.array([0.9, 0.8, 0.7, 0.6, 0.9], np.float32),
                      ["pedestrian"] * 4 + ["traffic_light"], np.zeros(5, np.int64))
    dets.light_states[4] = classes.LIGHT_GREEN
    row_gt, row_pred, _, _ = frame_records(dets, gt, 12, 0.5)
    keep, _ = split_ignored(gt, 12, 0.5)
    errors = frame_errors(keep, row_gt, row_pred, scene=7)
    found = sorted((e["row"], e["error"], e["reason"]) for e in errors)
    assert found == [("lights", "false positive", "wrong colour / type"), ("lights", "miss", "wrong colour / type"),
                     ("pedestrians", "false positive", "background"), ("pedestrians", "false positive", "box off"),
                     ("pedestrians", "false positive", "duplicate"), ("pedestrians", "miss", "box off"),
                     ("pedestrians", "miss", "no box")]
    assert all(e["scene"] == 7 for e in errors)
    off = next(e for e in errors if e["error"] == "miss" and e["reason"] == "box off")
    assert off["box"] == [300.0, 100.0, 320.0, 160.0] and abs(off["best_iou"] - 1 / 3) < 1e-3 and off["score"] == 0.7
    scores, counts = detection_scores([(row_gt, row_pred)]), error_counts(errors)
    for key, row in (("pedestrian", "pedestrians"), ("traffic_light", "lights")):
        assert sum(n for c, n in counts[row].items() if c.startswith("miss")) == scores[key]["fn"]
        assert sum(n for c, n in counts[row].items() if c.startswith("false positive")) == scores[key]["fp"]


def test_eval_errors_list_the_duplicate_not_the_box_that_matched() -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import Detections
    from perception_nodes.detection.evaluate import frame_errors, frame_records, split_ignored
    from perception_nodes.synth import ObjectGT

    gt = [ObjectGT((100, 100, 120, 160), classes.CATEGORY_PEDESTRIAN, "pedestrian", "person")]
    # the surer box matches (greedy by score) though the other one fits better
    dets = Detections(np.array([[100, 100, 120, 150], [100, 100, 120, 160]], np.float32),
                      np.array([0.9, 0.5], np.float32), ["pedestrian"] * 2, np.zeros(2, np.int64))
    row_gt, row_pred, _, _ = frame_records(dets, gt, 12, 0.5)
    errors = frame_errors(split_ignored(gt, 12, 0.5)[0], row_gt, row_pred)
    assert [(e["reason"], e["score"]) for e in errors] == [("duplicate", 0.5)]


def test_sign_retyping_and_type_agnostic_dedup(tmp_path: Path) -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import DetectionPipeline, Detections
    from perception_nodes.detection.signs import SignTypeClassifier, save_sign_classifier
    from perception_nodes.models.sign_type import SignTypeNet

    boxes = np.array([[10, 10, 30, 30], [11, 10, 31, 30], [100, 100, 150, 150]], np.float32)

    class FakeDetector:
        input_hw, names = (64, 64), list(classes.ALL_CLASSES)

        def __call__(self, image):
            return Detections(boxes.copy(), np.array([0.9, 0.8, 0.7], np.float32),
                              ["speed_limit_30", "speed_limit_80", "vehicle"], np.array([11, 16, 0]))

    class FakeSigns:
        def classify(self, image, b):
            return np.full(len(b), classes.SIGN_NAMES.index("stop")), np.ones(len(b), np.float32)

    out = DetectionPipeline([FakeDetector()], sign_classifier=FakeSigns())(np.zeros((200, 200, 3), np.uint8))
    assert out.labels == ["stop", "vehicle"]  # the duplicate sign box is gone
    assert out.class_ids.tolist() == [classes.ALL_CLASSES.index("stop"), 0]
    path = tmp_path / "signs.pt"
    save_sign_classifier(path, SignTypeNet(width=8), 8)
    types, conf = SignTypeClassifier(path).classify(np.zeros((200, 200, 3), np.uint8), boxes)
    assert types.shape == (3,) and ((types >= 1) & (types <= 15)).all() and ((conf > 0) & (conf <= 1)).all()
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        SignTypeClassifier(tmp_path / "missing.pt")


def test_weights_check_cli_saves_pred(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from perception_nodes.cli import main

    ckpt = tmp_path / "official.pt"
    reference = _save_official_like(ckpt, nc=80)
    x = torch.rand(1, 3, 64, 96)
    torch.save(x, tmp_path / "x.pt")
    assert main(["weights", "check", "yolov5", str(ckpt), "--input", str(tmp_path / "x.pt"),
                 "--save-outputs", str(tmp_path / "o.pt")]) == 0
    assert "loads strictly" in capsys.readouterr().out
    pred = torch.load(tmp_path / "o.pt", weights_only=True)["pred"]
    model = Y.YOLOv5(nc=80).eval()
    model.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in reference.items()})
    with torch.no_grad():
        assert torch.allclose(pred, model(x)[0], atol=1e-4)
    bad = tmp_path / "bad.pt"
    sd = model.state_dict()
    sd.pop("model.24.anchors")
    torch.save(sd, bad)
    assert main(["weights", "check", "yolov5", str(bad)]) == 1
    assert "missing from the checkpoint: model.24.anchors" in capsys.readouterr().out


def test_merge_sign_scores() -> None:
    from perception_nodes.detection.detector import merge_sign_scores

    pred = torch.tensor([[[1.0, 1.0, 2.0, 2.0, 0.9, 0.5, 0.2, 0.3, 0.1]]])  # 1 object class + 3 sign types
    out = merge_sign_scores(pred, torch.tensor([1, 2, 3]))
    assert out[0, 0, 5:].tolist() == pytest.approx([0.5, 0.0, 0.6, 0.0])
    assert out[0, 0, :5].tolist() == pred[0, 0, :5].tolist()


def test_threshold_sweep_rescores_each_row_at_each_threshold() -> None:
    from perception_nodes.detection.evaluate import threshold_sweep
    from perception_nodes.metrics import GTBox, PredBox

    gt = [GTBox((0, 0, 10, 10), "vehicle"), GTBox((20, 0, 30, 10), "vehicle"), GTBox((50, 0, 54, 20), "pedestrian")]
    pred = [PredBox((0, 0, 10, 10), "vehicle", 0.9), PredBox((20, 0, 30, 10), "vehicle", 0.3),
            PredBox((70, 0, 80, 10), "vehicle", 0.5),              # a false alarm between the two
            PredBox((50, 0, 54, 20), "pedestrian", 0.25)]
    sweep = threshold_sweep([(gt, pred)], [0.6, 0.2, 0.4])
    vehicles = {pt["threshold"]: (pt["tp"], pt["fp"], pt["fn"]) for pt in sweep["vehicles"]}
    assert vehicles == {0.2: (2, 1, 0), 0.4: (1, 1, 1), 0.6: (1, 0, 1)}
    assert [pt["tp"] for pt in sweep["pedestrians"]] == [1, 0, 0]
    assert [pt["threshold"] for pt in sweep["signs"]] == [0.2, 0.4, 0.6] and sweep["signs"][0]["tp"] == 0


def test_eval_detection_cli_prints_the_table_and_the_sweep(tmp_path: Path, capsys) -> None:
    from perception_nodes import classes
    from perception_nodes.cli import main

    names = classes.CLASS_SETS["all"]
    weights = tmp_path / "all.pt"
    save_bundle(weights, Y.YOLOv5(nc=len(names), size="n", width_multiple=0.125), names, "all", (192, 320))
    out = tmp_path / "det.json"
    assert main(["eval", "detection", "--frames", "1", "--weights", str(weights), "--input-width", "320",
                 "--input-height", "192", "--no-lights", "--no-sign-classifier", "--threads", "1",
                 "--sweep", "0.3,0.1", "--json", str(out), "--errors", str(tmp_path / "errors.json")]) == 0
    text = capsys.readouterr().out
    assert "pedestrians" in text and "mAP50" in text and "best F1 at:" in text and "errors by cause" in text
    figures = json.loads(out.read_text())
    errors = json.loads((tmp_path / "errors.json").read_text())
    misses = sum(1 for e in errors["errors"] if e["error"] == "miss")   # an untrained network: all missed
    assert misses == sum(r["fn"] for r in figures["per_class"].values()) > 0 and "errors" not in figures
    assert errors["run"]["max_truncation"] == 0.5
    assert [pt["threshold"] for pt in figures["sweep"]["vehicles"]] == [0.1, 0.3]
    assert figures["config"]["conf_pedestrians"] == figures["config"]["pedestrian_refiner_conf"] == 0.1  # detected once at the lowest threshold


class _ScaleAwareModel(torch.nn.Module):
    """Fake network: at the fine input a weak, cut-down box of a near car, at the coarse input the whole car."""

    nc = 1

    def forward(self, x: torch.Tensor):
        if x.shape[-1] == 1280:  # gain 1, pad_y 8: a 360 x 280 part of the car and a small far car
            return torch.tensor([[[640.0, 368.0, 360.0, 280.0, 0.3, 1.0], [100.0, 108.0, 20.0, 16.0, 0.9, 1.0]]]), None
        assert x.shape[-2:] == (384, 640)  # coarse_scale 0.5 of 736 x 1280, a multiple of 32
        # gain 0.5, pad_y 12: the whole car 400 x 300 px at (640, 360); a duplicate of the far car
        return torch.tensor([[[320.0, 192.0, 200.0, 150.0, 0.95, 1.0], [50.0, 62.0, 10.0, 8.0, 0.9, 1.0]]]), None


def test_coarse_pass_adds_large_objects_only() -> None:
    image = np.zeros((720, 1280, 3), np.uint8)
    fine = YoloDetector(_ScaleAwareModel(), ["vehicle"], (736, 1280), conf=0.25)
    assert sorted(fine(image).boxes[:, 3].tolist()) == pytest.approx([108.0, 500.0])  # only the part
    both = YoloDetector(_ScaleAwareModel(), ["vehicle"], (736, 1280), conf=0.25, coarse_scale=0.5,
                        coarse_min_height=100.0)
    assert both.coarse_hw() == (384, 640)
    out = both(image)
    # the whole car (coarse) suppresses the part; the far car's coarse copy (16 px) is dropped
    assert sorted(map(tuple, out.boxes.round().tolist())) == [(90.0, 92.0, 110.0, 108.0), (440.0, 210.0, 840.0, 510.0)]
    assert out.scores.tolist() == pytest.approx([0.95, 0.9])
    assert set(out.timings_ms) == {"pre", "net", "net_full", "net_coarse", "post"}
    with pytest.raises(ValueError, match="coarse_scale"):
        YoloDetector(_ScaleAwareModel(), ["vehicle"], (736, 1280), coarse_scale=1.5)


class _ZoomAwareModel(torch.nn.Module):
    """Fake network: the full frame shows nothing; the 2x band (640x260 -> 1280x520, padded to 544) shows a
    far pedestrian, a sign (not a zoom class), a box cut by the band's border and one too tall for the zoom."""

    nc = 2

    def forward(self, x: torch.Tensor):
        if x.shape[-2:] == (224, 768):  # the 3x strip of the second pass (256x72 -> 768x216, padded)
            return torch.tensor([[[300.0, 100.0, 9.0, 30.0, 0.9, 0.0, 1.0],     # a "stop" 3 x 10 px at (612, 320)
                                  [450.0, 100.0, 9.0, 30.0, 0.9, 1.0, 0.0]]]), None  # not this pass's class
        if x.shape[-2:] != (544, 1280):
            return torch.zeros((1, 0, 7)), None
        rows = [[600.0, 262.0, 12.0, 40.0, 0.9, 1.0, 0.0],    # pedestrian 6 x 20 px at (620, 355) original
                [900.0, 212.0, 20.0, 20.0, 0.9, 0.0, 1.0],    # a "sign": not reported by the zoom pass
                [3.0, 262.0, 10.0, 40.0, 0.9, 1.0, 0.0],      # touches the band's left border
                [300.0, 262.0, 40.0, 200.0, 0.9, 1.0, 0.0]]   # 100 px tall in the original: too tall
        return torch.tensor([rows]), None


def test_zoom_pass_finds_small_objects_in_the_band_only() -> None:
    from perception_nodes.detection.detector import ZoomPass

    image = np.zeros((720, 1280, 3), np.uint8)
    zoom = ZoomPass(2.0, (0.25, 0.32, 0.75, 0.68), max_height=48.0, classes=("pedestrian",))
    assert zoom.pixels((720, 1280)) == (320, 230, 960, 490)
    det = YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (736, 1280), conf=0.25, zoom=zoom)
    out = det(image)
    assert out.labels == ["pedestrian"]
    assert out.boxes[0].tolist() == pytest.approx([617.0, 345.0, 623.0, 365.0])
    assert len(YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (736, 1280), conf=0.25)(image)) == 0
    with pytest.raises(ValueError, match="zoom classes"):
        YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (736, 1280), zoom=ZoomPass(2.0, classes=("vehicle",)))
    with pytest.raises(ValueError, match="zoom band"):
        ZoomPass(2.0, (0.5, 0.3, 0.4, 0.6))


def test_two_zoom_passes_each_report_their_own_classes_from_their_own_band() -> None:
    from perception_nodes.detection.detector import ZoomPass

    first = ZoomPass(2.0, (0.25, 0.32, 0.75, 0.68), max_height=48.0, classes=("pedestrian",))
    strip = ZoomPass(3.0, (0.4, 0.4, 0.6, 0.5), max_height=30.0, classes=("stop",))
    assert strip.pixels((720, 1280)) == (512, 288, 768, 360)
    det = YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (736, 1280), conf=0.25, zoom=[first, strip])
    out = det(np.zeros((720, 1280, 3), np.uint8))
    assert sorted(out.labels) == ["pedestrian", "stop"]
    stop = out.boxes[out.labels.index("stop")]
    assert stop.tolist() == pytest.approx([610.5, 315.0, 613.5, 325.0])  # (100 - 4 px padding) / 3 + 288 = 320
    off = YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (736, 1280), zoom=[first, ZoomPass(1.0)])
    assert len(off.zooms) == 1  # a factor <= 1 is no pass


def test_zoom_pass_skips_a_tiny_image_and_a_model_without_its_classes(tmp_path: Path) -> None:
    from perception_nodes import classes
    from perception_nodes.detection.detector import ZoomPass

    det = YoloDetector(_ZoomAwareModel(), ["pedestrian", "stop"], (64, 64), conf=0.25,
                       zoom=ZoomPass(2.0, classes=("pedestrian",)))
    assert len(det(np.zeros((2, 2, 3), np.uint8))) == 0
    names = classes.CLASS_SETS["signs"]
    path = tmp_path / "signs.pt"
    save_bundle(path, Y.YOLOv5(nc=len(names), size="n", width_multiple=0.125), names, "signs", (256, 448))
    assert build_detector(ModelSpec(path, "signs"), (256, 448), zoom=[ZoomPass(2.0), ZoomPass(3.0)]).zooms == ()
