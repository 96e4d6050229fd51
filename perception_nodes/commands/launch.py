"""`perception launch [GRAPH.yaml]`: run a node graph under the process supervisor (core/launcher.py).

With the graph's `lifecycle: true` (the default) the managed nodes start unconfigured and are configured,
then activated, in graph order by a lifecycle client in this process (nodes/lifecycle_client.py), each
transition reported as `[launch] lifecycle: NAME TRANSITION -> STATE (T s)`; a failed one is reported with
the node's reason and stops the graph (exit 1). Ctrl-C deactivates, then shuts down the managed nodes in
reverse order before the processes are signalled.
"""
from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

DEFAULT_GRAPH = "camera.yaml"


def resolve_graph_path(name: str) -> Path:
    """A graph path as given, else config/graphs/<name>[.yaml]."""
    from perception_nodes.paths import config_dir

    given = Path(name)
    candidates = [given, config_dir() / "graphs" / name, config_dir() / "graphs" / f"{name}.yaml"]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"graph {name} not found (looked at: {', '.join(map(str, candidates))})")


def lifecycle_client_factory(domain_id: int | str | None):
    """A factory of the launcher's lifecycle client on `domain_id` (None: ROS_DOMAIN_ID of this process)."""
    def make():
        from perception_nodes.nodes.lifecycle_client import LifecycleClient

        return LifecycleClient(int(domain_id) if domain_id is not None and str(domain_id).isdigit() else None,
                               name="perception_launch")

    return make


def run_launch(args: argparse.Namespace) -> int:
    from perception_nodes.core.launcher import Launcher, load_graph

    graph = load_graph(resolve_graph_path(args.graph))
    env = {"ROS_DOMAIN_ID": args.domain_id} if args.domain_id is not None else {}
    lifecycle = None
    if graph.lifecycle and not args.no_lifecycle and any(spec.managed for spec in graph.nodes):
        lifecycle = lifecycle_client_factory(args.domain_id if args.domain_id is not None
                                             else graph.env.get("ROS_DOMAIN_ID"))
    launcher = Launcher(graph, env=env, lifecycle=lifecycle, transition_timeout_s=args.transition_timeout)
    if args.dry_run:
        for spec in graph.nodes:
            print(f"[{spec.name}] " + " ".join(launcher.command(spec)))
            if spec.parameters:  # the temporary params file is gone when this returns
                print(f"[{spec.name}]   parameters: {spec.parameters}")
        launcher.stop()
        return 0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    launcher.start()
    launcher.emit("launch", f"{len(graph.nodes)} node(s) from {graph.source}; Ctrl-C to stop")
    failed = False
    if launcher.managed():
        names = ", ".join(spec.name for spec in launcher.managed())
        launcher.emit("launch", f"lifecycle: configure, then activate, in graph order: {names}")
        if not launcher.bring_up(stop) and not stop.is_set():
            launcher.emit("launch", "error: the graph did not come up (the failed transition above says why); "
                                    "stopping it")
            failed = True
    # Wake up regularly: the signal handler only sets the event, and the graph may end by itself.
    while not failed and not stop.wait(0.2):
        if launcher.wait(timeout=0) is not None:
            break
    launcher.emit("launch", "shutting down")
    launcher.stop(args.sigint_timeout, args.sigterm_timeout)
    return 1 if failed else launcher.wait(timeout=0) or 0  # 1 when a node was given up (FAILED)


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    parser = groups[""].add_parser(
        "launch", help="run a node graph (config/graphs/*.yaml), each node its own process",
        description="Start each node of a YAML graph as its own process, prefix its log lines with "
                    "its name, restart crashed nodes with back-off, and stop all of them on "
                    "Ctrl-C / SIGTERM. Graph schema: config/graphs/README.md.")
    parser.add_argument("graph", nargs="?", default=DEFAULT_GRAPH,
                        help=f"graph file, or a name under config/graphs/ (default: {DEFAULT_GRAPH})")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for every node")
    parser.add_argument("--dry-run", action="store_true", help="print each node's command and exit")
    parser.add_argument("--no-lifecycle", action="store_true",
                        help="start the managed nodes as plain nodes (autostart), as with lifecycle: false")
    parser.add_argument("--transition-timeout", type=float, default=600.0,
                        help="longest configure / activate of a managed node [s] (default 600: weights load, "
                             "a first ONNX export)")
    parser.add_argument("--sigint-timeout", type=float, default=5.0,
                        help="seconds to wait after SIGINT before SIGTERM (default 5)")
    parser.add_argument("--sigterm-timeout", type=float, default=3.0,
                        help="seconds to wait after SIGTERM before SIGKILL (default 3)")
    parser.set_defaults(func=run_launch)
