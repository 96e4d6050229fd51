"""One bag of `perception batch`: its frames through the pipeline into <out>/<name>/results.mcap and
summary.json, and what decides whether a bag has to be processed again.

results.mcap has the topics and types of `perception run`'s results (batch.pipeline.RESULT_TOPICS), each
frame's messages logged at the frame's own log time in the input bag, with its recorded header (stamp and
frame_id, as bag_player sends them without restamping); without `timings`, no wall-clock figure is in the
file, so the same bag and configuration give the same bytes on any engine and machine. Files are written
under a temporary name and renamed: a bag's results.mcap and summary.json are there complete or not at all
(summary.json last). A bag that fails (unreadable, truncated, no images, a core's error) gets a summary.json
with status "failed" and the error; nothing escapes process_bag.
"""
from __future__ import annotations

import hashlib
import json
import os
import socket
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FORMAT = "roadsense-batch/1"
RESULTS_FILE = "results.mcap"
SUMMARY_FILE = "summary.json"
PROGRESS_FILE = ".progress"
PROGRESS_PERIOD_S = 1.0
_MODELS: dict[str, Any] = {}  # config hash -> the loaded pipeline: a worker process loads the networks once


@dataclass(frozen=True)
class Settings:
    """What a task needs besides its bag (picklable: it travels to the workers)."""

    graph: str                 # graph file whose node parameters configure the cores
    topic: str = ""            # image topic ("": the bag's only one)
    timings: bool = False      # real processing / latency figures in the results (then not reproducible)
    compression: str = "zstd"  # MCAP chunk compression of results.mcap
    threads: int = 1           # torch threads per task
    config_hash: str = ""      # of everything above and the weights (config_hash())


# -- hashes ------------------------------------------------------------------------------------------
def _sha256_file(path: Path, digest: Any = None) -> Any:
    digest = digest or hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest


def input_files(bag: Path) -> list[Path]:
    """The files a bag's results depend on: its own (a folder's, recursively) and its ground truth."""
    from perception_nodes.synth.demo_bag import ground_truth_path

    files = sorted(p for p in bag.rglob("*") if p.is_file()) if bag.is_dir() else [bag]
    truth = ground_truth_path(bag)
    return files + ([truth] if truth.is_file() else [])


def input_stats(bag: Path) -> dict[str, list[int]]:
    """name -> [size, mtime_ns] of each input file: unchanged stats mean an unchanged input, as git assumes."""
    return {_relative(bag, p): [p.stat().st_size, p.stat().st_mtime_ns] for p in input_files(bag)}


def input_hash(bag: Path) -> str:
    """sha256 over the input files' names and contents."""
    digest = hashlib.sha256()
    for path in input_files(bag):
        digest.update(_relative(bag, path).encode() + b"\0")
        _sha256_file(path, digest)
    return digest.hexdigest()


def _relative(bag: Path, path: Path) -> str:
    return str(path.relative_to(bag)) if path.is_relative_to(bag) else path.name


def config_hash(settings: Settings) -> str:
    """sha256 of the configuration: the four nodes' parameters in the graph, the settings, the format, and
    the contents of every weights file they name or fall back on (the bundled weights)."""
    from perception_nodes.batch.pipeline import NODES, node_parameters
    from perception_nodes.paths import WEIGHTS_DIR

    params = {node: node_parameters(Path(settings.graph), node) for node in NODES}
    named = {Path(v) for p in params.values() for v in p.values() if isinstance(v, str) and v and Path(v).is_file()}
    digest = hashlib.sha256(json.dumps({"format": FORMAT, "params": params, "topic": settings.topic,
                                        "timings": settings.timings, "compression": settings.compression},
                                       sort_keys=True, default=str).encode())
    for path in sorted(named | set(Path(WEIGHTS_DIR).glob("*.pt"))):
        digest.update(str(path.name).encode() + b"\0")
        _sha256_file(path, digest)
    return digest.hexdigest()


# -- done or not -----------------------------------------------------------------------------------
def read_summary(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None


def is_done(bag: Path, folder: Path, config: str) -> dict[str, Any] | None:
    """The summary of a complete earlier run of `bag` into `folder` with configuration hash `config` whose
    input is unchanged (same stats, or else the same content hash); None when it must be processed."""
    summary = read_summary(folder)
    if not summary or summary.get("status") != "ok" or summary.get("config_hash") != config:
        return None
    results = folder / RESULTS_FILE
    if not results.is_file() or results.stat().st_size != summary.get("results", {}).get("bytes"):
        return None
    try:
        if input_stats(bag) == summary.get("input_files") or input_hash(bag) == summary.get("input_hash"):
            return summary
    except OSError:
        return None
    return None


# -- the task ----------------------------------------------------------------------------------------
def _write_json(path: Path, data: dict[str, Any]) -> None:
    from perception_nodes.report import _jsonable

    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps(_jsonable(data), indent=2, sort_keys=True) + "\n")
    os.replace(temporary, path)


def _models(settings: Settings) -> tuple[Any, float]:
    """The pipeline of this configuration (loaded once per process) reset for a new drive; load seconds."""
    from perception_nodes.batch.pipeline import SequentialBaseline

    started = time.perf_counter()
    if settings.config_hash not in _MODELS:
        _MODELS.clear()
        _MODELS[settings.config_hash] = SequentialBaseline(Path(settings.graph), settings.threads)
    models = _MODELS[settings.config_hash]
    models.new_drive()
    return models, time.perf_counter() - started


class _Progress:
    """<folder>/.progress: frames done so far, for the driver's display (any engine, a shared folder)."""

    def __init__(self, folder: Path, total: int) -> None:
        self.path, self.total, self.last = folder / PROGRESS_FILE, total, 0.0

    def update(self, frames: int, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self.last >= PROGRESS_PERIOD_S:
            self.last = now
            temporary = self.path.with_name(self.path.name + ".tmp")
            temporary.write_text(json.dumps({"frames": frames, "total": self.total}))
            os.replace(temporary, self.path)


def read_progress(folder: Path) -> int:
    try:
        return int(json.loads((folder / PROGRESS_FILE).read_text())["frames"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def process_bag(bag: str | Path, folder: str | Path, settings: Settings) -> dict[str, Any]:
    """Run one bag; its summary (also written to <folder>/summary.json). Never raises for a bad bag."""
    bag, folder = Path(bag), Path(folder)
    started = time.perf_counter()
    summary: dict[str, Any] = {"format": FORMAT, "bag": str(bag), "name": folder.name, "status": "failed",
                               "error": "", "config_hash": settings.config_hash, "frames": 0,
                               "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name in (SUMMARY_FILE, RESULTS_FILE, RESULTS_FILE + ".partial"):  # nothing stale stays
            (folder / name).unlink(missing_ok=True)
        summary.update(input_files=input_stats(bag), input_hash=input_hash(bag))
        summary.update(_run(bag, folder, settings))
        summary["status"] = "ok"
    except Exception as error:  # isolation: whatever went wrong is this bag's error, named
        summary["error"] = f"{type(error).__name__}: {error}"
        summary["traceback"] = traceback.format_exc(limit=6)
    summary["seconds"] = time.perf_counter() - started
    try:
        (folder / PROGRESS_FILE).unlink(missing_ok=True)
        _write_json(folder / SUMMARY_FILE, summary)
    except OSError as error:
        summary.update(status="failed", error=summary["error"] or f"cannot write {folder}: {error}")
    return summary


def _run(bag: Path, folder: Path, settings: Settings) -> dict[str, Any]:
    from perception_nodes.bag import BagReader
    from perception_nodes.bag.results import percentiles
    from perception_nodes.bag.messages import done_message
    from perception_nodes.bag.storage import McapFile
    from perception_nodes.bag.writer import topic_def
    from perception_nodes.batch.pipeline import RESULT_TOPICS

    with BagReader(bag) as reader:
        info = reader.image_topic(settings.topic)
        if info.count == 0:
            raise ValueError(f"bag {bag}: image topic {info.name} ({info.msgtype}) has 0 messages")
        models, load_s = _models(settings)
        progress = _Progress(folder, info.count)
        partial = folder / (RESULTS_FILE + ".partial")
        results = McapFile(partial, settings.compression)
        stage_ms: dict[str, list[float]] = {}
        frames = skipped = 0
        first = time.perf_counter()
        try:
            for name, msgtype in RESULT_TOPICS:
                results.add_topic(topic_def(name, msgtype))
            last_ns = None
            for message in reader.messages([info.name]):
                frame = _decode(reader, message)
                if frame is None:
                    skipped += 1
                    continue
                header, recorded_ns, bgr = frame
                result = models(recorded_ns * 1e-9, bgr)
                for stage, ms in result.stage_ms.items():
                    stage_ms.setdefault(stage, []).append(ms)
                _write_frame(results, message.timestamp_ns, header, recorded_ns, info.name,
                             models.messages(header, result, settings.timings))
                last_ns = message.timestamp_ns
                frames += 1
                progress.update(frames)
            if not frames:
                raise ValueError(f"bag {bag}: none of the {info.count} frames of {info.name} could be decoded")
            _write(results, "/bag_player/done", last_ns, done_message())
        finally:
            results.close()
    os.replace(partial, folder / RESULTS_FILE)
    elapsed = time.perf_counter() - first
    return {"topic": info.name, "frames": frames, "frames_in_bag": info.count, "frames_skipped": skipped,
            "load_s": load_s, "processing_s": elapsed, "fps": frames / elapsed if elapsed > 0 else float("nan"),
            "stage_ms": {stage: percentiles(values) for stage, values in stage_ms.items()},
            "results": {"file": RESULTS_FILE, "bytes": (folder / RESULTS_FILE).stat().st_size,
                        "sha256": _sha256_file(folder / RESULTS_FILE).hexdigest()},
            "ground_truth": _score(bag, folder / RESULTS_FILE)}


def _decode(reader: Any, message: Any) -> tuple[Any, int, Any] | None:
    """(ROS header as bag_player sends it, recorded stamp, BGR image), or None for an unreadable frame."""
    from perception_nodes.bag.messages import header_message
    from perception_nodes.core.image_codec import ImageFormatError, compressed_to_bgr, image_to_bgr

    try:
        obj = reader.deserialize(message)
        bgr = compressed_to_bgr(obj) if message.msgtype.endswith("CompressedImage") else image_to_bgr(obj)
    except (ImageFormatError, ValueError):
        return None
    stamp = obj.header.stamp
    recorded_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) or message.timestamp_ns
    return header_message(recorded_ns, obj.header.frame_id or "camera"), recorded_ns, bgr


def _write(results: Any, topic: str, log_ns: int, msg: Any) -> None:
    from perception_nodes.bag.messages import to_cdr
    from perception_nodes.batch.pipeline import RESULT_TOPICS

    results.write(topic, log_ns, to_cdr(msg, dict(RESULT_TOPICS)[topic]))


def _write_frame(results: Any, log_ns: int, header: Any, recorded_ns: int, source: str,
                 messages: list[tuple[str, Any]]) -> None:
    """A frame's messages in the order the graph produces them: the player's time reference, the frame
    announced, then the results."""
    from perception_nodes.bag.messages import time_reference_message

    _write(results, "/bag_player/time_reference", log_ns, time_reference_message(header, recorded_ns, source))
    _write(results, "/perception/frames_taken", log_ns, header)
    for topic, msg in messages:
        _write(results, topic, log_ns, msg)


def _score(bag: Path, results: Path) -> dict[str, Any] | None:
    """The paper's figures of the results against the bag's ground truth (<bag>_gt.json), None without."""
    from perception_nodes.graph_eval import evaluate_results
    from perception_nodes.synth.demo_bag import ground_truth_path, load_ground_truth

    truth = ground_truth_path(bag)
    if not truth.is_file():
        return None
    figures = evaluate_results(results, load_ground_truth(truth))
    figures.pop("detection_per_label", None)
    return figures


def record_of(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary without what the index does not list (the per-file stats, the traceback)."""
    return {k: v for k, v in summary.items() if k not in ("input_files", "traceback")}


def watch_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """Exit this worker process when its parent is gone (a killed driver leaves no worker behind)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
