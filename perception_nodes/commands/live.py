"""Live graph commands: the nodes at the camera's own rate, nobody waiting for anybody (no lockstep).

`perception live`        the full graph fed by camera_node (a video, an image folder, /dev/videoN, the
                         synthetic world): HUD video, results MCAP, the run summary and per-topic figures
`perception bench live`  the demo drive published at a camera rate into the live graph: per output topic,
                         messages, share of the frames, latency p50 / p95 and its growth per minute

A replay (`perception run`) waits for the slowest node and loses no frame: it measures what the networks
see. Live, a slow node skips frames: these commands measure what a vehicle gets.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

CAMERA_INFO_TOPIC = "/camera/camera_info"  # one per frame camera_node sends: the live run's frames in
SCENES_PER_DETECTION_TARGET = 0.98
LATENCY_OVER_DETECTOR_TARGET = 1.2


def live_graph(graph_file: Path, camera: dict[str, Any], out: Path, foxglove_port: int | None = None) -> Any:
    """graph_file's graph with camera_node (`camera`: its parameters) in place of bag_player, each node on
    its live settings (the replay-only waits dropped), and the recorder taking the frames' CameraInfo.
    The camera holds its first frame until as many nodes subscribe as the player would wait for (the
    networks load first), unless `camera` says otherwise."""
    from perception_nodes.commands.graph import REPLAY_ONLY_PARAMETERS, _without, build_graph
    from perception_nodes.core.launcher import NodeSpec, RestartPolicy

    graph = build_graph(graph_file, Path(""), "", out, foxglove_port)
    player = next((n.parameters for n in graph.nodes if n.name == "bag_player"), {})
    camera = {"wait_for_subscribers": int(player.get("min_subscribers", 0)), **camera}
    nodes = [_without(n, *REPLAY_ONLY_PARAMETERS.get(n.name, ())) for n in graph.nodes if n.name != "bag_player"]
    for k, spec in enumerate(nodes):
        if spec.name == "recorder":
            topics = [t for t in spec.parameters.get("topics", []) if not t.startswith("/bag_player/")]
            nodes[k] = replace(spec, parameters={**spec.parameters, "topics": [*topics, CAMERA_INFO_TOPIC]})
    graph.nodes = [NodeSpec("camera_node", "camera_node", parameters=camera, policy=RestartPolicy(restart="never")),
                   *nodes]
    return graph


def _wait_live(launcher: Any, progress: Any, seconds: float, timeout_s: float) -> str:
    """Until `seconds` after the first scene, the end of a finite source, a failed node or Ctrl-C; '' or why."""
    started = time.monotonic()
    try:
        while time.monotonic() - started < timeout_s:
            if progress.scenes and time.monotonic() - started >= seconds + progress.first_scene_s:
                return ""
            if any("end of " in line for line in launcher.logs("camera_node")):
                return ""
            failed = [name for name, s in launcher.status().items() if s.state == "failed"]
            if failed:
                from perception_nodes.commands.graph import _last_words

                return f"node(s) failed: {', '.join(failed)}" + _last_words(launcher, failed)
            if sys.stdout.isatty():
                print(f"\r  {progress.scenes} scenes, {time.monotonic() - started:.0f} s, latest end-to-end "
                      f"latency {progress.latest_ms:.0f} ms   ", end="", flush=True)
            time.sleep(0.5)
    except KeyboardInterrupt:  # the user ends a live run: summarise what came
        return ""
    return f"timed out after {timeout_s:.0f} s"


def run_live(camera: dict[str, Any], out: Path, seconds: float, graph_name: str = "full.yaml",
             timeout_s: float = 3600.0, foxglove_port: int | None = None) -> dict[str, Any]:
    """The live graph from camera_node for `seconds` (0: until a finite source ends); the run's summary."""
    from perception_nodes.bag import BagReader
    from perception_nodes.bag.results import summarize_results, topic_figures
    from perception_nodes.commands.graph import _clear_previous, _video_frames, launch_and_wait, lease_domain
    from perception_nodes.commands.launch import resolve_graph_path

    out.mkdir(parents=True, exist_ok=True)
    _clear_previous(out)
    domain, _lease = lease_domain()
    graph = live_graph(resolve_graph_path(graph_name), camera, out, foxglove_port)
    print(f"perception live: {camera['source']} at {camera['rate'] or 'its own'} Hz through {len(graph.nodes)} "
          f"nodes (ROS_DOMAIN_ID {domain}); node logs in {out / 'graph.log'}", flush=True)
    problem, _ = launch_and_wait(graph, domain, out, lambda launcher, progress: _wait_live(
        launcher, progress, seconds or float("inf"), timeout_s))
    results = out / "results"
    if not (results / "metadata.yaml").exists():
        return {"frames_in": 0, "scenes": 0, "nodes": {}, "stage_latency_ms": {}, "topics": {},
                "graph_fps": float("nan"), "hud_video_frames": 0, "problem": problem or "no results recorded"}
    with BagReader(results) as bag:
        frames_in = next((t.count for t in bag.topics if t.name == CAMERA_INFO_TOPIC), 0)
    summary = summarize_results(results, frames_in)
    summary.update(source=camera["source"], topics=topic_figures(results, frames_in), results_bag=str(results),
                   hud_video=str(out / "hud.mp4"), hud_video_frames=_video_frames(out / "hud.mp4"), problem=problem)
    return summary


def live_targets(summary: dict[str, Any]) -> dict[str, float]:
    """The live figures judged by the targets: every detected frame fused, latency no worse than the
    detector's own by more than 1.2x, no growth."""
    topics = summary["topics"]
    taken, scenes = topics["/perception/frames_taken"], topics["/perception/scene"]
    detections = topics["/perception/detections"]
    return {"scenes_per_taken": scenes["messages"] / taken["messages"] if taken["messages"] else float("nan"),
            "scenes_per_detection": scenes["messages"] / detections["messages"] if detections["messages"]
            else float("nan"),
            "scene_p95_over_detection_p95": scenes["latency_ms"]["p95"] / detections["latency_ms"]["p95"]
            if detections["messages"] else float("nan"),
            "scene_growth_ms_per_min": scenes["growth_ms_per_min"]}


def print_live(summary: dict[str, Any], title: str) -> None:
    from perception_nodes.bag.results import TOPIC_COLUMNS, topic_rows
    from perception_nodes.commands.graph import _print_run
    from perception_nodes.report import print_table

    _print_run(summary, title)
    print_table(f"{title}: per output topic ({summary['frames_in']} frames sent)", TOPIC_COLUMNS,
                topic_rows(summary["topics"]))
    judged = live_targets(summary)
    print(f"scenes / frames the detector took {judged['scenes_per_taken']:.3f}, scenes / detections "
          f"{judged['scenes_per_detection']:.3f} (target >= {SCENES_PER_DETECTION_TARGET}), "
          f"scene latency p95 / detection latency p95 {judged['scene_p95_over_detection_p95']:.2f} "
          f"(target <= {LATENCY_OVER_DETECTOR_TARGET}), scene latency growth "
          f"{judged['scene_growth_ms_per_min']:.0f} ms / min (target ~0)", flush=True)


def cmd_live(args: argparse.Namespace) -> int:
    from perception_nodes.commands.graph import exit_status
    from perception_nodes.report import write_json

    camera = {"source": args.source, "rate": float(args.rate), "loop": bool(args.loop)}
    if args.calibration is not None:
        camera["calibration_file"] = str(Path(args.calibration).expanduser().resolve())
    out = Path(args.out).expanduser().resolve()
    summary = run_live(camera, out, args.seconds, args.graph, args.timeout, foxglove_port=args.foxglove)
    if summary["topics"]:
        print_live(summary, f"perception live: {args.source}")
    write_json(out / "summary.json", summary)
    return exit_status("perception live", summary, out)


def recorded_rate_hz(bag: Path, topic: str = "") -> float:
    """The image topic's recorded frame rate (frames over the bag's duration)."""
    from perception_nodes.bag import BagReader

    with BagReader(bag) as reader:
        info = reader.image_topic(topic)
        duration_s = reader.duration_ns * 1e-9
    if info.count < 2 or duration_s <= 0:
        raise SystemExit(f"perception bench live: {bag} has {info.count} frame(s) over {duration_s:.2f} s: "
                         "no rate to scale")
    return (info.count - 1) / duration_s


def cmd_bench_live(args: argparse.Namespace) -> int:
    from perception_nodes.bag.results import topic_figures
    from perception_nodes.commands.graph import exit_status, replay
    from perception_nodes.report import write_json

    bag = Path(args.bag).expanduser().resolve()
    recorded = recorded_rate_hz(bag, args.topic)
    out = Path(args.out).expanduser().resolve()
    summary = replay(bag, out, args.topic, args.graph, timeout_s=args.seconds + 600.0, rate=args.rate / recorded,
                     duration_s=args.seconds, label=f"perception bench live ({args.rate:g} Hz, {args.seconds:g} s)")
    summary["topics"] = topic_figures(out / "results", summary["frames_in"]) \
        if (out / "results" / "metadata.yaml").exists() else {}
    summary.update(rate_hz=args.rate, recorded_rate_hz=recorded)
    if summary["topics"]:
        print_live(summary, f"perception bench live: {args.rate:g} Hz")
        summary["targets"] = live_targets(summary)
    write_json(args.json, summary)
    return exit_status("perception bench live", summary, out)


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.commands.graph import add_foxglove_flag

    from perception_nodes.paths import bags_dir

    live = groups[""].add_parser(
        "live", help="the whole graph live from a camera source at its own rate (no lockstep)",
        description="Launch the full graph (config/graphs/full.yaml) with camera_node as the source, each node "
                    "on its live settings (latest-only, skipping what it cannot take), for --seconds or until "
                    "a finite source ends or Ctrl-C; writes hud.mp4, results/ and summary.json to --out and "
                    "prints what each node processed and skipped, latency per stage and per output topic.")
    live.add_argument("--source", default="synthetic",
                      help="a video file, an image folder, /dev/videoN or synthetic (default)")
    live.add_argument("--rate", type=float, default=10.0, help="camera rate [Hz] (default 10; 0: the source's own)")
    live.add_argument("--seconds", type=float, default=60.0,
                      help="run this long after the first scene (default 60; 0: until the source ends)")
    live.add_argument("--loop", action="store_true", help="start a video / folder again at its end")
    live.add_argument("--calibration", type=Path, default=None, help="a ROS camera_info YAML of the camera")
    live.add_argument("--out", type=Path, default=Path("live_output"), help="output folder (default ./live_output)")
    live.add_argument("--graph", default="full.yaml", help="graph file (default config/graphs/full.yaml)")
    live.add_argument("--timeout", type=float, default=3600.0, help="give up after this many seconds")
    add_foxglove_flag(live)
    live.set_defaults(func=cmd_live)

    bench = groups["bench"].add_parser(
        "live", help="the demo drive at a camera rate into the live graph: what reaches each output topic",
        description="Publish a bag (default: the bundled demo drive) at --rate Hz, looped for --seconds, into the "
                    "full graph on its live settings, and print per output topic the messages, their share of "
                    "the frames sent, latency from the frame's stamp p50 / p95 and its growth per minute, with "
                    f"the targets: scenes / detections >= {SCENES_PER_DETECTION_TARGET}, scene latency p95 "
                    f"within {LATENCY_OVER_DETECTOR_TARGET}x the detections', no growth.")
    bench.add_argument("bag", nargs="?", default=str(bags_dir() / "demo_drive"), help="bag (default: the demo drive)")
    bench.add_argument("--topic", default="", help="image topic (default: the bag's only image topic)")
    bench.add_argument("--rate", type=float, default=10.0, help="camera rate [Hz] (default 10)")
    bench.add_argument("--seconds", type=float, default=60.0, help="how long (default 60)")
    bench.add_argument("--out", type=Path, default=Path("bench_live_output"),
                       help="output folder (default ./bench_live_output)")
    bench.add_argument("--graph", default="full.yaml", help="graph file (default config/graphs/full.yaml)")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    bench.set_defaults(func=cmd_bench_live)
