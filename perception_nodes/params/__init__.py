"""Every node's parameter schema, without rclpy: perception_nodes.params.<node> holds its PARAMS (a list
of schema.Param) and LIVE (whether the node applies its parameters not marked read_only when they are
set at run time); the defaults are in config/<node>.yaml.

    from perception_nodes.params import node_params, load_defaults
    node_params("lane_node")       # [Param, ...]
"""
from __future__ import annotations

import importlib
from types import ModuleType

from perception_nodes.params.schema import Param, check_value, load_defaults

# The recorder's and bag_player's schemas are still in their node modules (which import rclpy): they
# move here once those modules are free to edit.
_IN_NODE_MODULES = ("recorder", "bag_player")
NODES = ("camera_node", "sgdepth_node", "lane_node", "detection_node", "distance_node", "gui_node",
         "foxglove_node", *_IN_NODE_MODULES)

__all__ = ["NODES", "Param", "check_value", "load_defaults", "node_params", "schema_module"]


def schema_module(node: str) -> ModuleType:
    """The module with the node's PARAMS (and LIVE)."""
    if node not in NODES:
        raise ValueError(f"no parameter schema for '{node}' (nodes: {', '.join(NODES)})")
    package = "nodes" if node in _IN_NODE_MODULES else "params"
    return importlib.import_module(f"perception_nodes.{package}.{node}")


def node_params(node: str) -> list[Param]:
    return list(schema_module(node).PARAMS)
