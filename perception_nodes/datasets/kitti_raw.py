"""KITTI raw drives with projected LiDAR depth (metric depth ground truth), read into LabelledFrames.

Layout (the KITTI raw release, with the depth of packnet-sfm's KITTI_tiny or of KITTI depth completion)
    <root>/<date>/calib_cam_to_cam.txt                           P_rect_0X: intrinsics of camera X
    <root>/<date>/<drive>_sync/image_0X/data/<frame>.png         X = 2 (left colour), 3 (right colour)
    <root>/<date>/<drive>_sync/image_0X/cam.txt                  optional 3x3 K (used before the calib file)
    <root>/<date>/<drive>_sync/proj_depth/velodyne/image_0X/<frame>.npz   float32 HxW m, 0 = no return
        or  .../proj_depth/groundtruth/image_0X/<frame>.png     KITTI depth completion: uint16, m x 256
`root` may also be a date folder or one drive folder. A frame is an image with a depth file; images without
one are counted in Dataset.notes. Options: `cameras` (default ("image_02",)).

No classes: the task is depth (CLASS_MAP is empty).
"""
from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Sequence

import numpy as np

from perception_nodes.datasets.types import Dataset, DatasetError, Intrinsics, LabelledFrame

CLASS_MAP: dict[str, str] = {}
DEPTH_KINDS = ("velodyne", "groundtruth")  # proj_depth/<kind>/: the raw projection, or the completion GT


def read_depth(path: Path) -> np.ndarray:
    """HxW float32 metres (0 = no measurement) from a .npz (key velodyne_depth, or its only array) or a
    KITTI depth-completion PNG (uint16, metres x 256)."""
    if path.suffix == ".npz":
        try:
            with np.load(path) as data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError) as error:  # not a zip, truncated, pickled objects
            raise DatasetError(path, f"not a readable .npz ({error})") from None
        depth = arrays.get("velodyne_depth", next(iter(arrays.values()), None))
        if depth is None:
            raise DatasetError(path, "no array in this .npz (expected 'velodyne_depth')")
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise DatasetError(path, "expected a 16-bit grey PNG (KITTI depth: metres x 256)")
        depth = raw.astype(np.float32) / 256.0
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise DatasetError(path, f"expected an HxW float depth map, got {depth.dtype} {depth.shape}")
    if (depth < 0).any() or not np.isfinite(depth).all():
        raise DatasetError(path, "depth must be finite and >= 0 (0 = no measurement)")
    return depth.astype(np.float32)


def _read_matrix(path: Path, rows: int, cols: int, lineno: int, values: list[str]) -> np.ndarray:
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        raise DatasetError(path, f"expected {rows * cols} numbers", lineno) from None
    if len(numbers) != rows * cols:
        raise DatasetError(path, f"expected {rows * cols} numbers, got {len(numbers)}", lineno)
    return np.array(numbers).reshape(rows, cols)


def read_cam_txt(path: Path) -> Intrinsics:
    """A 3x3 K written as three lines of three numbers."""
    values = path.read_text().split()
    k = _read_matrix(path, 3, 3, 1, values)
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))


def read_rect_intrinsics(path: Path, camera: str) -> Intrinsics | None:
    """P_rect_0X of calib_cam_to_cam.txt for camera 'image_0X'; None when the file has no such line."""
    key = f"P_rect_{camera[-2:]}:"
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith(key):
            p = _read_matrix(path, 3, 4, lineno, line[len(key):].split())
            return Intrinsics(float(p[0, 0]), float(p[1, 1]), float(p[0, 2]), float(p[1, 2]))
    return None


def _drives(root: Path) -> list[Path]:
    if (root / "image_02").is_dir() or (root / "image_03").is_dir():
        return [root]
    return sorted(p for p in root.rglob("*_sync") if p.is_dir())


def _depth_file(drive: Path, camera: str, stem: str) -> Path | None:
    for kind in DEPTH_KINDS:
        for suffix in (".npz", ".png"):
            candidate = drive / "proj_depth" / kind / camera / f"{stem}{suffix}"
            if candidate.is_file():
                return candidate
    return None


def _intrinsics(drive: Path, camera: str) -> Intrinsics | None:
    cam_txt = drive / camera / "cam.txt"
    if cam_txt.is_file():
        return read_cam_txt(cam_txt)
    calib = drive.parent / "calib_cam_to_cam.txt"
    return read_rect_intrinsics(calib, camera) if calib.is_file() else None


def read(path: Path, cameras: Sequence[str] = ("image_02",)) -> Dataset:
    path = Path(path)
    drives = _drives(path)
    if not drives:
        raise DatasetError(path, "no KITTI raw drive found (expected <date>/<drive>_sync/image_02/data/*.png)")
    frames, notes = [], []
    for drive in drives:
        for camera in cameras:
            images = sorted((drive / camera / "data").glob("*.png"))
            if not images:
                continue
            intrinsics = _intrinsics(drive, camera)
            if intrinsics is None:
                notes.append(f"{drive.name}/{camera}: no cam.txt or calib_cam_to_cam.txt: intrinsics None")
            without = 0
            for image in images:
                depth = _depth_file(drive, camera, image.stem)
                if depth is None:
                    without += 1
                    continue
                frames.append(LabelledFrame(f"{drive.name}/{camera}/{image.stem}", image, intrinsics=intrinsics,
                                            depth_reader=partial(read_depth, depth),
                                            meta={"depth_path": str(depth)}))
            if without:
                notes.append(f"{drive.name}/{camera}: {without} of {len(images)} image(s) have no depth file")
    return Dataset("kitti-raw", path, frames, ("depth",), dict(CLASS_MAP), notes)
