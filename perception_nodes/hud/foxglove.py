"""Our results in Foxglove's schemas, for foxglove_node (the Foxglove WebSocket server): no rclpy.

Annotations are built as plain dicts shaped like Foxglove's JSON schema of foxglove.ImageAnnotations
(`points`: PointsAnnotation with `type` POINTS / LINE_LOOP / LINE_STRIP / LINE_LIST, `points` [{x, y}],
`outline_color` / `fill_color` {r, g, b, a} in [0, 1], `thickness` [px]; `texts`: TextAnnotation with
`position` (the text's bottom-left) [px], `text`, `font_size`, `text_color`, `background_color`; a
`timestamp` {sec, nsec} on each), in pixels of the source camera image and with its stamp, so the
Foxglove Image panel draws them on that frame; `annotations_message` turns one into the foxglove-sdk
object (protobuf on the wire). The colours are the HUD's (hud/render.py). Images: `jpeg_image` (a
foxglove.CompressedImage of a BGR frame), `depth_image` (a foxglove.RawImage, 32FC1 metres, NaN
unknown). The scene: `scene_json`, a JSON-able dict (hud/live.py's scene state) with SCENE_SCHEMA.
"""
from __future__ import annotations

import json
import math
from typing import Any, Sequence

import cv2
import numpy as np

from perception_nodes.classes import CATEGORY_NAMES, CATEGORY_TRAFFIC_LIGHT
from perception_nodes.fusion.scene import FusedObject, SceneSummary, light_name
from perception_nodes.hud.icons import LAMP_COLOURS
from perception_nodes.hud.live import scene_state
from perception_nodes.hud.render import CATEGORY_COLOURS, EGO_FILL, IN_LANE_COLOUR

POINTS, LINE_LOOP, LINE_STRIP, LINE_LIST = 1, 2, 3, 4  # foxglove.PointsAnnotationType
BOX_THICKNESS = 2.0
LANE_THICKNESS = 3.0
ROI_THICKNESS = 1.0
FONT_SIZE = 14.0
EGO_LINE_COLOUR = (0, 230, 255)   # BGR, as the HUD draws the ego lane's lines
LINE_COLOUR = (230, 230, 230)
ROI_COLOUR = (160, 160, 160)
TEXT_COLOUR = (255, 255, 255)
EGO_FILL_ALPHA = 0.3
LABEL_BACKGROUND_ALPHA = 0.7
EGO_POSITIONS = (-1, 1)           # perception_msgs/Lane POSITION_EGO_LEFT / POSITION_EGO_RIGHT


def timestamp(stamp_ns: int) -> dict[str, int]:
    stamp_ns = int(stamp_ns)
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def rgba(bgr: Sequence[int], alpha: float = 1.0) -> dict[str, float]:
    """A BGR 0..255 colour (OpenCV's, the HUD's) as Foxglove's Color: r, g, b, a in [0, 1]."""
    return {"r": bgr[2] / 255.0, "g": bgr[1] / 255.0, "b": bgr[0] / 255.0, "a": float(alpha)}


def _point_list(points: np.ndarray) -> list[dict[str, float]]:
    return [{"x": float(x), "y": float(y)} for x, y in np.asarray(points, np.float64).reshape(-1, 2)]


def points_annotation(stamp_ns: int, kind: int, points: np.ndarray, colour: Sequence[int], thickness: float,
                      fill: Sequence[int] | None = None, fill_alpha: float = EGO_FILL_ALPHA) -> dict[str, Any]:
    out = {"timestamp": timestamp(stamp_ns), "type": kind, "points": _point_list(points),
           "outline_color": rgba(colour), "thickness": float(thickness)}
    if fill is not None:
        out["fill_color"] = rgba(fill, fill_alpha)
    return out


def text_annotation(stamp_ns: int, x: float, y: float, text: str, background: Sequence[int],
                    font_size: float = FONT_SIZE) -> dict[str, Any]:
    return {"timestamp": timestamp(stamp_ns), "position": {"x": float(x), "y": float(y)}, "text": text,
            "font_size": float(font_size), "text_color": rgba(TEXT_COLOUR),
            "background_color": rgba(background, LABEL_BACKGROUND_ALPHA)}


def box_colour(obj: FusedObject) -> tuple[int, int, int]:
    """The HUD's colour of a box (BGR): a light by its colour, an in-lane object red-orange, else by category."""
    if obj.category == CATEGORY_TRAFFIC_LIGHT and obj.light_state in LAMP_COLOURS:
        return LAMP_COLOURS[obj.light_state]
    if obj.in_ego_lane:
        return IN_LANE_COLOUR
    return CATEGORY_COLOURS.get(obj.category, (255, 255, 255))


def box_label(obj: FusedObject, tracked: bool) -> str:
    """'car 0.87', 'traffic_light red 0.92'; tracked: '#3 car 12.3 m TTC 2.1 s' (what is known of it)."""
    name = obj.label or (CATEGORY_NAMES[obj.category] if 0 <= obj.category < len(CATEGORY_NAMES) else "?")
    if obj.category == CATEGORY_TRAFFIC_LIGHT and obj.light_state:
        name += f" {light_name(obj.light_state)}"
    if not tracked:
        return f"{name} {obj.score:.2f}"
    parts = [f"#{obj.track_id}"] if obj.track_id else []
    parts.append(name)
    if math.isfinite(obj.best_distance):
        parts.append(f"{obj.best_distance:.1f} m")
    if math.isfinite(obj.ttc_s):
        parts.append(f"TTC {obj.ttc_s:.1f} s")
    return " ".join(parts)


def boxes_annotations(stamp_ns: int, objects: Sequence[FusedObject], tracked: bool = False,
                      font_size: float = FONT_SIZE) -> dict[str, Any]:
    """One frame's detections (tracked=False) or tracked objects as ImageAnnotations: a LINE_LOOP per box
    (its corners clockwise from the top left) and its label just above it (inside when the box touches
    the top edge)."""
    points, texts = [], []
    for obj in objects:
        x0, y0, x1, y1 = (float(v) for v in obj.box)
        colour = box_colour(obj)
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        points.append(points_annotation(stamp_ns, LINE_LOOP, corners, colour, BOX_THICKNESS))
        y = y0 - 2.0 if y0 - 2.0 >= font_size else y0 + font_size
        texts.append(text_annotation(stamp_ns, x0, y, box_label(obj, tracked), colour, font_size))
    return {"timestamp": timestamp(stamp_ns), "circles": [], "points": points, "texts": texts}


def lane_annotations(stamp_ns: int, lines: Sequence[tuple[np.ndarray, int]], roi_polygon: np.ndarray,
                     ego_polygon: np.ndarray) -> dict[str, Any]:
    """One frame's lanes as ImageAnnotations: the ROI outline (thin), the ego lane filled (LINE_LOOP with a
    translucent fill), then each line as a LINE_STRIP, the ego lane's two yellow. lines: (Nx2 points [px],
    Lane.position); a polygon with fewer than 3 points and a line with fewer than 2 are left out."""
    points = []
    roi = np.asarray(roi_polygon, np.float64).reshape(-1, 2)
    if len(roi) >= 3:
        points.append(points_annotation(stamp_ns, LINE_LOOP, roi, ROI_COLOUR, ROI_THICKNESS))
    ego = np.asarray(ego_polygon, np.float64).reshape(-1, 2)
    if len(ego) >= 3:
        points.append(points_annotation(stamp_ns, LINE_LOOP, ego, EGO_FILL, 1.0, fill=EGO_FILL))
    for line, position in lines:
        line = np.asarray(line, np.float64).reshape(-1, 2)
        if len(line) >= 2:
            colour = EGO_LINE_COLOUR if int(position) in EGO_POSITIONS else LINE_COLOUR
            points.append(points_annotation(stamp_ns, LINE_STRIP, line, colour, LANE_THICKNESS))
    return {"timestamp": timestamp(stamp_ns), "circles": [], "points": points, "texts": []}


def json_safe(value: Any) -> Any:
    """NaN -> None, +-inf -> 'inf' / '-inf' (JSON has neither), through dicts and lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def scene_json(scene: SceneSummary | None, stamp_ns: int, latency_ms: dict[str, float] | None = None
               ) -> dict[str, Any]:
    """The scene as the live page shows it (light status, signs by name, nearest vehicle, warnings, latency,
    a `text` of it all), JSON-safe, with the source stamp as `timestamp`."""
    state = scene_state(scene, stamp_ns, (), latency_ms)
    return json_safe({"timestamp": timestamp(stamp_ns), **state})


_NUMBER_OR_NULL = {"type": ["number", "string", "null"], "description": "null: unknown; 'inf': not closing"}
SCENE_SCHEMA = {
    "title": "roadsense.Scene",
    "description": "perception/scene as the HUD reads it (perception_nodes/hud/foxglove.py scene_json)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "stamp_ns": {"type": "integer"},
        "light_status": {"type": "string", "description": "PASS | WARNING | STOP | OFF | NONE | NO DATA"},
        "light_state": {"type": "integer", "description": "perception_msgs/Detection LIGHT_*"},
        "signs_ahead": {"type": "array", "items": {"type": "string"}},
        "nearest_distance_m": _NUMBER_OR_NULL,
        "nearest_ttc_s": _NUMBER_OR_NULL,
        "warnings": {"type": "integer", "description": "perception_msgs/Scene WARN_* bit flags"},
        "warning_texts": {"type": "array", "items": {"type": "string"}},
        "latency_ms": {"type": "object", "additionalProperties": {"type": "number"}},
        "partial": {"type": "array", "items": {"type": "string"}},
        "text": {"type": "string"},
    },
}


def scene_schema_bytes() -> bytes:
    return json.dumps(SCENE_SCHEMA).encode()


# --- foxglove-sdk objects -------------------------------------------------------------------------------
def _color(c: dict[str, float] | None):
    from foxglove.messages import Color

    return None if c is None else Color(r=c["r"], g=c["g"], b=c["b"], a=c["a"])


def _stamp(t: dict[str, int]):
    from foxglove.messages import Timestamp

    return Timestamp(int(t["sec"]), int(t["nsec"]))


def annotations_message(annotations: dict[str, Any]):
    """A dict of boxes_annotations / lane_annotations -> foxglove.messages.ImageAnnotations."""
    from foxglove.messages import ImageAnnotations, Point2, PointsAnnotation, PointsAnnotationType, TextAnnotation

    kinds = {POINTS: PointsAnnotationType.Points, LINE_LOOP: PointsAnnotationType.LineLoop,
             LINE_STRIP: PointsAnnotationType.LineStrip, LINE_LIST: PointsAnnotationType.LineList}
    points = [PointsAnnotation(timestamp=_stamp(p["timestamp"]), type=kinds[p["type"]],
                               points=[Point2(x=q["x"], y=q["y"]) for q in p["points"]],
                               outline_color=_color(p.get("outline_color")), fill_color=_color(p.get("fill_color")),
                               thickness=p["thickness"]) for p in annotations["points"]]
    texts = [TextAnnotation(timestamp=_stamp(t["timestamp"]),
                            position=Point2(x=t["position"]["x"], y=t["position"]["y"]), text=t["text"],
                            font_size=t["font_size"], text_color=_color(t.get("text_color")),
                            background_color=_color(t.get("background_color"))) for t in annotations["texts"]]
    return ImageAnnotations(timestamp=_stamp(annotations["timestamp"]), circles=[], points=points, texts=texts)


def encode_jpeg(bgr: np.ndarray, quality: int) -> bytes:
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {bgr.shape}")
    return data.tobytes()


def jpeg_image(stamp_ns: int, frame_id: str, bgr: np.ndarray, quality: int):
    """A BGR frame as foxglove.messages.CompressedImage (format 'jpeg')."""
    from foxglove.messages import CompressedImage

    return CompressedImage(timestamp=_stamp(timestamp(stamp_ns)), frame_id=frame_id,
                           data=encode_jpeg(bgr, quality), format="jpeg")


def depth_image(stamp_ns: int, frame_id: str, depth: np.ndarray):
    """An HxW depth map [m] as foxglove.messages.RawImage, encoding 32FC1 (little-endian), NaN where unknown."""
    from foxglove.messages import RawImage

    depth = np.ascontiguousarray(depth, dtype="<f4")
    if depth.ndim != 2:
        raise ValueError(f"a depth map is HxW, got shape {depth.shape}")
    height, width = depth.shape
    return RawImage(timestamp=_stamp(timestamp(stamp_ns)), frame_id=frame_id, width=width, height=height,
                    encoding="32FC1", step=4 * width, data=depth.tobytes())
