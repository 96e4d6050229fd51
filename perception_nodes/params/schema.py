"""One node parameter: name, type, range, choices, description, read-only; defaults from config/<node>.yaml.

No rclpy: the nodes declare these (nodes/common.declare_parameters), the CLI builds its flags from them
(params/flags.py), the README's table is generated from them (params/readme.py) and a test checks each
config/<node>.yaml against them.
"""
from __future__ import annotations

import array
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from perception_nodes.paths import config_dir


@dataclass(frozen=True)
class Param:
    """Declaration of one parameter; its default comes from config/<node>.yaml.

    type: bool, int, float, str or list[bool | int | float | str]. min / max bound a number, or each item
    of a list.
    read_only: never settable at run time; the others are only where the node applies them (its LIVE).
    """

    name: str
    description: str
    min: float | None = None
    max: float | None = None
    read_only: bool = False
    type: Any = None
    choices: tuple[Any, ...] = ()
    size: int = 0  # a list's length; 0 = any


def load_defaults(node_name: str, config_file: Path | None = None) -> dict[str, Any]:
    """The `ros__parameters` of config/<node_name>.yaml (or config_file)."""
    path = config_file or config_dir() / f"{node_name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"parameter defaults file {path} is missing")
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return dict(data[node_name]["ros__parameters"])
    except (KeyError, TypeError):
        raise ValueError(f"{path}: expected '{node_name}: ros__parameters: {{...}}'") from None


def type_name(kind: Any) -> str:
    """'float', 'list[str]', ...: how the errors name a type."""
    return kind.__name__ if isinstance(kind, type) else str(kind)


def _is(value: Any, kind: type) -> bool:
    # bool is an int in Python, not in ROS; and ROS types a parameter by its YAML literal (1 is no float)
    if kind is bool or isinstance(value, bool):
        return kind is bool and isinstance(value, bool)
    return isinstance(value, kind)


def _items(param: Param, value: Any) -> list[Any]:
    """value as a list of items of the param's type (a scalar: one item); TypeError where it is not."""
    item = param.type
    if typing.get_origin(param.type) is list:
        (item,) = typing.get_args(param.type)
        if not isinstance(value, (list, tuple, array.array)):
            raise TypeError(f"expected {type_name(param.type)}, got {type(value).__name__} {value!r}")
        if param.size and len(value) != param.size:
            raise TypeError(f"expected {param.size} values, got {len(value)}")
        value = list(value)
    else:
        value = [value]
    wrong = [v for v in value if not _is(v, item)]
    if wrong:
        raise TypeError(f"expected {type_name(param.type)}, got {type(wrong[0]).__name__} {wrong[0]!r}")
    return value


def check_value(param: Param, value: Any) -> None:
    """ValueError naming the parameter when value is not of its type, outside its range or not a choice."""
    try:
        items = _items(param, value) if param.type is not None else [value]
    except TypeError as error:
        raise ValueError(f"parameter '{param.name}' = {value!r}: {error}") from None
    for item in items:
        if param.choices and item not in param.choices:
            raise ValueError(f"parameter '{param.name}' = {item!r} is not one of "
                             f"{', '.join(map(str, param.choices))}")
        number = isinstance(item, (int, float)) and not isinstance(item, bool)
        if param.min is not None and number and not param.min <= item <= param.max:
            raise ValueError(f"parameter '{param.name}' = {item} is outside [{param.min}, {param.max}]")


def format_value(value: Any) -> str:
    """A parameter value as its YAML file reads: true / false, '' for an empty string, [a, b] for a list."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value or "''"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


# The ego vehicle's hood / dashboard (perception_nodes.core.ego_mask): every node that reads images or boxes
# declares these (their defaults are in its config/<node>.yaml).
EGO_MASK_PARAM = Param("ego_mask", "the car's own hood / dashboard in the frame: no detection, lane point or distance "
                       "from it. '' = off | band:F (bottom fraction) | polygon:x1,y1,x2,y2,... (image fractions) | "
                       "calibration:PATH (the ego_mask: key of a camera_info YAML) | auto (estimated from the first "
                       "frames that move; logged as a polygon to paste here)", read_only=True, type=str)
EGO_MASK_FRAMES_PARAM = Param("ego_mask_frames", "ego_mask auto: frames the estimate is made from", 2, 10000,
                              read_only=True, type=int)
FOLLOW_FRAMES_PARAM = Param("follow_frames", "process only the frames detection_node announces on "
                            "perception/frames_taken (every result of the graph then exists for the same frames)",
                            read_only=True, type=bool)
THREADS_PARAM = Param("threads", "CPU threads of the networks (torch, ONNX Runtime, OpenVINO)", 1, 64,
                      read_only=True, type=int)
# How the networks run (perception_nodes.inference): every network node declares these.
BACKEND_PARAMS = [
    Param("backend", "inference back-end of the networks: torch | onnxruntime | openvino (exported to ONNX on "
                     "first use, cached by weights hash, input size and version) | auto (the fastest installed one, "
                     "measured once per network and input size and recorded beside the cache)",
          read_only=True, type=str, choices=("torch", "onnxruntime", "openvino", "auto")),
    Param("device", "cpu | cuda (torch on the GPU, ONNX Runtime's CUDA provider) | auto (cuda where available)",
          read_only=True, type=str, choices=("cpu", "cuda", "auto")),
]
# Managed (lifecycle) nodes, nodes/common.ManagedNode: every processing node declares these.
AUTOSTART_PARAMS = [
    Param("autostart", "configure and activate at start (a plain node); false: wait in 'unconfigured' for the "
                       "lifecycle transitions (perception launch drives them in graph order)",
          read_only=True, type=bool),
]
DIAGNOSTICS_PARAMS = [
    Param("diagnostics_budget_ms", "processing time a frame may take, judged on /diagnostics: p50 over it WARN, "
                                   "over 2x ERROR; 0 = no budget", 0.0, 1e6, read_only=True, type=float),
    Param("diagnostics_stale_s", "/diagnostics: STALE when no input came for this long after the first [s]",
          0.1, 3600.0, read_only=True, type=float),
]

