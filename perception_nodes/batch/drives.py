"""Small synthetic drives as bags with their ground truth, for `perception bench batch` and the batch tests:
JPEG CompressedImage frames on /camera/image_raw/compressed (+ CameraInfo) in MCAP or sqlite3 storage, and
<bag>_gt.json beside each in the demo drive's format (synth.demo_bag), so the batch scores them.
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

DRIVE_SEED = 2_600_000  # test split, away from the eval drives (2_000_000) and the demo drive (2_500_000)


def write_drive_bag(out: str | Path, frames: int, seed: int = DRIVE_SEED, size: tuple[int, int] = (320, 180),
                    storage: str = "mcap", fps: float = 10.0, ground_truth: bool = True) -> Path:
    """Render `frames` frames of synth drive `seed` at `size` (width, height) into the bag `out`."""
    import cv2

    from perception_nodes.bag.footage import IMAGE_TOPIC, INFO_TOPIC, START_NS, camera_info_message, header_message
    from perception_nodes.bag.types import typestore
    from perception_nodes.bag.writer import BagWriter
    from perception_nodes.core.frame_sources import Intrinsics
    from perception_nodes.synth.camera import CameraModel
    from perception_nodes.synth.demo_bag import GT_FORMAT, frame_ground_truth, ground_truth_path
    from perception_nodes.synth.drive import Drive

    out = Path(out)
    camera = CameraModel().scaled(*size)
    intrinsics = Intrinsics.from_values(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    types = typestore().types
    truth: list[dict[str, Any]] = []
    with BagWriter(out, storage=storage) as writer:
        writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage")
        writer.add_topic(INFO_TOPIC, "sensor_msgs/msg/CameraInfo")
        for index, frame in enumerate(Drive(seed, camera=camera, fps=fps).frames(frames)):
            stamp_ns = START_NS + int(round(index * 1e9 / fps))
            ok, jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            if not ok:
                raise ValueError(f"frame {index}: JPEG encoding failed")
            header = header_message(stamp_ns)
            writer.write(IMAGE_TOPIC, stamp_ns, types["sensor_msgs/msg/CompressedImage"](
                header=header, format="jpeg", data=jpeg.reshape(-1)))
            writer.write(INFO_TOPIC, stamp_ns, camera_info_message(intrinsics, header))
            truth.append(frame_ground_truth(frame, index, stamp_ns, "drive"))
    if ground_truth:
        ground_truth_path(out).write_text(json.dumps(
            {"format": GT_FORMAT, "bag": out.name, "topic": IMAGE_TOPIC, "fps": fps, "seed": seed,
             "camera": asdict(camera), "segments": [], "frames": truth}, separators=(",", ":")) + "\n")
    return out


def write_drive_bags(folder: str | Path, count: int, frames: int, size: tuple[int, int] = (320, 180),
                     seed: int = DRIVE_SEED) -> list[Path]:
    """`count` drives (seeds seed, seed + 1, ...) as bags drive_000, drive_001, ... in `folder`, MCAP and
    sqlite3 alternately."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_drive_bag(folder / f"drive_{i:03d}", frames, seed + i, size, ("mcap", "sqlite3")[i % 2])
            for i in range(count)]
