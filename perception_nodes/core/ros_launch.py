"""A node graph (config/graphs/*.yaml) as the keyword arguments of ros2 launch's launch_ros.actions.Node.

launch/perception.launch.py builds its Node actions from this, so `ros2 launch perception_nodes
perception.launch.py` on a full ROS 2 install starts the same graph as `perception launch full.yaml`:
the same executables, names, namespaces, params files, inline parameters, remappings, arguments and
environment; the restart policy becomes launch's respawn (never -> no respawn; otherwise respawn after
backoff_s, at most max_restarts times: launch has no doubling back-off). Plain values only (no import of
launch here), so it is tested without ROS 2's launch installed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from perception_nodes.core.launcher import NodeSpec, load_graph
from perception_nodes.paths import config_dir

PACKAGE = "perception_nodes"


def node_kwargs(spec: NodeSpec, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """launch_ros.actions.Node(**these) for one node; `overrides` replace some of its inline parameters."""
    params_files = [str(p if Path(p).is_absolute() else config_dir() / p) for p in spec.params]
    inline = {**spec.parameters, **(overrides or {})}
    kwargs: dict[str, Any] = {
        "package": PACKAGE, "executable": spec.executable, "name": spec.name, "namespace": spec.namespace,
        "parameters": [*params_files, *([inline] if inline else [])],
        "remappings": list(spec.remaps.items()), "arguments": list(spec.args),
        "additional_env": dict(spec.env), "output": "screen",
        "respawn": spec.policy.restart != "never",
    }
    if kwargs["respawn"]:
        kwargs.update(respawn_delay=spec.policy.backoff_s, respawn_max_retries=spec.policy.max_restarts)
    return kwargs


def launch_nodes(graph_file: str | Path, overrides: dict[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """node_kwargs of every node of the graph file, in its order; overrides: node name -> parameters."""
    graph = load_graph(Path(graph_file))
    return [node_kwargs(spec, (overrides or {}).get(spec.name)) for spec in graph.nodes]
