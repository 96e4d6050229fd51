"""TuSimple lane benchmark reader: `label_data_*.json` / `test_label.json`, one JSON object per line.

Format (one line per labelled frame, the 20th frame of a clip)
    {"lanes": [[x, ...], ...], "h_samples": [y, ...], "raw_file": "clips/0313-1/6040/20.jpg"}
    Each lane lists one x per row of h_samples (px), x < 0 (TuSimple writes -2) where the lane is
    absent. raw_file is relative to the JSON file's folder.

`path` is a folder holding one or more such files (label_data_*.json, or test_label.json), or a
single JSON file. Frames are read in file order (files sorted by name), each line one frame, named
by raw_file without its suffix ("clips/0313-1/6040/20").

LabelledFrame.lanes: each lane's valid points (x >= 0) as an (N, 2) float64 polyline in image px,
ordered bottom-up (largest y first); a lane with fewer than 2 valid points is dropped (counted in
the notes). meta["tusimple"] = {"h_samples": [...], "lanes": [[x ...] ...]}: the raw label, every
lane kept, for lanes/benchmarks.tusimple_scores.

Class table (TuSimple labels lane markings only, no types)
    TuSimple    ours
    lane        lane
"""
from __future__ import annotations

import json
import numbers
from pathlib import Path
from typing import Any

import numpy as np

from perception_nodes.datasets.types import Dataset, DatasetError, LabelledFrame

CLASS_MAP: dict[str, str] = {"lane": "lane"}
LABEL_GLOBS = ("label_data_*.json", "test_label.json")
_EXPECTED = 'one JSON object per line: {"lanes": [[x, ...], ...], "h_samples": [y, ...], "raw_file": "..."}'


def read(path: Path, **options: Any) -> Dataset:
    """Every labelled frame of the TuSimple label file(s) at `path` (a folder or one JSON file)."""
    if options:
        raise TypeError(f"tusimple.read: unknown options {sorted(options)}")
    path = Path(path)
    files = _label_files(path)
    frames: list[LabelledFrame] = []
    seen: dict[str, str] = {}  # frame name -> "file:line" where it was first read
    dropped = 0
    for file in files:
        for line_no, text in enumerate(file.read_text().splitlines(), start=1):
            if not text.strip():
                continue
            frame, n_dropped = _frame(file, line_no, text)
            if frame.name in seen:
                raise DatasetError(file, f"raw_file '{frame.meta['raw_file']}' is labelled twice "
                                         f"(also at {seen[frame.name]}; expected one label per frame)", line_no)
            seen[frame.name] = f"{file}:{line_no}"
            frames.append(frame)
            dropped += n_dropped
    notes = [f"read {', '.join(f.name for f in files)}"]
    if dropped:
        notes.append(f"{dropped} lane(s) with fewer than 2 valid points dropped from LabelledFrame.lanes "
                     "(kept in meta['tusimple'] for the benchmark)")
    root = path if path.is_dir() else path.parent
    return Dataset("tusimple", root, frames, ("lanes",), dict(CLASS_MAP), notes)


def _label_files(path: Path) -> list[Path]:
    if not path.exists():
        raise DatasetError(path, "does not exist (expected a TuSimple folder or label JSON file)")
    if path.is_file():
        return [path]
    files = sorted({f for pattern in LABEL_GLOBS for f in path.glob(pattern)})
    if not files:
        raise DatasetError(path, "holds no label_data_*.json or test_label.json (expected a TuSimple folder)")
    return files


def _frame(file: Path, line_no: int, text: str) -> tuple[LabelledFrame, int]:
    """One label line -> (its frame, how many lanes were dropped for having < 2 valid points)."""
    try:
        label = json.loads(text)
    except json.JSONDecodeError as err:
        raise DatasetError(file, f"not JSON ({err.msg}; expected {_EXPECTED})", line_no) from None
    if not isinstance(label, dict):
        raise DatasetError(file, f"a JSON {type(label).__name__}, not an object (expected {_EXPECTED})", line_no)
    missing = [key for key in ("lanes", "h_samples", "raw_file") if key not in label]
    if missing:
        raise DatasetError(file, f"missing key(s) {', '.join(missing)} (expected {_EXPECTED})", line_no)
    h_samples = _numbers(label["h_samples"], file, line_no, "h_samples")
    raw_file = label["raw_file"]
    if not isinstance(raw_file, str) or not raw_file:
        raise DatasetError(file, "raw_file is not a non-empty string (expected the image path)", line_no)
    if not isinstance(label["lanes"], list):
        raise DatasetError(file, "lanes is not a list (expected a list of x lists)", line_no)
    raw_lanes = [_numbers(lane, file, line_no, f"lanes[{i}]") for i, lane in enumerate(label["lanes"])]
    for i, lane in enumerate(raw_lanes):
        if len(lane) != len(h_samples):
            raise DatasetError(file, f"lanes[{i}] has {len(lane)} x values but h_samples has {len(h_samples)} "
                                     "(expected one x per h_sample)", line_no)
    image_path = file.parent / raw_file
    if not image_path.is_file():
        raise DatasetError(file, f"its image {image_path} does not exist (raw_file '{raw_file}')", line_no)
    lanes = [_polyline(lane, h_samples) for lane in raw_lanes]
    kept = [lane for lane in lanes if len(lane) >= 2]
    name = str(Path(raw_file.lstrip("/")).with_suffix(""))
    meta = {"tusimple": {"h_samples": h_samples, "lanes": raw_lanes}, "raw_file": raw_file,
            "label_file": str(file), "line": line_no}
    return LabelledFrame(name=name, image_path=image_path, lanes=kept, meta=meta), len(lanes) - len(kept)


def _numbers(value: Any, file: Path, line_no: int, key: str) -> list[float]:
    """A JSON list of numbers, kept as written (ints stay ints)."""
    ok = isinstance(value, list) and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value)
    if not ok:
        raise DatasetError(file, f"{key} is not a list of numbers", line_no)
    return value


def _polyline(xs: list[float], ys: list[float]) -> np.ndarray:
    """Valid (x >= 0) points of one lane as (N, 2) float64, largest y (bottom of the image) first."""
    points = np.array([(x, y) for x, y in zip(xs, ys) if x >= 0], np.float64).reshape(-1, 2)
    return points[np.argsort(-points[:, 1], kind="stable")]
