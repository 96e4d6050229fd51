"""The detection module's core: weights loading, one YOLOv5 detector, and the full pipeline.

Pipeline = one "all" model or two models ("objects" + "signs", as the paper), each with its
own thresholds, then the traffic-light colour classifier on the light boxes. No rclpy.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
import torch

from perception_nodes import classes
from perception_nodes.core.ego_mask import EgoMask, is_auto, parse_ego_mask
from perception_nodes.detection.converter import convert_official, is_official_checkpoint
from perception_nodes.detection.letterbox import letterbox, letterbox_shape, to_tensor
from perception_nodes.detection.nms import nms, non_max_suppression
from perception_nodes.inference.backends import Backend, network_runner
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.weights_file import (LOAD_ERRORS, Checkpoint, WeightsError, compare_state, for_parameter,
                                                load_torch_file, require_file)
from perception_nodes.models.yolov5 import SIZES, YOLOv5
from perception_nodes.paths import bundled_weights

BUNDLE_FORMAT = "roadsense-yolov5"
DEFAULT_INPUT_HW = (640, 640)  # detect.py's --imgsz when the weights do not say
DEPTH_BY_BOTTLENECKS = {1: 0.33, 2: 0.67, 3: 1.0}  # model.2 has round(3 * gd) bottlenecks
YOLO_EXPECTED = "YOLOv5 weights: a roadsense bundle, a YOLOv5 state dict or an official ultralytics .pt"


class UnsupportedImageError(ValueError):
    """An image the detector cannot take (an extreme aspect ratio); the message says what is supported."""


@dataclass
class Detections:
    """Detections of one image, in original-image pixels."""

    boxes: np.ndarray                     # (n, 4) float32 xyxy
    scores: np.ndarray                    # (n,) float32
    labels: list[str]                     # detector class names
    class_ids: np.ndarray                 # (n,) int64 index into the producing model's class list
    light_states: np.ndarray = field(default=None)       # (n,) int64 LIGHT_*
    light_confidences: np.ndarray = field(default=None)  # (n,) float32
    timings_ms: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.scores)
        if self.light_states is None:
            self.light_states = np.full(n, classes.LIGHT_UNKNOWN, dtype=np.int64)
        if self.light_confidences is None:
            self.light_confidences = np.zeros(n, dtype=np.float32)

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def categories(self) -> np.ndarray:
        return np.array([classes.category_of_class(n) for n in self.labels], dtype=np.int64)

    @property
    def sign_types(self) -> np.ndarray:
        return np.array([classes.sign_type_of_class(n) for n in self.labels], dtype=np.int64)

    def select(self, keep: np.ndarray) -> "Detections":
        """The detections at indices / where the bool mask `keep` is true (timings kept)."""
        idx = np.flatnonzero(keep) if np.asarray(keep).dtype == bool else np.asarray(keep, np.int64)
        return Detections(self.boxes[idx], self.scores[idx], [self.labels[i] for i in idx], self.class_ids[idx],
                          self.light_states[idx], self.light_confidences[idx], dict(self.timings_ms))

    @staticmethod
    def concat(parts: Sequence["Detections"]) -> "Detections":
        if not parts:
            return empty_detections()
        return Detections(np.concatenate([p.boxes for p in parts]).reshape(-1, 4),
                          np.concatenate([p.scores for p in parts]),
                          [n for p in parts for n in p.labels],
                          np.concatenate([p.class_ids for p in parts]))


def empty_detections() -> Detections:
    return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), [], np.zeros(0, np.int64))


def _infer_architecture(sd: dict[str, torch.Tensor], path: Path) -> tuple[int, float, float]:
    """(nc, depth_multiple, width_multiple) from an official-layout state dict's shapes."""
    try:
        head = sd["model.24.m.0.weight"].shape[0]
        # the widest layer is exact: stem channels are rounded up to a multiple of 8
        width = sd["model.24.m.2.weight"].shape[1] / 1024
    except KeyError as error:
        raise WeightsError(path, f"is not a YOLOv5 state dict: key {error} is missing", (error.args[0],),
                           YOLO_EXPECTED) from None
    n_bottlenecks = len({k.split(".")[3] for k in sd if k.startswith("model.2.m.")})
    return head // 3 - 5, DEPTH_BY_BOTTLENECKS.get(n_bottlenecks, 0.33), width


def _size_of(depth: float, width: float) -> str:
    for name, (gd, gw) in SIZES.items():
        if abs(gd - depth) < 1e-6 and abs(gw - width) < 1e-6:
            return name
    return "custom"


def read_weights(path: str | Path) -> dict[str, Any]:
    """Any supported YOLOv5 file -> {'state_dict', 'nc', 'names', 'depth', 'width', 'meta'}.

    Accepts our bundle (dict with format roadsense-yolov5), a plain state dict, or an official
    ultralytics .pt (through the restricted converter; nothing in it is executed).
    """
    path = require_file(path, YOLO_EXPECTED)
    meta: dict[str, Any] = {}
    if is_official_checkpoint(path):
        converted = convert_official(path)
        sd, names = converted["state_dict"], converted["names"]
        meta = {"source": "official yolov5 checkpoint", "class_name": converted["class_name"]}
    else:
        obj = load_torch_file(path, YOLO_EXPECTED)
        if isinstance(obj, dict) and obj.get("format") == BUNDLE_FORMAT:
            sd, names = obj["state_dict"], obj.get("names")
            meta = {k: v for k, v in obj.items() if k != "state_dict"}
        elif isinstance(obj, dict) and all(isinstance(v, torch.Tensor) for v in obj.values()):
            sd, names = obj, None
        else:
            raise WeightsError(path, "is not a YOLOv5 state dict, bundle or official checkpoint",
                               expected=YOLO_EXPECTED)
    sd = OrderedDict((k, v.float() if v.is_floating_point() else v) for k, v in sd.items())
    nc, depth, width = _infer_architecture(sd, path)
    if names is not None and len(names) != nc:
        raise WeightsError(path, f"has {len(names)} class names but the head has {nc} classes")
    return {"state_dict": sd, "nc": nc, "names": list(names) if names else None,
            "depth": meta.get("depth_multiple", depth), "width": meta.get("width_multiple", width),
            "meta": meta}


def yolov5_checkpoint(path: str | Path) -> Checkpoint:
    """The file matched with the YOLOv5 its shapes describe, not loaded yet; info: read_weights' dict."""
    info = read_weights(path)
    model = YOLOv5(nc=info["nc"], depth_multiple=info["depth"], width_multiple=info["width"])
    return Checkpoint(path, f"YOLOv5(nc={info['nc']}, depth x{info['depth']:.2f}, width x{info['width']:.3f})",
                      model, info["state_dict"], YOLO_EXPECTED, info=info)


def strict_load_report(model: torch.nn.Module, sd: dict[str, torch.Tensor]) -> list[str]:
    """Plain-words problems of loading sd into model strictly (empty list = it fits exactly)."""
    return compare_state(model, sd).problems(limit=None)


def load_yolov5(path: str | Path, expected_names: Sequence[str] | None = None) -> tuple[YOLOv5, dict]:
    """Strictly loaded YOLOv5 in eval mode + its info; WeightsError naming the file on mismatch."""
    checkpoint = yolov5_checkpoint(path)
    checkpoint.load()
    info = checkpoint.info
    names = info["names"] or [str(i) for i in range(info["nc"])]
    if expected_names is not None and list(expected_names) != list(names):
        raise WeightsError(path, f"has classes {names}, expected {list(expected_names)}")
    info["names"] = names
    return checkpoint.model.eval(), info


@dataclass(frozen=True)
class ZoomPass:
    """A magnified pass over the band of the image where far, small objects are (around the horizon).

    The band is cut out, enlarged `factor` times and detected on; its boxes (in original pixels)
    shorter than `max_height`, of `classes`, and clear of the band's border join the other passes'
    before NMS. The full-resolution pass sees a 100 m pedestrian 5 px wide; the zoom sees it 10 px wide.
    A detector runs any number of them (the defaults: the horizon band at 2x, and a thin strip at the
    horizon at 3x for the farthest pedestrians).
    """

    factor: float = 0.0                                           # <= 1: off
    band: tuple[float, float, float, float] = (0.25, 0.32, 0.75, 0.68)  # x0, y0, x1, y1 as image fractions
    max_height: float = 48.0
    classes: tuple[str, ...] = ("vehicle", "pedestrian")

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.band
        if self.factor > 1 and not (0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1):
            raise ValueError(f"zoom band {self.band}: expected x0 < x1, y0 < y1, all within [0, 1]")

    def pixels(self, image_hw: tuple[int, int]) -> tuple[int, int, int, int]:
        h, w = image_hw
        x0, y0, x1, y1 = self.band
        return int(round(x0 * w)), int(round(y0 * h)), int(round(x1 * w)), int(round(y1 * h))


def as_passes(zoom: ZoomPass | Sequence[ZoomPass]) -> tuple[ZoomPass, ...]:
    """One zoom pass or several, as a tuple."""
    return (zoom,) if isinstance(zoom, ZoomPass) else tuple(zoom)


BAND_MARGIN_PX = 2.0  # a zoom box closer than this to the band's border is a cut object
MAX_STRIDE = 32       # the network's largest stride: every input side must be a multiple of it
# Image pixels a pass's letterbox must keep on each side: at 0 OpenCV's resize asserts, and a few px
# of a 10000x10 strip is nothing a detector can read.
MIN_LETTERBOXED_SIDE = 8


def _ratio(r: float) -> str:
    return f"{r:.0f}" if r >= 10 else f"{r:.2g}"


def _aspect(w: int, h: int) -> str:
    return f"{_ratio(w / h)}:1" if w >= h else f"1:{_ratio(h / w)}"


def check_letterbox(image_hw: tuple[int, int], input_sizes: Sequence[tuple[int, int]], auto: bool = True) -> None:
    """UnsupportedImageError when letterboxing the image into one of the passes' input sizes keeps too little."""
    for in_h, in_w in input_sizes:
        _, (new_w, new_h), _, _ = letterbox_shape(image_hw, (in_h, in_w), auto)
        if min(new_w, new_h) >= MIN_LETTERBOXED_SIDE:
            continue
        h, w = image_hw
        tall = min(hw[0] for hw in input_sizes) / MIN_LETTERBOXED_SIDE
        wide = min(hw[1] for hw in input_sizes) / MIN_LETTERBOXED_SIDE
        raise UnsupportedImageError(
            f"image of {w}x{h} px (aspect ratio {_aspect(w, h)}) is not supported: letterboxed into the network "
            f"input {in_w}x{in_h} it keeps {new_w}x{new_h} px; supported are aspect ratios from 1:{_ratio(tall)} "
            f"to {_ratio(wide)}:1 at this detector's input size(s) (at least {MIN_LETTERBOXED_SIDE} px per side "
            "after letterboxing)")


class YoloDetector:
    """One YOLOv5 model: letterbox -> network -> NMS -> original-image boxes.

    With `coarse_scale` > 0 the image also goes through the network at that fraction of the input
    size, and the coarse pass's boxes at least `coarse_min_height` px tall (original image) join the
    fine pass's before NMS: near vehicles and pedestrians larger than the network saw whole in
    training are found at the coarse scale, everything small at the full one.
    """

    def __init__(self, model: YOLOv5, names: Sequence[str], input_hw: tuple[int, int] = (384, 640),
                 conf: float | Sequence[float] = 0.25, iou: float = 0.45, max_det: int = 300,
                 auto: bool = True, coarse_scale: float = 0.0, coarse_min_height: float = 0.0,
                 zoom: ZoomPass | Sequence[ZoomPass] = ZoomPass(), backend: Backend = Backend()) -> None:
        if len(names) != model.nc:
            raise ValueError(f"{len(names)} class names for a {model.nc}-class model")
        if not 0.0 <= coarse_scale < 1.0:
            raise ValueError(f"coarse_scale = {coarse_scale}: expected 0 (off) or a fraction in (0, 1)")
        self.model, self.names = model.eval(), list(names)
        self.input_hw, self.iou, self.max_det, self.auto = tuple(input_hw), iou, max_det, auto
        # the passes differ in size (coarse, zoom bands): an export with free height and width serves them all
        self.runner = network_runner(self.model, "yolov5", lambda out: (out[0],), torch.zeros(1, 3, *self.input_hw),
                                     backend, dynamic_hw=True)
        self.coarse_scale, self.coarse_min_height = coarse_scale, coarse_min_height
        self.zooms = tuple(z for z in as_passes(zoom) if z.factor > 1)  # the magnified passes that run
        for z in self.zooms:
            unknown = sorted(set(z.classes) - set(self.names))
            if unknown:
                raise ValueError(f"zoom classes {unknown} are not classes of this model ({', '.join(self.names)})")
        # per pass, the class columns it does not report: zeroed in its predictions
        self._not_zoomed = [torch.tensor([n not in z.classes for n in self.names], dtype=torch.bool)
                            for z in self.zooms]
        self.conf = torch.as_tensor(conf, dtype=torch.float32).expand(model.nc).clone()
        # with a sign-type classifier downstream, a box's "sign" score is the summed probability
        # of the 15 types (their split would otherwise hide a sure sign of an unsure type)
        self.merge_signs = False
        self._sign_cols = torch.tensor([i for i, n in enumerate(self.names) if n in classes.SIGN_CLASSES],
                                       dtype=torch.long)

    def preprocess(self, image_bgr: np.ndarray, input_hw: tuple[int, int] | None = None):
        padded, info = letterbox(image_bgr, input_hw or self.input_hw, auto=self.auto)
        return to_tensor(padded), info

    def raw(self, tensor: torch.Tensor) -> torch.Tensor:
        return self.runner(tensor)[0]

    def check_image(self, image_hw: tuple[int, int]) -> None:
        """UnsupportedImageError for an image a pass of this detector cannot letterbox (checked before the
        work starts, instead of an OpenCV assertion halfway)."""
        sizes = [self.input_hw] + ([self.coarse_hw()] if self.coarse_scale > 0 else [])
        check_letterbox(tuple(image_hw), sizes, self.auto)

    def coarse_hw(self) -> tuple[int, int]:
        """Input size of the coarse pass: the fine one scaled, kept a multiple of the stride."""
        return tuple(max(MAX_STRIDE, int(round(v * self.coarse_scale / MAX_STRIDE)) * MAX_STRIDE)
                     for v in self.input_hw)

    def _predict(self, image_bgr: np.ndarray, input_hw: tuple[int, int], timings: dict[str, float],
                 name: str = "full") -> torch.Tensor:
        """Raw [N, 5+nc] predictions of one pass with xywh in original-image pixels; its network time goes
        to timings["net"] and timings["net_<name>"]."""
        t0 = time.perf_counter()
        tensor, info = self.preprocess(image_bgr, input_hw)
        t1 = time.perf_counter()
        pred = self.raw(tensor)[0].clone()
        pred[:, 0] -= info.pad_x
        pred[:, 1] -= info.pad_y
        pred[:, :4] /= info.gain
        timings["pre"] += (t1 - t0) * 1e3
        net_ms = (time.perf_counter() - t1) * 1e3
        timings["net"] += net_ms
        timings[f"net_{name}"] = timings.get(f"net_{name}", 0.0) + net_ms
        return pred

    def _zoom_predict(self, image_bgr: np.ndarray, zoom: ZoomPass, not_zoomed: torch.Tensor,
                      timings: dict[str, float]) -> torch.Tensor:
        """Raw predictions of a zoom pass (original-image xywh), only those it is meant for."""
        x0, y0, x1, y1 = zoom.pixels(image_bgr.shape[:2])
        f = zoom.factor
        if x1 <= x0 or y1 <= y0:  # an image too small for a band
            return torch.zeros((0, 5 + len(self.names)))
        band = cv2.resize(image_bgr[y0:y1, x0:x1], None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
        pred = self._predict(band, tuple(-(-side // MAX_STRIDE) * MAX_STRIDE for side in band.shape[:2]), timings,
                             f"zoom_{f:g}x")
        pred[:, :4] /= f
        pred[:, 0] += x0
        pred[:, 1] += y0
        half_w, half_h, m = pred[:, 2] / 2, pred[:, 3] / 2, BAND_MARGIN_PX
        clear = ((pred[:, 0] - half_w > x0 + m) & (pred[:, 0] + half_w < x1 - m)
                 & (pred[:, 1] - half_h > y0 + m) & (pred[:, 1] + half_h < y1 - m))
        pred = pred[clear & (pred[:, 3] < zoom.max_height)]
        pred[:, 5:][:, not_zoomed] = 0.0  # its other classes stay with the full-resolution pass
        return pred

    def __call__(self, image_bgr: np.ndarray) -> Detections:
        self.check_image(image_bgr.shape[:2])
        timings = {"pre": 0.0, "net": 0.0}
        pred = self._predict(image_bgr, self.input_hw, timings)
        if self.coarse_scale > 0:
            coarse = self._predict(image_bgr, self.coarse_hw(), timings, "coarse")
            pred = torch.cat((pred, coarse[coarse[:, 3] >= self.coarse_min_height]))
        for zoom, not_zoomed in zip(self.zooms, self._not_zoomed):
            pred = torch.cat((pred, self._zoom_predict(image_bgr, zoom, not_zoomed, timings)))
        pred = pred.unsqueeze(0)
        if self.merge_signs and len(self._sign_cols) > 1:
            pred = merge_sign_scores(pred, self._sign_cols)
        t1 = time.perf_counter()
        det = non_max_suppression(pred, self.conf, self.iou, self.max_det)[0]
        h, w = image_bgr.shape[:2]
        boxes = det[:, :4].clone()
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clamp(0, w)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clamp(0, h)
        ids = det[:, 5].long().numpy()
        out = Detections(boxes.numpy().astype(np.float32), det[:, 4].numpy().astype(np.float32),
                         [self.names[i] for i in ids], ids.astype(np.int64))
        out.timings_ms = {**timings, "post": (time.perf_counter() - t1) * 1e3}
        return out


def merge_sign_scores(pred: torch.Tensor, sign_cols: torch.Tensor) -> torch.Tensor:
    """Sign channels of [bs, N, 5+nc]: the most likely type keeps the summed sign probability, others 0."""
    out = pred.clone()
    probs = pred[..., 5 + sign_cols]
    best = probs.argmax(-1, keepdim=True)
    merged = torch.zeros_like(probs).scatter_(-1, best, probs.sum(-1, keepdim=True).clamp(max=1.0))
    out[..., 5 + sign_cols] = merged
    return out


@dataclass
class ModelSpec:
    """One detector of the pipeline: its weights, expected class set and thresholds."""

    weights: str | Path
    class_set: str = "all"              # key of classes.CLASS_SETS
    conf: float = 0.25
    iou: float = 0.45
    sign_conf: float | None = None      # in an "all" model: a separate threshold for sign classes
    class_conf: dict[str, float] = field(default_factory=dict)  # per-class overrides, e.g. pedestrian
    param: str = ""                     # the parameter that named the weights: said when they fail to load


def model_specs(p: dict[str, Any]) -> list[ModelSpec]:
    """ModelSpecs from detection_node's parameters (the node and the CLI share them)."""
    per_class = {"pedestrian": float(p["conf_pedestrians"]), "traffic_light": float(p["conf_lights"])}
    if p["mode"] == "single":
        return [ModelSpec(p["weights"] or bundled_weights("yolov5"), p["class_set"], p["conf_objects"],
                          p["iou_objects"], sign_conf=p["conf_signs"], class_conf=per_class, param="weights")]
    if p["mode"] == "two_models":
        missing = [k for k in ("objects_weights", "signs_weights") if not p[k]]
        if missing:
            raise ValueError(f"mode two_models needs parameter(s) {', '.join(missing)}")
        return [ModelSpec(p["objects_weights"], "objects", p["conf_objects"], p["iou_objects"],
                          class_conf=per_class, param="objects_weights"),
                ModelSpec(p["signs_weights"], "signs", p["conf_signs"], p["iou_signs"], param="signs_weights")]
    raise ValueError(f"parameter mode = '{p['mode']}': expected 'single' or 'two_models'")


def class_thresholds(spec: ModelSpec, names: Sequence[str]) -> list[float]:
    """Score threshold of each class of the model: its override, the signs' own, or the model's."""
    return [spec.class_conf.get(n, spec.sign_conf if (spec.sign_conf is not None and n in classes.SIGN_CLASSES)
                                else spec.conf) for n in names]


def build_detector(spec: ModelSpec, input_hw: tuple[int, int], max_det: int = 300,
                   auto: bool = True, coarse_scale: float = 0.0, coarse_min_height: float = 0.0,
                   zoom: ZoomPass | Sequence[ZoomPass] = ZoomPass(), backend: Backend = Backend()) -> YoloDetector:
    if spec.class_set not in classes.CLASS_SETS:
        raise ValueError(f"unknown class set '{spec.class_set}' (known: {', '.join(classes.CLASS_SETS)})")
    names = classes.CLASS_SETS[spec.class_set]
    with for_parameter(spec.param, spec.weights):
        model, info = load_yolov5(spec.weights, expected_names=names)
    prepare_for_inference(model)  # inference only: weights check keeps the unfolded network
    if not input_hw or min(input_hw) <= 0:  # 0: the input size the weights were made for
        input_hw = tuple(info["meta"].get("input_hw", DEFAULT_INPUT_HW))
    conf = class_thresholds(spec, names)
    zooms = []
    for z in as_passes(zoom):
        kept = tuple(c for c in z.classes if c in names)  # a signs-only model has no zoom classes: no zoom
        zooms.append(replace(z, classes=kept, factor=z.factor if kept else 0.0))
    return YoloDetector(model, names, input_hw, conf, spec.iou, max_det, auto, coarse_scale, coarse_min_height, zooms,
                        backend)


class DetectionPipeline:
    """All detectors on one image, then the sign-type and light-colour classifiers on their boxes; last, the
    boxes on the ego vehicle (ego_mask, core.ego_mask's box rule) are dropped."""

    def __init__(self, detectors: Sequence[YoloDetector], light_classifier: Any = None,
                 sign_classifier: Any = None, sign_iou: float = 0.45,
                 refiners: dict[str, tuple[Any, float]] | None = None, ego_mask: EgoMask | None = None) -> None:
        self.detectors = list(detectors)
        self.ego_mask = ego_mask
        self.light_classifier = light_classifier
        self.sign_classifier = sign_classifier
        self.sign_iou = sign_iou
        # category -> (box refiner, score threshold): the detectors hand over that category's
        # candidates, and the threshold applies to the refiner's scores
        self.refiners = dict(refiners or {})
        for detector in self.detectors:
            if hasattr(detector, "merge_signs"):
                detector.merge_signs = sign_classifier is not None or "sign" in self.refiners

    def check_image(self, image_hw: tuple[int, int]) -> None:
        """UnsupportedImageError naming the size and what is supported, for an image a detector cannot take."""
        for detector in self.detectors:
            if hasattr(detector, "check_image"):
                detector.check_image(image_hw)

    def __call__(self, image_bgr: np.ndarray) -> Detections:
        parts = [d(image_bgr) for d in self.detectors]
        out = Detections.concat(parts)
        keys = dict.fromkeys(k for p in parts for k in p.timings_ms)  # pre, net, net_<pass>..., post
        timings = {k: sum(p.timings_ms.get(k, 0.0) for p in parts) for k in keys}
        t0 = time.perf_counter()
        for category, (refiner, conf) in self.refiners.items():
            out = self._refine(image_bgr, out, category, refiner, conf)
        timings["refiners"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        if self.sign_classifier is not None:
            out = self._retype_signs(image_bgr, out)
        timings["signs"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        is_light = np.array([n == "traffic_light" for n in out.labels], dtype=bool)
        if self.light_classifier is not None and is_light.any():
            states, conf = self.light_classifier.classify(image_bgr, out.boxes[is_light])
            out.light_states[is_light] = states
            out.light_confidences[is_light] = conf
        timings["lights"] = (time.perf_counter() - t0) * 1e3
        if self.ego_mask is not None and len(out):
            out = out.select(self.ego_mask.keep_off_ego(out.boxes, image_bgr.shape[1], image_bgr.shape[0]))
        out.timings_ms = timings
        return out

    @staticmethod
    def _refine(image_bgr: np.ndarray, dets: Detections, category: str, refiner: Any, conf: float) -> Detections:
        """The category's candidates re-scored and re-fitted by its refiner, then thresholded."""
        mine = np.array([of_category(n, category) for n in dets.labels], dtype=bool)
        if not mine.any():
            return dets
        idx = np.flatnonzero(mine)
        kept, boxes, scores = refiner.refine(image_bgr, dets.boxes[idx], dets.scores[idx])
        sure = scores >= conf
        kept, boxes, scores = idx[kept[sure]], boxes[sure], scores[sure]
        h, w = image_bgr.shape[:2]
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, w)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, h)
        rest = np.flatnonzero(~mine)
        order = np.concatenate((rest, kept))
        return Detections(np.concatenate((dets.boxes[rest], boxes)).astype(np.float32),
                          np.concatenate((dets.scores[rest], scores)).astype(np.float32),
                          [dets.labels[i] for i in order], dets.class_ids[order],
                          dets.light_states[order], dets.light_confidences[order])

    def _retype_signs(self, image_bgr: np.ndarray, dets: Detections) -> Detections:
        """Sign type from the full-resolution crop; then one box per sign (type-agnostic NMS)."""
        is_sign = np.array([n in classes.SIGN_CLASSES for n in dets.labels], dtype=bool)
        if not is_sign.any():
            return dets
        idx = np.flatnonzero(is_sign)
        types, _ = self.sign_classifier.classify(image_bgr, dets.boxes[idx])
        for i, new_type in zip(idx, types):
            old_type = classes.sign_type_of_class(dets.labels[i])
            dets.labels[i] = classes.SIGN_NAMES[int(new_type)]
            dets.class_ids[i] += int(new_type) - old_type  # sign classes are contiguous in every class set
        keep_signs = idx[nms(torch.from_numpy(dets.boxes[idx]), torch.from_numpy(dets.scores[idx]),
                             self.sign_iou).numpy()]
        return dets.select(np.sort(np.concatenate((np.flatnonzero(~is_sign), keep_signs))))


def save_bundle(path: str | Path, model: YOLOv5, names: Sequence[str], class_set: str,
                input_hw: tuple[int, int], extra: dict[str, Any] | None = None) -> None:
    """Our weights file: fp16 state dict + what the network needs to be rebuilt (weights_only-safe)."""
    sd = OrderedDict((k, v.detach().cpu().half() if v.is_floating_point() else v.detach().cpu())
                     for k, v in model.state_dict().items())
    bundle = {"format": BUNDLE_FORMAT, "state_dict": sd, "names": list(names), "class_set": class_set,
              "depth_multiple": model.depth_multiple, "width_multiple": model.width_multiple,
              "input_hw": list(input_hw)}
    bundle.update(extra or {})
    torch.save(bundle, path)


def load_light_classifier(weights: str | Path | None = None, param: str = "light_weights") -> tuple[Any, str | None]:
    """(classifier or None, warning or None): lights fall back to LIGHT_UNKNOWN when it cannot load.
    `param` is the parameter that named the weights (said in the warning)."""
    try:
        from perception_nodes.detection.lights import TrafficLightClassifier
    except ImportError as error:
        return None, f"traffic-light colour classifier unavailable ({error}); lights are reported as unknown"
    try:
        with for_parameter(param, weights or "'' (bundled)"):
            return TrafficLightClassifier(weights or None), None
    except LOAD_ERRORS as error:  # reworded by for_parameter
        return None, f"traffic-light colour classifier not loaded ({error}); lights are reported as unknown"


def load_sign_classifier(weights: str | Path | None = None, param: str = "sign_weights") -> tuple[Any, str | None]:
    """(classifier or None, warning or None): without it the detector's own sign classes are kept."""
    from perception_nodes.detection.signs import SignTypeClassifier

    try:
        with for_parameter(param, weights or "'' (bundled)"):
            return SignTypeClassifier(weights or bundled_weights("signs")), None
    except LOAD_ERRORS as error:
        return None, f"sign-type classifier not loaded ({error}); sign types come from the detector"


def of_category(label: str, category: str) -> bool:
    """A refiner category: "sign" = any of the 15 sign classes, otherwise the class itself."""
    return label in classes.SIGN_CLASSES if category == "sign" else label == category


def load_refiner(category: str, weights: str | Path | None = None, param: str | None = None) -> tuple[Any, str | None]:
    """(refiner or None, warning or None): without it the category's boxes are the detector's own.
    `param` (default: detection_node's CATEGORY_refiner_weights) is said in the warning."""
    from perception_nodes.detection.refiner import BoxRefiner

    param = f"{category}_refiner_weights" if param is None else param
    try:
        with for_parameter(param, weights or "'' (bundled)"):
            refiner = BoxRefiner(weights or bundled_weights(f"refiner_{category}"))
    except LOAD_ERRORS as error:
        return None, f"{category} refiner not loaded ({error}); {category} boxes come from the detector alone"
    if refiner.category != category:
        return None, (f"{category} refiner not loaded (parameter '{param}': {weights} refines {refiner.category} "
                      f"boxes, expected a {category} refiner); {category} boxes come from the detector alone")
    return refiner, None


def hand_over(specs: Sequence[ModelSpec], category: str, candidate_conf: float) -> list[ModelSpec]:
    """The specs with their threshold for the category lowered to candidate_conf, for its refiner."""
    out = []
    for s in specs:
        names = classes.CLASS_SETS.get(s.class_set, ())
        if not any(of_category(n, category) for n in names):
            out.append(s)
        elif category != "sign":
            out.append(replace(s, class_conf={**s.class_conf, category: candidate_conf}))
        elif s.sign_conf is not None:  # a model of all classes: signs have their own threshold
            out.append(replace(s, sign_conf=candidate_conf))
        else:  # the signs model
            out.append(replace(s, conf=candidate_conf))
    return out


def set_thresholds(pipeline: DetectionPipeline, specs: Sequence[ModelSpec], refiner_conf: dict[str, float],
                   candidate_conf: dict[str, float]) -> None:
    """New score / NMS thresholds on a built pipeline (specs in the order of its detectors): each
    category with a refiner hands its candidates over at candidate_conf[category], and
    refiner_conf[category] applies to the refiner's scores."""
    for category, (refiner, _) in pipeline.refiners.items():
        specs = hand_over(specs, category, candidate_conf[category])
        pipeline.refiners[category] = (refiner, refiner_conf[category])
    set_detector_thresholds(pipeline.detectors, specs)


def set_detector_thresholds(detectors: Sequence[YoloDetector], specs: Sequence[ModelSpec]) -> None:
    """Each detector's score and NMS thresholds from its spec (same order)."""
    if len(specs) != len(detectors):
        raise ValueError(f"{len(specs)} model specs for {len(detectors)} detectors")
    for detector, spec in zip(detectors, specs):
        detector.conf = torch.tensor(class_thresholds(spec, detector.names), dtype=torch.float32)
        detector.iou = spec.iou


def build_pipeline(specs: Sequence[ModelSpec], input_hw: tuple[int, int], max_det: int = 300,
                   lights: bool = True, light_weights: str | Path | None = None,
                   signs: bool = True, sign_weights: str | Path | None = None,
                   coarse_scale: float = 0.0, coarse_min_height: float = 0.0,
                   zoom: ZoomPass | Sequence[ZoomPass] = ZoomPass(),
                   refiners: Sequence[tuple[str, str | Path | None, float]] = (),
                   ego_mask: EgoMask | None = None,
                   backend: Backend = Backend()) -> tuple[DetectionPipeline, list[str]]:
    """Pipeline of the given models (+ the second stages when wanted); returns warnings to log.

    refiners: (category, weights or None = bundled, candidate score, threshold of the refiner's score)
    for each box refiner wanted. A category whose refiner does not load keeps the specs' threshold.
    ego_mask: boxes on the ego vehicle are dropped (None: none are).
    backend: how the detectors' networks run (inference.Backend).
    """
    warnings: list[str] = []
    loaded: dict[str, tuple[Any, float]] = {}
    for category, weights, candidate_conf, conf in refiners:
        if not any(of_category(n, category) for s in specs for n in classes.CLASS_SETS.get(s.class_set, ())):
            continue
        refiner, warning = load_refiner(category, weights)
        warnings += [warning] if warning else []
        if refiner is not None:
            specs = hand_over(specs, category, candidate_conf)
            loaded[category] = (refiner, conf)
    detectors = [build_detector(spec, input_hw, max_det, coarse_scale=coarse_scale,
                                coarse_min_height=coarse_min_height, zoom=zoom, backend=backend) for spec in specs]
    light_classifier = sign_classifier = None
    if lights:
        light_classifier, warning = load_light_classifier(light_weights)
        warnings += [warning] if warning else []
    if signs and any(set(d.names) & set(classes.SIGN_CLASSES) for d in detectors):
        sign_classifier, warning = load_sign_classifier(sign_weights)
        warnings += [warning] if warning else []
    return DetectionPipeline(detectors, light_classifier, sign_classifier, refiners=loaded, ego_mask=ego_mask), warnings


def pipeline_from_params(p: dict[str, Any]) -> tuple[DetectionPipeline, list[str]]:
    """The pipeline detection_node's parameters describe (the node, the CLI and the graph bench share it).
    ego_mask 'auto' leaves the pipeline's ego_mask None: the node sets it once it is estimated."""
    return build_pipeline(model_specs(p), (p["input_height"], p["input_width"]), p["max_det"],
                          lights=p["light_classifier"], light_weights=p["light_weights"] or None,
                          signs=p["sign_classifier"], sign_weights=p["sign_weights"] or None,
                          coarse_scale=p["coarse_scale"], coarse_min_height=p["coarse_min_height"],
                          zoom=[zoom_from_params(p, "zoom"), zoom_from_params(p, "far_zoom")],
                          refiners=[(c, p[f"{c}_refiner_weights"] or None, float(p[f"{c}_candidate_conf"]),
                                     float(p[f"{c}_refiner_conf"]))
                                    for c in classes.REFINER_CATEGORIES if p[f"{c}_refiner"]],
                          ego_mask=None if is_auto(p["ego_mask"]) else parse_ego_mask(p["ego_mask"]),
                          backend=Backend.from_params(p))


def zoom_from_params(p: dict[str, Any], prefix: str) -> ZoomPass:
    """The ZoomPass of parameters PREFIX_factor, _band, _max_height, _classes (zoom, far_zoom)."""
    return ZoomPass(float(p[f"{prefix}_factor"]), tuple(float(v) for v in p[f"{prefix}_band"]),
                    float(p[f"{prefix}_max_height"]), tuple(p[f"{prefix}_classes"]))


def thresholds_from_params(pipeline: DetectionPipeline, p: dict[str, Any]) -> None:
    """The score / NMS thresholds of detection_node's parameters p on a pipeline built from p (whose
    models, passes and stages stay): the node applies them when they are set at run time."""
    set_thresholds(pipeline, model_specs(p), {c: float(p[f"{c}_refiner_conf"]) for c in classes.REFINER_CATEGORIES},
                   {c: float(p[f"{c}_candidate_conf"]) for c in classes.REFINER_CATEGORIES})
