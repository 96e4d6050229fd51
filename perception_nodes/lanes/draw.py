"""Debug overlay of a LaneResult on the camera image (for /perception/lanes/debug and contact sheets)."""
from __future__ import annotations

import cv2
import numpy as np

from perception_nodes.lanes.pipeline import LaneResult

# BGR per Lane.POSITION_*: ego lines green, outer lines yellow, unknown grey
COLOURS = {-1: (0, 220, 0), 1: (0, 220, 0), -2: (0, 220, 220), 2: (0, 220, 220), 0: (160, 160, 160)}


def draw_lanes(bgr: np.ndarray, result: LaneResult) -> np.ndarray:
    """Copy of the image with the ego-lane area (shaded), the ROI outline and the lane polylines."""
    out = bgr.copy()
    if result.ego.mask is not None:
        shade = out.copy()
        shade[result.ego.mask > 0] = (255, 120, 0)
        out = cv2.addWeighted(shade, 0.35, out, 0.65, 0)
    roi_colour = (255, 0, 255) if result.roi.dynamic else (0, 128, 255)
    cv2.polylines(out, [np.round(result.roi.polygon).astype(np.int32)], True, roi_colour, 2)
    for line in result.lines:
        cv2.polylines(out, [np.round(line.points).astype(np.int32)], False, COLOURS.get(line.position, (160,) * 3), 3)
    return out
