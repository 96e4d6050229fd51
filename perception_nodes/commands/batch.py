"""Fleet-scale processing of recorded drives.

`perception batch BAG_OR_DIR... --out DIR`  every bag through the perception pipeline in-process (no DDS),
                                            on local worker processes or on Ray; resumable; one bad bag
                                            fails alone (the exit status is the number that failed)
`perception bench batch`                    throughput with each worker count, alternated in one run
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
from pathlib import Path
from typing import Any

MAX_EXIT_STATUS = 100  # the exit status is the number of failed bags, at most this


def run_batch_command(args: argparse.Namespace) -> int:
    from perception_nodes.batch.engines import failed_count, run_batch
    from perception_nodes.batch.index import INDEX_CSV, INDEX_JSON, ROW_COLUMNS, row_cells
    from perception_nodes.report import print_table

    out = Path(args.out).expanduser().resolve()
    print(f"perception batch: {', '.join(map(str, args.inputs))} -> {out} ({args.engine} engine"
          + (f" at {args.address}" if args.address else "") + ")", flush=True)
    index = run_batch(args.inputs, out, engine=args.engine, address=args.address, workers=args.workers,
                      topic=args.topic, graph=args.graph, timings=args.timings, force=args.force)
    print_table(f"perception batch: {len(index['bags'])} bags", ROW_COLUMNS, [row_cells(r) for r in index["bags"]])
    failed = failed_count(index)
    frames = sum(int(r.get("frames") or 0) for r in index["bags"] if r.get("status") == "ok" and not r.get("skipped"))
    print(f"{frames} frames processed in {index['wall_s']:.1f} s "
          f"({frames / index['wall_s'] if index['wall_s'] > 0 else 0.0:.2f} frames/s overall); index "
          f"{out / INDEX_JSON}, {out / INDEX_CSV}", flush=True)
    if failed:
        print(f"perception batch: {failed} of {len(index['bags'])} bags failed (their errors are in "
              f"{out / INDEX_CSV}); the exit status is their number", file=sys.stderr)
    return min(failed, MAX_EXIT_STATUS)


# -- perception bench batch ----------------------------------------------------------------------------
def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got '{text}'") from None
    return width, height


def _counts(text: str) -> list[int]:
    try:
        counts = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected worker counts like 1,2, got '{text}'") from None
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"worker counts must be >= 1, got '{text}'")
    return counts


def bench_batch(args: argparse.Namespace) -> int:
    from perception_nodes.batch.drives import write_drive_bags
    from perception_nodes.batch.engines import failed_count, run_batch
    from perception_nodes.batch.index import ProgressDisplay
    from perception_nodes.report import print_table, write_json

    out = Path(args.out).expanduser().resolve()
    if out.exists():
        shutil.rmtree(out)
    bags = write_drive_bags(out / "bags", args.bags, args.frames, args.size)
    print(f"perception bench batch: {args.bags} bags of {args.frames} frames ({args.size[0]}x{args.size[1]}, "
          f"MCAP and sqlite3) in {out / 'bags'}; {args.engine} engine, workers {args.workers}, "
          f"{args.rounds} round(s)", flush=True)
    runs: list[dict[str, Any]] = []
    for round_index in range(args.rounds):  # alternated: 1,2 then 2,1, ... so drift in the load evens out
        order = args.workers if round_index % 2 == 0 else list(reversed(args.workers))
        for workers in order:
            folder = out / f"run_{round_index}_{workers}"
            index = run_batch([out / "bags"], folder, engine=args.engine, address=args.address, workers=workers,
                              force=True, display=ProgressDisplay(len(bags), 0, every_s=1e9))
            frames = sum(int(r.get("frames") or 0) for r in index["bags"])
            runs.append({"round": round_index, "workers": workers, "wall_s": index["wall_s"], "frames": frames,
                         "fps": frames / index["wall_s"], "failed": failed_count(index),
                         "results": {r["name"]: (r.get("results") or {}).get("sha256") for r in index["bags"]}})
            print(f"  round {round_index + 1}, {workers} worker(s): {frames} frames in {index['wall_s']:.1f} s, "
                  f"{runs[-1]['fps']:.2f} frames/s", flush=True)
    figures: dict[str, Any] = {}
    for workers in args.workers:
        mine = [r for r in runs if r["workers"] == workers]
        figures[str(workers)] = {"runs": len(mine), "frames": mine[0]["frames"],
                                 "wall_s": statistics.median(r["wall_s"] for r in mine),
                                 "fps": statistics.median(r["fps"] for r in mine)}
    base = figures[str(args.workers[0])]["fps"]
    rows = [[w, f["runs"], f["frames"], f["wall_s"], f["fps"], f["fps"] / base if base else float("nan")]
            for w, f in figures.items()]
    print_table(f"perception bench batch ({args.engine}): {args.bags} bags x {args.frames} frames",
                ["workers", "runs", "frames / run", "wall s (median)", "frames/s (median)",
                 f"ratio to {args.workers[0]} worker(s)"], rows)
    same = len({tuple(sorted(r["results"].items())) for r in runs}) == 1
    failed = sum(r["failed"] for r in runs)
    for w in args.workers[1:]:
        print(f"frames/s with {w} workers / with {args.workers[0]} = {figures[str(w)]['fps'] / base:.2f}", flush=True)
    print(f"results.mcap identical in every run: {'yes' if same else 'NO'}; failed bags: {failed}", flush=True)
    write_json(args.json, {"engine": args.engine, "bags": args.bags, "frames_per_bag": args.frames,
                           "size": list(args.size), "workers": figures, "runs": runs, "identical": same,
                           "cpu_count": __import__("os").cpu_count()})
    return 0 if same and not failed else 1


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.batch import ENGINES

    batch = groups[""].add_parser(
        "batch", help="process many recorded drives (resumable, on local workers or Ray): results + index",
        description="Run every bag of BAG_OR_DIR (a bag, or a folder searched for bags: MCAP or sqlite3) through "
                    "the perception pipeline in-process, the same cores the nodes use, one task per bag, into "
                    "DIR/<bag name>/results.mcap (the topics and types of `perception run`'s results) and "
                    "summary.json; DIR/batch.json and batch.csv index every bag: status, frames, FPS, the "
                    "paper's figures where <bag>_gt.json is beside the bag, the error of a bag that failed. "
                    "A bag whose outputs are complete, with its input and the configuration unchanged "
                    "(hashes recorded), is skipped: an interrupted run goes on where it stopped. One bad bag "
                    "fails alone; the exit status is the number of failed bags (at most 100).")
    batch.add_argument("inputs", nargs="+", metavar="BAG_OR_DIR", help="bags, or folders of bags")
    batch.add_argument("--out", type=Path, required=True, help="output folder")
    batch.add_argument("--engine", choices=ENGINES, default="local",
                       help="local: worker processes of this machine (default, no Ray needed); ray: Ray tasks "
                            "(an extra: pip install -r requirements/ray.txt)")
    batch.add_argument("--address", default="",
                       help="--engine ray: a running Ray cluster (e.g. ray://head:10001 or auto); default: a "
                            "local Ray started for this run")
    batch.add_argument("--workers", type=int, default=0,
                       help="bags processed at once (default: the CPU count; with --address, the cluster's CPUs)")
    batch.add_argument("--topic", default="", help="image topic (default: each bag's only image topic)")
    batch.add_argument("--graph", default="full.yaml",
                       help="graph file whose node parameters configure the cores (default config/graphs/full.yaml)")
    batch.add_argument("--timings", action="store_true",
                       help="write the measured processing / latency times into the results (then two runs "
                            "differ in those fields; default: 0, so the results are reproducible byte for byte)")
    batch.add_argument("--force", action="store_true", help="process every bag again, done or not")
    batch.set_defaults(func=run_batch_command)

    bench = groups["bench"].add_parser(
        "batch", help="perception batch throughput with each worker count, alternated in one run",
        description="Write --bags small synthetic drives (MCAP and sqlite3, with ground truth), then run "
                    "perception batch over them with each --workers count in turn, --rounds times alternated, "
                    "and print frames/s (median) per worker count and their ratio; checks that every run "
                    "gave the same results.mcap bytes.")
    bench.add_argument("--bags", type=int, default=4, help="bags to write (default 4)")
    bench.add_argument("--frames", type=int, default=8, help="frames per bag (default 8)")
    bench.add_argument("--size", type=_size, default=(320, 180), help="frame size WIDTHxHEIGHT (default 320x180)")
    bench.add_argument("--workers", type=_counts, default=[1, 2], help="worker counts, e.g. 1,2 (default)")
    bench.add_argument("--rounds", type=int, default=2, help="rounds of all worker counts (default 2)")
    bench.add_argument("--engine", choices=ENGINES, default="local", help="engine (default local)")
    bench.add_argument("--address", default="", help="--engine ray: a running cluster (default: a local Ray)")
    bench.add_argument("--out", type=Path, default=Path("bench_batch_output"),
                       help="work folder, replaced (default ./bench_batch_output)")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    bench.set_defaults(func=bench_batch)
