"""`perception diag`: the running graph's /diagnostics as a table (or JSON), e.g. during `perception launch`.

Listens for --seconds (each node reports once a second), keeps each status's latest report and prints one
row per status: level, message and the values every roadsense node reports (processing p50 / max, budget,
input rate, frames in / processed / skipped, last error). Exit status 0 when all are OK, 1 when any is WARN,
ERROR or STALE, 2 when nothing reported.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
COLUMNS = ("processing p50 ms", "processing max ms", "budget ms", "input rate hz", "frames processed",
           "frames skipped", "last error")


def as_level(value: Any) -> int:
    """DiagnosticStatus.level is a byte (b'\\x01') in rclpy's messages, an int elsewhere."""
    return value[0] if isinstance(value, (bytes, bytearray)) else int(value)


def collect(domain_id: int | None, seconds: float, topic: str = "/diagnostics") -> dict[str, dict[str, Any]]:
    """status name -> {level, message, hardware_id, values} of its latest report within `seconds`."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("perception_diag", context=context)
    latest: dict[str, dict[str, Any]] = {}

    def on_array(array: Any) -> None:
        for status in array.status:
            latest[status.name] = {"level": LEVELS.get(as_level(status.level), str(status.level)),
                                   "message": status.message, "hardware_id": status.hardware_id,
                                   "values": {kv.key: kv.value for kv in status.values}}

    node.create_subscription(DiagnosticArray, topic, on_array, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
    return latest


def cmd_diag(args: argparse.Namespace) -> int:
    from perception_nodes.report import print_table

    statuses = collect(args.domain_id, args.seconds, args.topic)
    if args.json:
        print(json.dumps(statuses, indent=2, sort_keys=True))
    elif statuses:
        rows = [[name, s["level"], s["message"], *(s["values"].get(c, "") for c in COLUMNS)]
                for name, s in sorted(statuses.items())]
        print_table(f"{args.topic} ({len(statuses)} statuses, {args.seconds:g} s)", ["status", "level", "message",
                                                                                      *COLUMNS], rows)
    if not statuses:
        print(f"perception diag: nothing on {args.topic} in {args.seconds:g} s (is a graph running, on this "
              "ROS_DOMAIN_ID?)", file=sys.stderr)
        return 2
    return 0 if all(s["level"] == "OK" for s in statuses.values()) else 1


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    parser = groups[""].add_parser(
        "diag", help="the running graph's /diagnostics as a table (every node's health)",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=3.0, help="listen this long (default 3)")
    parser.add_argument("--topic", default="/diagnostics", help="diagnostics topic (default /diagnostics)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    parser.add_argument("--json", action="store_true", help="print the statuses as JSON instead of a table")
    parser.set_defaults(func=cmd_diag)
