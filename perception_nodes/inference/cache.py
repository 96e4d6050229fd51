"""The exported networks on disk: one ONNX file per network, weights, input size and versions.

An entry is `<cache>/onnx/<name>-<key>.onnx` with a `.json` beside it holding the file's sha256 and what
the key was made of. An entry is used only when both are there and the hash matches; anything else
(a truncated copy, a missing sidecar, a file a runtime refuses) is exported again, with a log line.
Writers take a lock per entry and rename into place, so two nodes starting together export once.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import torch

from perception_nodes.paths import cache_dir

log = logging.getLogger("roadsense.inference")
UNUSED_DAYS = 30  # entries of a network not used for this long are removed when it exports anew


def state_hash(model: torch.nn.Module) -> str:
    """sha256 of a network's structure (its repr) and every parameter and buffer."""
    digest = hashlib.sha256(repr(model).encode())
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}".encode())
        digest.update(t.numpy().tobytes())
    return digest.hexdigest()


def entry_key(parts: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:24]


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def entry_problem(path: Path) -> str | None:
    """None for a usable entry, else what is wrong with it."""
    meta_path = path.with_suffix(".json")
    if not path.is_file():
        return "absent"
    if not meta_path.is_file():
        return "has no sidecar .json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        return f"has an unreadable sidecar ({e})"
    if meta.get("sha256") != file_sha256(path):
        return "does not match its recorded sha256 (truncated or changed)"
    return None


def remove_entry(path: Path) -> None:
    for p in (path, path.with_suffix(".json")):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def exported(name: str, parts: dict[str, Any], export: Callable[[Path], None]) -> Path:
    """The cached file of `name` for the key `parts`, made by `export(path)` when it is absent or damaged."""
    folder = cache_dir() / "onnx"
    path = folder / f"{name}-{entry_key(parts)}.onnx"
    with locked(folder / f"{path.stem}.lock"):
        problem = entry_problem(path)
        if problem is None:
            os.utime(path)  # last use, for pruning
            return path
        if problem != "absent":
            log.warning("inference cache: %s %s: exporting it again", path, problem)
        remove_entry(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        start = time.perf_counter()
        try:
            export(tmp)
            meta = {"sha256": file_sha256(tmp), "key": parts, "exported_s": round(time.perf_counter() - start, 2),
                    "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
            tmp.replace(path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
        log.info("inference cache: exported %s to %s in %.1f s", name, path, meta["exported_s"])
    prune(folder, name, keep=path)
    return path


def prune(folder: Path, name: str, keep: Path) -> None:
    """Remove the network's other entries unused for UNUSED_DAYS (older weights, sizes, versions)."""
    cutoff = time.time() - UNUSED_DAYS * 86400
    for other in folder.glob(f"{name}-*.onnx"):
        if other != keep and other.stat().st_mtime < cutoff:
            remove_entry(other)


def measurement_path(name: str, parts: dict[str, Any]) -> Path:
    return cache_dir() / "auto" / f"{name}-{entry_key(parts)}.json"
