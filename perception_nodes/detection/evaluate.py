"""`perception eval detection`: run the pipeline on synthetic test scenes and score it.

Rows as the paper: vehicles, pedestrians, traffic lights (correct only with the right colour),
signs (pooled over the 15 types, correct only with the right type); precision, recall, F1,
accuracy = TP / (TP + FP + FN) at IoU 0.5 (perception_nodes.metrics), plus mAP50 over the
detector classes.

Evaluable ground truth: the world labels everything with >= 4 visible pixels, down to 2-px
lights 200 m away. As in KITTI's difficulty levels and "don't care" regions, a GT box shorter than
`min_height` px, more than `max_occlusion` hidden or more than `max_truncation` outside the image
(KITTI "hard": 0.5) is ignored: it is no FN, and a prediction on it is no FP.
"On it" is the Caltech / CityPersons pedestrian protocol's rule for ignored boxes: at least half of
the prediction's area inside the ignored box (same category). The ground-truth box of a hidden object
is its whole silhouette, so a box on the visible part of a person two-thirds behind a car overlaps it
by IoU ~0.3 but lies wholly inside it. `min_height=0, max_occlusion=1, max_truncation=1` scores every
labelled object.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from perception_nodes import classes, metrics
from perception_nodes.datasets.types import DONT_CARE
from perception_nodes.metrics import GTBox, PredBox

ROWS = {"vehicle": "vehicles", "pedestrian": "pedestrians", "traffic_light": "lights", "sign": "signs"}
DEFAULT_MIN_HEIGHT = 12.0
DEFAULT_MAX_OCCLUSION = 0.5
DEFAULT_MAX_TRUNCATION = 0.5
IGNORED_OVERLAP = 0.5    # share of a prediction's area inside an ignored GT box that puts it "on" that box
EVERY_CATEGORY = -1      # the category of a don't-care region that ignores predictions of any category
DATASET_MIN_HEIGHT = 25.0  # real datasets: KITTI "moderate"'s 25 px (with occlusion level <= 1, truncation 0.5)


def _row_label(label: str) -> str:
    return "sign" if label in classes.SIGN_CLASSES else label


def _area(boxes: np.ndarray) -> np.ndarray:
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def _intersection_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    return np.clip(rb - lt, 0, None).prod(-1)


def _iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    inter = _intersection_matrix(a, b)
    return inter / np.maximum(_area(a)[:, None] + _area(b)[None, :] - inter, 1e-9)


def ioa_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Share of each box of a (rows) inside each box of b (columns): intersection / area of a."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    return _intersection_matrix(a, b) / np.maximum(_area(a), 1e-9)[:, None]


def split_ignored(objects: Sequence[Any], min_height: float, max_occlusion: float,
                  max_truncation: float = DEFAULT_MAX_TRUNCATION) -> tuple[list, list]:
    """(evaluable, ignored) ground-truth objects."""
    keep, ignore = [], []
    for obj in objects:
        small = obj.box[3] - obj.box[1] < min_height
        hard = obj.occlusion > max_occlusion or obj.truncation > max_truncation
        (ignore if small or hard or obj.label == DONT_CARE else keep).append(obj)
    return keep, ignore


def drop_on_ignored(dets: Any, keep: Sequence[Any], ignore: Sequence[Any]) -> np.ndarray:
    """Mask of predictions to score: those on an ignored GT (at least half inside it) and on no evaluable
    one (IoU >= 0.5) are dropped. A don't-care region of category -1 (KITTI DontCare) covers every category."""
    n = len(dets)
    mask = np.ones(n, bool)
    if not n or not ignore:
        return mask
    cats = dets.categories
    for cat in set(int(c) for c in cats):
        sel = np.flatnonzero(cats == cat)
        ign = np.array([o.box for o in ignore if o.category in (cat, EVERY_CATEGORY)], np.float64).reshape(-1, 4)
        kept = np.array([o.box for o in keep if o.category == cat], np.float64).reshape(-1, 4)
        boxes = dets.boxes[sel].astype(np.float64)
        on_ignored = ioa_matrix(boxes, ign).max(1, initial=0) >= IGNORED_OVERLAP
        on_kept = _iou_matrix(boxes, kept).max(1, initial=0) >= 0.5
        mask[sel[on_ignored & ~on_kept]] = False
    return mask


def frame_records(dets: Any, objects: Sequence[Any], min_height: float, max_occlusion: float,
                  max_truncation: float = DEFAULT_MAX_TRUNCATION):
    """(row GT, row preds, class GT, class preds) as metrics.GTBox / PredBox lists."""

    keep, ignore = split_ignored(objects, min_height, max_occlusion, max_truncation)
    mask = drop_on_ignored(dets, keep, ignore)
    row_gt = [GTBox(tuple(o.box), _row_label(o.label), _attr(o.label, o.sign_type, o.light_state, gt=True))
              for o in keep]
    cls_gt = [GTBox(tuple(o.box), o.label, 0) for o in keep]
    row_pred, cls_pred = [], []
    for i in np.flatnonzero(mask):
        label, box, score = dets.labels[i], tuple(float(v) for v in dets.boxes[i]), float(dets.scores[i])
        attr = _attr(label, classes.sign_type_of_class(label), int(dets.light_states[i]))
        row_pred.append(PredBox(box, _row_label(label), score, attr))
        cls_pred.append(PredBox(box, label, score, 0))
    return row_gt, row_pred, cls_gt, cls_pred


NEAR_MISS_IOU = 0.1   # a box overlapping an object at least this much (below 0.5) is "off" it, not elsewhere


def frame_errors(keep: Sequence[Any], row_gt: Sequence[GTBox], row_pred: Sequence[PredBox], **where: Any
                 ) -> list[dict[str, Any]]:
    """The frame's misses and false positives, one record each (starting with `where`, e.g. the scene),
    with what went wrong.

    keep: the evaluable objects in row_gt's order (split_ignored). A miss is "no box" (nothing of its row
    overlaps it), "box off" (best IoU under 0.5), "wrong colour / type" or "box taken by another object"; a
    false positive is "wrong colour / type", "duplicate" (its object already matched), "box off" or
    "background".
    """
    tp, gt_ok = metrics.match_frame(row_gt, row_pred)
    iou = _iou_matrix(np.array([g.box for g in row_gt], np.float64).reshape(-1, 4),
                      np.array([p.box for p in row_pred], np.float64).reshape(-1, 4))
    iou *= np.array([[g.label == p.label for p in row_pred] for g in row_gt], bool).reshape(iou.shape)
    out = []
    for i, (obj, g) in enumerate(zip(keep, row_gt)):
        if gt_ok[i]:
            continue
        j = int(iou[i].argmax()) if iou.shape[1] else -1
        best = float(iou[i, j]) if j >= 0 else 0.0
        if best < NEAR_MISS_IOU:
            reason = "no box"
        elif best < 0.5:
            reason = "box off"
        else:
            reason = "wrong colour / type" if g.attr is not None and row_pred[j].attr != g.attr \
                else "box taken by another object"
        out.append({**where, "row": ROWS[g.label], "error": "miss", "reason": reason,
                    "box": [round(float(v), 1) for v in g.box], "height": float(g.box[3] - g.box[1]),
                    "occlusion": round(float(obj.occlusion), 3), "truncation": round(float(obj.truncation), 3),
                    "distance_m": round(float(obj.distance_m), 2), "best_iou": round(best, 3),
                    "score": round(float(row_pred[j].score), 3) if best > 0 else None})
    for j, pred in enumerate(row_pred):
        if tp[j]:
            continue
        i = int(iou[:, j].argmax()) if iou.shape[0] else -1
        best = float(iou[i, j]) if i >= 0 else 0.0
        if best >= 0.5:
            reason = ("wrong colour / type" if row_gt[i].attr is not None and pred.attr != row_gt[i].attr
                      else "duplicate")
        else:
            reason = "box off" if best >= NEAR_MISS_IOU else "background"
        out.append({**where, "row": ROWS[pred.label], "error": "false positive", "reason": reason,
                    "box": [round(float(v), 1) for v in pred.box], "height": round(float(pred.box[3] - pred.box[1]), 1),
                    "best_iou": round(best, 3), "score": round(float(pred.score), 3)})
    return out


def error_counts(errors: Sequence[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """{row: {"miss: <reason>" | "false positive: <reason>": count}}, rows in table order."""
    out: dict[str, dict[str, int]] = {name: {} for name in ROWS.values()}
    for e in errors:
        key = f"{e['error']}: {e['reason']}"
        out[e["row"]][key] = out[e["row"]].get(key, 0) + 1
    return out


def _attr(label: str, sign_type: int, light_state: int, gt: bool = False) -> int | None:
    if label == "traffic_light":
        return metrics.light_gt_attr(light_state) if gt else int(light_state)
    return int(sign_type) if label in classes.SIGN_CLASSES else 0


def no_scores() -> dict[str, float]:
    """The figures of a row with neither ground truth nor predictions."""
    nan = float("nan")
    return {"tp": 0, "fp": 0, "fn": 0, "precision": nan, "recall": nan, "f1": nan, "accuracy": nan}


def drive_frames(first_seed: int, drives: int, frames: int) -> Iterator[tuple[int, Any]]:
    """(drive seed, frame) of `frames` consecutive 10 fps frames of each of `drives` synthetic drives:
    the drive seeds from first_seed on whose first frame shows a traffic light at least 12 px tall
    (the colour's temporal stage has something to do), at 1280x720."""
    from perception_nodes.synth import CameraModel, Drive

    seed, found = first_seed, 0
    while found < drives:
        drive = Drive(seed, CameraModel(), fps=10.0)
        if any(o.kind == "traffic_light" and o.box[3] - o.box[1] >= 12 for o in drive.frame(0).objects):
            found += 1
            for frame in drive.frames(frames):
                yield seed, frame
        seed += 1


def evaluate_detection(pipeline: Callable, seed: int | None = None, frames: int = 200, progress: bool = False,
                       min_height: float = DEFAULT_MIN_HEIGHT, max_occlusion: float = DEFAULT_MAX_OCCLUSION,
                       max_truncation: float = DEFAULT_MAX_TRUNCATION,
                       sweep: Sequence[float] = (), drives: int = 0, hysteresis_frames: int = 1,
                       errors: bool = False) -> dict:
    """Render scenes seed..seed+frames-1 at 1280x720, detect, and score with the paper's metrics.

    sweep: score thresholds at which each row is scored again (figures["sweep"]; the pipeline must
    run at or below the lowest of them), to choose the node's thresholds on validation scenes.
    drives > 0: instead, `frames` consecutive frames of each of that many drives (drive_frames from
    seed on), the light colours held by detection_node's temporal stage (LightSmoother) when
    hysteresis_frames > 1, restarted for each drive.
    errors: also list every miss and false positive (figures["errors"], frame_errors).
    """
    from perception_nodes.detection.lights import LightSmoother
    from perception_nodes.synth import DEFAULT_TEST_SEED, CameraModel, render_scene

    seed = DEFAULT_TEST_SEED if seed is None else seed
    camera = CameraModel()
    source = (drive_frames(seed, drives, frames) if drives
              else ((seed + k, render_scene(seed + k, camera=camera)) for k in range(frames)))
    rows, per_class, times, smoother, current, error_list = [], [], [], None, None, []
    for k, (scene, frame) in enumerate(source):
        if hysteresis_frames > 1 and scene != current:   # a new drive: a new temporal stage
            smoother, current = LightSmoother(hysteresis_frames), scene
        t0 = time.perf_counter()
        dets = pipeline(frame.image)
        if smoother is not None:
            smoother(dets)
        times.append((time.perf_counter() - t0) * 1e3)
        row_gt, row_pred, cls_gt, cls_pred = frame_records(dets, frame.objects, min_height, max_occlusion,
                                                           max_truncation)
        rows.append((row_gt, row_pred))
        per_class.append((cls_gt, cls_pred))
        if errors:
            keep, _ = split_ignored(frame.objects, min_height, max_occlusion, max_truncation)
            error_list += frame_errors(keep, row_gt, row_pred, scene=scene, frame=k if drives else 0)
        if progress and (k + 1) % 25 == 0:
            print(f"  {k + 1}/{frames * max(drives, 1)} frames", file=sys.stderr, flush=True)
    scores = metrics.detection_scores(rows)
    empty = no_scores()
    table = {name: scores.get(key, empty) for key, name in ROWS.items()}
    aps = metrics.map50(per_class)
    out = {"seed": seed, "frames": frames, "drives": drives, "hysteresis_frames": hysteresis_frames,
           "per_class": table, "all": scores.get("all", empty),
           "map50": aps.pop("mAP"), "ap50": aps, "median_ms": float(np.median(times)) if times else 0.0,
           "min_height": min_height, "max_occlusion": max_occlusion, "max_truncation": max_truncation}
    if sweep:
        out["sweep"] = threshold_sweep(rows, sweep)
    if errors:
        out["errors"] = error_list
    return out


def labelled_rows(dataset: Any) -> list[str]:
    """The table rows (ROWS keys) a real dataset labels: those its class map sends some class to."""
    mapped = {_row_label(ours) for ours in dataset.class_map.values() if ours and ours != DONT_CARE}
    return [row for row in ROWS if row in mapped]


def evaluate_detection_dataset(pipeline: Callable, dataset: Any, frames: int | None = None, progress: bool = False,
                               min_height: float = DATASET_MIN_HEIGHT, max_occlusion: float = DEFAULT_MAX_OCCLUSION,
                               max_truncation: float = DEFAULT_MAX_TRUNCATION, errors: bool = False) -> dict:
    """The paper's detection table on a real dataset (datasets.read_dataset), scored as evaluate_detection.

    Only the rows the dataset labels are scored (KITTI has no lights or signs: a light the pipeline
    reports there is neither right nor wrong); predictions of the other rows are counted, not scored.
    Don't-care regions and ground truth under min_height / over max_occlusion / max_truncation are
    ignored by the same rule as the synthetic eval. figures["raw"] keeps every frame's predictions
    (boxes, scores, categories) for a benchmark's own metric (KITTI AP).
    """
    labelled = dataset.labelled("detection", frames)
    scored = set(labelled_rows(dataset))
    rows, per_class, times, error_list, raw, unscored = [], [], [], [], [], 0
    for k, frame in enumerate(labelled):
        image = frame.image()
        t0 = time.perf_counter()
        dets = pipeline(image)
        times.append((time.perf_counter() - t0) * 1e3)
        row_gt, row_pred, cls_gt, cls_pred = frame_records(dets, frame.objects, min_height, max_occlusion,
                                                           max_truncation)
        unscored += sum(p.label not in scored for p in row_pred)
        keep_pred = [i for i, p in enumerate(row_pred) if p.label in scored]
        row_pred, cls_pred = [row_pred[i] for i in keep_pred], [cls_pred[i] for i in keep_pred]
        rows.append((row_gt, row_pred))
        per_class.append((cls_gt, cls_pred))
        raw.append((frame.objects, np.asarray(dets.boxes, np.float64).reshape(-1, 4),
                    np.asarray(dets.scores, np.float64), np.asarray(dets.categories, np.int64)))
        if errors:
            keep, _ = split_ignored(frame.objects, min_height, max_occlusion, max_truncation)
            error_list += frame_errors(keep, row_gt, row_pred, frame=frame.name)
        if progress and (k + 1) % 10 == 0:
            print(f"  {k + 1}/{len(labelled)} frames", file=sys.stderr, flush=True)
    scores = metrics.detection_scores(rows)
    table = {name: scores.get(key, no_scores()) for key, name in ROWS.items() if key in scored}
    aps = metrics.map50(per_class)
    out = {"dataset": dataset.format, "root": str(dataset.root), "frames": len(labelled), "per_class": table,
           "all": scores.get("all", no_scores()), "map50": aps.pop("mAP"), "ap50": aps,
           "rows_not_labelled": [ROWS[r] for r in ROWS if r not in scored], "predictions_not_scored": unscored,
           "median_ms": float(np.median(times)) if times else 0.0, "min_height": min_height,
           "max_occlusion": max_occlusion, "max_truncation": max_truncation, "raw": raw}
    if errors:
        out["errors"] = error_list
    return out


def threshold_sweep(rows: Sequence[tuple[list, list]], thresholds: Sequence[float]) -> dict[str, list[dict]]:
    """{row name: [{threshold, tp, fp, fn, precision, recall, f1, accuracy}, ...]}: the row records
    rescored keeping only predictions scoring >= each threshold (rows are matched independently)."""

    out: dict[str, list[dict]] = {name: [] for name in ROWS.values()}
    for threshold in sorted(thresholds):
        kept = [(gt, [p for p in pred if p.score >= threshold]) for gt, pred in rows]
        scores = metrics.detection_scores(kept)
        for key, name in ROWS.items():
            out[name].append({"threshold": float(threshold), **scores.get(key, no_scores())})
    return out


def table_rows(figures: dict) -> tuple[list[str], list[list[Any]]]:
    columns = ["class", "TP", "FP", "FN", "precision", "recall", "F1", "accuracy"]
    rows = [[name, r["tp"], r["fp"], r["fn"], r["precision"], r["recall"], r["f1"], r["accuracy"]]
            for name, r in figures["per_class"].items()]
    return columns, rows
