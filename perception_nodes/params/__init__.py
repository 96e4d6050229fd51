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

NODES = ("camera_node", "sgdepth_node", "lane_node", "detection_node", "distance_node", "gui_node",
         "foxglove_node", "recorder", "bag_player")

__all__ = ["NODES", "Param", "check_value", "load_defaults", "node_params", "schema_module"]


def schema_module(node: str) -> ModuleType:
    """The module with the node's PARAMS (and LIVE)."""
    if node not in NODES:
        raise ValueError(f"no parameter schema for '{node}' (nodes: {', '.join(NODES)})")
    return importlib.import_module(f"perception_nodes.params.{node}")


def node_params(node: str) -> list[Param]:
    return list(schema_module(node).PARAMS)
