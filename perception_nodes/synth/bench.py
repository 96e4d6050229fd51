"""Render-speed measurement of the synthetic world on one core."""
from __future__ import annotations

import os
import time

import cv2

from .camera import CameraModel
from .drive import Drive, render_scene


def pin_one_core() -> None:
    """Restrict this process (and OpenCV) to a single core so figures mean 'one core'."""
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[-1]})


def bench_render(seed: int, frames: int, width: int = 1280, height: int = 720, drive: bool = False,
                 warmup: int = 3) -> dict[str, float]:
    """Frames/s (wall clock and process CPU time) rendering `frames` scenes or drive frames."""
    pin_one_core()
    cam = CameraModel().scaled(width, height)
    d = Drive(seed, camera=cam) if drive else None
    render = (lambda i: d.frame(i)) if d else (lambda i: render_scene(seed + i, cam))
    for i in range(warmup):   # fills texture / noise caches, as in a long export
        render(frames + i)
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(frames):
        render(i)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"fps_wall": frames / wall, "fps_cpu": frames / cpu, "ms_per_frame_cpu": 1000 * cpu / frames,
            "ms_per_frame_wall": 1000 * wall / frames, "width": width, "height": height, "drive": drive}
