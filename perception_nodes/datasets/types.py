"""What every dataset reader returns: labelled frames in our vocabulary (numpy out, no rclpy).

A reader maps its dataset's classes onto ours (classes.py) with a documented table, keeps the
dataset's own difficulty attributes (KITTI truncation / occlusion levels, BDD100K occluded /
truncated flags) and marks "don't care" regions, so the evals can apply each benchmark's rules.
Images and masks are read lazily, one frame at a time. A malformed label file is refused with a
DatasetError naming the file and the line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

DONT_CARE = "dont_care"  # BoxLabel.label of a region no prediction is scored on (KITTI DontCare): for
                         # its category only, or for every category when its category is -1
OTHER_CLASS = 254        # a class id for pixels that are labelled but none of ours (BDD100K non-drivable)
TASKS = ("detection", "lanes", "segmentation", "distance", "depth")


class DatasetError(ValueError):
    """A malformed or missing dataset file: `path[:line]: what is wrong (what was expected)`."""

    def __init__(self, path: Path | str, what: str, line: int | None = None) -> None:
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {what}")
        self.path, self.line, self.what = Path(path), line, what


@dataclass
class Intrinsics:
    """Pinhole intrinsics of the frame's image, in its own pixels."""
    fx: float
    fy: float
    cx: float
    cy: float

    def for_image(self, width: int, height: int):
        """The same camera as depth.scale.Intrinsics (which also knows the image size), as the pipelines take it."""
        from perception_nodes.depth.scale import Intrinsics as SizedIntrinsics

        return SizedIntrinsics(self.fx, self.fy, self.cx, self.cy, int(width), int(height))


def finite_number(path: Path, line: int, text: str, what: str) -> float:
    """`text` as a finite float, else a DatasetError naming the file, the line and the field (`what`)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise DatasetError(path, f"{what} is '{text}', expected a finite number", line)
    return value


def token_lines(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(1-based line number, whitespace-separated tokens) of each non-blank line of a list file."""
    for line_no, text in enumerate(path.read_text().splitlines(), start=1):
        tokens = text.split()
        if tokens:
            yield line_no, tokens


def resolve_list_file(root: Path, list_file: Path | str) -> Path:
    """A split / list file: a relative one is looked up under the dataset root first (CULane's list/)."""
    list_file = Path(list_file)
    if not list_file.is_absolute() and (root / list_file).is_file():
        return root / list_file
    if not list_file.is_file():
        raise DatasetError(list_file, f"list file does not exist (nor under {root})")
    return list_file


@dataclass
class BoxLabel:
    """One labelled object (or "don't care" region), with the fields detection/evaluate.py scores on."""
    box: tuple[float, float, float, float]    # x_min, y_min, x_max, y_max px in the image
    category: int                              # classes.CATEGORY_*; -1: a don't-care region for every category
    label: str                                 # our detector class ("vehicle", "pedestrian", "traffic_light",
                                               # a sign name) or DONT_CARE
    source_class: str                          # the dataset's own class name ("Car", "Van", "traffic light" ...)
    kind: str = ""                             # car | bus | truck | person | traffic_light | sign | ...
    truncation: float = 0.0                    # share of the object outside the image, 0..1
    occlusion: float = 0.0                     # share hidden, 0..1 (from the dataset's level or flag)
    occlusion_level: int = -1                  # KITTI's 0 visible, 1 partly, 2 largely, 3 unknown; -1 none
    light_state: int = 0                       # classes.LIGHT_* (0 = unknown / not a light)
    sign_type: int = 0                         # classes.SIGN_* (0 = none)
    distance_m: float = math.nan               # to the object's nearest point (KITTI 3D: nearest box face)
    centre_distance_m: float = math.nan        # to the object's 3D centre
    attributes: dict[str, Any] = field(default_factory=dict)  # anything else the dataset says

    @property
    def dont_care(self) -> bool:
        return self.label == DONT_CARE

    @property
    def height(self) -> float:
        return self.box[3] - self.box[1]


@dataclass
class LabelledFrame:
    """One image and whatever its dataset labels for it; None = not labelled for that task."""
    name: str                                          # unique within the dataset (e.g. "000001")
    image_path: Path
    objects: list[BoxLabel] | None = None              # detection / distance labels
    lanes: list[np.ndarray] | None = None              # lane polylines (N, 2) float64 px, ordered bottom-up
    intrinsics: Intrinsics | None = None
    class_ids_reader: Callable[[], np.ndarray] | None = None  # -> HxW uint8 Cityscapes train ids, 255 void,
                                                              # OTHER_CLASS labelled but none of ours
    depth_reader: Callable[[], np.ndarray] | None = None      # -> HxW float32 metric depth, 0 = no measurement
    meta: dict[str, Any] = field(default_factory=dict)        # format-specific (e.g. TuSimple h_samples)

    def image(self) -> np.ndarray:
        """HxWx3 uint8 BGR."""
        import cv2

        if not self.image_path.is_file():
            raise DatasetError(self.image_path, "image file does not exist")
        image = cv2.imread(str(self.image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(self.image_path, "not a readable image (expected PNG / JPEG)")
        return image

    def labelled_for(self, task: str) -> bool:
        """Whether the frame carries labels for `task` (TASKS; an empty list of objects or lanes is a label)."""
        readers = {"detection": self.objects, "distance": self.objects, "lanes": self.lanes,
                   "segmentation": self.class_ids_reader, "depth": self.depth_reader}
        if task not in readers:
            raise ValueError(f"unknown task '{task}' (expected one of {', '.join(TASKS)})")
        return readers[task] is not None

    def class_ids(self) -> np.ndarray | None:
        return None if self.class_ids_reader is None else self.class_ids_reader()

    def depth(self) -> np.ndarray | None:
        return None if self.depth_reader is None else self.depth_reader()


@dataclass
class Dataset:
    """A dataset read from its own format: its frames, the tasks it labels and its class table."""
    format: str                          # the registry name (datasets.FORMATS)
    root: Path
    frames: list[LabelledFrame]
    tasks: tuple[str, ...]               # subset of TASKS
    class_map: dict[str, str]            # dataset class -> ours ("vehicle", ..., DONT_CARE, or "" = not used)
    notes: list[str] = field(default_factory=list)  # what the reader skipped and why (never silent)

    def __len__(self) -> int:
        return len(self.frames)

    def labelled(self, task: str, limit: int | None = None) -> list[LabelledFrame]:
        """The frames labelled for `task`, the first `limit` of them (all when None)."""
        return [f for f in self.frames if f.labelled_for(task)][:limit]
