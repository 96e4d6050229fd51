"""recorder's parameters (defaults: config/recorder.yaml; the node: nodes/recorder.py)."""
from perception_nodes.params.schema import DIAGNOSTICS_PARAMS, Param

LIVE = False
PARAMS = [
    Param("topics", "topics to record; types are discovered from the graph", type=list[str]),
    Param("output", "bag directory to create; empty: recording_<YYYYmmdd_HHMMSS> in the current directory",
          read_only=True, type=str),
    Param("storage", "storage format: mcap or sqlite3", read_only=True, type=str, choices=("mcap", "sqlite3")),
    Param("compression", "MCAP chunk compression: zstd | lz4 | none (sqlite3 files are never compressed)",
          read_only=True, type=str, choices=("zstd", "lz4", "none")),
    Param("flush_interval_s", "longest a received message waits in memory before it is in the file (MCAP chunk "
          "written, sqlite3 commit): what a SIGKILL can lose [s]", 0.01, 1.0, read_only=True, type=float),
    Param("max_bag_size", "start a new file once the current one reaches this many bytes; 0 = never",
          0, 2**62, read_only=True, type=int),
    Param("max_bag_duration", "start a new file once the current one spans this many seconds; 0 = never",
          0, 10**9, read_only=True, type=int),
    Param("queue_depth", "per-topic subscription queue (reliable), room for bursts", 1, 100000, type=int),
    *DIAGNOSTICS_PARAMS,
]
