"""Whole-graph commands: `perception synth demo-bag` (the bundled demo drive) and `perception run`
(replay a bag through the full graph; write the HUD video, a results MCAP and a summary)."""
from __future__ import annotations

import argparse
import fcntl
import os
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

DEMO_SEED = 2_500_000  # test split, away from the eval drives that start at 2_000_000
DOMAIN_LOCKS = Path("/tmp/roadsense-ros-domains")  # shared with test/harness.py: no two graphs meet
DOMAINS = range(10, 102)


def run_demo_bag(args: argparse.Namespace) -> int:
    from perception_nodes.bag.demo import write_demo_bag
    from perception_nodes.report import print_table, write_json

    summary = write_demo_bag(args.out, args.seconds, args.seed, fps=args.fps, quality=args.quality,
                             overwrite=args.overwrite)
    print_table(f"demo drive {summary['bag']}", ["segment", "drive seed", "frames", "shows", "missing"],
                [[s["name"], s["drive_seed"], s["frames"], ", ".join(s["shows"]), ", ".join(s["missing"]) or "-"]
                 for s in summary["segments"]])
    print(f"{summary['frames']} frames ({summary['seconds']:.1f} s), bag {summary['bag_mb']:.1f} MB, "
          f"ground truth {summary['ground_truth']} {summary['gt_mb']:.1f} MB", flush=True)
    write_json(args.json, summary)
    return 0


# -- perception run ------------------------------------------------------------------------
def lease_domain() -> tuple[int, TextIO | None]:
    """ROS_DOMAIN_ID from the environment, else one no test / other run on this machine holds."""
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"]), None
    DOMAIN_LOCKS.mkdir(parents=True, exist_ok=True)
    for domain in DOMAINS:
        handle = open(DOMAIN_LOCKS / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain, handle  # held until this process exits
        except OSError:
            handle.close()
    raise RuntimeError(f"every ROS domain in {DOMAINS} is in use")


def build_graph(graph_file: Path, bag: Path, topic: str, out: Path) -> Any:
    """The graph of graph_file with the bag, its topic and the output paths filled in."""
    from dataclasses import replace

    from perception_nodes.core.launcher import load_graph

    graph = load_graph(graph_file)
    fill = {"bag_player": {"bag": str(bag), "topic": topic}, "gui_node": {"video_path": str(out / "hud.mp4")},
            "recorder": {"output": str(out / "results")}}
    graph.nodes = [replace(n, parameters={**n.parameters, **fill.get(n.name, {})}) for n in graph.nodes]
    return graph


class Progress:
    """An rclpy node in this process counting /perception/scene, for the progress line."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from perception_msgs.msg import Scene
        from perception_nodes.nodes.common import RESULTS

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("perception_run_progress", context=self.context)
        self.scenes, self.latest_ms = 0, float("nan")
        self.node.create_subscription(Scene, "/perception/scene", self._on_scene, RESULTS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_scene(self, scene: Any) -> None:
        self.scenes += 1
        fusion = [s.latency_ms for s in scene.latency if s.stage == "fusion"]
        self.latest_ms = fusion[0] if fusion else float("nan")

    def _spin(self) -> None:
        while self.context.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)


def _clear_previous(out: Path) -> None:
    """Remove what an earlier run wrote to `out` (only our own files)."""
    results = out / "results"
    if results.is_dir() and (results / "metadata.yaml").exists():
        shutil.rmtree(results)
    for name in ("hud.mp4", "summary.json", "graph.log"):
        (out / name).unlink(missing_ok=True)


def _wait_for_player(launcher: Any, progress: Progress, frames: int, timeout_s: float) -> str:
    from perception_nodes.core.launcher import FINAL_STATES

    started = time.monotonic()
    while time.monotonic() - started < timeout_s:
        state = launcher.status()["bag_player"].state
        failed = [n for n, s in launcher.status().items() if s.state == "failed"]
        elapsed = time.monotonic() - started
        print(f"\r  {progress.scenes}/{frames} frames through the graph, {elapsed:.0f} s, "
              f"latest end-to-end latency {progress.latest_ms:.0f} ms   ", end="", flush=True)
        if failed:
            return f"node(s) failed: {', '.join(failed)}"
        if state in FINAL_STATES:
            return "" if launcher.status()["bag_player"].exit_codes[-1:] == (0,) else "bag_player failed"
        time.sleep(0.5)
    return f"timed out after {timeout_s:.0f} s"


def _video_frames(path: Path) -> int:
    import cv2

    if not path.exists():
        return 0
    capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    capture.release()
    return count


def run_graph(args: argparse.Namespace) -> int:
    from perception_nodes.bag import BagReader
    from perception_nodes.bag.results import SUMMARY_COLUMNS, summarize_results, summary_rows
    from perception_nodes.commands.launch import resolve_graph_path
    from perception_nodes.core.launcher import Launcher
    from perception_nodes.report import print_table, write_json

    bag_path = Path(args.bag).expanduser().resolve()
    with BagReader(bag_path) as bag:  # fail here, clearly, before starting eight processes
        topic = bag.image_topic(args.topic)
    out = Path(args.out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    _clear_previous(out)
    domain, _lease = lease_domain()
    graph = build_graph(resolve_graph_path(args.graph), bag_path, topic.name, out)
    print(f"perception run: {topic.count} frames of {topic.name} from {bag_path} through {len(graph.nodes)} "
          f"nodes (ROS_DOMAIN_ID {domain}); node logs in {out / 'graph.log'}", flush=True)
    with open(out / "graph.log", "w") as log:
        launcher = Launcher(graph, env={"ROS_DOMAIN_ID": domain}, output=log)
        progress = Progress(domain)
        try:
            launcher.start()
            problem = _wait_for_player(launcher, progress, topic.count, args.timeout)
            time.sleep(1.0)  # the last frame's results are still on their way to the recorder / gui
        finally:
            print(flush=True)
            launcher.stop()
            progress.close()
        player_log = launcher.logs("bag_player")
    summary = summarize_results(out / "results", topic.count)
    summary.update(bag=str(bag_path), topic=topic.name, hud_video=str(out / "hud.mp4"),
                   hud_video_frames=_video_frames(out / "hud.mp4"), results_bag=str(out / "results"),
                   player=[line for line in player_log if "done:" in line][-1:], problem=problem)
    print_table(f"perception run: {bag_path.name}", SUMMARY_COLUMNS, summary_rows(summary))
    print(f"frames in {summary['frames_in']}, scenes out {summary['scenes']} ({summary['partial_scenes']} partial), "
          f"HUD video frames {summary['hud_video_frames']}, whole graph {summary['graph_fps']:.2f} FPS", flush=True)
    write_json(out / "summary.json", summary)
    if problem:
        print(f"perception run: {problem}; see {out / 'graph.log'}", file=sys.stderr)
        return 1
    return 0


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.paths import bags_dir

    demo = groups["synth"].add_parser(
        "demo-bag", help="render the bundled demo drive (rosbag2 MCAP of CompressedImage + ground truth)",
        description="Render a continuous synthetic drive of a few segments (city with changing lights, "
                    "pedestrians and signs; a lead vehicle approached at dusk; an unmarked road) into a "
                    "rosbag2 MCAP bag of JPEG CompressedImage frames, with <out>_gt.json beside it.")
    demo.add_argument("--out", type=Path, default=bags_dir() / "demo_drive", help="bag directory to create")
    demo.add_argument("--seconds", type=float, default=24.0, help="length of the drive (default 24)")
    demo.add_argument("--seed", type=int, default=DEMO_SEED, help=f"first drive seed tried (default {DEMO_SEED})")
    demo.add_argument("--fps", type=float, default=10.0, help="frame rate (default 10)")
    demo.add_argument("--quality", type=int, default=75, help="JPEG quality (default 75)")
    demo.add_argument("--overwrite", action="store_true", help="replace an existing bag at --out")
    demo.add_argument("--json", type=Path, default=None, help="also write the summary as JSON")
    demo.set_defaults(func=run_demo_bag)

    run = groups[""].add_parser(
        "run", help="replay a bag through the whole graph: HUD video, results MCAP, summary",
        description="Launch the full graph (config/graphs/full.yaml), replay BAG's image topic in lockstep "
                    "(as fast as the slowest node, no frame dropped) and write to --out: hud.mp4, "
                    "results/ (rosbag2 MCAP of every perception topic), summary.json.")
    run.add_argument("bag", nargs="?", default=str(bags_dir() / "demo_drive"),
                     help="rosbag2 bag (default: the bundled demo drive)")
    run.add_argument("--out", type=Path, default=Path("run_output"), help="output folder (default ./run_output)")
    run.add_argument("--topic", default="", help="image topic (default: the bag's only image topic)")
    run.add_argument("--graph", default="full.yaml", help="graph file (default config/graphs/full.yaml)")
    run.add_argument("--timeout", type=float, default=1800.0, help="give up after this many seconds")
    run.set_defaults(func=run_graph)
