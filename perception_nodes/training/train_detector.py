"""Train YOLOv5 on the synthetic world (rendered on the fly), optionally mixed with real labels: seeded,
resumable, time-boxed.

Loss = upstream yolov5 ComputeLoss (v6/v7): CIoU box loss, BCE objectness (target = IoU)
with level balance 4 / 1 / 0.4, BCE class; targets matched to anchors whose w/h ratio is
within 4.0, each also assigned to the 2 nearest neighbour cells (offset 0.5).

    python -m perception_nodes.training.train_detector --out runs/detector --max-minutes 60

Fine-tuning on real labels: --data FORMAT:PATH[,...] (e.g. kitti:../shared/realdata/training/...) makes
each batch sample a real frame with probability --real-share (default 0.5), drawn from the step's own
rng (batches stay a function of (seed, step), with or without loader workers); a real frame goes
through the same crops (make_sample: letterbox / native / shrunk / zoomed, grey padding where the
crop is larger than the image) and photometric jitter. Its DontCare regions and the classes it does
not map to ours are not targets. --init-weights starts a new run from a bundle (detector.save_bundle,
e.g. perception_nodes/weights/yolov5_synth.pt) of the same class set and network size. The data, the
share and the init are recorded in the checkpoint (a resume with other --data is refused) and in the
exported bundle's "train" meta.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import random
import time
from copy import deepcopy
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import numpy as np
import torch
from torch import nn

from perception_nodes import classes
from perception_nodes.datasets import LabelledFrame
from perception_nodes.detection.letterbox import boxes_to_input, letterbox
from perception_nodes.models.yolov5 import YOLOv5
from perception_nodes.synth.variety import SceneVariety
from perception_nodes.synth.variety import add_arguments as add_scene_arguments
from perception_nodes.training import real_data
from perception_nodes.training.run_args import PeriodicExport, add_run_arguments, resolve_device

HYP = {"box": 0.05, "obj": 1.0, "cls": 0.5, "anchor_t": 4.0, "balance": (4.0, 1.0, 0.4)}


# ----------------------------------------------------------------------------- loss
def bbox_ciou(box1: torch.Tensor, box2: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU of paired xywh boxes (n, 4) x (n, 4) -> (n,)."""
    (x1, y1, w1, h1), (x2, y2, w2, h2) = box1.unbind(-1), box2.unbind(-1)
    b1x1, b1x2, b1y1, b1y2 = x1 - w1 / 2, x1 + w1 / 2, y1 - h1 / 2, y1 + h1 / 2
    b2x1, b2x2, b2y1, b2y2 = x2 - w2 / 2, x2 + w2 / 2, y2 - h2 / 2, y2 + h2 / 2
    inter = (torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0) * \
            (torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)).clamp(0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    c2 = cw ** 2 + ch ** 2 + eps
    rho2 = ((x2 - x1) ** 2 + (y2 - y1) ** 2)
    v = (4 / math.pi ** 2) * (torch.atan(w2 / (h2 + eps)) - torch.atan(w1 / (h1 + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (rho2 / c2 + v * alpha)


class YoloLoss:
    """yolov5 utils/loss.ComputeLoss for our Detect layer (anchors in grid units)."""

    def __init__(self, model: YOLOv5, input_hw: tuple[int, int], hyp: dict | None = None) -> None:
        det = model.detect
        self.hyp = dict(HYP, **(hyp or {}))
        self.na, self.nc, self.nl = det.na, det.nc, det.nl
        self.anchors = det.anchors.detach().clone()
        scale = 3 / self.nl
        # upstream scales the gains by class count and image size (relative to 80 classes, 640 px)
        self.box_gain = self.hyp["box"] * scale
        self.cls_gain = self.hyp["cls"] * self.nc / 80 * scale
        self.obj_gain = self.hyp["obj"] * (max(input_hw) / 640) ** 2 * scale
        self.bce = nn.BCEWithLogitsLoss()

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """preds: raw (bs, na, ny, nx, no) per level; targets (n, 6) [image, class, x, y, w, h] normalised."""
        device = preds[0].device
        lbox, lobj, lcls = (torch.zeros((), device=device) for _ in range(3))
        tcls, tbox, indices, anchors = self.build_targets(preds, targets.to(device))
        for i, pi in enumerate(preds):
            b, a, gj, gi = indices[i]
            tobj = torch.zeros(pi.shape[:4], dtype=pi.dtype, device=device)
            if b.shape[0]:
                ps = pi[b, a, gj, gi]
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anchors[i]
                iou = bbox_ciou(torch.cat((pxy, pwh), 1), tbox[i])
                lbox = lbox + (1.0 - iou).mean()
                tobj[b, a, gj, gi] = iou.detach().clamp(0).to(tobj.dtype)
                if self.nc > 1:
                    t = torch.zeros_like(ps[:, 5:])
                    t[torch.arange(len(b), device=device), tcls[i]] = 1.0
                    lcls = lcls + self.bce(ps[:, 5:], t)
            lobj = lobj + self.bce(pi[..., 4], tobj) * self.hyp["balance"][i]
        bs = preds[0].shape[0]
        parts = torch.stack((lbox * self.box_gain, lobj * self.obj_gain, lcls * self.cls_gain))
        return parts.sum() * bs, parts.detach()

    def build_targets(self, preds: list[torch.Tensor], targets: torch.Tensor):
        na, nt, device = self.na, targets.shape[0], targets.device
        tcls, tbox, indices, anch = [], [], [], []
        gain = torch.ones(7, device=device)
        ai = torch.arange(na, dtype=torch.float32, device=device).view(na, 1).repeat(1, nt)
        targets = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)  # (na, nt, 7)
        g = 0.5
        off = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], dtype=torch.float32, device=device) * g
        for i in range(self.nl):
            anchors, shape = self.anchors[i].to(device), preds[i].shape
            gain[2:6] = torch.tensor(shape, dtype=torch.float32, device=device)[[3, 2, 3, 2]]
            t = targets * gain
            if nt:
                r = t[..., 4:6] / anchors[:, None]
                keep = torch.max(r, 1 / r).max(2)[0] < self.hyp["anchor_t"]
                t = t[keep]
                gxy = t[:, 2:4]
                gxi = gain[[2, 3]] - gxy
                j, k = ((gxy % 1 < g) & (gxy > 1)).T
                l, m = ((gxi % 1 < g) & (gxi > 1)).T
                sel = torch.stack((torch.ones_like(j), j, k, l, m))
                t = t.repeat((5, 1, 1))[sel]
                offsets = (torch.zeros_like(gxy)[None] + off[:, None])[sel]
            else:
                t, offsets = targets[0], 0
            bc, gxy, gwh, a = t[:, :2], t[:, 2:4], t[:, 4:6], t[:, 6]
            a, (b, c) = a.long(), bc.long().T
            gij = (gxy - offsets).long()
            gi, gj = gij[:, 0].clamp(0, shape[3] - 1), gij[:, 1].clamp(0, shape[2] - 1)
            indices.append((b, a, gj, gi))
            tbox.append(torch.cat((gxy - torch.stack((gi, gj), 1), gwh), 1))
            anch.append(anchors[a])
            tcls.append(c)
        return tcls, tbox, indices, anch


# ----------------------------------------------------------------------------- data
# Why native-scale crops: at 1280x720 the median sign is ~9 px and the median light ~6 px wide,
# so the detector runs on the full-resolution frame; training on 448x256 crops of full-resolution
# renders keeps object sizes identical to inference at a fraction of the cost per step.
FULL_WH = (1280, 720)


def frame_targets(objects: Sequence[Any], names: Sequence[str], min_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """ObjectGT list -> (boxes xyxy px (n,4), class index (n,)) for the classes in `names`."""
    boxes, labels = [], []
    for obj in objects:
        if obj.label not in names:
            continue
        x0, y0, x1, y1 = obj.box
        if x1 - x0 < min_px or y1 - y0 < min_px:
            continue
        boxes.append((x0, y0, x1, y1))
        labels.append(names.index(obj.label))
    return np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(labels, np.int64)


class FrameStore:
    """Full-resolution synthetic frames cached on disk as .npz (image, boxes, labels) by seed.

    variety (synth.variety.SceneVariety, default: none): the scenes' opt-in options; a random camera keeps the
    1280 px width (objects at the scale of inference's letterbox), its height follows its aspect."""

    def __init__(self, root: Path, names: Sequence[str], variety: SceneVariety | None = None) -> None:
        self.root, self.names = root, tuple(names)
        self.variety = variety or SceneVariety()
        root.mkdir(parents=True, exist_ok=True)

    def path(self, seed: int) -> Path:
        return self.root / f"{seed}.npz"

    def render(self, seed: int) -> None:
        from perception_nodes.synth import CameraModel

        if self.path(seed).exists():
            return
        frame = self.variety.render(seed, CameraModel().scaled(*FULL_WH))  # no options: render_scene(seed)
        boxes, labels = frame_targets(frame.objects, self.names)
        tmp = self.root / f"{seed}.tmp.npz"
        np.savez(tmp, image=frame.image, boxes=boxes, labels=labels)
        tmp.replace(self.path(seed))  # readers never see a half-written file

    def available(self, seeds: Sequence[int]) -> list[int]:
        return [s for s in seeds if self.path(s).exists()]

    def load(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        data = np.load(self.path(seed))
        return data["image"], data["boxes"], data["labels"]


def render_worker(root: str, names: Sequence[str], seeds: Sequence[int], threads: int = 1,
                  variety: SceneVariety | None = None) -> None:
    """Background process: render every seed not yet cached (the trainer samples what exists)."""
    import os

    os.nice(5)
    torch.set_num_threads(threads)
    store = FrameStore(Path(root), names, variety)
    for seed in seeds:
        store.render(int(seed))


def _crop_boxes(boxes: np.ndarray, labels: np.ndarray, scale: float, x0: float, y0: float,
                w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of the scaled frame inside the crop [x0, x0+w) x [y0, y0+h); keep >= 40 % visible."""
    b = boxes * scale - np.array([x0, y0, x0, y0], np.float32)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    c = b.copy()
    c[:, [0, 2]] = c[:, [0, 2]].clip(0, w)
    c[:, [1, 3]] = c[:, [1, 3]].clip(0, h)
    cw, ch = c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]
    keep = (cw >= 2) & (ch >= 2) & (cw * ch >= 0.4 * np.maximum(area, 1e-6))
    return c[keep], labels[keep]


def paste_objects(image: np.ndarray, boxes: np.ndarray, labels: np.ndarray, names: Sequence[str],
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Copy-paste augmentation: sign faces (and light heads) from the renderer's own textures.

    Signs are ~1 per frame over 15 types; pasting more of them, at the small sizes they have
    in the world, gives the type classifier of the detector enough examples within the budget.
    """
    from perception_nodes.synth import textures

    h, w = image.shape[:2]
    new_boxes, new_labels = [boxes], [labels]
    ambient = rng.uniform(0.25, 1.1)
    wanted = []
    if set(classes.SIGN_CLASSES) & set(names):
        wanted += ["sign"] * int(rng.integers(0, 4))
    if "traffic_light" in names and rng.random() < 0.3:
        wanted.append("light")
    for kind in wanted:
        if kind == "sign":
            sign_type = int(rng.integers(1, classes.NUM_SIGN_TYPES + 1))
            tex, alpha = textures.sign_texture(sign_type)
            size = float(np.exp(rng.uniform(np.log(6), np.log(110))))  # near signs are rare in the world
            tw, th = max(int(round(size * rng.uniform(0.85, 1.0))), 3), max(int(round(size)), 3)
            label = classes.SIGN_NAMES[sign_type]
        else:
            state = int(rng.choice(classes.CLASSIFIER_LIGHT_STATES))
            tex, alpha = textures.light_texture(state, int(round(ambient * 20)), ambient < 0.4)
            tw = max(int(round(rng.uniform(3, 16))), 3)
            th = max(int(round(tw * rng.uniform(2.4, 3.0))), 6)
            label = "traffic_light"
        if label not in names or tw >= w - 2 or th >= h - 2:
            continue
        px, py = int(rng.integers(0, w - tw)), int(rng.integers(0, max(int(h * 0.7) - th, 1)))
        patch = cv2.resize(tex, (tw, th), interpolation=cv2.INTER_AREA).astype(np.float32)
        a = cv2.resize(alpha, (tw, th), interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255.0
        if kind == "sign":
            patch *= ambient
        region = image[py:py + th, px:px + tw].astype(np.float32)
        image[py:py + th, px:px + tw] = (region * (1 - a) + patch * a).clip(0, 255).astype(np.uint8)
        pasted = np.array([[px, py, px + tw, py + th]], np.float32)
        kept_boxes, kept_labels = _uncovered(np.concatenate(new_boxes), np.concatenate(new_labels), pasted[0])
        new_boxes, new_labels = [kept_boxes, pasted], [kept_labels, np.array([names.index(label)], np.int64)]
    return np.concatenate(new_boxes), np.concatenate(new_labels)


PASTE_HIDES = 0.5  # a box this much covered by a pasted object is no longer visible: not a target


def _uncovered(boxes: np.ndarray, labels: np.ndarray, cover: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The boxes (and labels) that the rectangle `cover` hides less than PASTE_HIDES of."""
    boxes = boxes.reshape(-1, 4)
    iw = (np.minimum(boxes[:, 2], cover[2]) - np.maximum(boxes[:, 0], cover[0])).clip(0)
    ih = (np.minimum(boxes[:, 3], cover[3]) - np.maximum(boxes[:, 1], cover[1])).clip(0)
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-6)
    keep = iw * ih / area < PASTE_HIDES
    return boxes[keep], labels[keep]


def _near_object(box: np.ndarray, scale: float, input_hw: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A crop centre near the (scaled) box: its centre jittered by up to 35 % of the crop size."""
    h, w = input_hw
    return (box[:2] + box[2:]) / 2 * scale + rng.uniform(-0.35, 0.35, 2) * (w, h)


def _crop_origin(centre: np.ndarray, image_wh: tuple[float, float], input_hw: tuple[int, int]) -> tuple[int, int]:
    """Top-left corner of the input_hw window around centre, kept inside an image of image_wh where it fits."""
    h, w = input_hw
    return (int(np.clip(centre[0] - w / 2, 0, max(image_wh[0] - w, 0))),
            int(np.clip(centre[1] - h / 2, 0, max(image_wh[1] - h, 0))))


def _on_canvas(crop: np.ndarray, input_hw: tuple[int, int]) -> np.ndarray:
    """The crop at the top-left of a grey (114, the letterbox colour) input_hw image."""
    out = np.full((*input_hw, 3), 114, np.uint8)
    out[:crop.shape[0], :crop.shape[1]] = crop
    return out


def _rarity_pick(labels: np.ndarray, candidates: np.ndarray, n_classes: int, rng: np.random.Generator) -> int:
    """Index of one candidate object, rarer classes more often."""
    weights = 1.0 / np.bincount(labels, minlength=n_classes)[labels[candidates]]
    return int(candidates[rng.choice(len(candidates), p=weights / weights.sum())])


# The zoom pass (detection/detector.py ZoomPass) enlarges the horizon band ~2x with INTER_LINEAR
# and keeps its boxes under 48 px: zoomed samples show the network that input, small objects enlarged.
ZOOM_SCALES = (1.6, 2.4)
ZOOM_OBJECT_MAX_PX = 48.0


def _zoomed_crop(image: np.ndarray, boxes: np.ndarray, labels: np.ndarray, input_hw: tuple[int, int],
                 n_classes: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A crop of the frame enlarged 1.6-2.4x (only the needed patch is resized), centred near a small object."""
    h, w = input_hw
    scale = float(rng.uniform(*ZOOM_SCALES))
    ih, iw = image.shape[:2]
    small = np.flatnonzero((boxes[:, 3] - boxes[:, 1]) < ZOOM_OBJECT_MAX_PX) if len(boxes) else np.zeros(0, int)
    if len(small):
        centre = _near_object(boxes[_rarity_pick(labels, small, n_classes, rng)], scale, input_hw, rng)
    else:
        centre = np.array([rng.uniform(0, iw * scale), rng.uniform(0.3, 0.7) * ih * scale])
    x0, y0 = _crop_origin(centre, (iw * scale, ih * scale), input_hw)
    sx0, sy0 = int(x0 // scale), int(y0 // scale)
    sx1, sy1 = min(iw, int(np.ceil((x0 + w) / scale)) + 1), min(ih, int(np.ceil((y0 + h) / scale)) + 1)
    patch = cv2.resize(image[sy0:sy1, sx0:sx1], None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    dx, dy = int(round(x0 - sx0 * scale)), int(round(y0 - sy0 * scale))
    crop = patch[dy:dy + h, dx:dx + w]
    out = _on_canvas(crop, input_hw)
    b, lab = _crop_boxes(boxes, labels, scale, sx0 * scale + dx, sy0 * scale + dy, crop.shape[1], crop.shape[0])
    return out, b, lab


def make_sample(image: np.ndarray, boxes: np.ndarray, labels: np.ndarray, input_hw: tuple[int, int],
                names: Sequence[str], rng: np.random.Generator, paste: bool = True,
                zoom_share: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One training input (HxWx3 BGR, the network size) + targets (n,5) [cls, x, y, w, h] normalised.

    zoom_share of the samples are enlarged crops (the zoom pass's input); the rest are, in turn, the
    whole frame letterboxed (15 %), native-scale crops (60 %) and crops shrunk 0.55-0.95x (25 %).
    """
    h, w = input_hw
    mode = rng.random()
    if zoom_share > 0 and rng.random() < zoom_share:  # no extra draw at 0: older runs replay exactly
        out, b, lab = _zoomed_crop(image, boxes, labels, input_hw, len(names), rng)
    elif mode < 0.15:  # the whole frame, letterboxed: large objects seen whole
        out, info = letterbox(image, input_hw, auto=False)
        b = boxes_to_input(boxes, info)
        keep = ((b[:, 2] - b[:, 0]) >= 2) & ((b[:, 3] - b[:, 1]) >= 2)
        b, lab = b[keep], labels[keep]
    else:
        scale = 1.0 if mode < 0.75 else float(rng.uniform(0.55, 0.95))
        if scale != 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        ih, iw = image.shape[:2]
        if len(boxes) and rng.random() < 0.7:  # centre on an object, rarer classes more often
            k = _rarity_pick(labels, np.arange(len(boxes)), len(names), rng)
            centre = _near_object(boxes[k], scale, input_hw, rng)
        else:
            centre = np.array([rng.uniform(0, iw), rng.uniform(0, ih)])
        x0, y0 = _crop_origin(centre, (iw, ih), input_hw)
        crop = image[y0:y0 + h, x0:x0 + w]
        out = _on_canvas(crop, input_hw)
        b, lab = _crop_boxes(boxes, labels, scale, x0, y0, crop.shape[1], crop.shape[0])
    if paste:
        out = np.ascontiguousarray(out)
        b, lab = paste_objects(out, b.reshape(-1, 4), lab, names, rng)
    xywh = np.stack(((b[:, 0] + b[:, 2]) / 2 / w, (b[:, 1] + b[:, 3]) / 2 / h,
                     (b[:, 2] - b[:, 0]) / w, (b[:, 3] - b[:, 1]) / h), 1).reshape(-1, 4)
    return out, np.concatenate((lab[:, None].astype(np.float32), xywh), 1)


def augment(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Mild photometric jitter (brightness / contrast); no flips (signs are chiral)."""
    gain = rng.uniform(0.8, 1.2)
    bias = rng.uniform(-15, 15)
    return np.clip(image.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)


class StepBatches(torch.utils.data.Dataset):
    """Step -> that step's batch of random crops from the frames rendered so far.

    A batch depends only on (rng_seed, step) and the frames on disk, so loader worker processes
    (`batches(workers=N)`) hand the trainer the same batches it would make itself. With real frames,
    each sample is one of them with probability real_share (a draw of the same rng); without, no
    extra draw is made, so the batches of synthetic-only runs stay what they were.
    """

    def __init__(self, store: FrameStore, seeds: Sequence[int], batch: int, input_hw: tuple[int, int],
                 rng_seed: int, min_frames: int = 8, zoom_share: float = 0.0,
                 real: Sequence[LabelledFrame] | None = None, real_share: float = 0.0) -> None:
        self.store, self.seeds, self.batch, self.input_hw = store, list(seeds), batch, input_hw
        self.rng_seed, self.min_frames, self.zoom_share = rng_seed, min_frames, zoom_share
        self.real, self.real_share = list(real or ()), float(real_share)
        self.images = real_data.ArrayCache(128 << 20)  # decoded real images: a JPEG decode costs more than its crops

    def __len__(self) -> int:
        return 2 ** 62  # one batch per step, however many steps the run takes

    def __getitem__(self, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        ready = self.store.available(self.seeds)
        while len(ready) < min(self.min_frames, len(self.seeds)):
            time.sleep(1.0)
            ready = self.store.available(self.seeds)
        rng = np.random.default_rng([self.rng_seed, step])
        images, targets = [], []
        for k in range(self.batch):
            if self.real and rng.random() < self.real_share:
                frame = self.real[int(rng.integers(len(self.real)))]
                image, boxes, labels = real_data.detection_sample(frame, self.store.names, self.images)
            else:
                image, boxes, labels = self.store.load(int(ready[int(rng.integers(len(ready)))]))
            out, t = make_sample(image, boxes, labels, self.input_hw, self.store.names, rng, zoom_share=self.zoom_share)
            images.append(augment(out, rng)[:, :, ::-1].transpose(2, 0, 1))  # BGR -> RGB, CHW
            targets.append(np.concatenate((np.full((len(t), 1), k, np.float32), t), 1))
        return (torch.from_numpy(np.ascontiguousarray(np.stack(images))).float().div_(255.0),
                torch.from_numpy(np.concatenate(targets)).reshape(-1, 6))


class _StepsFrom(torch.utils.data.Sampler):
    """step, step + 1, ... without end."""

    def __init__(self, step: int) -> None:
        self.step = step

    def __iter__(self) -> Iterator[int]:
        return itertools.count(self.step)


def _loader_worker_init(_: int) -> None:
    torch.set_num_threads(1)  # each worker makes whole batches: parallelism is across workers
    cv2.setNumThreads(1)


def batches(store: FrameStore, seeds: Sequence[int], batch: int, step: int, input_hw: tuple[int, int],
            rng_seed: int, min_frames: int = 8, zoom_share: float = 0.0, workers: int = 0,
            pin_memory: bool = False, real: Sequence[LabelledFrame] | None = None,
            real_share: float = 0.0) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """The batches of steps step, step + 1, ... (StepBatches), made here or by `workers` processes."""
    dataset = StepBatches(store, seeds, batch, input_hw, rng_seed, min_frames, zoom_share, real, real_share)
    if workers <= 0:
        return (dataset[s] for s in itertools.count(step))
    loader = torch.utils.data.DataLoader(dataset, batch_size=None, sampler=_StepsFrom(step), num_workers=workers,
                                         worker_init_fn=_loader_worker_init, prefetch_factor=4,
                                         persistent_workers=True, pin_memory=pin_memory,
                                         multiprocessing_context="spawn")  # a fork of a trainer mid-run can hang
    return iter(loader)


# ----------------------------------------------------------------------------- training
class ModelEMA:
    """Exponential moving average of the weights with upstream's warm-up ramp."""

    def __init__(self, model: nn.Module, decay: float = 0.9999, tau: float = 2000.0, updates: int = 0) -> None:
        self.ema = deepcopy(model).eval()
        self.decay, self.tau, self.updates = decay, tau, updates
        for p in self.ema.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def train_step(model: nn.Module, loss_fn: YoloLoss, opt: torch.optim.Optimizer, images: torch.Tensor,
               targets: torch.Tensor, device: torch.device, amp: bool) -> torch.Tensor:
    """One optimiser step on a batch; returns the (box, obj, cls) loss parts."""
    images, targets = images.to(device, non_blocking=True), targets.to(device, non_blocking=True)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        preds = model(images)
    loss, parts = loss_fn([pred.float() for pred in preds], targets)  # the loss in float32 either way
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
    opt.step()
    return parts


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(p, out="runs/detector", batch=8, lr=2e-3, steps=100000, max_minutes=60.0, device=True,
                      periodic_export=True, helps={"export": "write the EMA weights bundle (fp16) here at the end"})
    p.add_argument("--loader-workers", type=int, default=0, help="processes making the batches (0: the trainer "
                   "itself); the batches are the same either way")
    p.add_argument("--amp", action="store_true", help="forward pass in bfloat16 autocast (for GPUs; the loss, "
                   "optimiser and weights stay float32)")
    p.add_argument("--class-set", default="all", choices=sorted(classes.CLASS_SETS))
    p.add_argument("--size", default="n", help="yolov5 size n/s/m (depth, width multiples)")
    p.add_argument("--width", type=float, default=None, help="override width multiple (smaller = faster)")
    p.add_argument("--input-w", type=int, default=448, help="training crop width (native 1280x720 scale)")
    p.add_argument("--input-h", type=int, default=256)
    p.add_argument("--infer-w", type=int, default=1280, help="inference input stored in the bundle")
    p.add_argument("--infer-h", type=int, default=736)
    p.add_argument("--train-scenes", type=int, default=2000, help="distinct training seeds (cached)")
    p.add_argument("--render-workers", type=int, default=1, help="background processes rendering frames")
    p.add_argument("--seed-base", type=int, default=0, help="first training scene seed (train split)")
    p.add_argument("--zoom-share", type=float, default=0.0, help="share of samples enlarged 1.6-2.4x around "
                   "small objects, the zoom pass's input (0 = the first bundles' sampling)")
    p.add_argument("--ema-tau", type=float, default=500.0, help="EMA warm-up (updates); short runs need less")
    p.add_argument("--save-every-min", type=float, default=3.0)
    p.add_argument("--task", choices=("detector", "sign-classifier"), default="detector")
    p.add_argument("--frames-dir", default="runs/detector_all/frames",
                   help="sign-classifier: cached full-resolution frames (the detector run's)")
    add_scene_arguments(p)  # the detector's frames: OUT/frames, or OUT/frames-TAG with any of these options
    p.add_argument("--sign-width", type=int, default=16, help="sign-classifier base width")
    real_data.add_data_arguments(p, "detection", "a real sample is cropped and jittered as a synthetic one, its "
                                 "DontCare regions and unmapped classes are no targets")
    p.add_argument("--init-weights", default=None,
                   help="start a new run from this bundle (detector.save_bundle, e.g. "
                        "perception_nodes/weights/yolov5_synth.pt): same class set, --size and --width; "
                        "fresh optimiser, the EMA starts from it; ignored when out/last.pt exists")
    return p.parse_args(argv)


def _log(out: Path, record: dict) -> None:
    with open(out / "log.jsonl", "a") as f:
        f.write(json.dumps(record) + "\n")
    print(json.dumps(record), flush=True)


def train(args: argparse.Namespace) -> Path:
    device = resolve_device(args.device)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = classes.CLASS_SETS[args.class_set]
    input_hw = (args.input_h, args.input_w)
    model = YOLOv5(nc=len(names), size=args.size, width_multiple=args.width)
    ckpt_path = out / "last.pt"
    real = real_data.real_data_from_args(args, "detection")
    resumed = ckpt_path.exists()
    run: dict = _recorded_run(ckpt_path) if resumed else {}
    if resumed:
        real_data.check_resume(run.get("real_data"), real, ckpt_path)
        if args.init_weights:
            _log(out, {"init_weights_ignored": args.init_weights, "reason": f"{ckpt_path} exists: resuming it"})
    else:
        run = _run_record(real, _load_init(Path(args.init_weights), model, names, args) if args.init_weights
                          else None)
    if real is not None:
        _log(out, {"real_data": real.sources, "real_share": real.share})
        labelled = {obj.label for frame in real.frames for obj in frame.objects or ()}
        if set(names) - labelled:  # said once: such objects in a real frame are trained as background
            _log(out, {"real_data_note": f"the real frames label none of {sorted(set(names) - labelled)}"})
    model = model.to(device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # one input size all run long
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    ema = ModelEMA(model, tau=args.ema_tau)
    step, elapsed = _resume(ckpt_path, model, opt, ema)
    if resumed:  # weights, optimiser, EMA, step and time spent so far
        _log(out, {"resumed": True, "step": step, "elapsed_s": elapsed})
    loss_fn = YoloLoss(model, input_hw)
    scenes = SceneVariety.from_args(args)
    store = FrameStore(out / ("frames-" + scenes.tag if scenes.tag else "frames"), names, scenes)
    if scenes.tag:
        _log(out, {"scenes": scenes.tag, "frames": str(store.root)})
    seeds = list(range(args.seed_base, args.seed_base + args.train_scenes))
    if args.render_workers <= 0:  # no one else will render them: the trainer does, before its first step
        missing = [seed for seed in seeds if not store.path(seed).exists()]
        if missing:
            _log(out, {"rendering": len(missing)})
        for seed in missing:
            store.render(seed)
    workers = _start_render_workers(store, names, seeds, args.render_workers)
    budget_s = args.max_minutes * 60.0
    data = batches(store, seeds, args.batch, step, input_hw, args.seed, zoom_share=args.zoom_share,
                   workers=args.loader_workers, pin_memory=device.type == "cuda",
                   real=real.frames if real else None, real_share=real.share if real else 0.0)
    model.train()
    start, last_save, ema_loss = time.time() - elapsed, time.time(), None

    def export_now() -> None:
        _export(args, ema, names, input_hw, len(store.available(seeds)), step, time.time() - start, run)

    periodic = PeriodicExport(args.export_minutes, export_now if args.export else None)
    while True:
        elapsed = time.time() - start
        progress = max(step / args.steps, elapsed / budget_s)
        if progress >= 1.0:
            break
        lr = args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
        lr *= min(1.0, (step + 1) / 300)  # warm-up
        for group in opt.param_groups:
            group["lr"] = lr
        parts = train_step(model, loss_fn, opt, *next(data), device, args.amp)
        ema.update(model)
        step += 1
        ema_loss = parts if ema_loss is None else 0.98 * ema_loss + 0.02 * parts
        if step % 25 == 0:
            _log(out, {"step": step, "frames": len(store.available(seeds)), "elapsed_s": round(elapsed, 1), "lr": round(lr, 6),
                       "box": round(float(ema_loss[0]), 4), "obj": round(float(ema_loss[1]), 4),
                       "cls": round(float(ema_loss[2]), 4), "s_per_step": round(elapsed / max(step, 1), 3)})
        if time.time() - last_save > args.save_every_min * 60:
            _save(ckpt_path, model, opt, ema, step, time.time() - start, run)
            last_save = time.time()
            if periodic.due():
                _log(out, {"exported": args.export, "step": step})
    for worker in workers:
        worker.terminate()
    del data  # stops the loader workers
    _save(ckpt_path, model, opt, ema, step, time.time() - start, run)
    _log(out, {"done": True, "step": step, "elapsed_s": round(time.time() - start, 1)})
    if args.export:
        _export(args, ema, names, input_hw, len(store.available(seeds)), step, time.time() - start, run)
    return ckpt_path


def _export(args: argparse.Namespace, ema: "ModelEMA", names: Sequence[str], input_hw: tuple[int, int], frames: int,
            step: int, elapsed_s: float, run: dict) -> None:
    """The EMA weights as a bundle at --export, with how far the run had come (the end, or a periodic export)."""
    from perception_nodes.detection.detector import save_bundle

    save_bundle(args.export, ema.ema, names, args.class_set, (args.infer_h, args.infer_w),
                {"train": {"steps": step, "batch": args.batch, "seed": args.seed, "crop_hw": list(input_hw),
                           "frames": frames, "minutes": round(elapsed_s / 60, 1), **run}})


def _run_record(real: real_data.RealData | None, init: dict | None) -> dict:
    """What a run records beside its weights (only what it has: synthetic-only checkpoints stay as they were)."""
    return {**({"real_data": real.record()} if real is not None else {}), **({"init": init} if init else {})}


def _recorded_run(path: Path) -> dict:
    """The real_data / init record of a _save checkpoint ({} for one saved without them)."""
    ck = torch.load(path, map_location="cpu", weights_only=True)
    return {k: ck[k] for k in ("real_data", "init") if k in ck}


def _load_init(path: Path, model: YOLOv5, names: Sequence[str], args: argparse.Namespace) -> dict:
    """Load a save_bundle file into model (strictly); refuse another class set or network size.

    Returns its provenance for the checkpoint and the exported meta."""
    from perception_nodes.detection.detector import WeightsError, read_weights, strict_load_report

    try:
        info = read_weights(path)
    except (FileNotFoundError, WeightsError) as error:
        raise ValueError(f"--init-weights: {error}") from None
    if info["names"] is None or list(info["names"]) != list(names):
        raise ValueError(f"--init-weights {path}: its classes {info['names']} are not those of --class-set "
                         f"{args.class_set} {list(names)} (a bundle of the same class set is needed)")
    problems = strict_load_report(model, info["state_dict"])
    if problems:
        raise ValueError(f"--init-weights {path} (depth {info['depth']}, width {info['width']}) does not fit this "
                         f"network (--size {args.size} --width {args.width}: depth {model.depth_multiple}, width "
                         f"{model.width_multiple}); {len(problems)} problem(s): " + "; ".join(problems[:3]))
    model.load_state_dict(info["state_dict"], strict=True)
    return {"from": str(path), "train": info["meta"].get("train", {})}


def bench_training(store: FrameStore, seeds: Sequence[int], loader_workers: Sequence[int], steps: int,
                   rounds: int = 2, warmup: int = 5, device: str = "cpu", amp: bool = False, batch: int = 8,
                   width: float | None = 0.1875, input_hw: tuple[int, int] = (256, 448), zoom_share: float = 0.25,
                   seed: int = 0) -> list[dict]:
    """Time training steps (batch making + optimiser step) with each loader worker count, alternated.

    Renders the seeds missing from the store first. Per round and worker count: `warmup` untimed steps
    (worker start-up), then `steps` timed ones. Returns one record per (round, workers).
    """
    torch_device = resolve_device(device)
    for s in seeds:
        store.render(int(s))
    torch.manual_seed(seed)
    model = YOLOv5(nc=len(store.names), size="n", width_multiple=width).to(torch_device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    loss_fn = YoloLoss(model, input_hw)
    records = []
    for round_ in range(rounds):
        for workers in loader_workers:
            data = batches(store, seeds, batch, 0, input_hw, seed, zoom_share=zoom_share, workers=workers,
                           pin_memory=torch_device.type == "cuda")
            for _ in range(warmup):
                train_step(model, loss_fn, opt, *next(data), torch_device, amp)
            _synchronize(torch_device)
            waited, start = 0.0, time.perf_counter()
            for _ in range(steps):
                t = time.perf_counter()
                images, targets = next(data)
                waited += time.perf_counter() - t
                train_step(model, loss_fn, opt, images, targets, torch_device, amp)
            _synchronize(torch_device)
            total = time.perf_counter() - start
            del data  # stops this configuration's workers before the next one starts
            records.append({"round": round_, "loader_workers": workers, "steps": steps, "batch": batch,
                            "ms_per_step": 1e3 * total / steps, "data_wait_ms_per_step": 1e3 * waited / steps,
                            "crops_per_s": steps * batch / total})
    return records


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


# ----------------------------------------------------------------------------- sign-type classifier
def sign_crops_from_frames(store: FrameStore, seeds: Sequence[int]) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(frame image, sign box, SIGN_* type) for every sign in the cached frames."""
    items = []
    for seed in seeds:
        image, boxes, labels = store.load(seed)
        for box, label in zip(boxes, labels):
            name = store.names[int(label)]
            if name in classes.SIGN_CLASSES:
                items.append((image, box, classes.SIGN_NAMES.index(name)))
    return items


def synthetic_sign_crop(background: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """A renderer sign texture at a random world size and light level, on a patch of a frame."""
    from perception_nodes.detection.signs import crop_sign
    from perception_nodes.synth import textures

    sign_type = int(rng.integers(1, classes.NUM_SIGN_TYPES + 1))
    tex, alpha = textures.sign_texture(sign_type)
    size = float(np.exp(rng.uniform(np.log(5), np.log(48))))
    tw, th = max(int(round(size * rng.uniform(0.8, 1.0))), 3), max(int(round(size)), 3)
    side = int(3 * max(tw, th))
    h, w = background.shape[:2]
    y, x = int(rng.integers(0, h - side)), int(rng.integers(0, w - side))
    patch = background[y:y + side, x:x + side].astype(np.float32).copy()
    px, py = (side - tw) // 2, (side - th) // 2
    face = cv2.resize(tex, (tw, th), interpolation=cv2.INTER_AREA).astype(np.float32) * rng.uniform(0.2, 1.1)
    a = cv2.resize(alpha, (tw, th), interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255.0
    region = patch[py:py + th, px:px + tw]
    patch[py:py + th, px:px + tw] = region * (1 - a) + face * a
    patch = (patch + rng.normal(0, rng.uniform(0, 6), patch.shape)).clip(0, 255).astype(np.uint8)
    box = _jitter_box(np.array([px, py, px + tw, py + th], np.float32), rng)
    return crop_sign(patch, box), sign_type


def _jitter_box(box: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Detector-like box noise: centre shift up to 12 %, size change up to 15 %."""
    w, h = box[2] - box[0], box[3] - box[1]
    cx, cy = (box[0] + box[2]) / 2 + rng.uniform(-0.12, 0.12) * w, (box[1] + box[3]) / 2 + rng.uniform(-0.12, 0.12) * h
    w, h = w * rng.uniform(0.85, 1.15), h * rng.uniform(0.85, 1.15)
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


def train_sign_classifier(args: argparse.Namespace) -> Path:
    """Train models.sign_type.SignTypeNet on rendered sign crops + renderer-texture crops."""
    from perception_nodes.detection.signs import crop_sign, crops_to_tensor, save_sign_classifier
    from perception_nodes.models.sign_type import SignTypeNet

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = FrameStore(Path(args.frames_dir), classes.ALL_CLASSES)
    seeds = store.available(range(args.seed_base, args.seed_base + args.train_scenes))
    n_val = max(len(seeds) // 10, 1)
    train_items = sign_crops_from_frames(store, seeds[n_val:])
    val_items = sign_crops_from_frames(store, seeds[:n_val])
    backgrounds = [store.load(s)[0] for s in seeds[n_val:n_val + 40]]
    _log(out, {"sign_crops_train": len(train_items), "sign_crops_val": len(val_items)})
    model = SignTypeNet(width=args.sign_width)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    start = time.time()
    budget = args.max_minutes * 60
    step = 0
    while step < args.steps and time.time() - start < budget:
        progress = max(step / args.steps, (time.time() - start) / budget)
        for group in opt.param_groups:
            group["lr"] = args.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress)))
        crops, types = [], []
        for _ in range(args.batch):
            if train_items and rng.random() < 0.5:
                image, box, sign_type = train_items[int(rng.integers(len(train_items)))]
                crop = crop_sign(image, _jitter_box(box, rng))
            else:
                crop, sign_type = synthetic_sign_crop(backgrounds[int(rng.integers(len(backgrounds)))], rng)
            crops.append(augment(crop, rng))
            types.append(sign_type - 1)
        logits = model.train()(crops_to_tensor(np.stack(crops)))
        loss = nn.functional.cross_entropy(logits, torch.tensor(types), label_smoothing=0.05)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % 100 == 0:
            _log(out, {"step": step, "loss": round(loss.item(), 4), "elapsed_s": round(time.time() - start, 1),
                       **_sign_val(model, val_items)})
    figures = {"step": step, "minutes": round((time.time() - start) / 60, 1), **_sign_val(model, val_items)}
    _log(out, {"done": True, **figures})
    save_sign_classifier(args.export or out / "sign_classifier.pt", model, args.sign_width,
                         {"train": {"seed": args.seed, "batch": args.batch, **figures}})
    return out


@torch.no_grad()
def _sign_val(model: nn.Module, items: list) -> dict:
    """Accuracy on rendered val crops (exact GT boxes), overall and for boxes >= 12 px tall."""
    from perception_nodes.detection.signs import crop_sign, crops_to_tensor

    if not items:
        return {}
    crops = np.stack([crop_sign(image, box) for image, box, _ in items])
    pred = model.eval()(crops_to_tensor(crops)).argmax(1).numpy() + 1
    truth = np.array([t for _, _, t in items])
    tall = np.array([box[3] - box[1] >= 12 for _, box, _ in items])
    return {"val_acc": round(float((pred == truth).mean()), 4),
            "val_acc_12px": round(float((pred[tall] == truth[tall]).mean()), 4) if tall.any() else None,
            "val_n": len(items), "val_n_12px": int(tall.sum())}


def _start_render_workers(store: FrameStore, names: Sequence[str], seeds: Sequence[int], n: int) -> list:
    import multiprocessing as mp

    todo = [s for s in seeds if not store.path(s).exists()]
    ctx = mp.get_context("spawn")  # a clean interpreter: no torch threads inherited from the trainer
    workers = [ctx.Process(target=render_worker, args=(str(store.root), list(names), todo[i::n], 1, store.variety),
                           daemon=True) for i in range(n) if todo]
    for worker in workers:
        worker.start()
    return workers


def _save(path: Path, model: nn.Module, opt: torch.optim.Optimizer, ema: ModelEMA, step: int,
          elapsed: float, run: dict | None = None) -> None:
    """run: the run's real_data / init record (plain values), kept beside the weights when given."""
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "ema": ema.ema.state_dict(),
                "ema_updates": ema.updates, "step": step, "elapsed_s": elapsed, **(run or {})}, tmp)
    tmp.replace(path)  # atomic: a kill mid-save never corrupts the resumable checkpoint


def _resume(path: Path, model: nn.Module, opt: torch.optim.Optimizer, ema: ModelEMA) -> tuple[int, float]:
    """Load a _save checkpoint at path into model, optimiser and EMA; (step, seconds trained), (0, 0.0)
    without one."""
    if not path.exists():
        return 0, 0.0
    ck = torch.load(path, map_location="cpu", weights_only=True)
    model.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    ema.ema.load_state_dict(ck["ema"])
    ema.updates = ck["ema_updates"]
    return ck["step"], ck["elapsed_s"]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    (train_sign_classifier if args.task == "sign-classifier" else train)(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
