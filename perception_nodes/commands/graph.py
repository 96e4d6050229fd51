"""Whole-graph commands.

`perception synth demo-bag`  the bundled demo drive (bag + ground truth)
`perception run [BAG]`       replay a bag through the full graph: HUD video, results MCAP, summary
`perception eval graph`      the same over a drive with ground truth: the paper's accuracy tables
`perception bench graph`     graph FPS / latency against a sequential single-process baseline
"""
from __future__ import annotations

import argparse
import fcntl
import os
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, TextIO

from perception_nodes.inference.compare import backends_arg

DEMO_SEED = 2_500_000  # test split, away from the eval drives that start at 2_000_000
DOMAIN_LOCKS = Path("/tmp/roadsense-ros-domains")  # shared with test/harness.py: no two graphs meet
DOMAINS = range(10, 102)
RESULTS_GRACE_S = 3.5
# full.yaml waits long for every result of a lockstep replay; a replay at a rate uses the nodes' defaults
REPLAY_ONLY_PARAMETERS = {"lane_node": ("roi_timeout_s",), "distance_node": ("sync_timeout_s",),
                          "gui_node": ("sync_timeout_s",)}


def run_demo_bag(args: argparse.Namespace) -> int:
    from perception_nodes.synth.demo_bag import write_demo_bag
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


def build_graph(graph_file: Path, bag: Path, topic: str, out: Path, foxglove_port: int | None = None) -> Any:
    """The graph of graph_file with the bag, its topic and the output paths filled in; with foxglove_port,
    foxglove_node serving the results on it (a taken port is not cured by restarting: never restarted)."""
    from dataclasses import replace

    from perception_nodes.core.launcher import NodeSpec, RestartPolicy, load_graph

    graph = load_graph(graph_file)
    fill = {"bag_player": {"bag": str(bag), "topic": topic}, "gui_node": {"video_path": str(out / "hud.mp4")},
            "recorder": {"output": str(out / "results")}}
    graph.nodes = [replace(n, parameters={**n.parameters, **fill.get(n.name, {})}) for n in graph.nodes]
    if foxglove_port is not None:
        graph.nodes.append(NodeSpec("foxglove_node", "foxglove_node", parameters={"port": foxglove_port},
                                    policy=RestartPolicy(restart="never")))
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
        self.started, self.first_scene_s = time.monotonic(), 0.0
        self.node.create_subscription(Scene, "/perception/scene", self._on_scene, RESULTS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_scene(self, scene: Any) -> None:
        if not self.scenes:  # the networks have loaded: a timed replay counts from here
            self.first_scene_s = time.monotonic() - self.started
        self.scenes += 1
        fusion = [s.latency_ms for s in scene.latency if s.stage == "fusion"]
        self.latest_ms = fusion[0] if fusion else float("nan")

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self._running = False
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def _clear_previous(out: Path) -> None:
    """Remove what an earlier run wrote to `out` (only our own files)."""
    results = out / "results"
    if results.is_dir() and (results / "metadata.yaml").exists():
        shutil.rmtree(results)
    for name in ("hud.mp4", "summary.json", "graph.log"):
        (out / name).unlink(missing_ok=True)


def _wait_for_player(launcher: Any, progress: Progress, frames: int, timeout_s: float,
                     duration_s: float = 0.0, watch: Callable[[Any, Progress], None] | None = None) -> str:
    """Until the player is done (or `duration_s` of a looping replay has passed); '' or what went wrong.
    `watch(launcher, progress)` is called every turn (twice a second) while it waits."""
    from perception_nodes.core.launcher import FINAL_STATES

    started = last_line = time.monotonic()
    tty = sys.stdout.isatty()
    while time.monotonic() - started < timeout_s:
        if watch is not None:
            watch(launcher, progress)
        now = time.monotonic()
        if duration_s and progress.scenes and now - started >= duration_s + progress.first_scene_s:
            return ""
        done = f"{progress.scenes}" if duration_s else f"{progress.scenes}/{frames}"  # a looping replay has no end
        text = (f"  {done} frames through the graph, {now - started:.0f} s, "
                f"latest end-to-end latency {progress.latest_ms:.0f} ms" if progress.scenes else
                f"  starting the nodes (loading the networks), {now - started:.0f} s")
        if tty:  # one updating line on a terminal, a line every 10 s in a log
            print(f"\r{text}   ", end="", flush=True)
        elif now - last_line >= 10.0:
            print(text, flush=True)
            last_line = now
        status = launcher.status()
        failed = [name for name, s in status.items() if s.state == "failed"]
        if failed:
            return f"node(s) failed: {', '.join(failed)}" + _last_words(launcher, failed)
        if status["bag_player"].state in FINAL_STATES:
            return "" if status["bag_player"].exit_codes[-1:] == (0,) else \
                "bag_player failed" + _last_words(launcher, ["bag_player"])
        time.sleep(0.5)
    return f"timed out after {timeout_s:.0f} s"


def _last_words(launcher: Any, names: list[str]) -> str:
    """The fatal / error line each of `names` printed last, to say why without opening the log."""
    lines = []
    for name in names:
        said = [line for line in launcher.logs(name) if "fatal" in line or "ERROR" in line] or launcher.logs(name)[-1:]
        lines += [f"\n  [{name}] {said[-1].strip()}"] if said else []
    return "".join(lines)


def _video_frames(path: Path) -> int:
    import cv2

    if not path.exists():
        return 0
    capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    capture.release()
    return count


def replay(bag: str | Path, out: Path, topic: str = "", graph_name: str = "full.yaml", frames: int = 0,
           timeout_s: float = 1800.0, label: str = "perception run", rate: float = 0.0,
           duration_s: float = 0.0, recorder: dict[str, Any] | None = None,
           watch: Callable[[Any, Any], None] | None = None, foxglove_port: int | None = None) -> dict[str, Any]:
    """Replay `bag` through the graph; results bag, HUD video, graph.log in `out`; the run's summary.

    rate 0: the graph file's mode (full.yaml: lockstep, no frame dropped); rate > 0: that many
    times the recorded rate, latest-only nodes skip what they cannot take; with duration_s the bag
    loops for that long (e.g. 60 s to see whether latency stays flat). `recorder`: parameters for the
    results recorder (e.g. compression); `watch(launcher, progress)`: called twice a second while the
    graph runs (the soak bench samples the nodes' memory). summary["problem"] is empty when the run went
    through (else why not).
    """
    from perception_nodes.bag import BagReader
    from perception_nodes.bag.results import summarize_results
    from perception_nodes.commands.launch import resolve_graph_path

    bag_path = Path(bag).expanduser().resolve()
    with BagReader(bag_path) as reader:  # fail here, clearly, before starting the processes
        info = reader.image_topic(topic)
    if info.count == 0:  # the nodes would start, load their networks and report 0 frames
        raise SystemExit(f"{label}: bag {bag_path}: image topic {info.name} ({info.msgtype}) has 0 messages; "
                         "nothing to replay")
    frames_in = min(frames, info.count) if frames else info.count
    out.mkdir(parents=True, exist_ok=True)
    _clear_previous(out)
    domain, _lease = lease_domain()
    graph = build_graph(resolve_graph_path(graph_name), bag_path, info.name, out, foxglove_port)
    player = {"max_frames": frames}
    if rate > 0:  # live-like: nodes skip what they cannot take and use their live sync timeouts
        player.update(rate=rate, wait_for=[""], loop=duration_s > 0)
        graph.nodes = [_without(n, *REPLAY_ONLY_PARAMETERS.get(n.name, ())) for n in graph.nodes]
    graph.nodes = [_with(n, **player) if n.name == "bag_player" else n for n in graph.nodes]
    graph.nodes = [_with(n, **(recorder or {})) if n.name == "recorder" else n for n in graph.nodes]
    print(f"{label}: {frames_in} frames of {info.name} from {bag_path} through {len(graph.nodes)} nodes "
          f"(ROS_DOMAIN_ID {domain}); node logs in {out / 'graph.log'}", flush=True)
    problem, launcher = launch_and_wait(
        graph, domain, out, lambda launcher, progress: _wait_for_player(launcher, progress, frames_in, timeout_s,
                                                                        duration_s, watch))
    player_log = launcher.logs("bag_player")
    sent = _frames_sent(player_log)  # what the player says it sent; else the time references recorded
    summary = summarize_results(out / "results", sent) if (out / "results" / "metadata.yaml").exists() \
        else {"frames_in": sent or 0, "nodes": {}, "stage_latency_ms": {}, "graph_fps": float("nan"), "scenes": 0}
    problem = problem or _unclosed_results(out / "results")
    summary.update(bag=str(bag_path), topic=info.name, hud_video=str(out / "hud.mp4"),
                   hud_video_frames=_video_frames(out / "hud.mp4"), results_bag=str(out / "results"),
                   player=[line for line in player_log if "done:" in line][-1:], problem=problem)
    return summary


def _unclosed_results(results: Path) -> str:
    """Why there is no summary when the recorder died before closing its bag (and how to get the bag back)."""
    from perception_nodes.bag.layout import METADATA_FILE, storage_files
    from perception_nodes.bag.reader import RECOVER_COMMAND

    if (results / METADATA_FILE).exists() or not storage_files(results):
        return ""
    return (f"the results bag {results} was not closed (its recorder died) and needs recovering: "
            f"`{RECOVER_COMMAND} {results}`")


def launch_and_wait(graph: Any, domain: int, out: Path, wait: Callable[[Any, Progress], str]) -> tuple[str, Any]:
    """Start `graph` (node logs in out/graph.log), `wait(launcher, progress)` -> '' or what went wrong, give
    the last results time to land, stop the graph; (what went wrong, the stopped launcher)."""
    from perception_nodes.core.launcher import Launcher

    with open(out / "graph.log", "w") as log:
        launcher = Launcher(graph, env={"ROS_DOMAIN_ID": domain}, output=log)
        progress = Progress(domain)
        try:
            launcher.start()
            problem = wait(launcher, progress)
            # the last frame's results are on their way to the recorder / gui; a sample lost on a busy
            # machine is repaired at the writer's next heartbeat (Fast DDS: every 3 s)
            time.sleep(RESULTS_GRACE_S)
        finally:
            print(flush=True)
            launcher.stop()
            progress.close()
    return problem, launcher


def _frames_sent(player_log: list[str]) -> int | None:
    import re

    found = [re.search(r"done: (\d+) frames sent", line) for line in player_log]
    counts = [int(m.group(1)) for m in found if m]
    return counts[-1] if counts else None


def _with(spec: Any, **parameters: Any) -> Any:
    from dataclasses import replace

    return replace(spec, parameters={**spec.parameters, **parameters})


def _without(spec: Any, *names: str) -> Any:
    from dataclasses import replace

    return replace(spec, parameters={k: v for k, v in spec.parameters.items() if k not in names})


def _print_run(summary: dict[str, Any], title: str) -> None:
    from perception_nodes.bag.results import SUMMARY_COLUMNS, summary_rows
    from perception_nodes.report import print_table

    print_table(title, SUMMARY_COLUMNS, summary_rows(summary))
    print(f"frames in {summary['frames_in']}, scenes out {summary['scenes']} "
          f"({summary.get('partial_scenes', 0)} partial), HUD video frames {summary['hud_video_frames']}, "
          f"whole graph {summary['graph_fps']:.2f} FPS", flush=True)
    trend = summary.get("end_to_end_trend_ms", {})
    if trend:
        print(f"end-to-end latency p50: first third {trend['first_third_p50']:.0f} ms, "
              f"last third {trend['last_third_p50']:.0f} ms", flush=True)


def footage_bag(source: Path, out: Path, fps: float, calibration: Path | None, frames: int) -> Path:
    """`source` itself when it is a bag; a video file or an image folder written into <out>/input_bag."""
    from perception_nodes.bag.footage import is_footage, write_footage_bag

    if not is_footage(source):
        if calibration is not None or fps:
            raise SystemExit(f"perception run: --fps / --calibration apply to a video or an image folder, "
                             f"not to the bag {source} (its own stamps and CameraInfo are replayed)")
        return source
    bag = out / "input_bag"
    if bag.exists():
        shutil.rmtree(bag)
    out.mkdir(parents=True, exist_ok=True)
    try:
        written = write_footage_bag(source, bag, fps=fps, calibration=calibration, max_frames=frames)
    except (OSError, ValueError) as err:
        raise SystemExit(f"perception run: {err}") from None
    print(f"perception run: {written['frames']} frames of {source} ({written['size'][0]}x{written['size'][1]}, "
          f"{written['fps']:g} fps) written to {bag}" + ("" if written["camera_info"] else
          "; no calibration given, so the nodes use their own camera parameters"), flush=True)
    return bag


def _recorder_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The results recorder's parameters given on the command line (none: config/recorder.yaml's)."""
    return {"compression": args.results_compression} if args.results_compression else {}


def run_graph(args: argparse.Namespace) -> int:
    from perception_nodes.report import write_json

    out = Path(args.out).expanduser().resolve()
    bag = footage_bag(Path(args.bag), out, args.fps, args.calibration, args.frames)
    summary = replay(bag, out, args.topic, args.graph, args.frames, args.timeout, rate=args.rate,
                     duration_s=args.duration, recorder=_recorder_overrides(args), foxglove_port=args.foxglove)
    _print_run(summary, f"perception run: {Path(args.bag).name}")
    write_json(out / "summary.json", summary)
    return exit_status("perception run", summary, out)


def exit_status(label: str, summary: dict[str, Any], out: Path) -> int:
    """A graph command's exit status: 1, saying what went wrong and where the node logs are, when
    summary["problem"] says something; else 0."""
    if summary["problem"]:
        print(f"{label}: {summary['problem']}; see {out / 'graph.log'}", file=sys.stderr)
        return 1
    return 0


# -- perception eval graph -------------------------------------------------------------------
def realtime_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """Each module's FPS from its own compute time (p50), and the whole graph's measured FPS."""
    rows = [[node, f["processing_ms"]["p50"], 1000.0 / f["processing_ms"]["p50"] if f["processing_ms"]["p50"] else
             float("nan")] for node, f in summary["nodes"].items()]
    return rows + [["whole graph (measured)", float("nan"), summary["graph_fps"]]]


def eval_graph(args: argparse.Namespace) -> int:
    from perception_nodes.synth.demo_bag import ground_truth_path, load_ground_truth
    from perception_nodes.graph_eval import accuracy_tables, evaluate_results
    from perception_nodes.report import print_table, write_json

    gt_file = ground_truth_path(Path(args.bag).expanduser().resolve())
    if not gt_file.exists():
        raise FileNotFoundError(f"bag {args.bag} has no ground truth beside it ({gt_file}); "
                                "make one with `perception synth demo-bag`")
    ground_truth = load_ground_truth(gt_file)
    out = Path(args.out).expanduser().resolve()
    summary = replay(args.bag, out, args.topic, args.graph, args.frames, args.timeout, "perception eval graph",
                     rate=args.rate, duration_s=args.duration)
    if summary["problem"]:
        print(f"perception eval graph: {summary['problem']}; see {out / 'graph.log'}", file=sys.stderr)
        return 1
    figures = evaluate_results(out / "results", ground_truth)
    for title, columns, rows in accuracy_tables(figures):
        print_table(title, columns, rows)
    print_table("real time", ["module", "compute p50 ms", "FPS"], realtime_rows(summary))
    print(f"{figures['frames_with_results']} of {figures['frames_scored']} frames sent have results "
          f"({figures['frames_gt']} in the ground truth)", flush=True)
    write_json(args.json, {"accuracy": {k: v for k, v in figures.items() if k != "detection_per_label"},
                           "detection_per_label": figures["detection_per_label"], "run": summary})
    return 0


# -- perception bench graph ------------------------------------------------------------------
def run_baseline(bag: str | Path, topic: str, frames: int, threads: int, graph_file: Path) -> dict[str, Any]:
    """Sequential baseline over the first `frames` frames of the bag: FPS and per-frame latency. The baseline
    is perception batch's pipeline (batch/pipeline.py): the same cores one after another in one process."""
    import numpy as np

    from perception_nodes.bag import BagReader
    from perception_nodes.bag.results import percentiles
    from perception_nodes.batch.pipeline import SequentialBaseline
    from perception_nodes.core.image_codec import compressed_to_bgr, image_to_bgr

    baseline = SequentialBaseline(graph_file, threads)
    latencies: list[float] = []
    with BagReader(bag) as reader:
        info = reader.image_topic(topic)
        started = time.perf_counter()
        for index, message in enumerate(reader.messages([info.name])):
            if frames and index >= frames:
                break
            t0 = time.perf_counter()
            obj = reader.deserialize(message)  # decoding counts, as the graph's player decodes too
            bgr = compressed_to_bgr(obj) if info.msgtype.endswith("CompressedImage") else image_to_bgr(obj)
            baseline(message.timestamp_ns * 1e-9, bgr)
            latencies.append((time.perf_counter() - t0) * 1e3)
            print(f"\r  baseline {index + 1} frames, {1000.0 / np.mean(latencies):.2f} FPS   ", end="", flush=True)
        elapsed = time.perf_counter() - started
    print(flush=True)
    return {"frames": len(latencies), "fps": len(latencies) / elapsed if elapsed > 0 else float("nan"),
            "latency_ms": percentiles(latencies), "threads": threads}


NETWORK_NODES = ("sgdepth_node", "lane_node", "detection_node")


def add_foxglove_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--foxglove", type=int, default=None, metavar="PORT", nargs="?", const=8765,
                        help="also serve the results live to the Foxglove app on ws://127.0.0.1:PORT "
                             "(foxglove_node; PORT default 8765)")


def graph_with_backend(graph_file: Path, backend: str, folder: Path) -> Path:
    """A copy of the graph file whose network nodes run on `backend` (written into folder)."""
    import yaml

    graph = yaml.safe_load(graph_file.read_text())
    for spec in graph["nodes"]:
        if spec.get("executable") in NETWORK_NODES:
            spec["parameters"] = {**(spec.get("parameters") or {}), "backend": backend}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"graph_{backend}.yaml"
    path.write_text(yaml.safe_dump(graph, sort_keys=False))
    return path


def bench_graph(args: argparse.Namespace) -> int:
    """The graph and the sequential baseline per back-end: the graphs one after another, then the baselines."""
    from perception_nodes.commands.launch import resolve_graph_path
    from perception_nodes.report import print_table, write_json

    out = Path(args.out).expanduser().resolve()
    graph_file = resolve_graph_path(args.graph)
    files = {b: graph_with_backend(graph_file, b, out / "graphs") for b in args.backends} if args.backends \
        else {"as configured": graph_file}
    graphs, baselines = {}, {}
    for backend, path in files.items():
        run_out = out / backend.replace(" ", "_") if args.backends else out
        graphs[backend] = replay(args.bag, run_out, args.topic, str(path), args.frames, args.timeout,
                                 f"perception bench graph ({backend})", rate=args.rate, duration_s=args.duration)
        if graphs[backend]["problem"]:
            print(f"perception bench graph: {graphs[backend]['problem']}; see {run_out / 'graph.log'}",
                  file=sys.stderr)
            return 1
    for backend, path in files.items():
        baselines[backend] = run_baseline(args.bag, args.topic, args.frames, args.threads, path)
    rows, figures = [], {}
    for backend in files:
        graph, baseline = graphs[backend], baselines[backend]
        e2e = graph["stage_latency_ms"].get("fusion", {"p50": float("nan"), "p95": float("nan")})
        ratio = graph["graph_fps"] / baseline["fps"] if baseline["fps"] else float("nan")
        rows += [[backend, "graph (one process per node, lockstep)", graph["scenes"], graph["graph_fps"], e2e["p50"],
                  e2e["p95"], ratio],
                 [backend, f"sequential baseline ({args.threads} threads)", baseline["frames"], baseline["fps"],
                  baseline["latency_ms"]["p50"], baseline["latency_ms"]["p95"], ""]]
        figures[backend] = {"graph": graph, "baseline": baseline, "fps_ratio": ratio}
    print_table("whole system", ["back-end", "system", "frames", "FPS", "latency p50 ms", "latency p95 ms",
                                 "graph / baseline FPS (target >= 0.9)"], rows)
    write_json(args.json, figures if args.backends else figures["as configured"])
    return 0


def _replay_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    from perception_nodes.paths import bags_dir

    parser.add_argument("bag", nargs="?", default=str(bags_dir() / "demo_drive"),
                        help="rosbag2 bag (default: the bundled demo drive); perception run also takes a video "
                             "file or an image folder")
    parser.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default ./{default_out})")
    parser.add_argument("--topic", default="", help="image topic (default: the bag's only image topic)")
    parser.add_argument("--graph", default="full.yaml", help="graph file (default config/graphs/full.yaml)")
    parser.add_argument("--frames", type=int, default=0, help="replay only the first N frames (default: all)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="give up after this many seconds")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="replay at this factor of the recorded rate, nodes skipping what they cannot "
                             "take (default 0: lockstep, as fast as the slowest node, nothing skipped)")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="with --rate: loop the bag for this many seconds (e.g. 60: is latency flat?)")


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.paths import bags_dir

    demo = groups["synth"].add_parser(
        "demo-bag", help="render the bundled demo drive (rosbag2 MCAP of CompressedImage + ground truth)",
        description="Render a continuous synthetic drive of a few segments (city with changing lights, "
                    "pedestrians and signs; a lead vehicle approached; an unmarked road; dusk or night where found) into a "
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
    _replay_arguments(run, "run_output")
    add_foxglove_flag(run)
    run.add_argument("--fps", type=float, default=0.0,
                     help="a video or image folder as BAG: its frame rate (default: the video's own; a folder 10)")
    run.add_argument("--calibration", type=Path, default=None,
                     help="a video or image folder as BAG: a ROS camera_info YAML sent as its CameraInfo")
    run.add_argument("--results-compression", choices=("zstd", "lz4", "none"), default=None,
                     help="MCAP chunk compression of results/ (default: the recorder's, config/recorder.yaml: zstd)")
    run.set_defaults(func=run_graph)

    evaluate = groups["eval"].add_parser(
        "graph", help="the whole graph over a drive with ground truth: the paper's tables",
        description="Replay a bag that has <bag>_gt.json beside it (default: the bundled demo drive, "
                    "synthetic test-split drives) through the full graph and print segmentation (lane, "
                    "sidewalk), detection per class, distance and real-time tables.")
    _replay_arguments(evaluate, "eval_graph_output")
    evaluate.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    evaluate.set_defaults(func=eval_graph)

    bench = groups["bench"].add_parser(
        "graph", help="whole-graph FPS and latency vs. a sequential single-process baseline",
        description="On the same frames: the full graph (one process per node, lockstep replay) and the "
                    "same models called one after another in this process; prints FPS of both, their "
                    "ratio, and end-to-end latency p50 / p95.")
    _replay_arguments(bench, "bench_graph_output")
    bench.set_defaults(frames=100)
    bench.add_argument("--threads", type=int, default=1,
                       help="torch threads of the baseline (default 1, like each node in full.yaml; more threads "
                            "than free cores makes torch spin: 10x slower on this shared 2-core machine)")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    bench.add_argument("--backends", type=backends_arg, default=None, metavar="B1,B2",
                       help="run the graph and the baseline once per back-end (the network nodes' backend "
                            "parameter), e.g. torch,auto (default: the graph's own settings)")
    bench.set_defaults(func=bench_graph)
