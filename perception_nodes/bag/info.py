"""What a bag holds, for `perception bag info`: topics with types and counts, duration, size on disk and,
per storage file, its messages and compression (an MCAP's chunk compression, from its chunk index)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from perception_nodes.bag.reader import BagReader


def _mcap_chunks(path: Path) -> dict[str, Any]:
    """Chunk count, compressions used and the bytes before / after compression of one MCAP file."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    chunks = summary.chunk_indexes if summary is not None else []
    return {"chunks": len(chunks), "compression": sorted({c.compression or "none" for c in chunks}) or ["none"],
            "compressed_bytes": sum(c.compressed_size for c in chunks),
            "uncompressed_bytes": sum(c.uncompressed_size for c in chunks)}


def _file_info(path: Path, storage: str, counts: dict[str, int]) -> dict[str, Any]:
    info = {"file": path.name, "bytes": path.stat().st_size, "messages": counts.get(path.name)}
    if storage == "mcap":
        info.update(_mcap_chunks(path))
    else:
        info.update(chunks=0, compression=["none"])
    return info


def _listed_counts(reader: BagReader) -> dict[str, int]:
    """Messages per storage file as metadata.yaml lists them, in its order ({} for a bare file)."""
    files = getattr(reader.reader.storage, "files", None) or []
    return {Path(f["path"]).name: int(f["message_count"]) for f in files}


def bag_info(path: str | Path) -> dict[str, Any]:
    """Figures of the bag at `path` (a bag directory or a bare .mcap / .db3); BagError when unreadable."""
    path = Path(path).expanduser()
    with BagReader(path) as reader:
        storage = reader.storage
        topics = [{"topic": t.name, "type": t.msgtype, "messages": t.count} for t in reader.topics]
        counts = _listed_counts(reader)
        start_ns, duration_ns, total = reader.start_ns, reader.duration_ns, reader.message_count
    files = [path / name for name in counts] if path.is_dir() else [path]
    per_file = [_file_info(f, storage, counts) for f in files]
    compressions = sorted({c for f in per_file for c in f["compression"]})
    return {"bag": str(path), "storage": storage, "messages": total, "start_ns": start_ns if total else 0,
            "duration_s": duration_ns / 1e9, "bytes": sum(f["bytes"] for f in per_file),
            "compression": "/".join(compressions), "files": per_file, "topics": topics}


def human_bytes(n: float) -> str:
    """1234567 -> '1.2 MB' (powers of 1000, as `ros2 bag info` and disks count)."""
    if abs(n) < 1000:
        return f"{n:.0f} B"
    for unit in ("kB", "MB"):
        n /= 1000
        if abs(n) < 1000:
            return f"{n:.1f} {unit}"
    return f"{n / 1000:.1f} GB"
