"""The graph live and replayed with the real nodes and the bundled weights (commands/live.py, commands/graph.py).

Live: camera_node sends a folder of frames at 10 Hz, faster than the detector, and nobody waits: every frame
the detector announced must reach /perception/scene. Replay: `perception run` on the bundled demo drive.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception_nodes.bag.results import latency_growth_ms_per_min
from perception_nodes.commands.graph import REPLAY_ONLY_PARAMETERS
from perception_nodes.commands.launch import resolve_graph_path
from perception_nodes.commands.live import CAMERA_INFO_TOPIC, live_graph, live_targets
from perception_nodes.paths import bags_dir

N_FRAMES = 20


def test_the_live_graph_has_the_camera_in_place_of_the_player_and_live_waits(tmp_path: Path) -> None:
    graph = live_graph(resolve_graph_path("full.yaml"), {"source": "x", "rate": 10.0}, tmp_path)
    nodes = {n.name: n for n in graph.nodes}
    assert "bag_player" not in nodes and nodes["camera_node"].executable == "camera_node"
    assert nodes["camera_node"].parameters == {"source": "x", "rate": 10.0, "wait_for_subscribers": 4}
    recorded = nodes["recorder"].parameters["topics"]
    assert CAMERA_INFO_TOPIC in recorded and "/perception/frames_taken" in recorded
    assert not [t for t in recorded if t.startswith("/bag_player/")]
    for name, dropped in REPLAY_ONLY_PARAMETERS.items():
        assert not set(dropped) & set(nodes[name].parameters), name
    assert nodes["gui_node"].parameters["video_path"] == str(tmp_path / "hud.mp4")


def test_latency_growth_is_the_slope_after_the_warm_up() -> None:
    t = list(np.arange(0.0, 60.0, 0.5))
    flat = [800.0 if s < 10.0 else 500.0 for s in t]               # slow warm-up, then flat
    assert latency_growth_ms_per_min(t, flat) == pytest.approx(0.0, abs=1e-6)
    queue = [500.0 + 2.0 * s for s in t]                            # 2 ms more every second
    assert latency_growth_ms_per_min(t, queue) == pytest.approx(120.0)
    assert np.isnan(latency_growth_ms_per_min(t[:22], queue[:22]))  # 2 samples after the warm-up
    assert np.isnan(latency_growth_ms_per_min([], []))


def test_live_targets_divide_what_came_out_by_what_the_detector_took() -> None:
    def topic(messages: int, p95: float) -> dict:
        return {"messages": messages, "latency_ms": {"p50": p95 / 2, "p95": p95}, "growth_ms_per_min": 3.0}

    summary = {"topics": {"/perception/frames_taken": topic(50, 0.0), "/perception/detections": topic(50, 800.0),
                          "/perception/scene": topic(49, 880.0)}}
    assert live_targets(summary) == pytest.approx({"scenes_per_taken": 0.98, "scenes_per_detection": 0.98,
                                                   "scene_p95_over_detection_p95": 1.1,
                                                   "scene_growth_ms_per_min": 3.0})


def _frames_folder(folder: Path) -> Path:
    from perception_nodes.synth.camera import CameraModel
    from perception_nodes.synth.render import render_world
    from perception_nodes.synth.world import World

    folder.mkdir()
    world = World(2_000_007)
    camera = CameraModel().scaled(640, 360)
    for k in range(N_FRAMES):
        cv2.imwrite(str(folder / f"{k:03d}.jpg"), render_world(world, k * 0.1, camera, k).image)
    return folder


def test_live_every_frame_the_detector_took_reaches_the_scene(ros_domain_id: int, tmp_path: Path) -> None:
    from perception_nodes.commands.live import run_live

    source = _frames_folder(tmp_path / "frames")
    summary = run_live({"source": str(source), "rate": 10.0, "loop": False}, tmp_path / "out", seconds=0,
                       timeout_s=600.0)
    assert summary["problem"] == "", (tmp_path / "out" / "graph.log").read_text()[-3000:]
    topics = summary["topics"]
    taken = topics["/perception/frames_taken"]["messages"]
    assert summary["frames_in"] == N_FRAMES and 2 <= taken < N_FRAMES, "the detector should be slower than 10 Hz"
    for topic in ("/perception/detections", "/perception/depth_seg", "/perception/lanes", "/perception/objects",
                  "/perception/scene"):
        assert topics[topic]["messages"] == taken, topic            # the followers took the same frames
    assert summary["partial_scenes"] == 0
    assert summary["hud_video_frames"] >= taken
    assert summary["nodes"]["detection_node"]["skipped"] == N_FRAMES - taken


def test_perception_run_replays_the_demo_drive_through_the_real_nodes(ros_domain_id: int, tmp_path: Path) -> None:
    bag = bags_dir() / "demo_drive"
    if not (bag / "metadata.yaml").is_file():
        pytest.skip(f"{bag} is absent (the bundled demo drive)")
    frames = 8
    run = subprocess.run([sys.executable, "-m", "perception_nodes.cli", "run", str(bag), "--frames", str(frames),
                          "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["frames_in"] == frames and summary["scenes"] == frames and summary["partial_scenes"] == 0
    assert all(node["processed"] == frames for node in summary["nodes"].values())
    assert summary["hud_video_frames"] == frames
    assert "perception run: demo_drive" in run.stdout
