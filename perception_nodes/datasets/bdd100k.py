"""BDD100K: detection labels (JSON) and drivable-area maps, read into LabelledFrames.

Detection: `read(labels.json, images=None)`
    The det_20 / 2018 "list of frames" JSON: [{"name": "<image file>", "attributes": {weather, scene, timeofday},
    "labels": [{"category": ..., "attributes": {"occluded": bool, "truncated": bool, "trafficLightColor": ...},
    "box2d": {"x1", "y1", "x2", "y2"}}, ...]}, ...]. Labels without box2d (poly2d lanes / drivable areas of the
    2018 files) are skipped and counted in notes. A frame without "labels" has no objects.
    Images: the `images` folder, else `images/` beside the JSON, else the JSON's own folder. Every frame's
    image must exist (DatasetError naming the JSON and the image). Errors in the JSON name the file with the
    0-based index of the bad frame entry as the "line" (JSON has no useful lines).

    Class table (BDD100K category -> BoxLabel.label, kind, category)
        car / bus / truck           vehicle        car / bus / truck   CATEGORY_VEHICLE
        pedestrian (2018: person)   pedestrian     person              CATEGORY_PEDESTRIAN
        rider                       dont_care      rider               CATEGORY_PEDESTRIAN (a person on a bike)
        traffic light               traffic_light  traffic_light       CATEGORY_TRAFFIC_LIGHT
        traffic sign                dont_care      sign                CATEGORY_TRAFFIC_SIGN (BDD gives no type)
        train, motorcycle (motor), bicycle (bike), other person, other vehicle, trailer: dropped ("")
    Unknown categories with a box are dropped and counted in notes.
    trafficLightColor: red / yellow / green -> classes.LIGHT_RED / LIGHT_YELLOW / LIGHT_GREEN; none, NA or
    absent -> LIGHT_UNKNOWN. occluded -> occlusion 0.5, truncated -> truncation 0.5 (BDD gives flags, not
    shares); the flags are kept in attributes["occluded"], attributes["truncated"].

Drivable area: `read_drivable(masks_folder, images=None)`
    `<name>_drivable_id.png` (8-bit: 0 direct drivable, 1 alternative drivable, 2 background) or, when there is
    no id map, `<name>_drivable_color.png` (red direct, blue alternative, black background). The image
    `<name>.jpg` is looked up in `images` (default: `images/` beside the masks folder, else inside it).
    class_ids(): uint8 HxW, classes.ROAD for drivable (direct and alternative), types.OTHER_CLASS for
    background; a value outside 0..2 or another colour -> DatasetError naming the mask.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from perception_nodes import classes
from perception_nodes.datasets.types import DONT_CARE, OTHER_CLASS, BoxLabel, Dataset, DatasetError, LabelledFrame

CLASS_MAP: dict[str, str] = {
    "car": "vehicle", "bus": "vehicle", "truck": "vehicle", "pedestrian": "pedestrian", "person": "pedestrian",
    "rider": DONT_CARE, "traffic light": "traffic_light", "traffic sign": DONT_CARE,
    "train": "", "motorcycle": "", "motor": "", "bicycle": "", "bike": "", "other person": "",
    "other vehicle": "", "trailer": "",
}
# BDD category -> (kind, category) for the kept ones
_KIND_CATEGORY: dict[str, tuple[str, int]] = {
    "car": ("car", classes.CATEGORY_VEHICLE), "bus": ("bus", classes.CATEGORY_VEHICLE),
    "truck": ("truck", classes.CATEGORY_VEHICLE), "pedestrian": ("person", classes.CATEGORY_PEDESTRIAN),
    "person": ("person", classes.CATEGORY_PEDESTRIAN), "rider": ("rider", classes.CATEGORY_PEDESTRIAN),
    "traffic light": ("traffic_light", classes.CATEGORY_TRAFFIC_LIGHT),
    "traffic sign": ("sign", classes.CATEGORY_TRAFFIC_SIGN),
}
LIGHT_COLOURS = {"red": classes.LIGHT_RED, "yellow": classes.LIGHT_YELLOW, "green": classes.LIGHT_GREEN,
                 "none": classes.LIGHT_UNKNOWN, "NA": classes.LIGHT_UNKNOWN}
FLAG_SHARE = 0.5   # occlusion / truncation share given to a BDD "occluded" / "truncated" flag
DRIVABLE_CLASS_MAP: dict[str, str] = {"direct drivable": "road", "alternative drivable": "road", "background": ""}
# colour mask, BGR as cv2 reads it -> drivable id
_DRIVABLE_COLOURS = {(0, 0, 255): 0, (255, 0, 0): 1, (0, 0, 0): 2}


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        line = getattr(err, "lineno", None)
        raise DatasetError(path, f"not valid JSON ({err})", line) from None


def _images_dir(path: Path, images: Path | None) -> Path:
    if images is not None:
        if not Path(images).is_dir():
            raise DatasetError(images, "images folder does not exist")
        return Path(images)
    beside = path.parent / "images"
    return beside if beside.is_dir() else path.parent


def _box2d(path: Path, index: int, where: str, box: Any) -> tuple[float, float, float, float]:
    try:
        x1, y1, x2, y2 = (float(box[k]) for k in ("x1", "y1", "x2", "y2"))
    except (TypeError, KeyError, ValueError):
        raise DatasetError(path, f"{where}: box2d expected {{x1, y1, x2, y2}} numbers, got {box!r}", index) from None
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise DatasetError(path, f"{where}: box2d has a non-finite value", index)
    if x2 <= x1 or y2 <= y1:
        raise DatasetError(path, f"{where}: box2d x1 y1 x2 y2 = {x1:g} {y1:g} {x2:g} {y2:g}, expected x2 > x1 and "
                                 f"y2 > y1", index)
    return x1, y1, x2, y2


def _object(path: Path, index: int, where: str, label: dict, category: str) -> BoxLabel:
    box = _box2d(path, index, where, label["box2d"])
    attrs = label.get("attributes") or {}
    if not isinstance(attrs, dict):
        raise DatasetError(path, f"{where}: attributes expected a dict", index)
    occluded, truncated = bool(attrs.get("occluded", False)), bool(attrs.get("truncated", False))
    colour = attrs.get("trafficLightColor", "NA")
    if category == "traffic light" and colour not in LIGHT_COLOURS:
        raise DatasetError(path, f"{where}: trafficLightColor '{colour}', expected one of "
                                 f"{', '.join(LIGHT_COLOURS)}", index)
    kind, cat = _KIND_CATEGORY[category]
    return BoxLabel(box=box, category=cat, label=CLASS_MAP[category], source_class=category, kind=kind,
                    truncation=FLAG_SHARE if truncated else 0.0, occlusion=FLAG_SHARE if occluded else 0.0,
                    light_state=LIGHT_COLOURS[colour] if category == "traffic light" else 0,
                    attributes={"occluded": occluded, "truncated": truncated,
                                **({"id": label["id"]} if "id" in label else {})})


def _frame_objects(path: Path, index: int, entry: Any, counts: dict[str, int]) -> list[BoxLabel]:
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
        raise DatasetError(path, f"entry {index}: expected a dict with a string \"name\"", index)
    labels = entry.get("labels") or []
    if not isinstance(labels, list):
        raise DatasetError(path, f"entry {index}: \"labels\" expected a list", index)
    objects = []
    for j, label in enumerate(labels):
        where = f"entry {index} labels[{j}]"
        if not isinstance(label, dict) or not isinstance(label.get("category"), str):
            raise DatasetError(path, f"{where}: expected a dict with a string \"category\"", index)
        category = label["category"]
        if label.get("box2d") is None:
            counts["no box2d (poly2d lane / drivable area)"] = counts.get("no box2d (poly2d lane / drivable area)",
                                                                          0) + 1
            continue
        if CLASS_MAP.get(category, "") == "":
            reason = f"dropped '{category}'" if category in CLASS_MAP else f"unknown category '{category}'"
            counts[reason] = counts.get(reason, 0) + 1
            continue
        objects.append(_object(path, index, where, label, category))
    return objects


def read(path: Path, images: Path | None = None) -> Dataset:
    """Read a BDD100K detection labels JSON (list of frames); see the module docstring."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "expected a BDD100K labels .json file")
    data = _load_json(path)
    if not isinstance(data, list):
        raise DatasetError(path, f"expected a JSON list of frames, got {type(data).__name__}")
    image_dir = _images_dir(path, images)
    counts: dict[str, int] = {}
    frames = []
    for index, entry in enumerate(data):
        objects = _frame_objects(path, index, entry, counts)
        image_path = image_dir / entry["name"]
        if not image_path.is_file():
            raise DatasetError(path, f"entry {index}: image {image_path} does not exist", index)
        frames.append(LabelledFrame(name=str(Path(entry["name"]).with_suffix("")), image_path=image_path,
                                    objects=objects, meta={"attributes": entry.get("attributes") or {}}))
    notes = [f"images from {image_dir}"]
    notes += [f"skipped {n} labels: {reason}" for reason, n in sorted(counts.items())]
    return Dataset(format="bdd100k", root=path.parent, frames=frames, tasks=("detection",),
                   class_map=dict(CLASS_MAP), notes=notes)


# ---------------------------------------------------------------------------------------
# drivable area
# ---------------------------------------------------------------------------------------
def _drivable_ids(mask_path: Path) -> np.ndarray:
    """0 direct / 1 alternative / 2 background, from an id map or a colour mask."""
    import cv2

    raw = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(mask_path, "not a readable PNG")
    if mask_path.name.endswith("_drivable_id.png"):
        if raw.ndim != 2 or raw.dtype != np.uint8:
            raise DatasetError(mask_path, f"expected an 8-bit single-channel id map, got {raw.dtype} {raw.shape}")
        if raw.max(initial=0) > 2:
            raise DatasetError(mask_path, f"pixel value {int(raw.max())} outside 0..2 (0 direct, 1 alternative, "
                                          "2 background)")
        return raw
    if raw.ndim != 3 or raw.dtype != np.uint8:
        raise DatasetError(mask_path, f"expected an 8-bit colour mask, got {raw.dtype} {raw.shape}")
    bgr = raw[..., :3]
    ids = np.full(bgr.shape[:2], 255, np.uint8)
    for colour, value in _DRIVABLE_COLOURS.items():
        ids[np.all(bgr == colour, axis=-1)] = value
    if (ids == 255).any():
        y, x = np.argwhere(ids == 255)[0]
        raise DatasetError(mask_path, f"pixel ({x}, {y}) has colour BGR {tuple(int(c) for c in bgr[y, x])}, expected "
                                      "red (direct), blue (alternative) or black (background)")
    return ids


def drivable_class_ids(mask_path: Path) -> np.ndarray:
    """uint8 HxW: classes.ROAD where drivable (direct or alternative), OTHER_CLASS elsewhere."""
    return np.where(_drivable_ids(mask_path) <= 1, classes.ROAD, OTHER_CLASS).astype(np.uint8)


def _reader(mask_path: Path) -> Callable[[], np.ndarray]:
    return lambda: drivable_class_ids(mask_path)


def read_drivable(path: Path, images: Path | None = None) -> Dataset:
    """Read a folder of BDD100K drivable maps (*_drivable_id.png, else *_drivable_color.png)."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "expected a folder of *_drivable_id.png / *_drivable_color.png masks")
    masks = {p.name[:-len("_drivable_id.png")]: p for p in root.glob("*_drivable_id.png")}
    colour_only = {p.name[:-len("_drivable_color.png")]: p for p in root.glob("*_drivable_color.png")}
    notes = []
    if colour_only.keys() & masks.keys():
        notes.append(f"{len(colour_only.keys() & masks.keys())} frames have both maps: the id map is read")
    masks = {**colour_only, **masks}
    if not masks:
        raise DatasetError(root, "no *_drivable_id.png or *_drivable_color.png masks")
    if images is not None:
        image_dir = Path(images)
    else:
        image_dir = next((d for d in (root.parent / "images", root / "images") if d.is_dir()), root.parent / "images")
    if not image_dir.is_dir():
        raise DatasetError(image_dir, "images folder does not exist (pass images=)")
    frames = []
    for name, mask_path in sorted(masks.items()):
        image_path = image_dir / f"{name}.jpg"
        if not image_path.is_file():
            raise DatasetError(mask_path, f"no image for this mask (expected {image_path})")
        frames.append(LabelledFrame(name=name, image_path=image_path, class_ids_reader=_reader(mask_path),
                                    meta={"mask_path": mask_path}))
    notes.append(f"images from {image_dir}")
    return Dataset(format="bdd100k-drivable", root=root, frames=frames, tasks=("segmentation",),
                   class_map=dict(DRIVABLE_CLASS_MAP), notes=notes)
