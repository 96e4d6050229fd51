"""Single scenes and continuous drives over the procedural World."""
from __future__ import annotations

from typing import Iterator

from .camera import CameraModel
from .render import render_world
from .types import SynthFrame
from .world import World

SPLITS = {"train": range(0, 1_000_000), "val": range(1_000_000, 2_000_000), "test": range(2_000_000, 3_000_000)}
DEFAULT_TEST_SEED = 2_000_000
_DRIVE_SALT = 7_919_000_000   # drives and single scenes of the same seed are different worlds


def render_scene(seed: int, camera: CameraModel | None = None, wide: bool = False,
                 parked: bool = False) -> SynthFrame:
    """One random independent scene, deterministic in seed (wide: the wide world's roads, world.widen_config;
    parked: cars parked along the kerbs, world.park_config)."""
    return render_world(World(int(seed), wide=wide, parked=parked), 0.0, camera or CameraModel(), 0)


class Drive:
    """Continuous drive: ego motion along the road, moving actors, lights changing over time."""

    def __init__(self, seed: int, camera: CameraModel | None = None, fps: float = 10.0, wide: bool = False,
                 parked: bool = False) -> None:
        self.seed = int(seed)
        self.camera = camera or CameraModel()
        self.fps = float(fps)
        self.world = World(self.seed + _DRIVE_SALT, wide=wide, parked=parked)

    def frame(self, i: int) -> SynthFrame:
        f = render_world(self.world, i / self.fps, self.camera, int(i))
        f.meta["seed"] = self.seed
        f.meta["drive"] = True
        return f

    def frames(self, n: int, start: int = 0) -> Iterator[SynthFrame]:
        for i in range(start, start + n):
            yield self.frame(i)
