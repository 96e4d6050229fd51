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
    stamp = getattr(obj, "header", obj).stamp  # a std_msgs/Header (frames_taken) is its own header
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def latency_trend(latencies: list[float]) -> dict[str, float]:
    """p50 of the first and the last third of a run: a queue building up shows as last >> first."""
    third = len(latencies) // 3
    if third == 0:
        return {"first_third_p50": float("nan"), "last_third_p50": float("nan")}
    return {"first_third_p50": float(np.median(latencies[:third])),
            "last_third_p50": float(np.median(latencies[-third:]))}


def per_minute(receive_s: list[float], values: list[float], minute_s: float = 60.0) -> list[dict[str, Any]]:
    """`values` (e.g. end-to-end latency) by the minute of the run they were received in, counted from the
    first: [{"minute": 1, "n", "p50", "p95"}, ...]; a queue building up shows as a rising p50."""
    if not receive_s:
        return []
    first = min(receive_s)
    buckets: dict[int, list[float]] = defaultdict(list)
    for t, value in zip(receive_s, values):
        buckets[int((t - first) // minute_s)].append(value)
    return [{"minute": k + 1, **percentiles(buckets[k])} for k in sorted(buckets)]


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
        fusion_receive_s: list[float] = []  # beside stages["fusion"]: when each end-to-end latency was seen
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
                if stage.stage == "fusion":
                    fusion_receive_s.append(message.timestamp_ns * 1e-9)
    elapsed_s = (last_receive - first_stamp) / 1e9 if scenes else float("nan")
    return {
        "frames_in": frames_in, "scenes": scenes, "partial_scenes": partial,
        "scenes_skipped": max(0, frames_in - scenes), "nodes": nodes,
        "stage_latency_ms": {name: percentiles(values) for name, values in sorted(stages.items())},
        "end_to_end_trend_ms": latency_trend(stages.get("fusion", [])),
        "end_to_end_per_minute": per_minute(fusion_receive_s, stages.get("fusion", [])),
        "end_to_end_growth_ms_per_min": latency_growth_ms_per_min(fusion_receive_s, stages.get("fusion", [])),
        "elapsed_s": elapsed_s, "graph_fps": scenes / elapsed_s if scenes and elapsed_s > 0 else float("nan"),
    }


FRAMES_TAKEN_TOPIC = "/perception/frames_taken"
LIVE_TOPICS = (FRAMES_TAKEN_TOPIC, "/perception/depth_seg", "/perception/lanes", "/perception/detections",
               "/perception/objects", SCENE_TOPIC)


GROWTH_WARMUP_S = 10.0  # the first seconds of a topic are left out of its growth: the networks warm up


def latency_growth_ms_per_min(receive_s: list[float], latency_ms: list[float]) -> float:
    """Slope of a least-squares line through (receive time, latency) after the warm-up: a queue building up
    shows as > 0. NaN when fewer than 3 samples over at least 1 s remain."""
    t = np.asarray(receive_s, np.float64)
    y = np.asarray(latency_ms, np.float64)
    if len(t):
        keep = t >= t.min() + GROWTH_WARMUP_S
        t, y = t[keep], y[keep]
    if len(t) < 3 or t.max() - t.min() < 1.0:
        return float("nan")
    return float(np.polyfit(t, y, 1)[0] * 60.0)


def topic_figures(path: str | Path, frames_in: int) -> dict[str, dict[str, Any]]:
    """Per output topic of a live run's results bag: messages (distinct source stamps), their share of the
    frames sent, latency from the source stamp to the recorder's receive time p50 / p95, and its growth."""
    out = {}
    with BagReader(path) as bag:
        present = {t.name for t in bag.topics}
        for topic in LIVE_TOPICS:
            stamps, receive_s, latency = set(), [], []
            for message in bag.messages([topic]) if topic in present else []:
                stamp = _stamp(bag.deserialize(message))
                stamps.add(stamp)
                receive_s.append(message.timestamp_ns * 1e-9)
                latency.append((message.timestamp_ns - stamp) * 1e-6)
            out[topic] = {"messages": len(stamps), "share": len(stamps) / frames_in if frames_in else float("nan"),
                          "latency_ms": percentiles(latency),
                          "growth_ms_per_min": latency_growth_ms_per_min(receive_s, latency)}
    return out


def topic_rows(figures: dict[str, dict[str, Any]]) -> list[list[Any]]:
    """Rows for report.print_table under TOPIC_COLUMNS."""
    return [[topic, f["messages"], f"{100 * f['share']:.0f} %", f["latency_ms"]["p50"], f["latency_ms"]["p95"],
             f["growth_ms_per_min"]] for topic, f in figures.items()]


TOPIC_COLUMNS = ["topic", "messages", "share of frames", "latency p50 ms", "latency p95 ms",
                 "latency growth ms / min"]


def summary_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """Rows for report.print_table: one per node, then one per latency stage."""
    rows = [[node, f["processed"], f["skipped"], f["processing_ms"]["p50"], f["processing_ms"]["p95"], "", ""]
            for node, f in summary["nodes"].items()]
    rows += [[f"latency to {stage}", "", "", "", "", f["p50"], f["p95"]]
             for stage, f in summary["stage_latency_ms"].items()]
    return rows


SUMMARY_COLUMNS = ["node / stage", "processed", "skipped", "compute p50 ms", "compute p95 ms",
                   "latency p50 ms", "latency p95 ms"]
