"""Synthetic datasets on disk: export and loader.

Layout of an exported directory (``perception synth export --out DIR --frames N --seed S``)::

    DIR/meta.json              {"format": "roadsense-synth-v1", "split", "seed", "frames", "drive",
                                "fps", "camera": {CameraModel fields}, "files": [stem, ...]}
    DIR/frames/<stem>.png      image, 8-bit BGR (as cv2.imread returns it)
    DIR/frames/<stem>_cls.png  class ids, 8-bit single channel, Cityscapes train ids (255 unlabelled)
    DIR/frames/<stem>_depth.png  z-depth, 16-bit single channel, centimetres
                               (value / 100 = metres; 65535 = sky -> inf; finite depths beyond
                               655.34 m, i.e. ground at the horizon, are stored as 655.34 m)
    DIR/frames/<stem>.json     labels: "seed", "meta", "objects" (ObjectGT fields; box as
                               [x_min, y_min, x_max, y_max] px), "lanes" (points_px, points_ground_m,
                               marking, position), "ego_lane_polygon" [[x, y], ...]

<stem> is the 6-digit frame index (000000, 000001, ...): scene seed = meta["seed"] + index for
single scenes, frame index of Drive(meta["seed"]) for drives.
SynthDataset(DIR)[i] returns a SynthFrame (depth restored to float32 metres, inf for sky).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from .camera import CameraModel
from .types import LaneGT, ObjectGT, SynthFrame

FORMAT = "roadsense-synth-v1"
DEPTH_SCALE = 100.0          # depth PNG units per metre
DEPTH_INF = 65535


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """float32 metres (inf = sky) -> uint16 centimetres (65535 = inf)."""
    cm = np.clip(np.round(np.nan_to_num(depth, posinf=0.0) * DEPTH_SCALE), 0, DEPTH_INF - 1)
    cm[~np.isfinite(depth)] = DEPTH_INF
    return cm.astype(np.uint16)


def decode_depth(raw: np.ndarray) -> np.ndarray:
    depth = raw.astype(np.float32) / DEPTH_SCALE
    depth[raw == DEPTH_INF] = np.inf
    return depth


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def frame_labels(frame: SynthFrame) -> dict:
    """JSON-ready ground truth of a frame (everything except the pixel maps)."""
    return _jsonable({
        "seed": frame.meta.get("seed"),
        "meta": frame.meta,
        "objects": [dataclasses.asdict(o) for o in frame.objects],
        "lanes": [{"points_px": l.points_px, "points_ground_m": l.points_ground_m, "marking": l.marking,
                   "position": l.position} for l in frame.lanes],
        "ego_lane_polygon": frame.ego_lane_polygon,
    })


def write_frame(directory: Path, stem: str, frame: SynthFrame) -> None:
    frames = directory / "frames"
    cv2.imwrite(str(frames / f"{stem}.png"), frame.image)
    cv2.imwrite(str(frames / f"{stem}_cls.png"), frame.class_ids)
    cv2.imwrite(str(frames / f"{stem}_depth.png"), encode_depth(frame.depth))
    (frames / f"{stem}.json").write_text(json.dumps(frame_labels(frame)))


def export(out: str | Path, frames: Iterator[SynthFrame], info: dict, camera: CameraModel) -> Path:
    """Write frames (in order) and meta.json; returns the directory."""
    out = Path(out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    stems = []
    for i, frame in enumerate(frames):
        stem = f"{i:06d}"
        write_frame(out, stem, frame)
        stems.append(stem)
    meta = {"format": FORMAT, **info, "frames": len(stems), "camera": dataclasses.asdict(camera), "files": stems}
    (out / "meta.json").write_text(json.dumps(_jsonable(meta), indent=1))
    return out


class SynthDataset:
    """Loader of an exported directory: len(ds), ds[i] -> SynthFrame."""

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)
        meta_path = self.dir / "meta.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path} not found (not a synth export)")
        self.meta = json.loads(meta_path.read_text())
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{meta_path}: unknown format {self.meta.get('format')!r}")
        self.camera = CameraModel(**self.meta["camera"])
        self.stems: list[str] = list(self.meta["files"])

    def __len__(self) -> int:
        return len(self.stems)

    def labels(self, i: int) -> dict:
        """Raw JSON labels of frame i (cheap: no images read)."""
        return json.loads((self.dir / "frames" / f"{self.stems[i]}.json").read_text())

    def __getitem__(self, i: int) -> SynthFrame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        stem = self.stems[i]
        base = self.dir / "frames"
        image = cv2.imread(str(base / f"{stem}.png"), cv2.IMREAD_COLOR)
        cls = cv2.imread(str(base / f"{stem}_cls.png"), cv2.IMREAD_UNCHANGED)
        depth = decode_depth(cv2.imread(str(base / f"{stem}_depth.png"), cv2.IMREAD_UNCHANGED))
        lab = self.labels(i)
        objects = [ObjectGT(**{**o, "box": tuple(o["box"])}) for o in lab["objects"]]
        lanes = [LaneGT(np.asarray(l["points_px"], np.float32).reshape(-1, 2),
                        np.asarray(l["points_ground_m"], np.float32).reshape(-1, 2), l["marking"], int(l["position"]))
                 for l in lab["lanes"]]
        poly = np.asarray(lab["ego_lane_polygon"], np.float32).reshape(-1, 2)
        return SynthFrame(image, depth, cls, lanes, poly, objects, lab["meta"], self.camera)

    def __iter__(self) -> Iterator[SynthFrame]:
        for i in range(len(self)):
            yield self[i]
