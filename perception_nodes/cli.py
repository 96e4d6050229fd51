"""`perception`: the one command-line entry point.

Each feature module in perception_nodes.commands registers its subcommands into
the shared groups (synth, train, eval, bench, run, weights, launch, bag), so the CLI
stays one tree while features live in their own modules. Heavy imports (torch,
rclpy) happen inside the handlers, so `perception --help` is instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

GROUPS = {
    "synth": "synthetic driving world: export datasets, contact sheets",
    "train": "train a network on the synthetic world (and real crops)",
    "eval": "evaluate with the paper's metrics (prints a table; --json FILE)",
    "bench": "measure speed (prints a table; --json FILE)",
    "weights": "inspect and check checkpoints against our networks",
    "datasets": "real datasets in their own formats: what a folder holds, how its classes map onto ours",
    "bag": "rosbag2 bags: what one holds, a killed recording recovered",
}
COMMAND_MODULES = (
    "perception_nodes.commands.launch",
    "perception_nodes.commands.synth",
    "perception_nodes.commands.depth_lane",
    "perception_nodes.commands.lanes",
    "perception_nodes.commands.detection",
    "perception_nodes.commands.lights",
    "perception_nodes.commands.fusion",
    "perception_nodes.commands.graph",
    "perception_nodes.commands.live",
    "perception_nodes.commands.datasets",
    "perception_nodes.commands.bag",
    "perception_nodes.commands.live_page",
    "perception_nodes.commands.soak",
    "perception_nodes.commands.diag",
    "perception_nodes.commands.batch",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="perception", description="roadsense perception stack")
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    top.required = True
    groups: dict[str, argparse._SubParsersAction] = {"": top}
    for name, help_text in GROUPS.items():
        group_parser = top.add_parser(name, help=help_text, description=help_text)
        sub = group_parser.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
        sub.required = True
        groups[name] = sub
    # `weights check <network>`: one group that every network's module adds its network to
    check = groups["weights"].add_parser(
        "check", help="strictly load a checkpoint into our network; optionally run it on a saved input")
    groups["weights check"] = check.add_subparsers(dest="network", metavar="NETWORK")
    groups["weights check"].required = True
    for module_name in COMMAND_MODULES:  # one that fails to import is an error (its traceback), never skipped
        importlib.import_module(module_name).register(groups)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (FileNotFoundError, ValueError) as error:
        print(f"perception: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
