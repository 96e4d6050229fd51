"""Smoke tests of the eval / bench commands no other test ran (issue 30): `eval lane`, `bench lane`,
`bench lights` in this process, `eval graph` and `bench graph` as `perception` processes over the real
nodes on 2 frames of the bundled demo drive. Each checks that the figures it prints and writes are the
ones asked for and agree with each other, not only that they are positive.
(`perception run` with the real nodes: test_live_graph.py; `weights check sgdepth`: test_weights_check.py.)
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from perception_nodes.cli import main
from perception_nodes.paths import WEIGHTS_DIR, bags_dir

DEMO = bags_dir() / "demo_drive"


def _bundled(*files: str) -> None:
    missing = [f for f in files if not (WEIGHTS_DIR / f).is_file()]
    if missing:
        pytest.skip(f"bundled weights {missing} absent from {WEIGHTS_DIR}")


def test_eval_lane_scores_the_frames_asked_for(tmp_path: Path, capsys) -> None:
    _bundled("pinet_synth.pt")
    out = tmp_path / "lane.json"
    assert main(["eval", "lane", "--frames", "2", "--threads", "1", "--json", str(out)]) == 0
    f = json.loads(out.read_text())
    assert f["lane_frames"] == 2 and len(f["lane_ious"]) == 2
    assert (f["lane_seed"], f["lane_roi"], f["lane_unmarked_frames"]) == (2_000_000, "gt", 0)  # test split, GT ROI
    assert (f["lane_threshold_point"], f["lane_min_points"]) == (0.96, 6)                      # config/lane_node.yaml
    assert f["lane_iou"] == pytest.approx(sum(f["lane_ious"]) / 2)
    assert f["lane_share_iou_gt_0_5"] == sum(v > 0.5 for v in f["lane_ious"]) / 2
    assert all(0.8 < v <= 1.0 for v in f["lane_ious"]), f["lane_ious"]   # the bundled net: 0.93, 0.97
    text = capsys.readouterr().out
    assert "synthetic scenes 2000000..2000001" in text and f"{f['lane_iou']:.3f}" in text


def test_bench_lane_stages_add_up_to_the_module(tmp_path: Path, capsys) -> None:
    _bundled("pinet_synth.pt")
    out = tmp_path / "bench_lane.json"
    assert main(["bench", "lane", "--frames", "2", "--warmup", "1", "--backends", "torch", "--threads", "1",
                 "--json", str(out)]) == 0
    f = json.loads(out.read_text())
    assert (f["frames"], f["threads"], list(f["backends"])) == (2, 1, ["torch"])
    torch_ms = f["backends"]["torch"]
    # the median of 2 frames is their mean, and means add: module = pre + model + post
    assert torch_ms["total_ms"] == pytest.approx(torch_ms["pre_ms"] + torch_ms["model_ms"] + torch_ms["post_ms"],
                                                 rel=1e-6)
    assert min(torch_ms.values()) > 0
    text = capsys.readouterr().out
    assert f"{1000.0 / torch_ms['total_ms']:.3f}" in text      # the FPS row is 1000 / module ms


def test_bench_lights_times_each_crop_count(tmp_path: Path, capsys) -> None:
    _bundled("regnety_lights.pt")
    out = tmp_path / "bench_lights.json"
    assert main(["bench", "lights", "--max-crops", "3", "--repeats", "1", "--threads", "1",
                 "--json", str(out)]) == 0
    f = json.loads(out.read_text())
    assert (f["repeats"], f["threads"], sorted(f["latency"])) == (1, 1, ["1", "2", "3"])
    text = capsys.readouterr().out
    for crops, lat in f["latency"].items():
        assert lat["median_ms"] == lat["p90_ms"] > 0                  # one run: its median is its p90
        assert f"{lat['median_ms'] / int(crops):.3f}" in text          # the ms / crop column


def _perception(args: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "perception_nodes.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_eval_graph_scores_two_frames_of_the_demo_drive(ros_domain_id: int, tmp_path: Path) -> None:
    if not (DEMO / "metadata.yaml").is_file():
        pytest.skip(f"{DEMO} is absent (the bundled demo drive)")
    out = tmp_path / "eval.json"
    run = _perception(["eval", "graph", "--frames", "2", "--out", str(tmp_path / "run"), "--json", str(out)])
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    f = json.loads(out.read_text())
    acc = f["accuracy"]
    assert (acc["frames_scored"], acc["frames_with_results"], acc["frames_gt"]) == (2, 2, 240)
    assert (f["run"]["frames_in"], f["run"]["scenes"], f["run"]["partial_scenes"]) == (2, 2, 0)
    assert acc["lane"]["n"] == 2
    assert set(acc["detection"]) == {"vehicles", "pedestrians", "lights", "signs"}
    for row in acc["detection"].values():
        if row["tp"] + row["fp"]:
            assert row["precision"] == pytest.approx(row["tp"] / (row["tp"] + row["fp"]))
    assert acc["detection"]["vehicles"]["tp"] >= 1                         # the truck ahead, in both frames
    assert 0 < acc["distance"]["n"] <= acc["detection"]["vehicles"]["tp"]  # RA over matched vehicles
    assert "2 of 2 frames sent have results (240 in the ground truth)" in run.stdout
    assert "detection_node" in run.stdout and "real time" in run.stdout


def test_bench_graph_compares_the_graph_with_the_baseline_on_two_frames(ros_domain_id: int, tmp_path: Path) -> None:
    if not (DEMO / "metadata.yaml").is_file():
        pytest.skip(f"{DEMO} is absent (the bundled demo drive)")
    out = tmp_path / "bench.json"
    run = _perception(["bench", "graph", "--frames", "2", "--threads", "1", "--out", str(tmp_path / "run"),
                       "--json", str(out)])
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    f = json.loads(out.read_text())
    graph, baseline = f["graph"], f["baseline"]
    assert (graph["frames_in"], graph["scenes"], graph["problem"]) == (2, 2, "")
    assert (baseline["frames"], baseline["threads"]) == (2, 1)
    assert graph["graph_fps"] > 0 and baseline["fps"] > 0
    assert f["fps_ratio"] == pytest.approx(graph["graph_fps"] / baseline["fps"])
    assert baseline["latency_ms"]["p50"] <= baseline["latency_ms"]["p95"]
    assert "whole system" in run.stdout and "sequential baseline (1 threads)" in run.stdout
