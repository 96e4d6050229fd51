"""The bags of a batch, its index (<out>/batch.json and batch.csv) and its progress display.

A BAG_OR_DIR argument is a bag (a folder with metadata.yaml or with .mcap / .db3 files of its own, or a bare
.mcap / .db3 file) or a folder searched for bags (recursively; a bag's own folder is not searched further).
Each bag's outputs go to <out>/<bag name>; two bags of the same name get their path's hash appended.
"""
from __future__ import annotations

import csv
import hashlib
import io
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable, TextIO

from perception_nodes.bag.layout import METADATA_FILE, SUFFIXES, storage_files

INDEX_JSON, INDEX_CSV = "batch.json", "batch.csv"
CSV_COLUMNS = ["name", "status", "frames", "fps", "seconds", "skipped", "lane_iou", "sidewalk_iou",
               "vehicles_f1", "pedestrians_f1", "lights_f1", "signs_f1", "distance_ra", "error", "bag"]


def _is_bag(path: Path) -> bool:
    if path.is_dir():
        return (path / METADATA_FILE).is_file() or bool(storage_files(path))
    return path.suffix in SUFFIXES.values()


def find_bags(inputs: Iterable[str | Path]) -> list[Path]:
    """Every bag named or found under the inputs, resolved, each once, in the order given (a folder's sorted)."""
    found: list[Path] = []
    for given in inputs:
        path = Path(given).expanduser().resolve()
        if not path.exists():
            raise FileNotFoundError(f"perception batch: {given} does not exist")
        if _is_bag(path):
            found.append(path)
            continue
        if not path.is_dir():
            raise ValueError(f"perception batch: {given} is neither a bag nor a folder of bags")
        for root, dirs, files in os.walk(path):
            here = Path(root)
            dirs.sort()
            if here != path and _is_bag(here):
                found.append(here)
                dirs.clear()
                continue
            found += [here / f for f in sorted(files) if Path(f).suffix in SUFFIXES.values()
                      and not (here / METADATA_FILE).is_file()]
    unique = list(dict.fromkeys(found))
    if not unique:
        raise ValueError(f"perception batch: no bag in {', '.join(str(i) for i in inputs)}")
    return unique


def output_names(bags: list[Path]) -> dict[Path, str]:
    """bag -> its folder name under --out: the bag's name, with its path's hash where names repeat."""
    names = [b.stem if b.is_file() else b.name for b in bags]
    return {b: n if names.count(n) == 1 else f"{n}-{hashlib.sha256(str(b).encode()).hexdigest()[:8]}"
            for b, n in zip(bags, names)}


def _f1(figures: dict[str, Any] | None, row: str) -> Any:
    return ((figures or {}).get("detection", {}).get(row) or {}).get("f1", "")


def csv_row(record: dict[str, Any]) -> list[Any]:
    gt = record.get("ground_truth")
    return [record.get("name"), record.get("status"), record.get("frames", 0), _round(record.get("fps")),
            _round(record.get("seconds")), record.get("skipped", False),
            _round(((gt or {}).get("lane") or {}).get("mean_iou", "")),
            _round(((gt or {}).get("sidewalk") or {}).get("mean_iou", "")),
            *(_round(_f1(gt, row)) for row in ("vehicles", "pedestrians", "lights", "signs")),
            _round(((gt or {}).get("distance") or {}).get("mean_ra", "")), record.get("error", ""), record.get("bag")]


def _round(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 4) if value == value else ""
    return "" if value is None else value


def write_index(out: Path, records: list[dict[str, Any]], header: dict[str, Any]) -> None:
    """batch.json (header, totals, every bag's record) and batch.csv (one row per bag), each atomically."""
    from perception_nodes.batch.task import _write_json

    totals = {"bags": len(records), "ok": sum(r.get("status") == "ok" for r in records),
              "failed": sum(r.get("status") == "failed" for r in records),
              "pending": sum(r.get("status") == "pending" for r in records),
              "skipped": sum(bool(r.get("skipped")) for r in records),
              "frames": sum(int(r.get("frames") or 0) for r in records if r.get("status") == "ok")}
    _write_json(out / INDEX_JSON, {**header, "totals": totals, "bags": records})
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerows(csv_row(r) for r in records)
    temporary = out / (INDEX_CSV + ".tmp")
    temporary.write_text(text.getvalue())
    os.replace(temporary, out / INDEX_CSV)


def row_cells(record: dict[str, Any]) -> list[Any]:
    """A bag's line of the closing table."""
    gt = record.get("ground_truth") or {}
    return [record.get("name"), "skipped (done)" if record.get("skipped") else record.get("status"),
            record.get("frames", 0), record.get("fps", float("nan")) if record.get("status") == "ok" else float("nan"),
            (gt.get("lane") or {}).get("mean_iou", float("nan")),
            _f1(gt, "vehicles") if gt else float("nan"),
            (gt.get("distance") or {}).get("mean_ra", float("nan")), (record.get("error") or "")[:90]]


ROW_COLUMNS = ["bag", "status", "frames", "FPS", "lane IoU", "vehicles F1", "distance RA", "error"]


class ProgressDisplay:
    """Bags done / failed / remaining and frames per second overall: one updating line on a terminal, a plain
    line per finished bag (and every `every_s` seconds) otherwise."""

    def __init__(self, total: int, skipped: int, stream: TextIO | None = None, every_s: float = 30.0) -> None:
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.total, self.skipped, self.every_s = total, skipped, every_s
        self.done = self.failed = self.frames = 0
        self.started = self.last_line = time.monotonic()

    def line(self, running_frames: int = 0) -> str:
        elapsed = time.monotonic() - self.started
        fps = (self.frames + running_frames) / elapsed if elapsed > 0 else 0.0
        remaining = self.total - self.skipped - self.done - self.failed
        return (f"batch: {self.done + self.skipped}/{self.total} done ({self.skipped} already), {self.failed} failed, "
                f"{remaining} remaining, {fps:.2f} frames/s overall, {elapsed:.0f} s")

    def finished(self, record: dict[str, Any]) -> None:
        if record.get("status") == "ok":
            self.done += 1
            self.frames += int(record.get("frames") or 0)
            what = f"{record['name']}: {record['frames']} frames, {record.get('fps', 0.0):.2f} FPS"
        else:
            self.failed += 1
            what = f"{record['name']}: FAILED {record.get('error', '')}"
        self._print(f"  {what}", newline=True)
        self.tick()

    def tick(self, running_frames: int = 0) -> None:
        now = time.monotonic()
        if self.tty:
            self._print(self.line(running_frames))
        elif now - self.last_line >= self.every_s:
            self._print(self.line(running_frames), newline=True)
            self.last_line = now

    def close(self) -> None:
        self._print(self.line(), newline=True)

    def _print(self, text: str, newline: bool = False) -> None:
        if self.tty:
            self.stream.write("\r\033[K" + text + ("\n" if newline else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
