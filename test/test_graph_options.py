"""perception run / live / bench graph options that change the graph: --foxglove, --backends."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from perception_nodes.commands.graph import NETWORK_NODES, build_graph, graph_with_backend
from perception_nodes.commands.launch import resolve_graph_path
from perception_nodes.core.launcher import load_graph
from perception_nodes.inference.compare import backends_arg
from perception_nodes.inference.names import installed_backends


def test_foxglove_port_adds_a_never_restarted_foxglove_node(tmp_path: Path) -> None:
    full = resolve_graph_path("full.yaml")
    plain = build_graph(full, tmp_path / "bag", "/camera/image_raw", tmp_path)
    assert "foxglove_node" not in [n.name for n in plain.nodes]
    graph = build_graph(full, tmp_path / "bag", "/camera/image_raw", tmp_path, foxglove_port=9001)
    assert [n.name for n in graph.nodes] == [n.name for n in plain.nodes] + ["foxglove_node"]
    node = graph.nodes[-1]
    assert node.executable == "foxglove_node" and node.parameters == {"port": 9001}
    assert node.policy.restart == "never"


def test_graph_with_backend_sets_only_the_network_nodes(tmp_path: Path) -> None:
    full = resolve_graph_path("full.yaml")
    original = {n.name: n.parameters for n in load_graph(full).nodes}
    derived = load_graph(graph_with_backend(full, "onnxruntime", tmp_path))
    for node in derived.nodes:
        if node.executable in NETWORK_NODES:
            assert node.parameters == {**original[node.name], "backend": "onnxruntime"}
        else:
            assert node.parameters == original[node.name]
    assert {n.executable for n in derived.nodes} >= set(NETWORK_NODES)


def test_backends_argument() -> None:
    assert backends_arg("torch, onnxruntime") == ["torch", "onnxruntime"]
    assert backends_arg("installed") == installed_backends()
    for bad in ("tensorrt", ",", "torch,cuda"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected 'installed' or a comma-separated list"):
            backends_arg(bad)
