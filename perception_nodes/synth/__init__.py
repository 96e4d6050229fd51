"""Synthetic driving world with exact ground truth (API: docs/SYNTH_API.md).

camera.py   CameraModel (over a flat ground plane: pinhole, roll, radial distortion, the ego hood; .scaled(w, h)),
            random_camera(seed); lens.py the distorted frame and the hood after the pinhole render
sensor.py   sensor_effects(image, rng, strength) for training frames; variety.py the trainers' scene options
world.py    scene configuration, road geometry, actors, roadside chunks, ego motion
render.py   one instant of a World -> SynthFrame (ground pass, props, lighting, sensor, GT)
raster.py   z-buffered rasteriser of planar polygons (image, depth, class and instance ids)
models.py   box models of cars / buses / trucks; textures.py signs and traffic-light heads
drive.py    render_scene, Drive, SPLITS; dataset.py export / SynthDataset; camera_source.py the
            camera_node's synthetic source; viz.py colour maps and contact sheets; bench.py speed
"""
from __future__ import annotations

from .camera import CameraModel
from .drive import DEFAULT_TEST_SEED, SPLITS, Drive, render_scene
from .types import LaneGT, ObjectGT, SynthFrame

__all__ = ["CameraModel", "render_scene", "Drive", "SynthFrame", "ObjectGT", "LaneGT", "SPLITS", "DEFAULT_TEST_SEED"]
