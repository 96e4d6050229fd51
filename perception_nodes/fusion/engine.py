"""One frame of fusion: distances for the measured categories, tracks, TTC, ego lane and the scene.

This is everything the distance node does between converting messages, so the node stays thin and
the whole chain can be tested (and evaluated) without ROS.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from perception_nodes.classes import CATEGORY_PEDESTRIAN, CATEGORY_VEHICLE, PERSON
from perception_nodes.fusion.distance import METHODS, DistanceConfig, occluders
from perception_nodes.fusion.scene import FusedObject, LaneInfo, SceneConfig, SceneSummary, summarise
from perception_nodes.fusion.tracking import Tracker, TrackerConfig

# ObjectDistance.DISTANCE_*
DISTANCE_VALID, DISTANCE_NO_DEPTH, DISTANCE_NO_PIXELS, DISTANCE_NOT_MEASURED = 0, 1, 2, 3
RIDER = 12
PEDESTRIAN_TRAIN_IDS = (PERSON, RIDER)


@dataclass(frozen=True)
class FusionConfig:
    distance: DistanceConfig = DistanceConfig()
    tracker: TrackerConfig = TrackerConfig()
    scene: SceneConfig = SceneConfig()
    method: str = "hierarchical"                       # or "median" (the baseline)
    measured_categories: tuple[int, ...] = (CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN)
    exclude_occluders: bool = False   # beyond the paper: blank overlapping objects in front (measured in eval)


def fusion_config(p: dict[str, Any]) -> FusionConfig:
    """distance_node's parameters (config/distance_node.yaml keys, perception_nodes.params.distance_node) ->
    the core's configuration."""
    distance = DistanceConfig(use_mask=bool(p["use_mask"]), mask_classes=tuple(int(c) for c in p["mask_classes"]),
                              min_valid_pixels=int(p["min_valid_pixels"]), mask_fallback=bool(p["mask_fallback"]),
                              quantile=float(p["quantile"]), contact_band=int(p["contact_band"]),
                              contact_min_visible=float(p["contact_min_visible"]),
                              contact_near_m=float(p["contact_near_m"]))
    tracker = TrackerConfig(iou_threshold=float(p["iou_threshold"]), centre_threshold=float(p["centre_threshold"]),
                            max_age_s=float(p["track_max_age_s"]), alpha=float(p["alpha"]), beta=float(p["beta"]),
                            min_closing_mps=float(p["min_closing_mps"]))
    scene = SceneConfig(fcw_ttc_s=float(p["fcw_ttc_s"]), fcw_distance_m=float(p["fcw_distance_m"]),
                        lane_departure_offset=float(p["lane_departure_offset"]),
                        pedestrian_warn_m=float(p["pedestrian_warn_m"]),
                        light_min_score=float(p["light_min_score"]), sign_min_score=float(p["sign_min_score"]),
                        ego_overlap=float(p["ego_overlap"]))
    return FusionConfig(distance=distance, tracker=tracker, scene=scene, method=str(p["method"]),
                        exclude_occluders=bool(p["exclude_occluders"]))


class FusionEngine:
    """Stateful (the tracker) fusion of a stream of frames."""

    def __init__(self, config: FusionConfig = FusionConfig()) -> None:
        if config.method not in METHODS:
            raise ValueError(f"unknown distance method '{config.method}' (known: {', '.join(METHODS)})")
        self.config = config
        self.tracker = Tracker(config.tracker)
        self._measure = METHODS[config.method]
        # pedestrians are masked by person / rider, vehicles by the configured classes
        self._pedestrian_config = dataclasses.replace(config.distance, mask_classes=PEDESTRIAN_TRAIN_IDS)

    def measure(self, obj: FusedObject, depth: np.ndarray | None, class_ids: np.ndarray | None,
                image_size: tuple[int, int], exclude: Sequence[tuple[float, float, float, float]] = ()) -> None:
        """Fill distance_m / distance_status of one object (`exclude`: boxes of objects in front of it)."""
        if obj.category not in self.config.measured_categories:
            obj.distance_m, obj.distance_status = float("nan"), DISTANCE_NOT_MEASURED
            return
        if depth is None:
            obj.distance_m, obj.distance_status = float("nan"), DISTANCE_NO_DEPTH
            return
        cfg = self._pedestrian_config if obj.category == CATEGORY_PEDESTRIAN else self.config.distance
        obj.distance_m = self._measure(depth, obj.box, image_size, class_ids, cfg, exclude)
        obj.distance_status = DISTANCE_VALID if math.isfinite(obj.distance_m) else DISTANCE_NO_PIXELS

    def process(self, t: float, objects: Sequence[FusedObject], image_size: tuple[int, int],
                depth: np.ndarray | None, class_ids: np.ndarray | None = None,
                lanes: LaneInfo | None = None, missing: Sequence[str] = ()) -> SceneSummary:
        """Fill distances, tracks and in_ego_lane of `objects` (time t [s]) and return the scene."""
        solid = [o.box for o in objects if o.category in (CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN)]
        for obj in objects:
            exclude = occluders(obj.box, solid) if self.config.exclude_occluders else ()
            self.measure(obj, depth, class_ids, image_size, exclude)
        tracks = self.tracker.update(t, [o.box for o in objects], [o.category for o in objects],
                                     [o.distance_m for o in objects])
        for obj, track in zip(objects, tracks):
            obj.track_id, obj.smoothed_distance_m = track.track_id, track.smoothed_distance_m
            obj.range_rate_mps, obj.ttc_s = track.range_rate_mps, track.ttc_s
        return summarise(objects, lanes, image_size, missing, self.config.scene)
