"""Back-ends side by side in one run: the module benches time each back-end frame by frame, alternating,
so that a machine busy elsewhere slows every back-end alike."""
from __future__ import annotations

import argparse
import statistics
from typing import Any, Callable, Sequence

from perception_nodes.inference.names import BACKENDS, installed_backends


def backends_arg(text: str) -> list[str]:
    """--backends: 'installed' (every installed one), or a comma-separated list."""
    if text == "installed":
        return installed_backends()
    chosen = [b.strip() for b in text.split(",") if b.strip()]
    unknown = [b for b in chosen if b not in (*BACKENDS, "auto")]
    if unknown or not chosen:
        raise argparse.ArgumentTypeError(f"'{text}': expected 'installed' or a comma-separated list of "
                                         f"{', '.join(BACKENDS)}, auto")
    return chosen


def add_backends_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backends", type=backends_arg, default=None, metavar="B1,B2|installed",
                        help="inference back-ends timed side by side, alternating frame by frame (default: every "
                             "installed one: " + ", ".join(installed_backends()) + ")")


def alternated(runs: dict[str, Callable[[int], dict[str, float]]], frames: int,
               warmup: int = 2) -> dict[str, dict[str, list[float]]]:
    """runs[backend](i) processes frame i and returns its stage timings [ms]; frame i goes through every
    back-end before frame i + 1 does. Returns backend -> stage -> the timings of the measured frames."""
    for i in range(warmup):
        for run in runs.values():
            run(i)
    timings: dict[str, dict[str, list[float]]] = {b: {} for b in runs}
    for i in range(frames):
        for backend, run in runs.items():
            for stage, ms in run(i).items():
                timings[backend].setdefault(stage, []).append(ms)
    return timings


def medians(timings: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, float]]:
    return {b: {s: statistics.median(v) for s, v in stages.items()} for b, stages in timings.items()}


def side_by_side(timings: dict[str, dict[str, list[float]]], stages: Sequence[str],
                 total: str) -> tuple[list[str], list[list[Any]]]:
    """Columns and rows: median ms of each stage per back-end, then FPS and the speed-up over the first."""
    med = medians(timings)
    names = list(med)
    rows: list[list[Any]] = [[s] + [med[b].get(s, 0.0) for b in names] for s in stages]
    rows.append(["FPS"] + [1000.0 / med[b][total] for b in names])
    rows.append([f"speed-up over {names[0]}"] + [med[names[0]][total] / med[b][total] for b in names])
    return ["stage (median ms)"] + names, rows
