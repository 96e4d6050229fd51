"""The annotated frame with the HUD panel on its right (pure numpy / OpenCV).

Inputs are plain data (FusedObject / SceneSummary from fusion.scene, HudLanes, HudSegmentation); None
for an input means "did not arrive for this frame": the frame is drawn with what is there and marked
PARTIAL, so a late stage never holds the picture back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from perception_nodes.classes import (CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_TRAFFIC_SIGN,
                                      CATEGORY_VEHICLE, LIGHT_NAMES, SIDEWALK, SIGN_NAMES)
from perception_nodes.fusion.scene import FusedObject, SceneSummary
from perception_nodes.hud.icons import LAMP_COLOURS, light_icon, light_status, sign_icon

AA = cv2.LINE_AA
FONT = cv2.FONT_HERSHEY_SIMPLEX
PANEL_BG = (32, 32, 32)
EGO_FILL = (80, 200, 80)
SIDEWALK_TINT = (200, 80, 200)
PARTIAL_COLOUR = (0, 140, 255)
EGO_OUTLINE = (200, 200, 200)   # the ego-vehicle mask's outline, faint
CATEGORY_COLOURS = {CATEGORY_VEHICLE: (255, 200, 0), CATEGORY_PEDESTRIAN: (220, 60, 220),
                    CATEGORY_TRAFFIC_LIGHT: (200, 200, 200), CATEGORY_TRAFFIC_SIGN: (255, 120, 60)}
IN_LANE_COLOUR = (0, 80, 255)


@dataclass
class HudLanes:
    """Lane lines (N x 2 px, with Lane.POSITION_*) and the ego-lane polygon of one frame."""

    lines: list[tuple[np.ndarray, int]] = field(default_factory=list)
    ego_polygon: np.ndarray = field(default_factory=lambda: np.empty((0, 2), np.float32))


@dataclass
class HudSegmentation:
    """Segmentation of one frame: class ids at any resolution and/or sidewalk polygons in image px."""

    class_ids: np.ndarray | None = None
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)


@dataclass(frozen=True)
class HudStyle:
    panel_share: float = 0.42   # panel width as a share of the frame height
    safe_zone_m: float = 40.0   # no vehicle nearer than this -> "SAFE ZONE"
    alpha: float = 0.35         # opacity of the lane / sidewalk fills


def _scale(h: int) -> float:
    return h / 720.0


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float, colour, thickness: int = 1,
          bg: tuple[int, int, int] | None = None) -> int:
    """Put text (optionally on a filled box); returns the text height in px."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, thickness)
    if bg is not None:
        x, y = org
        cv2.rectangle(img, (x - 2, y - th - 3), (x + tw + 2, y + base), bg, -1)
    cv2.putText(img, text, org, FONT, scale, colour, thickness, AA)
    return th + base


def _blend(img: np.ndarray, mask: np.ndarray, colour, alpha: float) -> None:
    """img = (1 - alpha) img + alpha colour where mask (uint8 / bool); on the mask's bounding box (speed)."""
    mask = mask.view(np.uint8) if mask.dtype == bool else mask
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return
    part = img[y:y + h, x:x + w]
    tinted = cv2.addWeighted(part, 1.0 - alpha, np.full_like(part, colour), alpha, 0.0)
    cv2.copyTo(tinted, mask[y:y + h, x:x + w], part)


def draw_sidewalks(img: np.ndarray, seg: HudSegmentation, alpha: float) -> None:
    h, w = img.shape[:2]
    if seg.class_ids is not None and seg.class_ids.size:
        ids = cv2.resize(np.ascontiguousarray(seg.class_ids), (w, h), interpolation=cv2.INTER_NEAREST)
        mask = (ids == SIDEWALK).view(np.uint8)
    else:
        mask = np.zeros((h, w), np.uint8)
        for poly in seg.sidewalk_polygons:
            if len(poly) >= 3:
                cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    _blend(img, mask, SIDEWALK_TINT, alpha)


def draw_ego_outline(img: np.ndarray, polygon: np.ndarray, alpha: float) -> None:
    """The ego-vehicle mask's outline (polygon (N, 2) px), thin and translucent."""
    if len(polygon) < 3:
        return
    layer = np.zeros(img.shape[:2], np.uint8)
    cv2.polylines(layer, [np.round(polygon).astype(np.int32)], True, 1, max(1, round(2 * _scale(img.shape[0]))), AA)
    _blend(img, layer, EGO_OUTLINE, alpha)


def draw_lanes(img: np.ndarray, lanes: HudLanes, alpha: float, exclude: np.ndarray | None = None) -> None:
    """The ego-lane fill (less the polygon `exclude` [px], the ego-vehicle mask) and the lane lines."""
    s = _scale(img.shape[0])
    if len(lanes.ego_polygon) >= 3:
        layer = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(layer, [np.round(lanes.ego_polygon).astype(np.int32)], 1)
        if exclude is not None and len(exclude) >= 3:
            cv2.fillPoly(layer, [np.round(exclude).astype(np.int32)], 0)
        _blend(img, layer, EGO_FILL, alpha)
    for points, position in lanes.lines:
        if len(points) < 2:
            continue
        ego = abs(int(position)) == 1
        colour = (0, 230, 255) if ego else (230, 230, 230)
        cv2.polylines(img, [np.round(points).astype(np.int32)], False, colour,
                      max(1, round((5 if ego else 3) * s)), AA)


def _box_label(obj: FusedObject) -> str:
    if obj.category == CATEGORY_TRAFFIC_SIGN and 0 < obj.sign_type < len(SIGN_NAMES):
        name = SIGN_NAMES[obj.sign_type]
    elif obj.category == CATEGORY_TRAFFIC_LIGHT:
        name = f"light {LIGHT_NAMES[obj.light_state] if 0 <= obj.light_state < len(LIGHT_NAMES) else '?'}"
    else:
        name = obj.label or "object"
    d = obj.best_distance
    return f"{name} {d:.1f} m" if math.isfinite(d) else name


def _box_colour(obj: FusedObject):
    if obj.category == CATEGORY_TRAFFIC_LIGHT and obj.light_state in LAMP_COLOURS:
        return LAMP_COLOURS[obj.light_state]
    if obj.in_ego_lane and obj.category in (CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN):
        return IN_LANE_COLOUR
    return CATEGORY_COLOURS.get(obj.category, (255, 255, 255))


def draw_objects(img: np.ndarray, objects: Sequence[FusedObject], min_label_area: float = 500.0) -> None:
    """Boxes, small (far) first so near objects' labels end on top; tiny boxes get no label (clutter)."""
    s = _scale(img.shape[0])
    for obj in sorted(objects, key=lambda o: (o.box[2] - o.box[0]) * (o.box[3] - o.box[1])):
        x0, y0, x1, y1 = (int(round(v)) for v in obj.box)
        colour = _box_colour(obj)
        cv2.rectangle(img, (x0, y0), (x1, y1), colour, max(1, round(2 * s)), AA)
        if (x1 - x0) * (y1 - y0) >= min_label_area * s * s:
            _text(img, _box_label(obj), (x0 + 2, max(int(14 * s), y0 - 4)), 0.5 * s, (0, 0, 0),
                  max(1, round(s)), bg=colour)


def draw_warnings(img: np.ndarray, texts: Sequence[str]) -> None:
    """Red banner lines at the top of the frame (PARTIAL lines are drawn by the panel instead)."""
    s = _scale(img.shape[0])
    y = int(34 * s)
    for text in texts:
        if text.startswith("PARTIAL"):
            continue
        y += _text(img, text, (int(12 * s), y), 0.8 * s, (255, 255, 255), max(1, round(2 * s)),
                   bg=(0, 0, 200)) + int(10 * s)


def _paste(panel: np.ndarray, icon: np.ndarray, x: int, y: int) -> None:
    h, w = icon.shape[:2]
    panel[y:y + h, x:x + w] = icon


def _section(panel: np.ndarray, title: str, y: int, s: float) -> int:
    cv2.line(panel, (int(10 * s), y), (panel.shape[1] - int(10 * s), y), (90, 90, 90), 1)
    return y + _text(panel, title, (int(14 * s), y + int(26 * s)), 0.55 * s, (180, 180, 180), max(1, round(s))) + int(14 * s)


def _light_section(panel: np.ndarray, scene: SceneSummary | None, y: int, s: float, icon: int) -> int:
    y = _section(panel, "TRAFFIC LIGHT", y, s)
    state = scene.light_state if scene is not None else 0
    _paste(panel, light_icon(state, icon), int(14 * s), y)
    word, colour = light_status(state)
    _text(panel, word, (int(24 * s) + icon, y + icon // 2 + int(10 * s)), 0.95 * s, colour, max(1, round(2 * s)))
    return y + icon + int(12 * s)


def _sign_section(panel: np.ndarray, scene: SceneSummary | None, y: int, s: float, icon: int) -> int:
    y = _section(panel, "SIGN AHEAD", y, s)
    signs = scene.signs_ahead if scene is not None else []
    first = signs[0] if signs else 0
    _paste(panel, sign_icon(first, icon), int(14 * s), y)
    name = SIGN_NAMES[first].replace("_", " ") if 0 < first < len(SIGN_NAMES) else "none"
    tx = int(24 * s) + icon
    _text(panel, name.upper(), (tx, y + icon // 2), 0.6 * s, (255, 255, 255), max(1, round(s)))
    if len(signs) > 1:
        _text(panel, f"+{len(signs) - 1} more", (tx, y + icon // 2 + int(26 * s)), 0.5 * s, (170, 170, 170), 1)
    return y + icon + int(12 * s)


def _distance_section(panel: np.ndarray, scene: SceneSummary | None, y: int, s: float, style: HudStyle) -> int:
    y = _section(panel, "NEAREST VEHICLE", y, s)
    x, thick = int(14 * s), max(1, round(2 * s))
    d = scene.nearest_distance_m if scene is not None else float("nan")
    if scene is None:
        _text(panel, "no data", (x, y + int(30 * s)), 0.9 * s, (150, 150, 150), thick)
        return y + int(50 * s)
    if not math.isfinite(d) or d >= style.safe_zone_m:
        _text(panel, "SAFE ZONE", (x, y + int(32 * s)), 1.0 * s, (90, 220, 60), thick)
        note = "no vehicle ahead" if not math.isfinite(d) else f"nearest {d:.0f} m"
        _text(panel, note, (x, y + int(60 * s)), 0.55 * s, (170, 170, 170), 1)
        return y + int(80 * s)
    colour = (50, 50, 255) if d < 10 else (0, 210, 255) if d < 20 else (255, 255, 255)
    _text(panel, f"{d:.1f} m", (x, y + int(44 * s)), 1.4 * s, colour, max(1, round(3 * s)))
    ttc = scene.nearest_ttc_s
    ttc_text = f"TTC {ttc:.1f} s" if math.isfinite(ttc) else ("not closing" if ttc == math.inf else "TTC n/a")
    _text(panel, ttc_text, (x, y + int(76 * s)), 0.6 * s, (200, 200, 200), 1)
    return y + int(100 * s)


def draw_panel(h: int, width: int, scene: SceneSummary | None, missing: Sequence[str], info: str,
               style: HudStyle) -> np.ndarray:
    s = _scale(h)
    panel = np.full((h, width, 3), PANEL_BG, np.uint8)
    icon = int(96 * s)
    y = int(14 * s)
    y += _text(panel, "ROADSENSE HUD", (int(14 * s), y + int(22 * s)), 0.7 * s, (255, 255, 255), max(1, round(2 * s)))
    y = _light_section(panel, scene, y + int(16 * s), s, icon)
    y = _sign_section(panel, scene, y, s, icon)
    y = _distance_section(panel, scene, y, s, style)
    if scene is not None and scene.warnings & ~32:
        n = sum(1 for t in scene.warning_texts if not t.startswith("PARTIAL"))
        _text(panel, f"{n} WARNING(S)", (int(14 * s), y + int(20 * s)), 0.65 * s, (255, 255, 255), max(1, round(2 * s)),
              bg=(0, 0, 200))
    if missing:
        draw_partial_marker(panel, missing, s)
    if info:
        _text(panel, info, (int(10 * s), h - int(10 * s)), 0.42 * s, (150, 150, 150), 1)
    return panel


def draw_partial_marker(panel: np.ndarray, missing: Sequence[str], s: float) -> None:
    """Orange PARTIAL box near the bottom of the panel, naming what was missing."""
    h, w = panel.shape[:2]
    y0, y1 = h - int(90 * s), h - int(34 * s)
    cv2.rectangle(panel, (int(8 * s), y0), (w - int(8 * s), y1), PARTIAL_COLOUR, -1)
    _text(panel, "PARTIAL", (int(16 * s), y0 + int(24 * s)), 0.7 * s, (0, 0, 0), max(1, round(2 * s)))
    _text(panel, "no " + ", ".join(missing), (int(16 * s), y0 + int(46 * s)), 0.45 * s, (0, 0, 0), 1)


def panel_width(h: int, style: HudStyle = HudStyle()) -> int:
    return max(160, int(round(style.panel_share * h)))


def render_hud(frame: np.ndarray, objects: Sequence[FusedObject] | None = None, scene: SceneSummary | None = None,
               lanes: HudLanes | None = None, segmentation: HudSegmentation | None = None,
               missing: Sequence[str] = (), info: str = "", style: HudStyle = HudStyle(),
               ego_outline: np.ndarray | None = None) -> np.ndarray:
    """BGR frame (H x W) -> annotated frame with the panel on the right (H x (W + panel_width(H))).
    ego_outline: the ego-vehicle mask's polygon [px], drawn faintly under the results (no ego-lane fill in it)."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"render_hud needs an HxWx3 uint8 BGR frame, got {frame.shape} {frame.dtype}")
    img = np.array(frame, copy=True)  # frames decoded from messages are read-only views
    if ego_outline is not None:
        draw_ego_outline(img, ego_outline, style.alpha)
    if segmentation is not None:
        draw_sidewalks(img, segmentation, style.alpha)
    if lanes is not None:
        draw_lanes(img, lanes, style.alpha, ego_outline)
    if objects is not None:
        draw_objects(img, objects)
    if scene is not None:
        draw_warnings(img, scene.warning_texts)
    if missing:  # a thin orange frame so a partial picture is obvious even without the panel
        cv2.rectangle(img, (0, 0), (img.shape[1] - 1, img.shape[0] - 1), PARTIAL_COLOUR, max(2, img.shape[0] // 120))
    panel = draw_panel(img.shape[0], panel_width(img.shape[0], style), scene, missing, info, style)
    return np.hstack([img, panel])
