"""KITTI object detection (2D boxes, truncation / occlusion, 3D distance), read into LabelledFrames.

Layout
    <root>/image_2/<id>.png (or .jpg / .jpeg)   left colour camera
    <root>/label_2/<id>.txt                     one object per line (below)
    <root>/calib/<id>.txt                       optional; its `P2:` line (3x4) gives the intrinsics
A frame is a label file; its image must exist (else DatasetError naming both). `ids=[...]` or
`split_file=` (a txt of ids, one per line, e.g. ImageSets/val.txt) selects frames; listed ids without
a label file are reported in Dataset.notes.

Label line (space-separated, 15 fields; 16 with a detector's score)
    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]
    truncated: 0..1 share outside the image; occluded: 0 visible, 1 partly, 2 largely occluded, 3 unknown;
    x1..y2: 2D box px; h w l: 3D size m; x y z: bottom centre of the 3D box in camera coordinates (x right,
    y down, z forward) m; rotation_y: yaw around the camera's y axis. DontCare uses -1 / -10 / -1000
    placeholders for everything but the box.

Class table (KITTI type -> BoxLabel.label, kind, category)
    Car             vehicle      car             CATEGORY_VEHICLE
    Van             vehicle      van             CATEGORY_VEHICLE
    Truck           vehicle      truck           CATEGORY_VEHICLE
    Pedestrian      pedestrian   person          CATEGORY_PEDESTRIAN
    Person_sitting  dont_care    person_sitting  CATEGORY_PEDESTRIAN  (looks like one; not scored either way)
    Cyclist         dont_care    cyclist         CATEGORY_PEDESTRIAN
    Tram            dont_care    tram            CATEGORY_VEHICLE
    Misc            dont_care    misc            CATEGORY_VEHICLE
    DontCare        dont_care    dont_care       -1 (a region unscored for every category)
source_class keeps the KITTI type, so detection/kitti_ap.py can apply the benchmark's own rules.

Occlusion: occlusion_level keeps KITTI's level; BoxLabel.occlusion (a share) is derived from it as
0 -> 0.0, 1 -> 0.25, 2 -> 0.6, 3 (unknown) -> 0.9 (a judgement: KITTI gives levels, not shares).
Truncation is KITTI's own share.

Distance (objects with a valid 3D box: not DontCare, no -1000 placeholders, positive size)
    distance_m          camera z (forward) of the centre of the box's vertical face nearest to the camera
                        (of the 4 vertical face centres, the one with the smallest Euclidean distance)
    centre_distance_m   camera z of the 3D box centre
    attributes["nearest_face_euclidean_m"]: that face centre's Euclidean distance.
attributes also holds alpha, dimensions_hwl, location_xyz, rotation_y (and score when present);
LabelledFrame.meta holds label_path, calib_path and P2 (3x4 numpy) when calib is read.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from perception_nodes import classes
from perception_nodes.datasets.types import (DONT_CARE, BoxLabel, Dataset, DatasetError, Intrinsics, LabelledFrame,
                                             finite_number)

CLASS_MAP: dict[str, str] = {
    "Car": "vehicle", "Van": "vehicle", "Truck": "vehicle", "Pedestrian": "pedestrian",
    "Person_sitting": DONT_CARE, "Cyclist": DONT_CARE, "Tram": DONT_CARE, "Misc": DONT_CARE, "DontCare": DONT_CARE,
}
# KITTI type -> (kind, category)
_KIND_CATEGORY: dict[str, tuple[str, int]] = {
    "Car": ("car", classes.CATEGORY_VEHICLE), "Van": ("van", classes.CATEGORY_VEHICLE),
    "Truck": ("truck", classes.CATEGORY_VEHICLE), "Pedestrian": ("person", classes.CATEGORY_PEDESTRIAN),
    "Person_sitting": ("person_sitting", classes.CATEGORY_PEDESTRIAN),
    "Cyclist": ("cyclist", classes.CATEGORY_PEDESTRIAN), "Tram": ("tram", classes.CATEGORY_VEHICLE),
    "Misc": ("misc", classes.CATEGORY_VEHICLE), "DontCare": ("dont_care", -1),
}
OCCLUSION_SHARE = {0: 0.0, 1: 0.25, 2: 0.6, 3: 0.9}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_FIELDS = ("type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z",
           "rotation_y", "score")


def _text_lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines()
    except UnicodeDecodeError:
        raise DatasetError(path, "not a text file (expected KITTI text)") from None


def nearest_face_centre(location_xyz: Sequence[float], dimensions_hwl: Sequence[float], rotation_y: float
                        ) -> np.ndarray:
    """Centre (x, y, z) of the vertical face of a KITTI 3D box nearest (Euclidean) to the camera origin.

    location_xyz is the bottom centre; the box's length runs along (cos ry, 0, -sin ry), its width along
    (sin ry, 0, cos ry) (KITTI's rotation about the camera's y axis)."""
    h, w, length = dimensions_hwl
    centre = np.asarray(location_xyz, np.float64) - np.array([0.0, h / 2.0, 0.0])
    along = np.array([math.cos(rotation_y), 0.0, -math.sin(rotation_y)])
    across = np.array([math.sin(rotation_y), 0.0, math.cos(rotation_y)])
    faces = centre + np.stack([along * length / 2, -along * length / 2, across * w / 2, -across * w / 2])
    return faces[int(np.argmin(np.linalg.norm(faces, axis=1)))]


def _numbers(path: Path, lineno: int, fields: list[str]) -> list[float]:
    return [finite_number(path, lineno, text, f"field {k + 1} ({_FIELDS[k]})") for k, text in enumerate(fields[1:], 1)]


def parse_label_line(path: Path, lineno: int, text: str) -> BoxLabel:
    """One label_2 line -> BoxLabel (DatasetError naming path:lineno when malformed)."""
    fields = text.split()
    if len(fields) not in (15, 16):
        raise DatasetError(path, f"expected 15 or 16 space-separated fields (type truncated occluded alpha x1 y1 "
                                 f"x2 y2 h w l x y z rotation_y [score]), got {len(fields)}", lineno)
    kitti_type = fields[0]
    if kitti_type not in CLASS_MAP:
        raise DatasetError(path, f"unknown type '{kitti_type}' (expected one of {', '.join(CLASS_MAP)})", lineno)
    v = _numbers(path, lineno, fields)
    truncated, occluded, alpha = v[0], v[1], v[2]
    x1, y1, x2, y2 = v[3:7]
    hwl, xyz, ry = (v[7], v[8], v[9]), (v[10], v[11], v[12]), v[13]
    if x2 <= x1 or y2 <= y1:
        raise DatasetError(path, f"box x1 y1 x2 y2 = {x1:g} {y1:g} {x2:g} {y2:g}: expected x2 > x1 and y2 > y1",
                           lineno)
    dont_care_region = kitti_type == "DontCare"
    if not dont_care_region:
        if not 0.0 <= truncated <= 1.0:
            raise DatasetError(path, f"truncated = {truncated:g}, expected 0..1", lineno)
        if occluded not in OCCLUSION_SHARE:
            raise DatasetError(path, f"occluded = {fields[2]}, expected 0, 1, 2 or 3", lineno)
    kind, category = _KIND_CATEGORY[kitti_type]
    attributes = {"alpha": alpha, "dimensions_hwl": hwl, "location_xyz": xyz, "rotation_y": ry}
    if len(fields) == 16:
        attributes["score"] = v[14]
    label = BoxLabel(box=(x1, y1, x2, y2), category=category, label=CLASS_MAP[kitti_type], source_class=kitti_type,
                     kind=kind, truncation=0.0 if dont_care_region else truncated,
                     occlusion=0.0 if dont_care_region else OCCLUSION_SHARE[int(occluded)],
                     occlusion_level=-1 if dont_care_region else int(occluded), attributes=attributes)
    valid_3d = not dont_care_region and all(abs(c) < 999.0 for c in xyz) and min(hwl) > 0
    if valid_3d:
        face = nearest_face_centre(xyz, hwl, ry)
        label.distance_m = float(face[2])
        label.centre_distance_m = float(xyz[2])
        attributes["nearest_face_euclidean_m"] = float(np.linalg.norm(face))
    return label


def read_labels(path: Path) -> list[BoxLabel]:
    """All objects of one label_2 file (blank lines skipped)."""
    return [parse_label_line(path, n, line) for n, line in enumerate(_text_lines(path), 1) if line.strip()]


def read_p2(path: Path) -> np.ndarray:
    """The 3x4 `P2:` projection matrix of a KITTI calib file."""
    for lineno, line in enumerate(_text_lines(path), 1):
        key, _, rest = line.partition(":")
        if key.strip() != "P2":
            continue
        numbers = rest.split()
        if len(numbers) != 12:
            raise DatasetError(path, f"P2: expected 12 numbers (3x4 projection matrix), got {len(numbers)}", lineno)
        try:
            return np.array([float(n) for n in numbers], np.float64).reshape(3, 4)
        except ValueError:
            raise DatasetError(path, "P2: expected 12 numbers, found a non-number", lineno) from None
    raise DatasetError(path, "no 'P2:' line (expected 'P2:' followed by 12 numbers)")


def intrinsics_of_p2(p2: np.ndarray) -> Intrinsics:
    return Intrinsics(fx=float(p2[0, 0]), fy=float(p2[1, 1]), cx=float(p2[0, 2]), cy=float(p2[1, 2]))


def _find_image(image_dir: Path, frame_id: str) -> Path | None:
    for suffix in IMAGE_SUFFIXES:
        candidate = image_dir / f"{frame_id}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def _selected_ids(label_files: dict[str, Path], ids: Sequence[str] | None, split_file: Path | None,
                  notes: list[str]) -> list[str]:
    if ids is not None and split_file is not None:
        raise ValueError("pass ids or split_file, not both")
    if split_file is not None:
        split_file = Path(split_file)
        if not split_file.is_file():
            raise DatasetError(split_file, "split file does not exist (expected a txt of ids, one per line)")
        ids = [line.strip() for line in _text_lines(split_file) if line.strip()]
    if ids is None:
        return sorted(label_files)
    wanted = list(dict.fromkeys(str(i).strip() for i in ids))
    absent = [i for i in wanted if i not in label_files]
    if absent:
        shown = ", ".join(absent[:12]) + (" ..." if len(absent) > 12 else "")
        notes.append(f"{len(absent)} of {len(wanted)} listed ids have no label file, skipped: {shown}")
    return [i for i in wanted if i in label_files]


def read(path: Path, ids: Sequence[str] | None = None, split_file: Path | None = None) -> Dataset:
    """Read a KITTI object root (image_2/, label_2/, optional calib/); see the module docstring."""
    root = Path(path)
    image_dir, label_dir, calib_dir = root / "image_2", root / "label_2", root / "calib"
    for folder in (image_dir, label_dir):
        if not folder.is_dir():
            raise DatasetError(folder, "missing folder (expected a KITTI object root with image_2/ and label_2/)")
    notes: list[str] = []
    label_files = {p.stem: p for p in label_dir.glob("*.txt")}
    selected = _selected_ids(label_files, ids, split_file, notes)
    if ids is None and split_file is None:
        unlabelled = {p.stem for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES} - set(label_files)
        if unlabelled:
            notes.append(f"{len(unlabelled)} images in image_2/ have no label file: not read")
    has_calib = calib_dir.is_dir()
    if not has_calib:
        notes.append("no calib/ folder: intrinsics None")
    frames, no_calib = [], []
    for frame_id in selected:
        label_path = label_files[frame_id]
        image_path = _find_image(image_dir, frame_id)
        if image_path is None:
            raise DatasetError(label_path, f"no image for this label file (expected {image_dir / frame_id}"
                                           f" with suffix {' / '.join(IMAGE_SUFFIXES)})")
        meta: dict = {"label_path": label_path}
        intrinsics = None
        calib_path = calib_dir / f"{frame_id}.txt"
        if has_calib and calib_path.is_file():
            p2 = read_p2(calib_path)
            intrinsics = intrinsics_of_p2(p2)
            meta.update(calib_path=calib_path, P2=p2)
        elif has_calib:
            no_calib.append(frame_id)
        frames.append(LabelledFrame(name=frame_id, image_path=image_path, objects=read_labels(label_path),
                                    intrinsics=intrinsics, meta=meta))
    if no_calib:
        notes.append(f"{len(no_calib)} frames have no calib file, intrinsics None: {', '.join(no_calib[:12])}")
    counts: dict[str, int] = {}
    for frame in frames:
        for obj in frame.objects or ():
            counts[obj.source_class] = counts.get(obj.source_class, 0) + 1
    notes.append("objects per KITTI type: " + (", ".join(f"{k} {n}" for k, n in sorted(counts.items())) or "none"))
    has_3d = any(not math.isnan(o.distance_m) for f in frames for o in f.objects or ())
    return Dataset(format="kitti", root=root, frames=frames, tasks=("detection", "distance") if has_3d
                   else ("detection",), class_map=dict(CLASS_MAP), notes=notes)
