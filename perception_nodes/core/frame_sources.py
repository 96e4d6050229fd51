"""Frame sources of the camera node (ROS-free): video file, image folder, V4L2 device, synthetic, test pattern.

Every source has ``read() -> HxWx3 uint8 BGR | None`` (None: the source has ended),
``close()``, ``fps`` (its own frame rate, or None when it has none) and ``description``.
``open_source(spec, ...)`` picks one from a string:

    synthetic        perception_nodes.synth.camera_source.SyntheticFrameSource (test pattern when absent)
    test_pattern     a moving colour-bar pattern with a frame counter
    /dev/videoN, vN  a V4L2 device through OpenCV (also "v4l2:N")
    a directory      its images, sorted by name
    a file           a video file (anything OpenCV / FFmpeg reads)

Also here: camera intrinsics (from a field of view, a ROS camera_info YAML file, or values)
and resizing, so the node only converts and publishes.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import yaml

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
DEFAULT_SIZE = (1280, 720)  # size of the generated sources when width / height are 0
_DEVICE = re.compile(r"^(?:/dev/video(\d+)|v4l2:(\S+)|(\d+))$")


class FrameSource(Protocol):
    fps: float | None
    description: str

    def read(self) -> np.ndarray | None: ...

    def close(self) -> None: ...


class SourceError(RuntimeError):
    """A source that opened but cannot deliver frames (unreadable video, empty folder)."""


def _to_bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class VideoFileSource:
    """A video file decoded by OpenCV; loops by seeking back to the first frame."""

    def __init__(self, path: str | Path, loop: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"video file {self.path} does not exist")
        self.loop = loop
        self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            raise SourceError(f"video file {self.path} cannot be opened by OpenCV")
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None
        self.description = f"video file {self.path}"
        self.frames_read = 0

    def read(self) -> np.ndarray | None:
        ok, frame = self._capture.read()
        if not ok and self.loop and self.frames_read > 0:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._capture.read()
        if not ok:
            return None
        self.frames_read += 1
        return _to_bgr(frame)

    def close(self) -> None:
        self._capture.release()


class ImageFolderSource:
    """The images of one directory in name order."""

    def __init__(self, path: str | Path, loop: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"image folder {self.path} does not exist")
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"image folder {self.path} has no images ({', '.join(IMAGE_SUFFIXES)})")
        self.loop = loop
        self.fps = None
        self.description = f"image folder {self.path} ({len(self.files)} images)"
        self._index = 0

    def read(self) -> np.ndarray | None:
        if self._index >= len(self.files):
            if not self.loop:
                return None
            self._index = 0
        path = self.files[self._index]
        self._index += 1
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise SourceError(f"image {path} cannot be decoded")
        if image.dtype != np.uint8:  # 16-bit PNG / TIFF: scale to 8 bits
            image = (image / max(1, np.iinfo(image.dtype).max) * 255).astype(np.uint8)
        return _to_bgr(image)

    def close(self) -> None:
        pass


class DeviceSource:
    """A V4L2 camera through OpenCV."""

    def __init__(self, device: str, width: int = 0, height: int = 0) -> None:
        match = _DEVICE.match(device)
        if match is None:
            raise ValueError(f"'{device}' is not a V4L2 device (expected /dev/videoN, v4l2:N or N)")
        index_text = next(group for group in match.groups() if group is not None)
        target: int | str = int(index_text) if index_text.isdigit() else index_text
        path = f"/dev/video{target}" if isinstance(target, int) else target
        if not Path(path).exists():
            raise FileNotFoundError(f"camera device {path} does not exist")
        self._capture = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if not self._capture.isOpened():
            raise FileNotFoundError(f"camera device {path} cannot be opened")
        if width and height:  # ask the driver for the size; resize_frame makes it exact
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None
        self.description = f"camera device {path}"

    def read(self) -> np.ndarray | None:
        ok, frame = self._capture.read()
        return _to_bgr(frame) if ok else None

    def close(self) -> None:
        self._capture.release()


class TestPatternSource:
    """Colour bars scrolling one bar width per second, a moving box and the frame number."""

    __test__ = False  # not a pytest class

    def __init__(self, width: int = 0, height: int = 0, fps: float = 30.0, seed: int = 0) -> None:
        self.width, self.height = width or DEFAULT_SIZE[0], height or DEFAULT_SIZE[1]
        self.fps = fps
        self.description = f"test pattern {self.width}x{self.height}"
        rng = np.random.default_rng(seed)
        self._colours = rng.integers(40, 256, size=(8, 3), dtype=np.uint8)
        self._index = 0

    def read(self) -> np.ndarray:
        w, h, i = self.width, self.height, self._index
        bar = max(1, w // 8)
        shift = int(i * bar / max(self.fps, 1e-3)) % w
        columns = ((np.arange(w) + shift) // bar) % 8
        frame = np.ascontiguousarray(np.broadcast_to(self._colours[columns], (h, w, 3)))
        size = max(4, min(w, h) // 8)
        x = int((i * 7) % max(1, w - size))
        y = int(h / 2 + (h / 4) * math.sin(i / 15.0)) - size // 2
        cv2.rectangle(frame, (x, max(0, y)), (x + size, min(h - 1, y + size)), (255, 255, 255), -1)
        cv2.putText(frame, str(i), (10, max(20, h // 10)), cv2.FONT_HERSHEY_SIMPLEX,
                    max(0.4, h / 480), (0, 0, 0), 2)
        self._index += 1
        return frame

    def close(self) -> None:
        pass


def synthetic_source(seed: int, width: int, height: int, fps: float) -> tuple[FrameSource, str | None]:
    """The synthetic-world camera, or a test pattern (with a note why) when synth has none yet."""
    w, h = width or DEFAULT_SIZE[0], height or DEFAULT_SIZE[1]
    try:
        from perception_nodes.synth.camera_source import SyntheticFrameSource
    except ImportError as error:
        note = f"synthetic source unavailable ({error}); using the test pattern"
        return TestPatternSource(w, h, fps, seed), note
    source = SyntheticFrameSource(seed, w, h, fps)
    if not hasattr(source, "fps"):
        source.fps = fps
    if not hasattr(source, "description"):
        source.description = f"synthetic drive seed {seed} {w}x{h}"
    return source, None


def source_intrinsics(source: FrameSource) -> "Intrinsics | None":
    """The exact intrinsics a source knows (the synthetic camera's `camera` model), else None."""
    camera = getattr(source, "camera", None)
    try:
        return Intrinsics.from_values(int(camera.width), int(camera.height), float(camera.fx),
                                      float(camera.fy), float(camera.cx), float(camera.cy))
    except (AttributeError, TypeError, ValueError):
        return None


def open_source(spec: str, *, loop: bool = False, seed: int = 0, width: int = 0, height: int = 0,
                fps: float = 30.0) -> tuple[FrameSource, str | None]:
    """Open the source named by `spec`; returns it and an optional note for the log.

    Raises FileNotFoundError naming the file / folder / device when it does not exist.
    """
    spec = spec.strip()
    if spec == "synthetic":
        return synthetic_source(seed, width, height, fps)
    if spec == "test_pattern":
        return TestPatternSource(width, height, fps, seed), None
    if _DEVICE.match(spec):
        return DeviceSource(spec, width, height), None
    path = Path(spec).expanduser()
    if path.is_dir():
        return ImageFolderSource(path, loop), None
    if path.is_file():
        return VideoFileSource(path, loop), None
    raise FileNotFoundError(
        f"camera source {spec} does not exist (expected a video file, an image folder, "
        f"/dev/videoN, synthetic or test_pattern)")


def output_size(native: tuple[int, int], width: int, height: int) -> tuple[int, int]:
    """(width, height) of the published image: 0 keeps native, one 0 keeps the aspect ratio."""
    nw, nh = native
    if width and height:
        return width, height
    if width:
        return width, max(1, round(nh * width / nw))
    if height:
        return max(1, round(nw * height / nh)), height
    return nw, nh


def resize_frame(frame: np.ndarray, width: int, height: int) -> np.ndarray:
    size = output_size((frame.shape[1], frame.shape[0]), width, height)
    if size == (frame.shape[1], frame.shape[0]):
        return frame
    shrink = size[0] < frame.shape[1]
    return cv2.resize(frame, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def read_calibration_yaml(path: str | Path) -> dict:
    """The keys of a ROS camera_info YAML file (Intrinsics.from_file; the ego_mask: key of core.ego_mask)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"calibration file {path}: expected a YAML mapping of camera_info keys")
    return data


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera of one image size, in the terms of sensor_msgs/CameraInfo."""

    width: int
    height: int
    k: tuple[float, ...]          # 3x3 row-major
    d: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    r: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p: tuple[float, ...] | None = None  # 3x4 row-major; None: [K | 0]
    distortion_model: str = "plumb_bob"

    @classmethod
    def from_values(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> "Intrinsics":
        return cls(width, height, (fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the centre, focal length from the horizontal FOV."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"horizontal field of view {hfov_deg} deg is outside (0, 180)")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls.from_values(width, height, f, f, width / 2.0, height / 2.0)

    @classmethod
    def from_file(cls, path: str | Path) -> "Intrinsics":
        """A ROS camera_info YAML file (camera_calibration_parsers format)."""
        path = Path(path)
        data = read_calibration_yaml(path)

        def matrix(key: str, size: int, required: bool = True) -> tuple[float, ...] | None:
            values = (data.get(key) or {}).get("data")
            if values is None and not required:
                return None
            if values is None or len(values) != size:
                raise ValueError(f"calibration file {path}: '{key}.data' needs {size} numbers")
            return tuple(float(v) for v in values)

        try:
            width, height = int(data["image_width"]), int(data["image_height"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"calibration file {path}: needs image_width and image_height") from None
        d = (data.get("distortion_coefficients") or {}).get("data") or [0.0] * 5
        return cls(width, height, matrix("camera_matrix", 9), tuple(float(v) for v in d),
                   matrix("rectification_matrix", 9, False) or cls.r, matrix("projection_matrix", 12, False),
                   str(data.get("distortion_model") or "plumb_bob"))

    def projection(self) -> tuple[float, ...]:
        if self.p is not None:
            return self.p
        k = self.k
        return (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0)

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The same camera at another image size (focal lengths and principal point scaled)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        k = list(self.k)
        k[0], k[2], k[4], k[5] = k[0] * sx, k[2] * sx, k[4] * sy, k[5] * sy
        p = list(self.projection())
        p[0], p[2], p[3], p[5], p[6], p[7] = p[0] * sx, p[2] * sx, p[3] * sx, p[5] * sy, p[6] * sy, p[7] * sy
        return Intrinsics(width, height, tuple(k), self.d, self.r, tuple(p), self.distortion_model)
