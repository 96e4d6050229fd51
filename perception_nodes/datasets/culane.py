"""CULane lane benchmark reader: a `<stem>.lines.txt` beside each labelled image.

Format
    <root>/driver_100_30frame/05251517_0433.MP4/00000.jpg
    <root>/driver_100_30frame/05251517_0433.MP4/00000.lines.txt
    Each line of a .lines.txt is one lane, `x1 y1 x2 y2 ...` (floats, px in the image; an even count,
    at least 2 points). An empty .lines.txt is a frame with no lanes.

`path` is the dataset root. Frames: every *.lines.txt under it (recursively, sorted by path) with an
image of the same stem beside it (.jpg, else .png); a label whose image is missing is an error.
Option `list_file` (e.g. "list/test.txt", relative to the root or absolute; lines such as
"/driver_100_30frame/05251517_0433.MP4/00000.jpg", only the first token of a line is used, so
train_gt.txt works too) restricts the frames to the listed images, in the list's order.
Frames are named by their path relative to the root without the suffix
("driver_100_30frame/05251517_0433.MP4/00000").

LabelledFrame.lanes: each lane as an (N, 2) float64 polyline in image px, ordered bottom-up (a
lane written top-down is reversed); points are kept as written (CULane has some outside the image).

Class table (CULane labels lane markings only, no types)
    CULane      ours
    lane        lane
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from perception_nodes.datasets.types import Dataset, DatasetError, LabelledFrame, resolve_list_file, token_lines

CLASS_MAP: dict[str, str] = {"lane": "lane"}
LABEL_SUFFIX = ".lines.txt"
IMAGE_SUFFIXES = (".jpg", ".png")


def read(path: Path, list_file: str | Path | None = None, **options: Any) -> Dataset:
    """The CULane frames under `path` (every *.lines.txt, or those of the images in `list_file`)."""
    if options:
        raise TypeError(f"culane.read: unknown options {sorted(options)}")
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "is not a folder (expected the CULane root)")
    notes: list[str] = []
    if list_file is None:
        pairs = [(label, _image_of(label)) for label in sorted(root.rglob("*" + LABEL_SUFFIX))]
    else:
        list_path = resolve_list_file(root, list_file)
        pairs = _listed(root, list_path)
        notes.append(f"frames restricted to the {len(pairs)} image(s) listed in {list_path}")
    frames = [_frame(root, label, image) for label, image in pairs]
    return Dataset("culane", root, frames, ("lanes",), dict(CLASS_MAP), notes)


def read_lines_file(label: Path) -> list[np.ndarray]:
    """The lanes of one .lines.txt, each (N, 2) float64 ordered bottom-up."""
    lanes = []
    for line_no, text in enumerate(label.read_text().splitlines(), start=1):
        tokens = text.split()
        if not tokens:
            continue  # a blank (trailing) line is no lane
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise DatasetError(label, f"not a list of numbers (expected 'x1 y1 x2 y2 ...'): '{text.strip()[:60]}'",
                               line_no) from None
        if len(values) % 2 or len(values) < 4 or not all(math.isfinite(v) for v in values):
            raise DatasetError(label, f"{len(values)} values (expected an even count of finite numbers, "
                                      "'x1 y1 x2 y2 ...' with at least 2 points)", line_no)
        points = np.array(values, np.float64).reshape(-1, 2)
        lanes.append(points[::-1].copy() if points[0, 1] < points[-1, 1] else points)
    return lanes


def _frame(root: Path, label: Path, image: Path) -> LabelledFrame:
    name = label.relative_to(root).as_posix()[:-len(LABEL_SUFFIX)]
    return LabelledFrame(name=name, image_path=image, lanes=read_lines_file(label), meta={"label_file": str(label)})


def _image_of(label: Path) -> Path:
    stem = label.name[:-len(LABEL_SUFFIX)]
    for suffix in IMAGE_SUFFIXES:
        image = label.with_name(stem + suffix)
        if image.is_file():
            return image
    raise DatasetError(label, f"its image {label.with_name(stem + IMAGE_SUFFIXES[0])} does not exist "
                              f"(expected {stem}.jpg or {stem}.png beside it)")


def _listed(root: Path, list_path: Path) -> list[tuple[Path, Path]]:
    pairs = []
    for line_no, tokens in token_lines(list_path):
        image = root / tokens[0].lstrip("/")
        if image.suffix.lower() not in IMAGE_SUFFIXES:
            raise DatasetError(list_path, f"'{tokens[0]}' is not an image path (expected .jpg / .png)", line_no)
        label = image.with_name(image.stem + LABEL_SUFFIX)
        if not label.is_file():
            raise DatasetError(list_path, f"listed image '{tokens[0]}' has no label file {label} "
                                          "(expected <stem>.lines.txt beside the image)", line_no)
        if not image.is_file():
            raise DatasetError(list_path, f"listed image {image} does not exist (its label is {label})", line_no)
        pairs.append((label, image))
    return pairs
