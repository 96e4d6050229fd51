"""Train YOLOv5 on the synthetic world (rendered on the fly): seeded, resumable, time-boxed.

Loss = upstream yolov5 ComputeLoss (v6/v7): CIoU box loss, BCE objectness (target = IoU)
with level balance 4 / 1 / 0.4, BCE class; targets matched to anchors whose w/h ratio is
within 4.0, each also assigned to the 2 nearest neighbour cells (offset 0.5).

    python -m perception_nodes.training.train_detector --out runs/detector --max-minutes 60
"""
from __future__ import annotations

import argparse
import json
import math
import random
import time
from copy import deepcopy
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from torch import nn

from perception_nodes import classes
from perception_nodes.detection.letterbox import boxes_to_input, letterbox
from perception_nodes.models.yolov5 import YOLOv5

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
        lbox, lobj, lcls = (torch.zeros(()) for _ in range(3))
        tcls, tbox, indices, anchors = self.build_targets(preds, targets)
        for i, pi in enumerate(preds):
            b, a, gj, gi = indices[i]
            tobj = torch.zeros(pi.shape[:4], dtype=pi.dtype)
            if b.shape[0]:
                ps = pi[b, a, gj, gi]
                pxy = ps[:, :2].sigmoid() * 2 - 0.5
                pwh = (ps[:, 2:4].sigmoid() * 2) ** 2 * anchors[i]
                iou = bbox_ciou(torch.cat((pxy, pwh), 1), tbox[i])
                lbox = lbox + (1.0 - iou).mean()
                tobj[b, a, gj, gi] = iou.detach().clamp(0).to(tobj.dtype)
                if self.nc > 1:
                    t = torch.zeros_like(ps[:, 5:])
                    t[torch.arange(len(b)), tcls[i]] = 1.0
                    lcls = lcls + self.bce(ps[:, 5:], t)
            lobj = lobj + self.bce(pi[..., 4], tobj) * self.hyp["balance"][i]
        bs = preds[0].shape[0]
        parts = torch.stack((lbox * self.box_gain, lobj * self.obj_gain, lcls * self.cls_gain))
        return parts.sum() * bs, parts.detach()

    def build_targets(self, preds: list[torch.Tensor], targets: torch.Tensor):
        na, nt = self.na, targets.shape[0]
        tcls, tbox, indices, anch = [], [], [], []
        gain = torch.ones(7)
        ai = torch.arange(na, dtype=torch.float32).view(na, 1).repeat(1, nt)
        targets = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)  # (na, nt, 7)
        g = 0.5
        off = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], dtype=torch.float32) * g
        for i in range(self.nl):
            anchors, shape = self.anchors[i], preds[i].shape
            gain[2:6] = torch.tensor(shape, dtype=torch.float32)[[3, 2, 3, 2]]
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


def render_sample(seed: int, render_wh: tuple[int, int], input_hw: tuple[int, int],
                  names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """One synthetic scene -> (letterboxed CHW RGB uint8 image, targets (n,5) [cls, x, y, w, h] norm)."""
    from perception_nodes.synth import CameraModel, render_scene

    frame = render_scene(seed, camera=CameraModel().scaled(*render_wh))
    image, info = letterbox(frame.image, input_hw, auto=False)
    boxes, labels = frame_targets(frame.objects, names, min_px=2.0 * render_wh[0] / 1280)
    boxes = boxes_to_input(boxes, info)
    h, w = input_hw
    xywh = np.stack(((boxes[:, 0] + boxes[:, 2]) / 2 / w, (boxes[:, 1] + boxes[:, 3]) / 2 / h,
                     (boxes[:, 2] - boxes[:, 0]) / w, (boxes[:, 3] - boxes[:, 1]) / h), 1)
    targets = np.concatenate((labels[:, None].astype(np.float32), xywh), 1)
    return np.ascontiguousarray(image[:, :, ::-1].transpose(2, 0, 1)), targets


def augment(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Mild photometric jitter (brightness / contrast); geometry untouched (signs are chiral)."""
    gain = rng.uniform(0.75, 1.25)
    bias = rng.uniform(-20, 20)
    return np.clip(image.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)


class SampleCache:
    """Rendered samples kept on disk (one .npz per seed), so later epochs skip rendering."""

    def __init__(self, root: Path, render_wh: tuple[int, int], input_hw: tuple[int, int],
                 names: Sequence[str]) -> None:
        self.root, self.render_wh, self.input_hw, self.names = root, render_wh, input_hw, names
        root.mkdir(parents=True, exist_ok=True)

    def get(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        path = self.root / f"{seed}.npz"
        if path.exists():
            data = np.load(path)
            return data["image"], data["targets"]
        image, targets = render_sample(seed, self.render_wh, self.input_hw, self.names)
        np.savez(path, image=image, targets=targets)
        return image, targets


def batches(cache: SampleCache, seeds: Sequence[int], batch: int, step: int,
            rng_seed: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Deterministic batches from `step` on: epoch order is a seeded permutation."""
    n = len(seeds)
    while True:
        epoch, pos = divmod(step * batch, n)
        order = np.random.default_rng(rng_seed + epoch).permutation(n)
        rng = np.random.default_rng(rng_seed * 1000003 + step)
        images, targets = [], []
        for k in range(batch):
            idx = order[(pos + k) % n]
            image, t = cache.get(int(seeds[idx]))
            images.append(augment(image, rng))
            targets.append(np.concatenate((np.full((len(t), 1), k, np.float32), t), 1))
        yield (torch.from_numpy(np.stack(images)).float().div_(255.0),
               torch.from_numpy(np.concatenate(targets)).reshape(-1, 6))
        step += 1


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


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/detector", help="run folder (checkpoints, log, cache)")
    p.add_argument("--class-set", default="all", choices=sorted(classes.CLASS_SETS))
    p.add_argument("--size", default="n", help="yolov5 size n/s/m (depth, width multiples)")
    p.add_argument("--width", type=float, default=None, help="override width multiple (smaller = faster)")
    p.add_argument("--input-w", type=int, default=640)
    p.add_argument("--input-h", type=int, default=384)
    p.add_argument("--render-w", type=int, default=640, help="synthetic camera width (scaled from 1280x720)")
    p.add_argument("--train-scenes", type=int, default=4000, help="distinct training seeds (cached)")
    p.add_argument("--seed-base", type=int, default=0, help="first training scene seed (train split)")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--steps", type=int, default=100000, help="planned steps (cosine schedule length)")
    p.add_argument("--max-minutes", type=float, default=60.0, help="stop (and save) after this long")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save-every-min", type=float, default=3.0)
    p.add_argument("--export", default=None, help="write the EMA weights bundle (fp16) here at the end")
    return p.parse_args(argv)


def _log(out: Path, record: dict) -> None:
    with open(out / "log.jsonl", "a") as f:
        f.write(json.dumps(record) + "\n")
    print(json.dumps(record), flush=True)


def train(args: argparse.Namespace) -> Path:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = classes.CLASS_SETS[args.class_set]
    input_hw = (args.input_h, args.input_w)
    render_wh = (args.render_w, int(round(args.render_w * 720 / 1280)))
    model = YOLOv5(nc=len(names), size=args.size, width_multiple=args.width)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    ema = ModelEMA(model)
    step, elapsed = 0, 0.0
    ckpt_path = out / "last.pt"
    if ckpt_path.exists():  # resume: weights, optimiser, EMA, step and time spent so far
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        ema.ema.load_state_dict(ck["ema"])
        ema.updates, step, elapsed = ck["ema_updates"], ck["step"], ck["elapsed_s"]
        _log(out, {"resumed": True, "step": step, "elapsed_s": elapsed})
    loss_fn = YoloLoss(model, input_hw)
    cache = SampleCache(out / "cache" / f"{render_wh[0]}x{render_wh[1]}_{input_hw[1]}x{input_hw[0]}",
                        render_wh, input_hw, names)
    seeds = list(range(args.seed_base, args.seed_base + args.train_scenes))
    budget_s = args.max_minutes * 60.0
    data = batches(cache, seeds, args.batch, step, args.seed)
    model.train()
    start, last_save, ema_loss = time.time() - elapsed, time.time(), None
    while True:
        elapsed = time.time() - start
        progress = max(step / args.steps, elapsed / budget_s)
        if progress >= 1.0:
            break
        lr = args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
        lr *= min(1.0, (step + 1) / 300)  # warm-up
        for group in opt.param_groups:
            group["lr"] = lr
        images, targets = next(data)
        loss, parts = loss_fn(model(images), targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        ema.update(model)
        step += 1
        ema_loss = parts if ema_loss is None else 0.98 * ema_loss + 0.02 * parts
        if step % 25 == 0:
            _log(out, {"step": step, "elapsed_s": round(elapsed, 1), "lr": round(lr, 6),
                       "box": round(float(ema_loss[0]), 4), "obj": round(float(ema_loss[1]), 4),
                       "cls": round(float(ema_loss[2]), 4), "s_per_step": round(elapsed / max(step, 1), 3)})
        if time.time() - last_save > args.save_every_min * 60:
            _save(ckpt_path, model, opt, ema, step, time.time() - start)
            last_save = time.time()
    _save(ckpt_path, model, opt, ema, step, time.time() - start)
    _log(out, {"done": True, "step": step, "elapsed_s": round(time.time() - start, 1)})
    if args.export:
        from perception_nodes.detection.detector import save_bundle

        save_bundle(args.export, ema.ema, names, args.class_set, input_hw,
                    {"train": {"steps": step, "batch": args.batch, "seed": args.seed,
                               "train_scenes": args.train_scenes, "render_wh": list(render_wh),
                               "minutes": round((time.time() - start) / 60, 1)}})
    return ckpt_path


def _save(path: Path, model: nn.Module, opt: torch.optim.Optimizer, ema: ModelEMA, step: int,
          elapsed: float) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "ema": ema.ema.state_dict(),
                "ema_updates": ema.updates, "step": step, "elapsed_s": elapsed}, tmp)
    tmp.replace(path)  # atomic: a kill mid-save never corrupts the resumable checkpoint


def main(argv: Sequence[str] | None = None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
