"""Ground-truth records of one synthetic frame (see docs/SYNTH_API.md)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .camera import CameraModel


@dataclass
class LaneGT:
    points_px: np.ndarray          # (N,2) float32 x, y ordered bottom-up
    points_ground_m: np.ndarray    # (N,2) float32 lateral x (right), forward z
    marking: str                   # "solid" | "dashed"
    position: int                  # perception_msgs/Lane POSITION_* (-2, -1, +1, +2)


@dataclass
class ObjectGT:
    box: tuple[float, float, float, float]   # x_min, y_min, x_max, y_max px, clipped to the image
    category: int                             # classes.CATEGORY_*
    label: str                                # detector class name (classes.ALL_CLASSES)
    kind: str                                 # car | bus | truck | person | traffic_light | sign
    sign_type: int = 0
    light_state: int = 0
    occlusion: float = 0.0
    distance_m: float = 0.0
    track_id: int = -1
    truncation: float = 0.0                   # share of the object outside the image (KITTI's truncation)


@dataclass
class SynthFrame:
    image: np.ndarray              # HxWx3 uint8 BGR
    depth: np.ndarray              # HxW float32 z-depth [m], inf for sky
    class_ids: np.ndarray          # HxW uint8 Cityscapes train ids, 255 unlabelled
    lanes: list[LaneGT]
    ego_lane_polygon: np.ndarray   # (M,2) float32 px; (0,2) when unmarked / no lanes
    objects: list[ObjectGT]
    meta: dict[str, Any] = field(default_factory=dict)
    camera: CameraModel = field(default_factory=CameraModel)
