"""Real footage (a video file or an image folder) as a rosbag2 MCAP bag that the graph can replay.

`perception run dashcam.mp4` converts first, into <out>/input_bag: JPEG CompressedImage frames on
/camera/image_raw/compressed at the footage's own frame rate (an image folder, which has none: `fps`),
and, with a calibration file, its CameraInfo on /camera/camera_info with every frame (without one
the bag carries none and the nodes fall back on their own camera parameters).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception_nodes.bag.types import typestore
from perception_nodes.bag.writer import BagWriter
from perception_nodes.core.frame_sources import IMAGE_SUFFIXES, Intrinsics, open_source

IMAGE_TOPIC = "/camera/image_raw/compressed"
INFO_TOPIC = "/camera/camera_info"
START_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: fixed, so a conversion is reproducible
FOLDER_FPS = 10.0


def is_bag(path: str | Path) -> bool:
    """A rosbag2 folder (metadata.yaml) or a bare .mcap / .db3 file."""
    path = Path(path)
    return (path / "metadata.yaml").is_file() if path.is_dir() else path.suffix in (".mcap", ".db3")


def is_footage(path: str | Path) -> bool:
    """A file that is not a bag (a video, for OpenCV to decode) or a folder of images that is not a bag."""
    path = Path(path)
    if not path.exists() or is_bag(path):
        return False
    return path.is_file() or any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir())


def header_message(stamp_ns: int, frame_id: str = "camera") -> Any:
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def camera_info_message(intrinsics: Intrinsics, header: Any) -> Any:
    types = typestore().types
    roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return types["sensor_msgs/msg/CameraInfo"](
        header=header, height=intrinsics.height, width=intrinsics.width,
        distortion_model=intrinsics.distortion_model, d=np.array(intrinsics.d, np.float64),
        k=np.array(intrinsics.k, np.float64), r=np.array(intrinsics.r, np.float64),
        p=np.array(intrinsics.projection(), np.float64), binning_x=0, binning_y=0, roi=roi)


def write_footage_bag(source: str | Path, out: str | Path, fps: float = 0.0, quality: int = 90,
                      calibration: str | Path | None = None, max_frames: int = 0) -> dict[str, Any]:
    """Write every frame of `source` (up to max_frames; 0 = all) into the MCAP bag `out`; a summary.

    fps 0: the video's own rate (an image folder: FOLDER_FPS). Raises FileNotFoundError / ValueError
    naming the source when it cannot be read or holds no frame.
    """
    if quality < 1 or quality > 100:
        raise ValueError(f"JPEG quality {quality} is outside 1..100")
    reader, _note = open_source(str(source))
    rate = fps or getattr(reader, "fps", None) or FOLDER_FPS
    base = Intrinsics.from_file(calibration) if calibration else None
    types = typestore().types
    frames, size = 0, None
    try:
        with BagWriter(out, storage="mcap") as writer:
            writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage")
            if base is not None:
                writer.add_topic(INFO_TOPIC, "sensor_msgs/msg/CameraInfo")
            while not max_frames or frames < max_frames:
                image = reader.read()
                if image is None:
                    break
                if size is None:
                    size = (image.shape[1], image.shape[0])
                elif (image.shape[1], image.shape[0]) != size:
                    raise ValueError(f"{source}: frame {frames} is {image.shape[1]}x{image.shape[0]}, the first "
                                     f"was {size[0]}x{size[1]} (expected one frame size)")
                ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
                if not ok:
                    raise ValueError(f"{source}: frame {frames} could not be JPEG-encoded")
                stamp_ns = START_NS + int(round(frames * 1e9 / rate))
                header = header_message(stamp_ns)
                writer.write(IMAGE_TOPIC, stamp_ns, types["sensor_msgs/msg/CompressedImage"](
                    header=header, format="jpeg", data=jpeg.reshape(-1)))
                if base is not None:
                    writer.write(INFO_TOPIC, stamp_ns, camera_info_message(base.scaled(*size), header))
                frames += 1
    finally:
        reader.close()
    if not frames:
        raise ValueError(f"{source}: no frame could be read (expected a video OpenCV decodes or an image folder)")
    return {"source": str(source), "bag": str(out), "frames": frames, "fps": rate,
            "size": list(size), "camera_info": base is not None}
