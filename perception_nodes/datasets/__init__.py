"""Real datasets in their own formats, read into LabelledFrames in our vocabulary (datasets/types.py).

One module per format; each defines `CLASS_MAP` (its classes -> ours, the documented table) and
`read(path: Path, **options) -> Dataset`. `read_dataset("kitti", path)` picks the module by name.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from perception_nodes.datasets.types import (DONT_CARE, OTHER_CLASS, TASKS, BoxLabel, Dataset, DatasetError,
                                             Intrinsics, LabelledFrame)

# format name -> (module, reader function, what it reads)
FORMATS: dict[str, tuple[str, str, str]] = {
    "kitti": ("kitti", "read", "KITTI object: image_2/, label_2/, calib/ (2D boxes, truncation / occlusion, "
                               "3D distance)"),
    "kitti-raw": ("kitti_raw", "read", "KITTI raw drives with projected LiDAR depth (proj_depth/velodyne .npz or "
                                       "depth-completion PNG), intrinsics from cam.txt / calib_cam_to_cam.txt"),
    "bdd100k": ("bdd100k", "read", "BDD100K detection JSON (boxes, traffic-light colour, occluded / truncated)"),
    "bdd100k-drivable": ("bdd100k", "read_drivable", "BDD100K drivable-area masks"),
    "coco": ("coco", "read", "COCO detection JSON"),
    "yolo": ("yolo", "read", "YOLO txt labels beside the images, with a class-names file"),
    "tusimple": ("tusimple", "read", "TuSimple lanes: label_data_*.json (lanes, h_samples, raw_file)"),
    "culane": ("culane", "read", "CULane lanes: *.lines.txt beside each image"),
    "cityscapes": ("cityscapes", "read", "Cityscapes gtFine: *_labelIds.png (-> train ids) or *_labelTrainIds.png"),
    "camvid": ("camvid", "read", "CamVid: the 12-class SegNet masks"),
    "camvid-boxes": ("camvid", "read_boxes", "CamVid: vehicle / pedestrian boxes from the SegNet masks' components, "
                                             "for training (touching objects and signs: don't-care regions)"),
}

__all__ = ["DONT_CARE", "FORMATS", "OTHER_CLASS", "TASKS", "BoxLabel", "Dataset", "DatasetError", "Intrinsics",
           "LabelledFrame", "read_dataset"]


def read_dataset(format_name: str, path: Path | str, **options: Any) -> Dataset:
    """Read the dataset at `path` in format `format_name` (a key of FORMATS)."""
    if format_name not in FORMATS:
        raise ValueError(f"unknown dataset format '{format_name}' (known: {', '.join(FORMATS)})")
    path = Path(path)
    if not path.exists():
        raise DatasetError(path, f"does not exist (expected a {format_name} dataset)")
    module, function, _ = FORMATS[format_name]
    reader = getattr(importlib.import_module(f"perception_nodes.datasets.{module}"), function)
    return reader(path, **options)
