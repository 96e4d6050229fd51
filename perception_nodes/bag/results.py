"""Figures of a graph run, from the results bag the recorder wrote (no ROS graph needed).

Per node: frames processed (distinct source stamps on its output topic) and skipped (frames in
minus processed), its own processing time p50 / p95 (the `processing_ms` of its messages).
Per stage: latency from the source stamp to the moment distance_node received the stage's
result (Scene.latency; "fusion" = end to end up to the scene). Whole graph: scenes per second
from the first frame's stamp (the send time when the player restamps) to the last scene's
receive time in the bag.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from perception_nodes.bag.reader import BagReader
from perception_nodes.fusion.scene import WARN_PARTIAL

NODE_TOPICS = {
    "sgdepth_node": "/perception/depth_seg",
    "lane_node": "/perception/lanes",
    "detection_node": "/perception/detections",
    "distance_node": "/perception/objects",
}
SCENE_TOPIC = "/perception/scene"
TIME_REFERENCE_TOPIC = "/bag_player/time_reference"  # one per frame the player sent


def percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p95": float("nan"), "n": 0}
    array = np.asarray(values, np.float64)
    return {"p50": float(np.percentile(array, 50)), "p95": float(np.percentile(array, 95)), "n": len(values)}


def _stamp(obj: Any) -> int:
    return int(obj.header.stamp.sec) * 1_000_000_000 + int(obj.header.stamp.nanosec)


def latency_trend(latencies: list[float]) -> dict[str, float]:
    """p50 of the first and the last third of a run: a queue building up shows as last >> first."""
    third = len(latencies) // 3
    if third == 0:
        return {"first_third_p50": float("nan"), "last_third_p50": float("nan")}
    return {"first_third_p50": float(np.median(latencies[:third])),
            "last_third_p50": float(np.median(latencies[-third:]))}


def summarize_results(path: str | Path, frames_in: int | None = None) -> dict[str, Any]:
    """Summary dict of the results bag at `path` for a run that sent `frames_in` frames
    (None: as many as the player's time references in the bag)."""
    with BagReader(path) as bag:
        present = {t.name for t in bag.topics}
        if frames_in is None:
            frames_in = next((t.count for t in bag.topics if t.name == TIME_REFERENCE_TOPIC), 0)
        nodes = {}
        for node, topic in NODE_TOPICS.items():
            stamps, processing = set(), []
            for message in bag.messages([topic]) if topic in present else []:
                obj = bag.deserialize(message)
                stamps.add(_stamp(obj))
                processing.append(float(obj.processing_ms))
            nodes[node] = {"topic": topic, "processed": len(stamps), "skipped": max(0, frames_in - len(stamps)),
                           "processing_ms": percentiles(processing)}
        stages: dict[str, list[float]] = defaultdict(list)  # in scene (= frame) order
        first_stamp = last_receive = None
        scenes = partial = 0
        for message in bag.messages([SCENE_TOPIC]) if SCENE_TOPIC in present else []:
            scene = bag.deserialize(message)
            scenes += 1
            partial += bool(scene.warnings & WARN_PARTIAL)
            first_stamp = _stamp(scene) if first_stamp is None else min(first_stamp, _stamp(scene))
            last_receive = message.timestamp_ns if last_receive is None else max(last_receive, message.timestamp_ns)
            for stage in scene.latency:
                stages[stage.stage].append(float(stage.latency_ms))
    elapsed_s = (last_receive - first_stamp) / 1e9 if scenes else float("nan")
    return {
        "frames_in": frames_in, "scenes": scenes, "partial_scenes": partial,
        "scenes_skipped": max(0, frames_in - scenes), "nodes": nodes,
        "stage_latency_ms": {name: percentiles(values) for name, values in sorted(stages.items())},
        "end_to_end_trend_ms": latency_trend(stages.get("fusion", [])),
        "elapsed_s": elapsed_s, "graph_fps": scenes / elapsed_s if scenes and elapsed_s > 0 else float("nan"),
    }


def summary_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """Rows for report.print_table: one per node, then one per latency stage."""
    rows = [[node, f["processed"], f["skipped"], f["processing_ms"]["p50"], f["processing_ms"]["p95"], "", ""]
            for node, f in summary["nodes"].items()]
    rows += [[f"latency to {stage}", "", "", "", "", f["p50"], f["p95"]]
             for stage, f in summary["stage_latency_ms"].items()]
    return rows


SUMMARY_COLUMNS = ["node / stage", "processed", "skipped", "compute p50 ms", "compute p95 ms",
                   "latency p50 ms", "latency p95 ms"]
