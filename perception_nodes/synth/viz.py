"""Visualisation of synthetic frames: depth / class colour maps, GT overlays, contact sheets."""
from __future__ import annotations

import cv2
import numpy as np

from .. import classes as C
from .camera import CameraModel
from .drive import render_scene
from .types import SynthFrame
from .world import World

# Cityscapes colours (RGB), index = train id
_PALETTE_RGB = [(128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
                (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
                (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32)]
PALETTE_BGR = np.zeros((256, 3), np.uint8)
PALETTE_BGR[:len(_PALETTE_RGB)] = np.array(_PALETTE_RGB, np.uint8)[:, ::-1]
LANE_COLOURS = {-2: (255, 160, 0), -1: (0, 255, 255), 1: (0, 255, 0), 2: (255, 0, 255)}


def colour_depth(depth: np.ndarray, max_depth: float = 80.0, min_depth: float = 2.0) -> np.ndarray:
    """Log-depth TURBO map (near = red, max_depth and beyond = dark blue), sky black."""
    finite = np.isfinite(depth)
    d = np.clip(np.where(finite, depth, max_depth), min_depth, max_depth)
    v = 1.0 - np.log(d / min_depth) / np.log(max_depth / min_depth)
    out = cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[~finite] = 0
    return out


def colour_classes(class_ids: np.ndarray) -> np.ndarray:
    return PALETTE_BGR[class_ids]


def draw_gt(img: np.ndarray, frame: SynthFrame, scale: float = 1.0) -> np.ndarray:
    """Boxes (with label, light state, distance) and lane polylines drawn on img (a copy)."""
    out = img.copy()
    if len(frame.ego_lane_polygon):
        poly = np.round(frame.ego_lane_polygon * scale).astype(np.int32)
        cv2.polylines(out, [poly], True, (255, 255, 255), 1, cv2.LINE_AA)
    for lane in frame.lanes:
        pts = np.round(lane.points_px * scale).astype(np.int32)
        cv2.polylines(out, [pts], False, LANE_COLOURS.get(lane.position, (255, 255, 255)), 2, cv2.LINE_AA)
    for o in frame.objects:
        if o.occlusion > 0.8:
            continue
        x0, y0, x1, y1 = (int(round(v * scale)) for v in o.box)
        if y1 - y0 < 10:
            continue
        cv2.rectangle(out, (x0, y0), (x1, y1), (255, 255, 255), 1)
        name = o.label if o.kind != "traffic_light" else f"light {C.LIGHT_NAMES[o.light_state]}"
        cv2.putText(out, f"{name} {o.distance_m:.0f}m", (x0, max(y0 - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _pick_seeds(start: int, rows: int) -> list[int]:
    """Seeds with varied time of day, lane count, markings and curvature (cheap: configs only)."""
    wanted = [("day", False, True), ("night", False, False), ("dusk", False, True), ("day", True, False),
              ("day", False, False), ("night", False, True), ("dusk", True, False), ("day", False, True)]
    chosen: list[int] = []
    seed = start
    for row in range(rows):
        tod, unmarked, curved = wanted[row % len(wanted)]
        for s in range(seed, seed + 400):
            cfg = World(s).cfg
            if s in chosen or cfg.time_of_day != tod or cfg.unmarked != unmarked:
                continue
            if curved != (abs(cfg.k0) > 1 / 600) or (chosen and World(chosen[-1]).cfg.n_lanes == cfg.n_lanes):
                continue
            chosen.append(s)
            break
        else:
            chosen.append(seed + row)
    return chosen


def contact_sheet(start_seed: int, rows: int = 8, cell_width: int = 480, random_camera: bool = False,
                  sensor_strength: float = 0.0, wide: bool = False, parked: bool = False) -> np.ndarray:
    """Rows of [image | depth | class ids with GT overlay] for varied scenes.

    random_camera: each scene through camera.random_camera(seed) at cell_width (rows as tall as its aspect),
    the GT also drawn on the image and the hood's ego mask outlined in yellow; sensor_strength > 0: the image
    through sensor.sensor_effects(image, seed, strength); wide / parked: World's options."""
    from .camera import random_camera as sample_camera
    from .sensor import sensor_effects

    full = CameraModel()
    cell_h = int(round(cell_width * full.height / full.width))
    cam = full.scaled(cell_width, cell_h)
    lines = []
    for seed in _pick_seeds(start_seed, rows):
        f = render_scene(seed, sample_camera(seed, width=cell_width) if random_camera else cam, wide=wide,
                         parked=parked)
        label = f"seed {seed}  {f.meta['time_of_day']}  lanes {f.meta['n_lanes']}" + (
            "  unmarked" if f.meta["unmarked"] else "") + f"  k={f.meta['curvature']:.4f}"
        img = f.image.copy()
        if sensor_strength > 0:
            img = sensor_effects(img, seed, sensor_strength)
        gt = draw_gt(colour_classes(f.class_ids), f)
        if random_camera:
            c = f.camera
            label += (f"  hfov {2 * np.degrees(np.arctan(c.width / 2 / c.fx)):.0f}  roll {c.roll_deg:.1f}"
                      f"  k1 {c.k1:.2f}")
            img = draw_gt(img, f)
            if c.has_hood:
                from perception_nodes.core.ego_mask import parse_ego_mask
                poly = parse_ego_mask(f.meta["ego_mask"]).pixel_polygon(c.width, c.height) - 0.5
                for panel in (img, gt):
                    cv2.polylines(panel, [np.round(poly).astype(np.int32)], True, (0, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        lines.append(np.hstack([img, colour_depth(f.depth), gt]))
    header = np.zeros((28, lines[0].shape[1], 3), np.uint8)
    for i, title in enumerate(("image (BGR, with noise / blur)", "z-depth (log scale 2-80 m, sky black)",
                               "class ids (Cityscapes) + boxes + lanes + ego lane")):
        cv2.putText(header, title, (i * cell_width + 8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return np.vstack([header] + lines)
