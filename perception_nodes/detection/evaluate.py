"""`perception eval detection`: run the pipeline on synthetic test scenes and score it.

Rows as the paper: vehicles, pedestrians, traffic lights (colour-correct), signs (type-correct);
precision, recall, F1, accuracy = TP / (TP + FP + FN) at IoU 0.5, plus mAP50 over the
detector classes. Scoring itself is perception_nodes.metrics (shared with the other modules).
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable

import numpy as np

from perception_nodes import classes


def frame_predictions(dets: Any) -> list[dict]:
    """Detections -> plain records (label, box, score, sign_type, light_state) for the metrics."""
    return [{"label": label, "box": tuple(float(v) for v in box), "score": float(score),
             "category": classes.category_of_class(label), "sign_type": classes.sign_type_of_class(label),
             "light_state": int(light)}
            for box, label, score, light in zip(dets.boxes, dets.labels, dets.scores, dets.light_states)]


def evaluate_detection(pipeline: Callable, seed: int | None = None, frames: int = 200,
                       progress: bool = False) -> dict:
    """Render scenes seed..seed+frames-1 at 1280x720, detect, and score with the paper's metrics."""
    from perception_nodes import metrics
    from perception_nodes.synth import DEFAULT_TEST_SEED, CameraModel, render_scene

    seed = DEFAULT_TEST_SEED if seed is None else seed
    preds, gts, times = [], [], []
    camera = CameraModel()
    for k in range(frames):
        frame = render_scene(seed + k, camera=camera)
        t0 = time.perf_counter()
        dets = pipeline(frame.image)
        times.append((time.perf_counter() - t0) * 1e3)
        preds.append(frame_predictions(dets))
        gts.append(frame.objects)
        if progress and (k + 1) % 25 == 0:
            print(f"  {k + 1}/{frames} frames", file=sys.stderr, flush=True)
    figures = metrics.detection_metrics(preds, gts)
    figures.update({"seed": seed, "frames": frames, "median_ms": float(np.median(times)) if times else 0.0})
    return figures


def table_rows(figures: dict) -> tuple[list[str], list[list[Any]]]:
    columns = ["class", "TP", "FP", "FN", "precision", "recall", "F1", "accuracy"]
    rows = []
    for name, row in figures["per_class"].items():
        rows.append([name, row["tp"], row["fp"], row["fn"], row["precision"], row["recall"], row["f1"],
                     row["accuracy"]])
    return columns, rows
