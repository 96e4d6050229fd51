"""`perception bench live-page`: the live HUD page under load, over loopback only.

The page (hud/live.py LiveServer, as gui_node runs it) is fed HUD frames of the demo drive at a camera
rate; N MJPEG streams stay open while a burst of requests, all started at once, hits /healthz, /,
/frame.jpg and /scene.json. Prints how many were answered, p50 / p95 / max, per path, the frames each
stream got meanwhile and what one stream over the cap got. A bench, not a test: the figures depend on
the machine.
"""
from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Any

P95_TARGET_MS = 1000.0
HOST = "127.0.0.1"  # loopback only: a load test never leaves the machine


def hud_frames(count: int) -> list[Any]:
    """`count` HUD frames rendered from the demo drive's first images (plain grey frames without the bag)."""
    import cv2
    import numpy as np

    from perception_nodes.bag import BagReader
    from perception_nodes.hud.render import render_hud
    from perception_nodes.paths import bags_dir

    bag = bags_dir() / "demo_drive"
    images: list[Any] = []
    if (bag / "metadata.yaml").exists():
        with BagReader(bag) as reader:
            for message in reader.messages([reader.image_topic().name]):
                images.append(cv2.imdecode(np.asarray(reader.deserialize(message).data), cv2.IMREAD_COLOR))
                if len(images) == count:
                    break
    images = images or [np.full((720, 1280, 3), 40 + 20 * i, np.uint8) for i in range(count)]
    return [render_hud(image) for image in images]


def _print(figures: dict[str, Any], streams: int) -> None:
    from perception_nodes.report import print_table

    rows = [["all", figures["requests"], figures["latency_ms"]["p50"], figures["latency_ms"]["p95"],
             figures["latency_ms"]["max"]]]
    rows += [[path, f["n"], f["p50"], f["p95"], f["max"]] for path, f in figures["by_path"].items()]
    print_table(f"live page: {figures['requests']} requests at once, {streams} MJPEG streams open",
                ["path", "requests", "p50 ms", "p95 ms", "max ms"], rows)
    statuses = ", ".join(f"{status}: {n}" for status, n in sorted(figures["statuses"].items()))
    stream_frames = [s["frames_during_burst"] for s in figures["streams"]]
    print(f"answered {figures['answered']} of {figures['requests']} ({statuses}) in {figures['burst_s']:.2f} s; "
          f"streams {[s['status'] for s in figures['streams']]}, frames each during the burst {stream_frames}; "
          f"stream {streams + 1}: {figures['extra_stream_status']}", flush=True)
    met = figures["answered"] == figures["requests"] and figures["latency_ms"]["p95"] < P95_TARGET_MS
    print(f"target: every request answered, p95 < {P95_TARGET_MS:.0f} ms: {'met' if met else 'NOT met'}", flush=True)


def bench_live_page(args: argparse.Namespace) -> int:
    from perception_nodes.hud.live import LiveServer
    from perception_nodes.hud.loadtest import feed, run_load
    from perception_nodes.report import write_json

    frames = hud_frames(8)
    server = LiveServer(0, HOST, max_clients=args.max_clients, max_streams=args.streams)
    stop = threading.Event()
    server.start()
    try:
        server.update(frames[0])
        feeder = feed(server.update, frames, args.fps, stop)
        figures = run_load(HOST, server.port, args.streams, args.requests, args.timeout)
    finally:
        stop.set()
        server.stop()
    feeder.join(timeout=2.0)
    figures.update(fps=args.fps, max_clients=args.max_clients, frame_shape=list(frames[0].shape))
    _print(figures, args.streams)
    write_json(args.json, figures)
    return 0 if figures["answered"] == figures["requests"] else 1


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    bench = groups["bench"].add_parser(
        "live-page", help="the live HUD page under load (loopback): MJPEG streams + a burst of requests",
        description="Serve the live page on 127.0.0.1 fed with HUD frames of the demo drive, hold --streams MJPEG "
                    "streams open (the page's stream cap) and fire --requests requests at once at /healthz, /, "
                    "/frame.jpg and /scene.json; print how many were answered and p50 / p95 / max (target p95 "
                    "under 1 s), per path, the frames every stream got meanwhile and the answer to one stream "
                    "over the cap. Exit 1 when a request got no answer.")
    bench.add_argument("--streams", type=int, default=8, help="MJPEG streams held open, also the cap (default 8)")
    bench.add_argument("--requests", type=int, default=200, help="requests fired at once (default 200)")
    bench.add_argument("--max-clients", type=int, default=8,
                       help="requests the page serves at once besides the streams (gui_node's live_max_clients)")
    bench.add_argument("--fps", type=float, default=10.0, help="HUD frames per second fed to the page (default 10)")
    bench.add_argument("--timeout", type=float, default=10.0, help="per-request timeout in seconds (default 10)")
    bench.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    bench.set_defaults(func=bench_live_page)
