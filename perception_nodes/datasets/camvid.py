"""CamVid reader, the 12-class SegNet release: `<split>/*.png` images, `<split>annot/*.png` masks.

Format
    <root>/train/0001TP_006690.png        the image (480x360 in the SegNet release)
    <root>/trainannot/0001TP_006690.png   the mask, one class index 0..11 per pixel
    splits: train, val, test (option `split`, default "train"), or option `list_file`: a SegNet list,
    lines "/SegNet/CamVid/train/x.png /SegNet/CamVid/trainannot/x.png" (image, mask); everything up to
    and including "CamVid/" is dropped and the rest resolved under the root (relative to the root or
    absolute; a relative list file is looked up under the root first).
Frames: every mask of the split (sorted by name) with its image of the same name (a mask without its
image is an error), named by the file stem. The mask is read when LabelledFrame.class_ids() is called:
its size must equal the image's and its values be 0..11. CamVid has no camera intrinsics (None).

Class table: SegNet index, CamVid class -> our train id (classes.CITYSCAPES_TRAIN_IDS)
     0 Sky         sky (10)              6 SignSymbol  traffic_sign (7)
     1 Building    building (2)          7 Fence       fence (4)
     2 Pole        pole (5)              8 Car         car (13)
     3 Road        road (0)              9 Pedestrian  person (11)
     4 Pavement    sidewalk (1)         10 Bicyclist   bicycle (18)
     5 Tree        vegetation (8)       11 Unlabelled  void (255)
(SegNet's Bicyclist covers rider and bicycle together; it maps to bicycle.)

Boxes from the masks (read_boxes, format "camvid-boxes"): CamVid labels no boxes, but each connected
component of a Car or Pedestrian mask is one object unless objects touch. A component of a single
object's shape becomes a box (BOX_RULES: height, height / width, share of the box it fills); any other
Car / Pedestrian component (a row of parked cars, a group of people), every Bicyclist component and
every SignSymbol component (signs and traffic lights, which CamVid does not tell apart) becomes a
don't-care region, so a trainer neither learns it as background nor as a wrong box. The SegNet release
is CamVid halved (960x720 -> 480x360): LabelledFrame.meta["detection_scale"] = 2 tells a trainer to
restore the camera's size, at which the objects have their real pixel sizes.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from perception_nodes.classes import CATEGORY_PEDESTRIAN, CATEGORY_VEHICLE, CITYSCAPES_TRAIN_IDS, UNLABELLED
from perception_nodes.datasets.cityscapes import read_label_png
from perception_nodes.datasets.types import (DONT_CARE, BoxLabel, Dataset, DatasetError, LabelledFrame,
                                             resolve_list_file, token_lines)

SEGNET_CLASSES = ("Sky", "Building", "Pole", "Road", "Pavement", "Tree", "SignSymbol", "Fence", "Car",
                  "Pedestrian", "Bicyclist", "Unlabelled")
# CamVid (SegNet) class -> our train-id name ("" = void, 255)
CLASS_MAP: dict[str, str] = {
    "Sky": "sky", "Building": "building", "Pole": "pole", "Road": "road", "Pavement": "sidewalk",
    "Tree": "vegetation", "SignSymbol": "traffic_sign", "Fence": "fence", "Car": "car", "Pedestrian": "person",
    "Bicyclist": "bicycle", "Unlabelled": "",
}
SPLITS = ("train", "val", "test")
SEGNET_SCALE = 2.0  # the SegNet release's images are CamVid's 960x720 halved


@dataclass(frozen=True)
class BoxRule:
    """What a mask component of one object looks like, in the SegNet release's pixels."""
    label: str
    category: int
    kind: str
    min_height: float
    min_aspect: float    # height / width
    max_aspect: float
    min_fill: float      # component pixels / box area


BOX_RULES: dict[str, BoxRule] = {
    "Car": BoxRule("vehicle", CATEGORY_VEHICLE, "car", 8, 1 / 3.0, 1.25, 0.5),
    "Pedestrian": BoxRule("pedestrian", CATEGORY_PEDESTRIAN, "person", 10, 1.7, 5.0, 0.3),
}
DONT_CARE_CLASSES = ("Car", "Pedestrian", "Bicyclist", "SignSymbol")  # their components that are no box
DONT_CARE_MARGIN = 2  # px around a don't-care region (anti-aliased mask edges)


def segnet_lut() -> np.ndarray:
    """256-entry table: a SegNet mask value -> our train id; -1 (invalid) above 11."""
    lut = np.full(256, -1, np.int16)
    for index, name in enumerate(SEGNET_CLASSES):
        ours = CLASS_MAP[name]
        lut[index] = CITYSCAPES_TRAIN_IDS[ours] if ours else UNLABELLED
    return lut


_LUT = segnet_lut()


def read(path: Path, split: str = "train", list_file: str | Path | None = None, **options: Any) -> Dataset:
    """The CamVid frames of `split` (or of the SegNet `list_file`) under the root `path`."""
    if options:
        raise TypeError(f"camvid.read: unknown options {sorted(options)}")
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "is not a folder (expected the CamVid root with train/, trainannot/, ...)")
    if list_file is None:
        pairs = _split_pairs(root, split)
        notes = [f"split '{split}'"]
        labelled = {image for image, _ in pairs}
        unlabelled = sum(image not in labelled for image in (root / split).glob("*.png"))
        if unlabelled:
            notes.append(f"{unlabelled} image(s) in {split}/ without a mask in {split}annot/: not frames")
    else:
        list_path = resolve_list_file(root, list_file)
        pairs = _listed(root, list_path)
        notes = [f"frames from the list file {list_path}"]
    notes.append("CamVid has no camera intrinsics: intrinsics None")
    frames = [_frame(image, mask) for image, mask in pairs]
    return Dataset("camvid", root, frames, ("segmentation",), dict(CLASS_MAP), notes)


def read_boxes(path: Path, split: str = "train", list_file: str | Path | None = None,
               **options: Any) -> Dataset:
    """The frames of read(), labelled for detection with boxes from their masks' components (BOX_RULES)."""
    if options:
        raise TypeError(f"camvid.read_boxes: unknown options {sorted(options)}")
    masks = read(path, split=split, list_file=list_file)
    frames = []
    for frame in masks.frames:
        raw = _raw_mask(Path(frame.meta["label_file"]))
        frames.append(LabelledFrame(name=frame.name, image_path=frame.image_path, objects=mask_boxes(raw),
                                    meta={**frame.meta, "detection_scale": SEGNET_SCALE}))
    counts = {label: sum(o.label == label for f in frames for o in f.objects) for label in ("vehicle", "pedestrian")}
    notes = masks.notes + [f"boxes from mask components: {counts['vehicle']} vehicle, {counts['pedestrian']} "
                           f"pedestrian; {sum(o.dont_care for f in frames for o in f.objects)} don't-care regions"]
    class_map = {name: rule.label for name, rule in BOX_RULES.items()}
    class_map.update({name: DONT_CARE for name in DONT_CARE_CLASSES if name not in BOX_RULES})
    return Dataset("camvid-boxes", masks.root, frames, ("detection",), class_map, notes)


def mask_boxes(mask: np.ndarray) -> list[BoxLabel]:
    """The boxes and don't-care regions of one SegNet mask (HxW class indices 0..11)."""
    import cv2

    objects = []
    for class_name in DONT_CARE_CLASSES:
        pixels = (mask == SEGNET_CLASSES.index(class_name)).astype(np.uint8)
        count, _, stats, _ = cv2.connectedComponentsWithStats(pixels)
        rule = BOX_RULES.get(class_name)
        for x, y, w, h, area in stats[1:count]:
            box = (float(x), float(y), float(x + w), float(y + h))
            if rule is not None and _one_object(rule, w, h, area):
                objects.append(BoxLabel(box=box, category=rule.category, label=rule.label,
                                        source_class=class_name, kind=rule.kind))
            elif max(w, h) >= 3:
                m = DONT_CARE_MARGIN
                objects.append(BoxLabel(box=(box[0] - m, box[1] - m, box[2] + m, box[3] + m), category=-1,
                                        label=DONT_CARE, source_class=class_name))
    return objects


def _one_object(rule: BoxRule, width: int, height: int, area: int) -> bool:
    return (height >= rule.min_height and rule.min_aspect <= height / width <= rule.max_aspect
            and area >= rule.min_fill * width * height)


def _raw_mask(path: Path) -> np.ndarray:
    """A SegNet mask's class indices, checked as class_ids() checks them."""
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise DatasetError(path, "not a readable single-channel label PNG")
    if raw.max(initial=0) >= len(SEGNET_CLASSES):
        raise DatasetError(path, f"holds value(s) {np.unique(raw[raw >= len(SEGNET_CLASSES)])[:10].tolist()} "
                                 "(expected SegNet CamVid class indices 0..11)")
    return raw


def _split_pairs(root: Path, split: str) -> list[tuple[Path, Path]]:
    if split not in SPLITS:
        raise ValueError(f"camvid split must be one of {SPLITS}, got '{split}'")
    masks_dir = root / f"{split}annot"
    if not masks_dir.is_dir():
        raise DatasetError(masks_dir, f"does not exist (expected the '{split}' masks folder)")
    pairs = []
    for mask in sorted(masks_dir.glob("*.png")):
        image = root / split / mask.name
        if not image.is_file():
            raise DatasetError(mask, f"its image {image} does not exist")
        pairs.append((image, mask))
    return pairs


def _under_root(root: Path, listed: str) -> Path:
    """A SegNet list path ("/SegNet/CamVid/train/x.png") under our root ("<root>/train/x.png")."""
    marker = "CamVid/"
    rest = listed[listed.index(marker) + len(marker):] if marker in listed else listed
    return root / rest.lstrip("/")


def _listed(root: Path, list_path: Path) -> list[tuple[Path, Path]]:
    pairs = []
    for line_no, tokens in token_lines(list_path):
        if len(tokens) != 2:
            raise DatasetError(list_path, f"{len(tokens)} path(s) (expected 'image_path mask_path')", line_no)
        image, mask = (_under_root(root, token) for token in tokens)
        if not mask.is_file():
            raise DatasetError(list_path, f"listed mask {mask} does not exist", line_no)
        if not image.is_file():
            raise DatasetError(list_path, f"listed image {image} does not exist (its mask is {mask})", line_no)
        pairs.append((image, mask))
    return pairs


def _frame(image: Path, mask: Path) -> LabelledFrame:
    reader = partial(read_label_png, mask, image, _LUT, "SegNet CamVid class indices 0..11")
    return LabelledFrame(name=mask.stem, image_path=image, class_ids_reader=reader,
                         meta={"split": image.parent.name, "label_file": str(mask)})
