"""COCO detection JSON (instances_*.json), read into LabelledFrames.

`read(annotations.json, images=None)`: "images" [{id, file_name, width, height}], "annotations" [{id, image_id,
category_id, bbox [x, y, w, h] px, iscrowd}], "categories" [{id, name}]. Every image entry is a frame (one
without annotations has no objects). Segmentations, areas and keypoints are not read.

Image folder, first that exists: the `images` option; a folder named like the JSON's stem without
"instances_" (instances_val2017.json -> val2017/) beside the JSON, or beside its folder (the COCO layout
annotations/instances_val2017.json + val2017/); `images/` beside the JSON or beside its folder; the JSON's own
folder. Every image must exist (DatasetError naming the JSON and the image).

Class table (COCO category name -> BoxLabel.label, kind, category)
    car / bus / truck   vehicle        car / bus / truck   CATEGORY_VEHICLE
    person              pedestrian     person              CATEGORY_PEDESTRIAN
    traffic light       traffic_light  traffic_light       CATEGORY_TRAFFIC_LIGHT (colour LIGHT_UNKNOWN: COCO
                                                           has none, so any colour matches in the metrics)
    stop sign           stop           sign                CATEGORY_TRAFFIC_SIGN, sign_type SIGN "stop"
    every other category: dropped (""), counted in notes.
iscrowd = 1 (a region of many objects) -> label DONT_CARE with that category (source_class keeps the name).
Errors name the JSON file and the annotation's index and id (JSON has no useful lines; DatasetError.line is
None).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from perception_nodes import classes
from perception_nodes.datasets.types import DONT_CARE, BoxLabel, Dataset, DatasetError, LabelledFrame

CLASS_MAP: dict[str, str] = {
    "car": "vehicle", "bus": "vehicle", "truck": "vehicle", "person": "pedestrian",
    "traffic light": "traffic_light", "stop sign": "stop",
    # the other road users COCO has, listed so the table shows they are dropped on purpose
    "bicycle": "", "motorcycle": "", "train": "",
}
KINDS: dict[str, str] = {"car": "car", "bus": "bus", "truck": "truck", "person": "person",
                         "traffic light": "traffic_light", "stop sign": "sign"}


def class_of(name: str) -> str:
    """Our class of a COCO category name ("" = not used)."""
    return CLASS_MAP.get(name, "")


def make_label(box: tuple[float, float, float, float], source_class: str, ours: str, kind: str,
               dont_care: bool = False) -> BoxLabel:
    """A BoxLabel of our class `ours` (category, sign type from classes.py); DONT_CARE with it when dont_care."""
    return BoxLabel(box=box, category=classes.category_of_class(ours), label=DONT_CARE if dont_care else ours,
                    source_class=source_class, kind=kind, sign_type=classes.sign_type_of_class(ours),
                    light_state=classes.LIGHT_UNKNOWN)


def _load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(path, f"not valid JSON ({err})", getattr(err, "lineno", None)) from None
    if not isinstance(data, dict) or not all(isinstance(data.get(k), list) for k in ("images", "categories")):
        raise DatasetError(path, "expected a COCO object with \"images\" and \"categories\" lists")
    if not isinstance(data.get("annotations", []), list):
        raise DatasetError(path, "\"annotations\" expected a list")
    return data


def images_dir(path: Path, images: Path | None = None) -> Path:
    """The image folder of a COCO JSON (module docstring: lookup order)."""
    if images is not None:
        if not Path(images).is_dir():
            raise DatasetError(images, "images folder does not exist")
        return Path(images)
    stem = path.stem.removeprefix("instances_")
    for candidate in (path.parent / stem, path.parent.parent / stem, path.parent / "images",
                      path.parent.parent / "images"):
        if candidate.is_dir():
            return candidate
    return path.parent


def _bbox(path: Path, where: str, ann: dict) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in ann["bbox"])
    except (KeyError, TypeError, ValueError):
        raise DatasetError(path, f"{where}: bbox expected [x, y, w, h] numbers, got {ann.get('bbox')!r}") from None
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise DatasetError(path, f"{where}: bbox has a non-finite value")
    if w <= 0 or h <= 0:
        raise DatasetError(path, f"{where}: bbox [x, y, w, h] = {[x, y, w, h]}, expected w > 0 and h > 0")
    return x, y, x + w, y + h


def read(path: Path, images: Path | None = None) -> Dataset:
    """Read a COCO detection annotations JSON; see the module docstring."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "expected a COCO annotations .json file")
    data = _load(path)
    try:
        categories = {int(c["id"]): str(c["name"]) for c in data["categories"]}
        entries = {int(im["id"]): str(im["file_name"]) for im in data["images"]}
    except (KeyError, TypeError, ValueError):
        raise DatasetError(path, "categories expected {id, name}, images expected {id, file_name}") from None
    image_dir = images_dir(path, images)
    objects: dict[int, list[BoxLabel]] = {image_id: [] for image_id in entries}
    dropped: dict[str, int] = {}
    for index, ann in enumerate(data.get("annotations", [])):
        where = f"annotations[{index}] (id {ann.get('id') if isinstance(ann, dict) else '?'})"
        if not isinstance(ann, dict):
            raise DatasetError(path, f"{where}: expected a dict")
        if ann.get("category_id") not in categories:
            raise DatasetError(path, f"{where}: category_id {ann.get('category_id')!r} is not in categories")
        if ann.get("image_id") not in entries:
            raise DatasetError(path, f"{where}: image_id {ann.get('image_id')!r} is not in images")
        box = _bbox(path, where, ann)
        name = categories[ann["category_id"]]
        ours = class_of(name)
        if not ours:
            dropped[name] = dropped.get(name, 0) + 1
            continue
        objects[ann["image_id"]].append(make_label(box, name, ours, KINDS[name], dont_care=ann.get("iscrowd") == 1))
    frames = []
    for image_id, file_name in entries.items():
        image_path = image_dir / file_name
        if not image_path.is_file():
            raise DatasetError(path, f"image id {image_id}: {image_path} does not exist")
        frames.append(LabelledFrame(name=str(Path(file_name).with_suffix("")), image_path=image_path,
                                    objects=objects[image_id], meta={"image_id": image_id}))
    notes = [f"images from {image_dir}"]
    if dropped:
        notes.append("dropped annotations of categories we do not use: "
                     + ", ".join(f"{k} {n}" for k, n in sorted(dropped.items())))
    class_map = {name: class_of(name) for name in categories.values()}
    return Dataset(format="coco", root=path.parent, frames=frames, tasks=("detection",), class_map=class_map,
                   notes=notes)
