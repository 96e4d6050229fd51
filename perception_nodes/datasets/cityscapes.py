"""Cityscapes gtFine reader: fine semantic labels mapped to our Cityscapes train ids.

Format
    <root>/leftImg8bit/<split>/<city>/<name>_leftImg8bit.png        the image (2048x1024)
    <root>/gtFine/<split>/<city>/<name>_gtFine_labelIds.png          label ids 0..33 (-1 written as 255)
    <root>/gtFine/<split>/<city>/<name>_gtFine_labelTrainIds.png     train ids 0..18, 255 void (optional;
                                                                     used as is when present)
    <root>/camera/<split>/<city>/<name>_camera.json                  {"intrinsic": {"fx", "fy", "u0", "v0"}}
                                                                     (optional)
<name> is "<city>_<seq>_<frame>" (e.g. aachen_000001_000019), also the frame's name. Option `split`
(a name or a list of names; default: every split folder under gtFine/). Frames: every gtFine label of
the splits (sorted), each needing its image (a label without its image is an error); images without a
label are not frames. The mask is read when LabelledFrame.class_ids() is called: its size must equal
the image's, and its values must be in the table below (labelIds) or 0..18 / 255 (labelTrainIds).
Intrinsics from the camera JSON when present, else None (noted).

Class table: label id, Cityscapes name -> our train id (classes.CITYSCAPES_TRAIN_IDS), the
cityscapesScripts table; "-" = void (255)
     0 unlabeled -          9 parking -          18 polegroup -        27 truck 14
     1 ego vehicle -       10 rail track -       19 traffic light 6    28 bus 15
     2 rectification b. -  11 building 2         20 traffic sign 7     29 caravan -
     3 out of roi -        12 wall 3             21 vegetation 8       30 trailer -
     4 static -            13 fence 4            22 terrain 9          31 train 16
     5 dynamic -           14 guard rail -       23 sky 10             32 motorcycle 17
     6 ground -            15 bridge -           24 person 11          33 bicycle 18
     7 road 0              16 tunnel -           25 rider 12           -1 license plate - (stored as 255)
     8 sidewalk 1          17 pole 5             26 car 13
"""
from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from perception_nodes.classes import CITYSCAPES_TRAIN_IDS, UNLABELLED
from perception_nodes.datasets.types import Dataset, DatasetError, Intrinsics, LabelledFrame

LABEL_IDS: dict[int, str] = {
    0: "unlabeled", 1: "ego vehicle", 2: "rectification border", 3: "out of roi", 4: "static", 5: "dynamic",
    6: "ground", 7: "road", 8: "sidewalk", 9: "parking", 10: "rail track", 11: "building", 12: "wall",
    13: "fence", 14: "guard rail", 15: "bridge", 16: "tunnel", 17: "pole", 18: "polegroup",
    19: "traffic light", 20: "traffic sign", 21: "vegetation", 22: "terrain", 23: "sky", 24: "person",
    25: "rider", 26: "car", 27: "truck", 28: "bus", 29: "caravan", 30: "trailer", 31: "train",
    32: "motorcycle", 33: "bicycle", -1: "license plate",
}
_VOID = ("unlabeled", "ego vehicle", "rectification border", "out of roi", "static", "dynamic", "ground",
         "parking", "rail track", "guard rail", "bridge", "tunnel", "polegroup", "caravan", "trailer",
         "license plate")
# Cityscapes class name -> our train-id name ("" = void, 255)
CLASS_MAP: dict[str, str] = {name: ("" if name in _VOID else name.replace(" ", "_"))
                             for name in LABEL_IDS.values()}

IMAGE_SUFFIX = "_leftImg8bit.png"
LABEL_IDS_SUFFIX, TRAIN_IDS_SUFFIX = "_gtFine_labelIds.png", "_gtFine_labelTrainIds.png"
_INVALID = -1  # a lookup-table entry for a value the format does not allow


def label_id_lut() -> np.ndarray:
    """256-entry table: a labelIds PNG value -> our train id (255 void), _INVALID outside 0..33 / 255."""
    lut = np.full(256, _INVALID, np.int16)
    for label_id, name in LABEL_IDS.items():
        ours = CLASS_MAP[name]
        lut[label_id & 0xFF] = CITYSCAPES_TRAIN_IDS[ours] if ours else UNLABELLED  # -1 is stored as 255
    return lut


def train_id_lut() -> np.ndarray:
    """256-entry table for labelTrainIds PNGs: 0..18 and 255 kept, anything else _INVALID."""
    lut = np.full(256, _INVALID, np.int16)
    lut[:len(CITYSCAPES_TRAIN_IDS)] = np.arange(len(CITYSCAPES_TRAIN_IDS))
    lut[UNLABELLED] = UNLABELLED
    return lut


def read(path: Path, split: str | Sequence[str] | None = None, **options: Any) -> Dataset:
    """The gtFine frames of `split` (default every split present) under the Cityscapes root `path`."""
    if options:
        raise TypeError(f"cityscapes.read: unknown options {sorted(options)}")
    root = Path(path)
    if not (root / "gtFine").is_dir():
        raise DatasetError(root / "gtFine", "does not exist (expected a Cityscapes root with gtFine/ and leftImg8bit/)")
    splits = _splits(root, split)
    frames: list[LabelledFrame] = []
    for name in splits:
        frames += [_frame(root, name, label) for label in _labels(root / "gtFine" / name)]
    notes = [f"splits read: {', '.join(splits)}"]
    unlabelled = _images_without_label(root, splits, {f.image_path for f in frames})
    if unlabelled:
        notes.append(f"{unlabelled} image(s) under leftImg8bit/ without a gtFine label: not frames")
    no_camera = sum(f.intrinsics is None for f in frames)
    if no_camera:
        notes.append(f"{no_camera} frame(s) without camera/<split>/<city>/<name>_camera.json: intrinsics None")
    if "test" in splits:
        notes.append("split 'test': Cityscapes withholds the test labels, its gtFine masks are placeholders")
    return Dataset("cityscapes", root, frames, ("segmentation",), dict(CLASS_MAP), notes)


def read_label_png(label_path: Path, image_path: Path, lut: np.ndarray, expected: str) -> np.ndarray:
    """A single-channel label PNG mapped through `lut` -> HxW uint8; DatasetError (naming the label
    file) when it is unreadable, its size differs from its image's or a value is _INVALID in `lut`."""
    import cv2

    raw = cv2.imread(str(label_path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(label_path, "not a readable image (expected a single-channel label PNG)")
    if raw.ndim != 2:
        raise DatasetError(label_path, f"has {raw.shape[2]} channels (expected a single-channel label PNG)")
    height, width = image_size(image_path)
    if raw.shape != (height, width):
        raise DatasetError(label_path, f"is {raw.shape[1]}x{raw.shape[0]} but its image {image_path} is "
                                       f"{width}x{height} (expected the same size)")
    values = raw.astype(np.int64)
    mapped = np.where((values >= 0) & (values < len(lut)), lut[np.clip(values, 0, len(lut) - 1)], _INVALID)
    if (mapped == _INVALID).any():
        bad = np.unique(values[mapped == _INVALID])
        raise DatasetError(label_path, f"holds value(s) {bad[:10].tolist()} (expected {expected})")
    return mapped.astype(np.uint8)


def image_size(image_path: Path) -> tuple[int, int]:
    """(height, width) of an image; a PNG's from its header (no decoding), anything else decoded."""
    if not image_path.is_file():
        raise DatasetError(image_path, "image file does not exist")
    with open(image_path, "rb") as f:
        head = f.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
    import cv2

    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError(image_path, "not a readable image (expected PNG / JPEG)")
    return image.shape[0], image.shape[1]


_LABEL_ID_LUT, _TRAIN_ID_LUT = label_id_lut(), train_id_lut()


def _splits(root: Path, split: str | Sequence[str] | None) -> list[str]:
    if split is None:
        found = sorted(p.name for p in (root / "gtFine").iterdir() if p.is_dir())
        if not found:
            raise DatasetError(root / "gtFine", "holds no split folder (expected train/, val/, test/)")
        return found
    names = [split] if isinstance(split, str) else list(split)
    for name in names:
        if not (root / "gtFine" / name).is_dir():
            raise DatasetError(root / "gtFine" / name, f"split '{name}' does not exist")
    return names


def _images_without_label(root: Path, splits: list[str], labelled: set[Path]) -> int:
    return sum(image not in labelled for split in splits
               for image in (root / "leftImg8bit" / split).glob("*/*" + IMAGE_SUFFIX))


def _labels(split_dir: Path) -> list[Path]:
    """One label per frame: its labelTrainIds PNG when present, else its labelIds PNG."""
    by_name: dict[Path, Path] = {}
    for label in sorted(split_dir.glob("*/*" + LABEL_IDS_SUFFIX)):
        by_name[label.parent / label.name[:-len(LABEL_IDS_SUFFIX)]] = label
    for label in sorted(split_dir.glob("*/*" + TRAIN_IDS_SUFFIX)):
        by_name[label.parent / label.name[:-len(TRAIN_IDS_SUFFIX)]] = label
    return [by_name[key] for key in sorted(by_name)]


def _frame(root: Path, split: str, label: Path) -> LabelledFrame:
    train_ids = label.name.endswith(TRAIN_IDS_SUFFIX)
    name = label.name[:-len(TRAIN_IDS_SUFFIX if train_ids else LABEL_IDS_SUFFIX)]
    city = label.parent.name
    image = root / "leftImg8bit" / split / city / (name + IMAGE_SUFFIX)
    if not image.is_file():
        raise DatasetError(label, f"its image {image} does not exist")
    if train_ids:
        reader = partial(read_label_png, label, image, _TRAIN_ID_LUT, "train ids 0..18 or 255")
    else:
        reader = partial(read_label_png, label, image, _LABEL_ID_LUT, "Cityscapes label ids 0..33, or 255 for -1")
    camera = root / "camera" / split / city / (name + "_camera.json")
    return LabelledFrame(name=name, image_path=image, class_ids_reader=reader,
                         intrinsics=_intrinsics(camera) if camera.is_file() else None,
                         meta={"split": split, "city": city, "label_file": str(label),
                               "label_kind": "labelTrainIds" if train_ids else "labelIds"})


def _intrinsics(camera: Path) -> Intrinsics:
    expected = 'expected {"intrinsic": {"fx": .., "fy": .., "u0": .., "v0": ..}}'
    try:
        intrinsic = json.loads(camera.read_text())["intrinsic"]
        return Intrinsics(*(float(intrinsic[key]) for key in ("fx", "fy", "u0", "v0")))
    except json.JSONDecodeError as err:
        raise DatasetError(camera, f"not JSON ({err.msg}; {expected})", err.lineno) from None
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(camera, f"no usable intrinsic ({type(err).__name__}: {err}; {expected})") from None
