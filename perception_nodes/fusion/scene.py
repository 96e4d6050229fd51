"""What the driver needs to know about one frame: ego-lane membership, relevant light, signs, warnings.

Plain data in, plain data out (no ROS): the distance node converts messages to FusedObject / LaneInfo
and SceneSummary back to perception_msgs/Scene. Warning bits equal perception_msgs/Scene WARN_*.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from perception_nodes.classes import (CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_TRAFFIC_SIGN,
                                      CATEGORY_VEHICLE, LIGHT_NAMES, LIGHT_RED, LIGHT_UNKNOWN, SIGN_NAMES)

WARN_FORWARD_COLLISION = 1
WARN_LANE_DEPARTURE_LEFT = 2
WARN_LANE_DEPARTURE_RIGHT = 4
WARN_RED_LIGHT = 8
WARN_PEDESTRIAN_AHEAD = 16
WARN_PARTIAL = 32

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneConfig:
    """Thresholds of the scene summary. Defaults documented in config/distance_node.yaml."""

    fcw_ttc_s: float = 2.5                 # forward-collision warning below this TTC (in-lane vehicle)
    fcw_distance_m: float = 0.0            # also warn closer than this regardless of TTC (0 = off)
    lane_departure_offset: float = 0.8     # |ego_offset| above this -> lane-departure warning
    pedestrian_warn_m: float = 25.0        # pedestrian in the ego corridor closer than this
    light_min_score: float = 0.3           # lights / signs under this detector score are ignored
    sign_min_score: float = 0.3
    ego_overlap: float = 0.3               # share of a box's bottom edge inside the ego lane to be "in lane"
    # default corridor when no ego-lane polygon is known: a trapezoid in image fractions
    corridor_bottom_width: float = 0.5     # share of the image width at the bottom row
    corridor_top_width: float = 0.06       # share of the image width at the top of the corridor
    corridor_top_y: float = 0.55           # top of the corridor as a share of the image height


@dataclass
class FusedObject:
    """One detection with its distance, track and ego-lane membership (mirrors ObjectDistance)."""

    box: Box
    category: int
    label: str = ""
    score: float = 1.0
    light_state: int = LIGHT_UNKNOWN
    light_confidence: float = 0.0
    sign_type: int = 0
    distance_m: float = float("nan")
    distance_status: int = 0
    track_id: int = 0
    smoothed_distance_m: float = float("nan")
    range_rate_mps: float = float("nan")
    ttc_s: float = float("nan")
    in_ego_lane: bool = False

    @property
    def best_distance(self) -> float:
        """Smoothed distance when known, else this frame's measurement (NaN when neither)."""
        return self.smoothed_distance_m if math.isfinite(self.smoothed_distance_m) else self.distance_m


@dataclass
class LaneInfo:
    ego_polygon: np.ndarray = field(default_factory=lambda: np.empty((0, 2), np.float32))
    ego_offset: float = float("nan")


@dataclass
class SceneSummary:
    light_state: int = LIGHT_UNKNOWN
    light_confidence: float = 0.0
    signs_ahead: list[int] = field(default_factory=list)
    vehicle_ahead: bool = False
    nearest_track_id: int = 0
    nearest_distance_m: float = float("nan")
    nearest_ttc_s: float = float("nan")
    warnings: int = 0
    warning_texts: list[str] = field(default_factory=list)


def default_corridor(image_size: tuple[int, int], config: SceneConfig = SceneConfig()) -> np.ndarray:
    """Trapezoid ahead of the ego vehicle, used when the lanes give no ego-lane polygon."""
    w, h = image_size
    bottom, top, top_y = config.corridor_bottom_width * w / 2, config.corridor_top_width * w / 2, config.corridor_top_y * h
    cx = w / 2
    return np.array([[cx - bottom, h], [cx - top, top_y], [cx + top, top_y], [cx + bottom, h]], np.float32)


def ego_polygon(lanes: LaneInfo | None, image_size: tuple[int, int], config: SceneConfig = SceneConfig()) -> np.ndarray:
    if lanes is not None and len(lanes.ego_polygon) >= 3:
        return np.asarray(lanes.ego_polygon, np.float32)
    return default_corridor(image_size, config)


def bottom_edge_overlap(box: Box, polygon: np.ndarray, samples: int = 11) -> float:
    """Share of points along the box's bottom edge that lie inside the polygon."""
    if len(polygon) < 3:
        return 0.0
    contour = np.asarray(polygon, np.float32).reshape(-1, 1, 2)
    xs = np.linspace(box[0], box[2], samples)
    inside = [cv2.pointPolygonTest(contour, (float(x), float(box[3])), False) >= 0 for x in xs]
    return float(np.mean(inside))


def mark_ego_lane(objects: Sequence[FusedObject], polygon: np.ndarray, config: SceneConfig = SceneConfig()) -> None:
    """Set in_ego_lane on vehicles and pedestrians whose bottom edge overlaps the ego lane enough."""
    for obj in objects:
        obj.in_ego_lane = (obj.category in (CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN)
                           and bottom_edge_overlap(obj.box, polygon) >= config.ego_overlap)


def _area(box: Box) -> float:
    return max(0.0, box[2] - box[0]) * max(0.0, box[3] - box[1])


def relevant_light(objects: Sequence[FusedObject], image_size: tuple[int, int],
                   config: SceneConfig = SceneConfig()) -> FusedObject | None:
    """The light that most likely governs the ego lane: large (near) and close to the centre-top.

    Score = area x (1 - 0.5 x distance of the box centre from (w/2, 0) / image diagonal): size
    dominates; between lights of similar size the one above the road ahead wins.
    """
    w, h = image_size
    diagonal = math.hypot(w, h)
    best, best_score = None, -1.0
    for obj in objects:
        if obj.category != CATEGORY_TRAFFIC_LIGHT or obj.score < config.light_min_score:
            continue
        cx, cy = (obj.box[0] + obj.box[2]) / 2, (obj.box[1] + obj.box[3]) / 2
        score = _area(obj.box) * (1.0 - 0.5 * math.hypot(cx - w / 2, cy) / diagonal)
        if score > best_score:
            best, best_score = obj, score
    return best


def signs_ahead(objects: Sequence[FusedObject], config: SceneConfig = SceneConfig()) -> list[int]:
    """Sign types in view, largest (nearest) first, each type once."""
    signs = [o for o in objects if o.category == CATEGORY_TRAFFIC_SIGN and o.sign_type
             and o.score >= config.sign_min_score]
    out: list[int] = []
    for obj in sorted(signs, key=lambda o: -_area(o.box)):
        if obj.sign_type not in out:
            out.append(obj.sign_type)
    return out


def nearest_vehicle(objects: Sequence[FusedObject]) -> FusedObject | None:
    vehicles = [o for o in objects if o.category == CATEGORY_VEHICLE and math.isfinite(o.best_distance)]
    return min(vehicles, key=lambda o: o.best_distance) if vehicles else None


def _fmt_ttc(ttc: float) -> str:
    return f"{ttc:.1f} s" if math.isfinite(ttc) else "n/a"


def collision_warning(objects: Sequence[FusedObject], config: SceneConfig) -> str | None:
    """Text of the forward-collision warning for the nearest in-lane vehicle, or None."""
    in_lane = [o for o in objects if o.category == CATEGORY_VEHICLE and o.in_ego_lane
               and math.isfinite(o.best_distance)]
    if not in_lane:
        return None
    lead = min(in_lane, key=lambda o: o.best_distance)
    by_ttc = math.isfinite(lead.ttc_s) and lead.ttc_s < config.fcw_ttc_s
    by_distance = lead.best_distance < config.fcw_distance_m
    if not (by_ttc or by_distance):
        return None
    return f"FORWARD COLLISION: vehicle {lead.best_distance:.1f} m ahead, TTC {_fmt_ttc(lead.ttc_s)}"


def summarise(objects: Sequence[FusedObject], lanes: LaneInfo | None, image_size: tuple[int, int],
              missing: Sequence[str] = (), config: SceneConfig = SceneConfig()) -> SceneSummary:
    """Scene of one frame. Marks in_ego_lane on `objects` as a side effect (the node publishes it)."""
    mark_ego_lane(objects, ego_polygon(lanes, image_size, config), config)
    scene = SceneSummary(signs_ahead=signs_ahead(objects, config))
    warnings: list[tuple[int, str]] = []
    light = relevant_light(objects, image_size, config)
    if light is not None:
        scene.light_state, scene.light_confidence = light.light_state, light.light_confidence
        if light.light_state == LIGHT_RED:
            warnings.append((WARN_RED_LIGHT, "RED LIGHT: stop"))
    lead = nearest_vehicle(objects)
    if lead is not None:
        scene.vehicle_ahead = True
        scene.nearest_track_id, scene.nearest_distance_m, scene.nearest_ttc_s = (
            lead.track_id, lead.best_distance, lead.ttc_s)
    fcw = collision_warning(objects, config)
    if fcw:
        warnings.append((WARN_FORWARD_COLLISION, fcw))
    offset = lanes.ego_offset if lanes is not None else float("nan")
    if math.isfinite(offset) and offset < -config.lane_departure_offset:
        warnings.append((WARN_LANE_DEPARTURE_LEFT, f"LANE DEPARTURE LEFT (offset {offset:+.2f})"))
    if math.isfinite(offset) and offset > config.lane_departure_offset:
        warnings.append((WARN_LANE_DEPARTURE_RIGHT, f"LANE DEPARTURE RIGHT (offset {offset:+.2f})"))
    walkers = [o for o in objects if o.category == CATEGORY_PEDESTRIAN and o.in_ego_lane
               and not o.best_distance >= config.pedestrian_warn_m]  # unknown distance still warns
    if walkers:
        warnings.append((WARN_PEDESTRIAN_AHEAD, "PEDESTRIAN AHEAD"))
    if missing:
        warnings.append((WARN_PARTIAL, "PARTIAL: no " + ", ".join(missing) + " for this frame"))
    scene.warnings = sum(bit for bit, _ in warnings)
    scene.warning_texts = [text for _, text in warnings]
    return scene


def light_name(state: int) -> str:
    return LIGHT_NAMES[state] if 0 <= state < len(LIGHT_NAMES) else "unknown"


def sign_name(sign_type: int) -> str:
    return SIGN_NAMES[sign_type] if 0 <= sign_type < len(SIGN_NAMES) else "none"
