"""Bag commands.

`perception bag info BAG`     topics, types, counts, duration, size on disk, compression (per file too)
`perception bag recover BAG`  a recording whose recorder was killed: every complete MCAP chunk (every
                              committed sqlite3 row) kept, a fresh metadata.yaml written
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def _when(start_ns: int) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(start_ns / 1e9)) + " UTC" if start_ns else "-"


def run_info(args: argparse.Namespace) -> int:
    from perception_nodes.bag.info import bag_info, human_bytes
    from perception_nodes.report import print_table, write_json

    info = bag_info(args.bag)
    print(f"bag {info['bag']}: {info['storage']}, {len(info['files'])} file(s), {human_bytes(info['bytes'])}, "
          f"compression {info['compression']}", flush=True)
    print(f"{info['messages']} messages over {info['duration_s']:.2f} s from {_when(info['start_ns'])}", flush=True)
    print_table("topics", ["topic", "type", "messages"],
                [[t["topic"], t["type"], t["messages"]] for t in info["topics"]])
    rows = [[f["file"], human_bytes(f["bytes"]), "-" if f["messages"] is None else f["messages"],
             "/".join(f["compression"]), f["chunks"] or "-",
             human_bytes(f["uncompressed_bytes"]) if f.get("uncompressed_bytes") else "-"] for f in info["files"]]
    print_table("files", ["file", "size", "messages", "compression", "chunks", "chunks uncompressed"], rows)
    write_json(args.json, info)
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from perception_nodes.bag import BagReader
    from perception_nodes.bag.info import human_bytes
    from perception_nodes.bag.recover import recover_bag
    from perception_nodes.report import print_table, write_json

    recovery = recover_bag(args.bag, keep_damaged=args.keep_damaged)
    rows = [[f.path.name, f.state, f.messages, f.chunks or "-", human_bytes(f.dropped_bytes) if f.dropped_bytes
             else "-", f.reason or "-"] for f in recovery.files]
    print_table(f"recovered {recovery.bag} ({recovery.storage})",
                ["file", "state", "messages", "chunks read", "cut tail left out", "reading stopped at"], rows)
    with BagReader(recovery.bag) as bag:  # the proof: our own reader takes the bag now
        topics = ", ".join(f"{t.name} {t.count}" for t in bag.topics) or "none"
        print(f"wrote {recovery.metadata}: {bag.message_count} messages over {bag.duration_ns / 1e9:.2f} s; "
              f"{topics}", flush=True)
    write_json(args.json, {"bag": str(recovery.bag), "storage": recovery.storage, "messages": recovery.messages,
                           "files": [{"file": f.path.name, "state": f.state, "messages": f.messages,
                                      "chunks": f.chunks, "dropped_bytes": f.dropped_bytes, "reason": f.reason}
                                     for f in recovery.files]})
    return 0


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    info = groups["bag"].add_parser(
        "info", help="topics, types, counts, duration, size and compression of a bag",
        description="Read a rosbag2 bag (directory, or a bare .mcap / .db3) and print its topics with types and "
                    "message counts, its duration and start, its size on disk and, per storage file, the messages, "
                    "the MCAP chunk compression and the chunks' size before compression.")
    info.add_argument("bag", type=Path, help="bag directory (or a .mcap / .db3 file)")
    info.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    info.set_defaults(func=run_info)

    recover = groups["bag"].add_parser(
        "recover", help="make a bag whose recorder was killed readable again (in place)",
        description="For a bag directory left without metadata.yaml (a recorder killed by SIGKILL, a power cut) "
                    "or with a cut storage file: keep every complete file as it is, rewrite a cut MCAP from its "
                    "complete chunks (each checked against its CRC), keep the committed rows of a sqlite3 file "
                    "(its write-ahead log replayed), and write a fresh metadata.yaml listing the files in split "
                    "order.")
    recover.add_argument("bag", type=Path, help="bag directory")
    recover.add_argument("--keep-damaged", action="store_true",
                         help="keep each cut file beside the rewritten one (<file>.damaged) instead of replacing it")
    recover.add_argument("--json", type=Path, default=None, help="also write what was done as JSON")
    recover.set_defaults(func=run_recover)
