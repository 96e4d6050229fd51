"""Real labelled frames for the trainers' --data / --real-share options (numpy out, no rclpy, no torch).

    --data FORMAT:PATH[,FORMAT:PATH...]   datasets in their own formats (perception_nodes.datasets.FORMATS)
    --real-share R                        share of each batch's samples drawn from them (default 0.5)

parse_data_spec checks the text; load_real reads each dataset and keeps the frames labelled for the
trainer's task ("detection", "lanes", "segmentation"). Nothing under ../shared/realdata/validation is
ever trained on (refuse_validation): that folder is for measuring and choosing recipes. The small
*_sample helpers turn one LabelledFrame into what a trainer samples; ArrayCache keeps recently decoded
images within a byte budget, since a JPEG decode costs more than a training crop of it.
The run's record (RealData.record: datasets with their frame counts, and the share) goes into the
checkpoint and the exported weights' meta; check_resume refuses to resume a run with other data.
"""
from __future__ import annotations

import argparse
import os
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable, Hashable, Sequence

import numpy as np

from perception_nodes.datasets import DONT_CARE, FORMATS, OTHER_CLASS, LabelledFrame, read_dataset

REAL_TASKS = ("detection", "lanes", "segmentation")
DEFAULT_SHARE = 0.5
VOID = 255  # train id of pixels no class is trained on
VALIDATION_RULE = "../shared/realdata/validation is for measuring and choosing recipes; never train on its frames"
_SPEC_FORM = "FORMAT:PATH[,FORMAT:PATH...]"


# ----------------------------------------------------------------------------- the spec and the guard
def in_validation(path: Path | str) -> bool:
    """Whether path lies in (or is) a folder named validation below a folder named realdata."""
    for candidate in (Path(os.path.abspath(path)), Path(path).resolve()):  # as written, and through links
        parts = candidate.parts
        if "realdata" in parts and "validation" in parts[parts.index("realdata") + 1:]:
            return True
    return False


def refuse_validation(path: Path | str) -> None:
    """ValueError for a path in ../shared/realdata/validation: the project's rule."""
    if in_validation(path):
        raise ValueError(f"{path}: {VALIDATION_RULE}")


def parse_data_spec(text: str) -> list[tuple[str, Path]]:
    """'kitti:/a,camvid:/b' -> [('kitti', Path('/a')), ('camvid', Path('/b'))], paths made absolute.

    ValueError for an empty spec or item, an unknown format (naming the known ones), a missing path,
    or a path in the validation folder."""
    known = ", ".join(FORMATS)
    if not text or not text.strip():
        raise ValueError(f"--data is empty: expected {_SPEC_FORM} (formats: {known})")
    specs = []
    for item in text.split(","):
        item = item.strip()
        format_name, sep, path_text = item.partition(":")
        format_name, path_text = format_name.strip(), path_text.strip()
        if not item or not sep or not format_name or not path_text:
            raise ValueError(f"--data item '{item}': expected FORMAT:PATH (the whole option: {_SPEC_FORM}; "
                             f"formats: {known})")
        if format_name not in FORMATS:
            raise ValueError(f"--data {item}: unknown format '{format_name}' (known: {known})")
        path = Path(os.path.abspath(Path(path_text).expanduser()))
        if not path.exists():
            raise ValueError(f"--data {item}: {path} does not exist (expected a {format_name} dataset)")
        refuse_validation(path)
        specs.append((format_name, path))
    return specs


def format_spec(specs: Sequence[tuple[str, Path | str]]) -> str:
    """The --data text of specs (the inverse of parse_data_spec)."""
    return ",".join(f"{format_name}:{path}" for format_name, path in specs)


# ----------------------------------------------------------------------------- reading
def _labels_what(dataset: Any) -> str:
    """What a dataset labels, in words: its tasks, and for detection the classes of ours it maps to."""
    tasks = ", ".join(dataset.tasks) or "nothing"
    ours = sorted({v for v in dataset.class_map.values() if v and v != DONT_CARE})
    return f"{tasks} ({', '.join(ours)})" if "detection" in dataset.tasks and ours else tasks


def load_real(specs: Sequence[tuple[str, Path]], task: str) -> tuple[list[LabelledFrame], list[dict[str, Any]]]:
    """The frames of every dataset labelled for task, and per dataset {format, path, frames, labels}.

    ValueError for a dataset that labels none of its frames for the task (naming it and what it labels)
    and for any frame whose image lies in the validation folder."""
    if task not in REAL_TASKS:
        raise ValueError(f"unknown task '{task}' (expected one of {', '.join(REAL_TASKS)})")
    frames: list[LabelledFrame] = []
    sources: list[dict[str, Any]] = []
    for format_name, path in specs:
        dataset = read_dataset(format_name, path)
        kept = dataset.labelled(task)
        if not kept:
            raise ValueError(f"--data {format_name}:{path} labels no frames for {task}: it labels "
                             f"{_labels_what(dataset)} ({len(dataset)} frames)")
        for frame in kept:  # a reader that walks folders could reach the validation frames
            refuse_validation(frame.image_path)
        frames += kept
        sources.append({"format": format_name, "path": str(path), "frames": len(kept),
                        "labels": _labels_what(dataset)})
    return frames, sources


def load_real_frames(specs: Sequence[tuple[str, Path]], task: str) -> list[LabelledFrame]:
    """The frames of every dataset labelled for task (see load_real)."""
    return load_real(specs, task)[0]


@dataclass
class RealData:
    """A run's real frames and how they are mixed in."""
    specs: list[tuple[str, Path]]
    share: float
    frames: list[LabelledFrame]
    sources: list[dict[str, Any]]

    def record(self) -> dict[str, Any]:
        """Plain values for the checkpoint and the exported meta (loads with weights_only)."""
        return {"datasets": [dict(source) for source in self.sources], "real_share": float(self.share)}


def add_data_arguments(p: argparse.ArgumentParser, task: str, what: str) -> None:
    """--data and --real-share; `what` says what the trainer does with a real sample."""
    p.add_argument("--data", default=None, metavar=_SPEC_FORM,
                   help=f"real labelled datasets in their own formats ({', '.join(FORMATS)}), read with "
                        f"perception_nodes.datasets; their {task}-labelled frames are mixed into the batches: "
                        f"{what}. Recorded in the run (a resume must pass the same) and in the exported meta. "
                        f"Never a path in ../shared/realdata/validation")
    p.add_argument("--real-share", type=float, default=None, metavar="R",
                   help=f"with --data: the share (0..1) of each batch's samples drawn from the real frames, "
                        f"the rest from the synthetic world (default {DEFAULT_SHARE})")


def real_data_from_args(args: argparse.Namespace, task: str) -> RealData | None:
    """The RealData of --data / --real-share, None without --data (then --real-share is refused)."""
    if args.data is None:
        if args.real_share is not None:
            raise ValueError("--real-share needs --data (the real datasets to draw that share from)")
        return None
    share = DEFAULT_SHARE if args.real_share is None else float(args.real_share)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"--real-share {share:g}: expected a share between 0 and 1")
    specs = parse_data_spec(args.data)
    frames, sources = load_real(specs, task)
    return RealData(specs, share, frames, sources)


# ----------------------------------------------------------------------------- resume
def _key(record: dict[str, Any] | None) -> tuple | None:
    if not record:
        return None
    return tuple((d["format"], str(d["path"])) for d in record["datasets"]), float(record["real_share"])


def describe(record: dict[str, Any] | None) -> str:
    if not record:
        return "no --data"
    spec = format_spec([(d["format"], d["path"]) for d in record["datasets"]])
    return f"--data {spec} --real-share {float(record['real_share']):g}"


def check_resume(recorded: dict[str, Any] | None, real: RealData | None, checkpoint: Path | str) -> None:
    """ValueError unless a run recorded with `recorded` (None: a run without --data) resumes with `real`."""
    current = None if real is None else real.record()
    if _key(recorded) != _key(current):
        raise ValueError(f"{checkpoint} was trained with {describe(recorded)}, not {describe(current)}: resume "
                         "with the run's own --data / --real-share, or start a new run in another --out (from "
                         "this run's exported weights to fine-tune it)")


# ----------------------------------------------------------------------------- samples
def _nbytes(value: Any) -> int:
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, (tuple, list)):
        return sum(_nbytes(v) for v in value)
    return 0


class ArrayCache:
    """Least-recently-used values (arrays, or tuples / lists of them) within max_bytes.

    Callers must not write into what get returns: it is the cached value itself. Pickles empty
    (a loader worker process starts with its own cache)."""

    def __init__(self, max_bytes: int = 128 << 20) -> None:
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._bytes = 0

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = make()
        size = _nbytes(value)
        if size <= self.max_bytes:
            self._items[key] = value
            self._bytes += size
            while self._bytes > self.max_bytes:
                _, dropped = self._items.popitem(last=False)
                self._bytes -= _nbytes(dropped)
        return value

    def __len__(self) -> int:
        return len(self._items)

    def __getstate__(self) -> dict[str, Any]:
        return {"max_bytes": self.max_bytes}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["max_bytes"])


def frame_image(frame: LabelledFrame, cache: ArrayCache | None = None) -> np.ndarray:
    """The frame's HxWx3 uint8 BGR image, through the cache when one is given."""
    return frame.image() if cache is None else cache.get(("image", str(frame.image_path)), frame.image)


def detection_targets(frame: LabelledFrame, names: Sequence[str],
                      min_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """(boxes xyxy px float32 (n, 4), class index int64 (n,) into names) of the frame's objects.

    As train_detector.frame_targets: objects whose label is not in names (DONT_CARE regions, classes
    the trainer does not train) and boxes under min_px on a side are skipped."""
    boxes, labels = [], []
    for obj in frame.objects or ():
        if obj.label == DONT_CARE or obj.label not in names:
            continue
        x0, y0, x1, y1 = obj.box
        if x1 - x0 < min_px or y1 - y0 < min_px:
            continue
        boxes.append((x0, y0, x1, y1))
        labels.append(list(names).index(obj.label))
    return np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(labels, np.int64)


def detection_sample(frame: LabelledFrame, names: Sequence[str],
                     cache: ArrayCache | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image BGR, boxes xyxy px (n, 4) float32, class index (n,)) of a detection-labelled frame.

    Its don't-care regions are painted over (detection_image), so that what they hide is trained neither
    as an object nor as background; a frame whose meta has a "detection_scale" (a release shrunk from the
    camera's size) is enlarged by it, image and boxes."""
    boxes, labels = detection_targets(frame, names)
    scale = float(frame.meta.get("detection_scale", 1.0))
    make = partial(detection_image, frame, scale)
    image = make() if cache is None else cache.get(("detection", str(frame.image_path)), make)
    return image, boxes * np.float32(scale), labels


def detection_image(frame: LabelledFrame, scale: float = 1.0) -> np.ndarray:
    """The frame's image with each don't-care region filled with its own mean colour, resized by scale."""
    import cv2

    image = frame.image()
    height, width = image.shape[:2]
    for obj in frame.objects or ():
        if obj.dont_care:
            x0, y0 = max(int(np.floor(obj.box[0])), 0), max(int(np.floor(obj.box[1])), 0)
            x1, y1 = min(int(np.ceil(obj.box[2])), width), min(int(np.ceil(obj.box[3])), height)
            if x1 > x0 and y1 > y0:
                region = image[y0:y1, x0:x1]
                region[:] = region.reshape(-1, 3).mean(0).astype(np.uint8)
    if scale != 1.0:
        image = cv2.resize(image, (int(round(width * scale)), int(round(height * scale))),
                           interpolation=cv2.INTER_LINEAR)
    return image


def lane_sample(frame: LabelledFrame, cache: ArrayCache | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """(image BGR, lane polylines (N, 2) float64 in the image's pixels, those with >= 2 points)."""
    lanes = [np.asarray(lane, np.float64).reshape(-1, 2) for lane in frame.lanes or ()]
    return frame_image(frame, cache), [lane for lane in lanes if len(lane) >= 2]


def segmentation_sample(frame: LabelledFrame, cache: ArrayCache | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(image BGR, train ids HxW uint8, 255 void): OTHER_CLASS pixels become void, no class of ours names them."""
    from perception_nodes.datasets import DatasetError

    image = frame_image(frame, cache)
    ids = frame.class_ids()
    if ids is None:
        raise ValueError(f"{frame.image_path}: the frame has no segmentation labels")
    if ids.shape != image.shape[:2]:
        raise DatasetError(frame.image_path, f"its mask is {ids.shape[1]}x{ids.shape[0]}, the image "
                                             f"{image.shape[1]}x{image.shape[0]} (expected the same size)")
    ids = ids.astype(np.uint8, copy=True)
    ids[ids == OTHER_CLASS] = VOID
    return image, ids
