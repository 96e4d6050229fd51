"""The paper's distance table on the synthetic world: mean RA and share RA > 0.8, per method and mask.

Vehicles count when their box is at least min_area px^2 at 1280x720 (the paper's rule; the threshold
scales with the camera's pixel count). Each depth source maps a SynthFrame to (depth [m], class ids) at
any resolution; boxes are scaled to it by the distance functions themselves.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Callable, Iterable

import numpy as np

from perception_nodes.classes import CATEGORY_PEDESTRIAN, CATEGORY_VEHICLE
from perception_nodes.fusion.distance import METHODS, DistanceConfig, occluders
from perception_nodes.metrics import distance_stats

DepthSource = Callable[[object], tuple[np.ndarray, np.ndarray | None]]
PAPER_AREA = 6000.0
PAPER_PIXELS = 1280 * 720
RA_CORRECT = 0.8


@dataclass
class Scores:
    true_m: list[float] = field(default_factory=list)
    pred_m: list[float] = field(default_factory=list)

    def add(self, true_m: float, pred_m: float) -> None:
        self.true_m.append(true_m)
        self.pred_m.append(pred_m)

    def figures(self) -> dict[str, float]:
        """metrics.distance_stats; an invalid (NaN) distance counts as a miss: predicted 0 m, RA 0."""
        pred = np.nan_to_num(np.asarray(self.pred_m, np.float64), nan=0.0)
        stats = distance_stats(self.true_m, pred, RA_CORRECT)
        return {"mean_ra": stats["mean_ra"], "share_correct": stats["share_correct"], "count": stats["n"],
                "invalid": int(np.isnan(np.asarray(self.pred_m, np.float64)).sum())}


def variant_name(method: str, mask: bool, excluded: bool) -> str:
    """Row name of one method / mask / occluder-exclusion combination."""
    return f"{method} mask {'on' if mask else 'off'}" + (" excl. occluders" if excluded else "")


def variants() -> list[tuple[str, str, bool, bool]]:
    """(row name, method, mask, occluders excluded) in table order; the paper's variants first."""
    return [(variant_name(m, mask, ex), m, mask, ex) for ex in (False, True) for m in METHODS
            for mask in (False, True)]


def eligible_vehicles(frame, min_area: float = PAPER_AREA) -> list:
    width, height = frame.image.shape[1], frame.image.shape[0]
    area_min = min_area * width * height / PAPER_PIXELS
    out = []
    for obj in frame.objects:
        x0, y0, x1, y1 = obj.box
        if obj.category == CATEGORY_VEHICLE and (x1 - x0) * (y1 - y0) >= area_min and obj.distance_m > 0:
            out.append(obj)
    return out


def score_frame(frame, depth: np.ndarray, class_ids: np.ndarray | None, scores: dict[str, Scores],
                base: DistanceConfig = DistanceConfig(), min_area: float = PAPER_AREA) -> None:
    size = (frame.image.shape[1], frame.image.shape[0])
    vehicles = eligible_vehicles(frame, min_area)
    solid = [tuple(o.box) for o in frame.objects if o.category in (CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN)]
    for name, method, mask, ex in variants():
        cfg = dataclasses.replace(base, use_mask=mask)
        for obj in vehicles:
            exclude = occluders(tuple(obj.box), solid) if ex else ()
            scores[name].add(obj.distance_m, METHODS[method](depth, obj.box, size, class_ids, cfg, exclude))


def evaluate_distance(frames: Iterable, sources: dict[str, DepthSource], min_area: float = PAPER_AREA,
                      base: DistanceConfig = DistanceConfig()) -> dict[str, dict[str, dict[str, float]]]:
    """{source: {variant: {mean_ra, share_correct, count}}} over the frames."""
    scores = {src: {v[0]: Scores() for v in variants()} for src in sources}
    for frame in frames:
        for src, source in sources.items():
            depth, class_ids = source(frame)
            score_frame(frame, depth, class_ids, scores[src], base, min_area)
    return {src: {name: s.figures() for name, s in rows.items()} for src, rows in scores.items()}


def evaluate_distance_dataset(dataset, source: Callable, frames: int | None = None, min_area: float = PAPER_AREA,
                              base: DistanceConfig = DistanceConfig()) -> dict[str, dict[str, float]]:
    """{variant: {mean_ra, share_correct, count}} on a real dataset's vehicles with a 3D distance (KITTI's
    boxes: the camera z of the nearest face's centre, as the synthetic world's distance_m).

    source(image, frame) -> (depth [m], class ids) at any resolution. Don't-care regions are left out;
    the paper's area rule applies, scaled to the image's pixel count.
    """
    scores = {v[0]: Scores() for v in variants()}
    labelled = dataset.labelled("distance", frames)
    for frame in labelled:
        image = frame.image()
        view = SimpleNamespace(image=image, objects=[o for o in frame.objects if not o.dont_care])
        depth, class_ids = source(image, frame)
        score_frame(view, depth, class_ids, scores, base, min_area)
    return {name: s.figures() for name, s in scores.items()}


def ground_truth_source(frame) -> tuple[np.ndarray, np.ndarray]:
    """The world's own depth and class ids (sanity check of the method itself)."""
    return frame.depth, frame.class_ids
