"""The camera_node's `synthetic` source: BGR frames of a continuous Drive, in order."""
from __future__ import annotations

import numpy as np

from .camera import CameraModel
from .drive import Drive
from .types import SynthFrame


class SyntheticFrameSource:
    """Frames of Drive(seed) rendered directly at width x height (intrinsics scaled)."""

    def __init__(self, seed: int, width: int, height: int, fps: float, max_frames: int | None = None) -> None:
        self.camera = CameraModel().scaled(int(width), int(height))
        self.fps = float(fps)
        self.seed = int(seed)
        self.drive = Drive(self.seed, camera=self.camera, fps=self.fps)
        self.max_frames = max_frames
        self.index = 0
        self.last_frame: SynthFrame | None = None   # full ground truth of the frame last read
        self.description = f"synthetic drive seed {self.seed} {self.camera.width}x{self.camera.height} @ {self.fps:g} fps"
        self._closed = False

    def read(self) -> np.ndarray | None:
        """Next BGR frame, or None once closed (or past max_frames)."""
        if self._closed or (self.max_frames is not None and self.index >= self.max_frames):
            return None
        self.last_frame = self.drive.frame(self.index)
        self.index += 1
        return self.last_frame.image

    def close(self) -> None:
        self._closed = True
