"""Train a box refiner (models.box_refiner.RefinerNet) for pedestrians or signs on the detector's own candidates.

    python -m perception_nodes.training.train_refiner --category pedestrian --out runs/refiner_pedestrian \\
        --scenes 1200 --max-minutes 30 --export perception_nodes/weights/refiner_pedestrian.pt

Data: synthetic-world train scenes (seeds --seed-base ..), each rendered at 1280x720 and run
through the detectors as configured in config/detection_node.yaml (bundled detector, all passes)
with the category's threshold lowered to --candidate-conf. Every candidate of the category they
give, and every labelled object of it, is cached with its neighbourhood (candidates/SEED.npz):
- a candidate's target is the labelled object it overlaps most (none: a background box);
- labelled objects give extra samples, their boxes jittered like a detector's.
Each batch: 70 % candidates, 30 % jittered labelled objects, brightness / contrast jitter.
Loss: BCE of the score towards the IoU of the re-fitted box (YOLOv5's objectness target), smooth
L1 on the deltas of boxes with IoU >= --fit-iou. EMA of the weights is exported. Validation
candidates (val seeds 1,000,000..) are logged (`validate`). Seeded, resumable (last.pt), time-boxed (--max-minutes).
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from perception_nodes.detection.letterbox import padded_window
from perception_nodes.detection.refiner import (
    CROP_HW, crop_candidate, crop_region, decode_deltas, encode_deltas, save_refiner)
from perception_nodes.detection.signs import crops_to_tensor
from perception_nodes.models.box_refiner import WINDOW_HEIGHTS, RefinerNet
from perception_nodes.training.run_args import add_run_arguments
from perception_nodes.training.train_detector import ModelEMA, _log, _resume, _save, augment

CONTEXT = 2.0        # a cached neighbourhood is this many default (WINDOW_HEIGHTS) crop windows wide and tall
VAL_SEED = 1_000_000
MIN_LABELLED_PX = 8  # labelled objects shorter than this are neither targets nor extra samples


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--category", choices=tuple(CROP_HW), default="pedestrian")
    add_run_arguments(p, out="runs/refiner_pedestrian", batch=128, lr=2e-3, steps=6000, max_minutes=40.0,
                      helps={"out": "run folder (candidate cache, checkpoint, log)",
                             "export": "write the EMA weights bundle (fp16) here at the end"})
    p.add_argument("--scenes", type=int, default=1200, help="train scenes to collect candidates from")
    p.add_argument("--seed-base", type=int, default=0, help="first train scene seed")
    p.add_argument("--val-scenes", type=int, default=60, help="val scenes (seeds 1,000,000..) for the log")
    p.add_argument("--candidate-conf", type=float, default=0.05, help="detector score of a candidate")
    p.add_argument("--detector-weights", default="", help="YOLOv5 weights whose candidates to learn from "
                   "(default: the node's, config/detection_node.yaml); the candidates are cached in --out, so use "
                   "a new --out for other weights")
    p.add_argument("--fit-iou", type=float, default=0.2, help="boxes overlapping their object this much "
                   "learn to re-fit onto it")
    p.add_argument("--width", type=int, default=16, help="network base width")
    p.add_argument("--window-heights", type=float, default=WINDOW_HEIGHTS,
                   help="crop window height in box heights (at most 2: the cached neighbourhoods are 3)")
    p.add_argument("--box-weight", type=float, default=2.0)
    p.add_argument("--score-power", type=float, default=1.0, help="stored in the export: the pipeline's score is "
                   "p ** power * detector score ** (1 - power); choose it on val scenes, then run the same command "
                   "again with it (a finished run only exports)")
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- candidates
def candidate_detectors(category: str, candidate_conf: float, detector_weights: str = ""):
    """The node's default detectors, their threshold for `category` lowered to candidate_conf as the
    pipeline hands a refiner its candidates, no refiner (with the sign classifier's score merging)."""
    from perception_nodes.detection.detector import (
        hand_over, model_specs, pipeline_from_params, set_detector_thresholds)
    from perception_nodes.params import load_defaults

    p = load_defaults("detection_node")
    p.update({"weights": detector_weights or p["weights"], "light_classifier": False,
              **{f"{c}_refiner": False for c in CROP_HW}})
    pipeline, _ = pipeline_from_params(p)
    set_detector_thresholds(pipeline.detectors, hand_over(model_specs(p), category, candidate_conf))
    return pipeline.detectors


def neighbourhood(image: np.ndarray, box: np.ndarray, crop_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(patch around the box's crop window, CONTEXT times its size; grey outside the image, origin xy)."""
    xa, ya, xb, yb = crop_region(box, crop_hw)
    cx, cy, hw, hh = (xa + xb) / 2, (ya + yb) / 2, CONTEXT * (xb - xa) / 2, CONTEXT * (yb - ya) / 2
    x0, y0 = int(np.floor(cx - hw)), int(np.floor(cy - hh))
    return padded_window(image, x0, y0, int(np.ceil(cx + hw)), int(np.ceil(cy + hh))), np.array([x0, y0], np.float32)


def frame_items(image: np.ndarray, objects: np.ndarray, cand_boxes: np.ndarray, cand_scores: np.ndarray,
                crop_hw: tuple[int, int]) -> list[dict[str, Any]]:
    """Cacheable items of one frame: candidates (score >= 0) and labelled objects (score -1)."""
    from perception_nodes.detection.evaluate import _iou_matrix

    items = []
    boxes = np.concatenate([cand_boxes.reshape(-1, 4), objects.reshape(-1, 4)]).astype(np.float32)
    scores = np.concatenate([cand_scores, -np.ones(len(objects))]).astype(np.float32)
    iou = _iou_matrix(boxes.astype(np.float64), objects.reshape(-1, 4).astype(np.float64))
    for box, score, row in zip(boxes, scores, iou):
        target = objects[int(row.argmax())] if len(objects) else np.full(4, np.nan, np.float32)
        patch, origin = neighbourhood(image, box, crop_hw)
        items.append({"patch": patch, "box": box - np.tile(origin, 2), "target": target - np.tile(origin, 2),
                      "score": float(score)})
    return items


def collect(out: Path, seeds: Sequence[int], category: str, candidate_conf: float,
            detector_weights: str = "") -> list[dict[str, Any]]:
    """Items of the given scenes, from out/candidates/SEED.npz or made (and cached) now."""
    from perception_nodes.detection.detector import Detections, of_category
    from perception_nodes.synth import CameraModel, render_scene

    cache = out / "candidates"
    cache.mkdir(parents=True, exist_ok=True)
    detectors, camera, items, made, t0 = None, CameraModel(), [], 0, time.time()
    for seed in seeds:
        path = cache / f"{seed}.npz"
        if not path.exists():
            detectors = detectors or candidate_detectors(category, candidate_conf, detector_weights)
            frame = render_scene(seed, camera=camera)
            dets = Detections.concat([d(frame.image) for d in detectors])
            mine = np.array([of_category(n, category) for n in dets.labels], bool)
            gt = np.array([o.box for o in frame.objects if of_category(o.label, category)], np.float32).reshape(-1, 4)
            gt = gt[gt[:, 3] - gt[:, 1] >= MIN_LABELLED_PX]
            _save_items(path, frame_items(frame.image, gt, dets.boxes[mine], dets.scores[mine], CROP_HW[category]))
            made += 1
            if made % 100 == 0:
                print(f"  candidates: {made} scenes rendered and detected ({time.time() - t0:.0f} s)", flush=True)
        items += _load_items(path)
    return items


def _save_items(path: Path, items: list[dict[str, Any]]) -> None:
    tmp = path.with_name(path.stem + ".tmp.npz")
    arrays = {"box": np.array([i["box"] for i in items], np.float32).reshape(-1, 4),
              "target": np.array([i["target"] for i in items], np.float32).reshape(-1, 4),
              "score": np.array([i["score"] for i in items], np.float32)}
    arrays.update({f"patch{k}": i["patch"] for k, i in enumerate(items)})
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _load_items(path: Path) -> list[dict[str, Any]]:
    with np.load(path) as z:
        return [{"patch": z[f"patch{k}"], "box": z["box"][k], "target": z["target"][k], "score": float(z["score"][k])}
                for k in range(len(z["score"]))]


# ----------------------------------------------------------------------------- samples
def paired_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of a[i] with b[i] (N x 4 xyxy each); 0 where b has no box (NaN)."""
    w = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    h = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = w * h
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.nan_to_num(inter / np.maximum(union, 1e-9), nan=0.0)


def jitter(box: np.ndarray, rng: np.random.Generator, shift: float, scale: float) -> np.ndarray:
    """Box moved by up to `shift` of its height and resized by up to e^+-scale per side."""
    w, h = box[2] - box[0], box[3] - box[1]
    cx, cy = (box[0] + box[2]) / 2 + rng.uniform(-shift, shift) * h, (box[1] + box[3]) / 2 + rng.uniform(-shift, shift) * h
    w, h = w * math.exp(rng.uniform(-scale, scale)), h * math.exp(rng.uniform(-scale, scale))
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


def make_batch(candidates: list, labelled: list, batch: int, rng: np.random.Generator, crop_hw: tuple[int, int],
               window_heights: float = WINDOW_HEIGHTS) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """(crops, their boxes N x 4, the boxes of their objects N x 4, NaN for none), patch coordinates."""
    crops, boxes, targets = [], [], []
    for _ in range(batch):
        if labelled and rng.random() < 0.3:
            item = labelled[int(rng.integers(len(labelled)))]
            box = jitter(item["target"], rng, 0.15, 0.25)
        else:
            item = candidates[int(rng.integers(len(candidates)))]
            box = jitter(item["box"], rng, 0.03, 0.05)
        boxes.append(box)
        targets.append(item["target"])
        crops.append(augment(crop_candidate(item["patch"], box, crop_hw, window_heights), rng))
    return crops_to_tensor(np.stack(crops)), np.stack(boxes), np.stack(targets)


def loss_of(out: torch.Tensor, boxes: np.ndarray, targets: np.ndarray, fit_iou: float,
            box_weight: float) -> tuple[torch.Tensor, float, float]:
    """Score: BCE towards the IoU of the re-fitted box with its object (0 for none), as YOLOv5's
    objectness, so a score ranks boxes by how well they fit; box: smooth L1 on the deltas of the
    boxes with IoU >= fit_iou."""
    refit = decode_deltas(boxes, out[:, 1:].detach().numpy())
    score_target = torch.from_numpy(paired_iou(refit, targets).astype(np.float32))
    cls = nn.functional.binary_cross_entropy_with_logits(out[:, 0], score_target)
    fit = torch.from_numpy(paired_iou(boxes, targets) >= fit_iou)
    if fit.any():
        deltas = torch.from_numpy(encode_deltas(boxes[fit.numpy()], targets[fit.numpy()]))
        box = nn.functional.smooth_l1_loss(out[fit, 1:], deltas, beta=0.05)
    else:
        box = out.sum() * 0.0
    return cls + box_weight * box, float(cls.detach()), float(box.detach())


@torch.no_grad()
def validate(model: nn.Module, items: list) -> dict[str, float]:
    """On val candidates: how often score >= 0.5 agrees with re-fitted IoU >= 0.5, and the share of
    candidates with IoU >= 0.3 whose box reaches IoU 0.5 before / after re-fitting."""
    cands = [i for i in items if i["score"] >= 0]
    if not cands:
        return {}
    boxes, targets = np.stack([i["box"] for i in cands]), np.stack([i["target"] for i in cands])
    crops = [crop_candidate(i["patch"], i["box"], model.crop_hw, model.window_heights) for i in cands]
    out = model.eval()(crops_to_tensor(np.stack(crops))).numpy()
    before, after = paired_iou(boxes, targets), paired_iou(decode_deltas(boxes, out[:, 1:]), targets)
    near = before >= 0.3
    return {"val_agree": round(float(((out[:, 0] > 0) == (after >= 0.5)).mean()), 4), "val_near": int(near.sum()),
            "val_iou50_before": round(float((before[near] >= 0.5).mean()), 4),
            "val_iou50_after": round(float((after[near] >= 0.5).mean()), 4)}


# ----------------------------------------------------------------------------- training
def train(args: argparse.Namespace) -> Path:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    items = collect(out, range(args.seed_base, args.seed_base + args.scenes), args.category, args.candidate_conf,
                    args.detector_weights)
    val_items = collect(out, range(VAL_SEED, VAL_SEED + args.val_scenes), args.category, args.candidate_conf,
                        args.detector_weights)
    candidates = [i for i in items if i["score"] >= 0]
    labelled = [i for i in items if i["score"] < 0]
    if not candidates:
        raise SystemExit(f"no {args.category} candidates in scenes {args.seed_base}..: nothing to train on")
    crop_hw = CROP_HW[args.category]
    model = RefinerNet(args.width, crop_hw, args.window_heights)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    ema = ModelEMA(model, decay=0.999, tau=200)
    ckpt_path = out / "last.pt"
    resumed = ckpt_path.exists()
    step, elapsed = _resume(ckpt_path, model, opt, ema)
    if resumed:
        _log(out, {"resumed": True, "step": step, "elapsed_s": elapsed})
    else:
        _log(out, {"candidates": len(candidates), "labelled": len(labelled), "val_items": len(val_items)})
    budget_s = args.max_minutes * 60.0
    start, last_save = time.time() - elapsed, time.time()
    while True:
        elapsed = time.time() - start
        progress = max(step / args.steps, elapsed / budget_s) if budget_s > 0 else 1.0
        if progress >= 1.0:
            break
        lr = args.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress))) * min(1.0, (step + 1) / 100)
        for group in opt.param_groups:
            group["lr"] = lr
        rng = np.random.default_rng([args.seed, step])  # per step: a resumed run draws what it would have
        crops, boxes, targets = make_batch(candidates, labelled, args.batch, rng, crop_hw, args.window_heights)
        loss, cls, box = loss_of(model.train()(crops), boxes, targets, args.fit_iou, args.box_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ema.update(model)
        step += 1
        if step % 250 == 0:
            _log(out, {"step": step, "elapsed_s": round(elapsed, 1), "lr": round(lr, 6), "cls": round(cls, 4),
                       "box": round(box, 4), **validate(ema.ema, val_items)})
        if time.time() - last_save > 300:
            _save(ckpt_path, model, opt, ema, step, time.time() - start)
            last_save = time.time()
    _save(ckpt_path, model, opt, ema, step, time.time() - start)
    figures = {"step": step, "minutes": round((time.time() - start) / 60, 1),
               **validate(ema.ema, val_items)}
    _log(out, {"done": True, **figures})
    if args.export:
        save_refiner(args.export, ema.ema, args.category,
                     {"score_power": args.score_power, "train": {"seed": args.seed, "batch": args.batch, "scenes": args.scenes,
                                "seed_base": args.seed_base, "candidate_conf": args.candidate_conf,
                                "candidates": len(candidates), "labelled": len(labelled),
                                **figures}})
    return ckpt_path


def main(argv: Sequence[str] | None = None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
