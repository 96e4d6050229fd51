"""Debug drawing of detections on a BGR image (the node's /perception/detections/debug)."""
from __future__ import annotations

import cv2
import numpy as np

from perception_nodes import classes
from perception_nodes.detection.detector import Detections

COLOURS = {classes.CATEGORY_VEHICLE: (255, 160, 0), classes.CATEGORY_PEDESTRIAN: (0, 200, 255),
           classes.CATEGORY_TRAFFIC_LIGHT: (0, 255, 0), classes.CATEGORY_TRAFFIC_SIGN: (255, 0, 255)}


def draw_detections(image_bgr: np.ndarray, dets: Detections) -> np.ndarray:
    """A copy of the image with each box, its label, score and (for lights) colour state."""
    out = np.ascontiguousarray(image_bgr).copy()
    for box, label, score, cat, light in zip(dets.boxes, dets.labels, dets.scores, dets.categories,
                                             dets.light_states):
        x0, y0, x1, y1 = (int(round(v)) for v in box)
        colour = COLOURS.get(int(cat), (255, 255, 255))
        cv2.rectangle(out, (x0, y0), (x1, y1), colour, 2)
        text = f"{label} {score:.2f}"
        if cat == classes.CATEGORY_TRAFFIC_LIGHT:
            text += f" {classes.LIGHT_NAMES[int(light)]}"
        cv2.putText(out, text, (x0, max(y0 - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return out
