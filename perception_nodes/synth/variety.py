"""The training scripts' opt-in variety over render_scene: wide world, parked cars, random cameras, sensor effects.

SceneVariety() (every option off) renders exactly render_scene(seed, camera), so a trainer without the flags
makes the frames it always made. With random_camera each seed gets camera.random_camera(seed) at the trainer's
width (its own aspect, field of view, height, pitch / roll, lens, hood); with sensor_strength > 0 the image goes
through sensor.sensor_effects(image, seed, strength) (the ground truth is untouched). fit_frame resizes a frame of
any aspect to a network's input as inference resizes a camera's frame (the whole frame, per-axis scale).
add_arguments gives the trainers their flags; SceneVariety.from_args reads them; .tag names a cache of such frames.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import CameraModel, random_camera
from .drive import render_scene
from .sensor import sensor_effects
from .types import SynthFrame


@dataclass(frozen=True)
class SceneVariety:
    wide: bool = False
    parked: bool = False
    random_camera: bool = False
    sensor_strength: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.sensor_strength <= 1.0:
            raise ValueError(f"sensor effects strength {self.sensor_strength} must be in [0, 1] (0 = off)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "SceneVariety":
        return cls(wide=bool(getattr(args, "wide_world", False)), parked=bool(getattr(args, "parked_cars", False)),
                   random_camera=bool(getattr(args, "random_camera", False)),
                   sensor_strength=float(getattr(args, "sensor_effects", 0.0) or 0.0))

    @property
    def tag(self) -> str:
        """'' when every option is off, else a short name of the options (cache folders, cache keys)."""
        flags = (("wide", self.wide), ("parked", self.parked), ("rcam", self.random_camera))
        parts = [name for name, on in flags if on]
        if self.sensor_strength:
            parts.append(f"sensor{self.sensor_strength:g}")
        return "-".join(parts)

    def camera(self, seed: int, camera: CameraModel, min_height: int = 0) -> CameraModel:
        """The camera scene `seed` is rendered with: `camera`, or random_camera(seed) as wide as it (at least
        min_height tall)."""
        return random_camera(int(seed), width=camera.width, min_height=min_height) if self.random_camera else camera

    def render(self, seed: int, camera: CameraModel, min_height: int = 0) -> SynthFrame:
        """render_scene(seed) with these options; deterministic in seed."""
        frame = render_scene(int(seed), self.camera(seed, camera, min_height), wide=self.wide, parked=self.parked)
        if self.sensor_strength > 0:
            frame.image = sensor_effects(frame.image, int(seed), self.sensor_strength)
        return frame


def fit_frame(frame: SynthFrame, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(image, depth, class ids, scale (sx, sy)) of the whole frame resized to size (width, height): the image
    area-filtered when shrinking (bilinear when enlarging), depth and class ids by nearest neighbour; a point
    (x, y) of the frame is at (x * sx, y * sy) in the result. A frame already at size is returned as it is."""
    w, h = int(size[0]), int(size[1])
    fh, fw = frame.image.shape[:2]
    scale = np.array([w / fw, h / fh])
    if (fw, fh) == (w, h):
        return frame.image, frame.depth, frame.class_ids, scale
    shrink = w <= fw and h <= fh
    image = cv2.resize(frame.image, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    depth = cv2.resize(frame.depth, (w, h), interpolation=cv2.INTER_NEAREST)
    ids = cv2.resize(frame.class_ids, (w, h), interpolation=cv2.INTER_NEAREST)
    return image, depth, ids, scale


def add_arguments(p: argparse.ArgumentParser, wide_world: bool = True) -> None:
    """--random-camera, --sensor-effects STRENGTH, --parked-cars (and --wide-world unless the script has its own)."""
    if wide_world:
        p.add_argument("--wide-world", action="store_true",
                       help="the wide world's roads (light concrete, yellow edges, double centre lines, worn paint, "
                            "paving: synth.world.widen_config) over the base world's scenes")
    p.add_argument("--parked-cars", action="store_true",
                   help="cars parked along the kerbs (World(seed, parked=True): parking lanes where there is a "
                        "sidewalk, more car shapes and colours)")
    p.add_argument("--random-camera", action="store_true",
                   help="each scene through synth.camera.random_camera(seed): horizontal FOV 40-100 deg, aspect 4:3 "
                        "to 3.3:1, height 1.2-2.0 m, pitch / roll, radial distortion, the ego hood (half of them)")
    p.add_argument("--sensor-effects", type=float, default=0.0, metavar="STRENGTH",
                   help="rendered images through synth.sensor.sensor_effects at this strength, 0 (off) .. 1: "
                        "exposure, white balance, JPEG, motion blur, noise, glare, vignetting")
