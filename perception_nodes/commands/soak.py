"""`perception bench soak --minutes M`: the demo drive replayed in a loop at its recorded rate through the
whole graph (commands/graph.replay with rate 1 and a duration), to make memory growth and queue build-up
visible: each node's resident memory (VmRSS of the launcher's node processes) once the networks are
loaded and at the end, and every minute between; frames processed / skipped per node; end-to-end latency
per minute and its growth.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Callable

SAMPLE_EVERY_S = 60.0  # the RSS table's rows between the first and the last sample


def read_rss_kb(pid: int) -> int | None:
    """Resident set size of process `pid` in kB (/proc/<pid>/status VmRSS); None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None  # a zombie has no VmRSS line


class RssWatch:
    """replay()'s `watch`: each node's RSS from the first scene on (the networks are loaded by then): the
    first sample, one every `every_s`, and the latest (taken every call, so it is the end when it stops)."""

    def __init__(self, every_s: float = SAMPLE_EVERY_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.every_s, self.clock = every_s, clock
        self.started: float | None = None
        self.samples: list[dict[str, Any]] = []  # {"t_s": seconds since the first, "rss_kb": {node: kB}}
        self.latest: dict[str, Any] | None = None

    def __call__(self, launcher: Any, progress: Any) -> None:
        if not progress.scenes:
            return
        now = self.clock()
        self.started = now if self.started is None else self.started
        rss = {name: read_rss_kb(s.pid) for name, s in launcher.status().items() if s.pid is not None}
        self.latest = {"t_s": now - self.started, "rss_kb": {k: v for k, v in rss.items() if v is not None}}
        if not self.samples or self.latest["t_s"] - self.samples[-1]["t_s"] >= self.every_s:
            self.samples.append(self.latest)

    def series(self) -> list[dict[str, Any]]:
        """The samples with the latest last (once)."""
        if self.latest is None:
            return []
        return self.samples + ([self.latest] if self.latest is not self.samples[-1] else [])


def rss_rows(series: list[dict[str, Any]], nodes: dict[str, Any]) -> list[list[Any]]:
    """Per node: RSS MB at the first and the last sample, its change, and frames processed / skipped."""
    if not series:
        return []
    first, last = series[0], series[-1]
    minutes = (last["t_s"] - first["t_s"]) / 60.0
    rows = []
    for name in sorted(set(first["rss_kb"]) | set(last["rss_kb"])):
        start, end = first["rss_kb"].get(name), last["rss_kb"].get(name)
        growth = (end - start) / 1024 if start is not None and end is not None else float("nan")
        figures = nodes.get(name, {})
        rows.append([name, start / 1024 if start else float("nan"), end / 1024 if end else float("nan"), growth,
                     growth / minutes if minutes > 0 else float("nan"), figures.get("processed", ""),
                     figures.get("skipped", "")])
    return rows


RSS_COLUMNS = ["node", "RSS start MB", "RSS end MB", "change MB", "MB / min", "processed", "skipped"]


def _print_soak(summary: dict[str, Any], series: list[dict[str, Any]], minutes: float) -> None:
    from perception_nodes.report import print_table

    span = series[-1]["t_s"] - series[0]["t_s"] if series else 0.0
    print_table(f"soak: {minutes:g} min of the demo drive looped at its recorded rate; memory over {span:.0f} s",
                RSS_COLUMNS, rss_rows(series, summary["nodes"]))
    print_table("end-to-end latency (camera stamp -> scene) per minute", ["minute", "scenes", "p50 ms", "p95 ms"],
                [[m["minute"], m["n"], m["p50"], m["p95"]] for m in summary["end_to_end_per_minute"]])
    print(f"frames in {summary['frames_in']}, scenes {summary['scenes']} ({summary.get('partial_scenes', 0)} "
          f"partial), whole graph {summary['graph_fps']:.2f} FPS; end-to-end latency growth "
          f"{summary['end_to_end_growth_ms_per_min']:.1f} ms / min (after the first "
          f"{summary['growth_warmup_s']:.0f} s)", flush=True)


def soak(bag: Path, out: Path, minutes: float, graph: str = "full.yaml", rate: float = 1.0,
         every_s: float = SAMPLE_EVERY_S) -> dict[str, Any]:
    """Replay `bag` looped for `minutes` at `rate` x its recorded rate; the summary with memory and latency."""
    from perception_nodes.bag.results import GROWTH_WARMUP_S
    from perception_nodes.commands.graph import replay

    watch = RssWatch(every_s)
    seconds = minutes * 60.0
    summary = replay(bag, out, graph_name=graph, timeout_s=seconds + 900.0, label="perception bench soak",
                     rate=rate, duration_s=seconds, watch=watch)
    summary.setdefault("end_to_end_per_minute", [])  # absent when no results bag was written
    summary.setdefault("end_to_end_growth_ms_per_min", float("nan"))
    summary.update(minutes=minutes, rate=rate, rss=watch.series(), growth_warmup_s=GROWTH_WARMUP_S)
    return summary


def bench_soak(args: argparse.Namespace) -> int:
    from perception_nodes.commands.graph import exit_status
    from perception_nodes.report import write_json

    out = Path(args.out).expanduser().resolve()
    summary = soak(Path(args.bag), out, args.minutes, args.graph, args.rate)
    _print_soak(summary, summary["rss"], args.minutes)
    write_json(args.json, summary)
    return exit_status("perception bench soak", summary, out)


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.paths import bags_dir

    parser = groups["bench"].add_parser(
        "soak", help="the demo drive looped at its recorded rate for M minutes: memory, skips, latency per minute",
        description="Replay a bag (default: the bundled demo drive) in a loop at its recorded rate through the full "
                    "graph for --minutes, then print each node's RSS once the networks are loaded and at the end "
                    "(and its change per minute), frames processed / skipped per node, end-to-end latency p50 / "
                    "p95 per minute and its growth: memory growth and a queue building up show there.")
    parser.add_argument("bag", nargs="?", default=str(bags_dir() / "demo_drive"), help="rosbag2 bag")
    parser.add_argument("--minutes", type=float, default=10.0, help="how long to loop (default 10)")
    parser.add_argument("--rate", type=float, default=1.0, help="factor of the recorded rate (default 1)")
    parser.add_argument("--graph", default="full.yaml", help="graph file (default config/graphs/full.yaml)")
    parser.add_argument("--out", type=Path, default=Path("soak_output"), help="output folder (default ./soak_output)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    parser.set_defaults(func=bench_soak)
