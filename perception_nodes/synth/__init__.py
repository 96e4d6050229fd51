"""Synthetic driving world with exact ground truth (API: docs/SYNTH_API.md)."""
from __future__ import annotations

from .camera import CameraModel
from .drive import DEFAULT_TEST_SEED, SPLITS, Drive, render_scene
from .types import LaneGT, ObjectGT, SynthFrame

__all__ = ["CameraModel", "render_scene", "Drive", "SynthFrame", "ObjectGT", "LaneGT", "SPLITS", "DEFAULT_TEST_SEED"]
