"""README.md's parameter table, generated from the schemas (perception_nodes.params) and config/<node>.yaml.

    python -m perception_nodes.params.readme            # print the table
    python -m perception_nodes.params.readme --write    # put it into README.md (between the markers)
    python -m perception_nodes.params.readme --check    # exit 1 when README.md's table is not current

test_params checks that README.md's table is current. The recorder's and bag_player's schemas are still in
their node modules, so generating the table imports rclpy.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from perception_nodes.params import NODES, load_defaults, schema_module
from perception_nodes.params.schema import format_value
from perception_nodes.paths import REPO_DIR

README = REPO_DIR / "README.md"
BEGIN = ("<!-- parameters: generated from perception_nodes/params/ and config/ by "
         "`python -m perception_nodes.params.readme --write`; edit those, not this table -->")
END = "<!-- end of the generated parameters -->"
# The README's pick of each node's parameters (`ros2 param describe` and config/<node>.yaml have them all).
SHOWN = {
    "camera_node": ("source", "rate", "loop", "width", "height", "calibration_file", "hfov_deg"),
    "sgdepth_node": ("weights", "input_width", "input_height", "scale_method", "camera_height_m", "mask_width",
                     "sidewalk_bias", "sidewalk_min_solidity", "follow_frames", "threads"),
    "lane_node": ("weights", "n_blocks", "threshold_point", "threshold_instance", "min_points", "dynamic_roi",
                  "roi_timeout_s", "follow_frames", "threads"),
    "detection_node": ("mode", "weights", "class_set", "conf_objects", "conf_lights", "conf_pedestrians",
                       "conf_signs", "iou_objects", "max_det", "coarse_scale", "zoom_factor", "far_zoom_factor",
                       "threads", "light_classifier", "sign_classifier", "pedestrian_refiner",
                       "pedestrian_refiner_conf", "sign_refiner", "sign_refiner_conf", "traffic_light_refiner",
                       "traffic_light_refiner_conf", "hysteresis_frames"),
    "distance_node": ("method", "use_mask", "exclude_occluders", "use_lanes", "sync_timeout_s", "alpha", "beta",
                      "fcw_ttc_s", "lane_departure_offset", "pedestrian_warn_m"),
    "gui_node": ("video_path", "live_port", "sync_timeout_s", "draw_untaken", "safe_zone_m"),
    "bag_player": ("bag", "topic", "rate", "wait_for", "loop", "start_offset_s", "publish_clock"),
    "recorder": ("topics", "output", "storage", "compression", "max_bag_size", "max_bag_duration"),
    # shared by several nodes: one row naming them all
    "foxglove_node": ("host", "port", "channels", "jpeg_quality", "mcap_path"),
    "": ("backend", "device", "ego_mask", "ego_mask_frames", "autostart", "diagnostics_budget_ms",
         "diagnostics_stale_s"),
}


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _rows() -> list[tuple[list[str], str, str, bool, str]]:
    """(nodes, parameter, default, live, description) in NODES' and each schema's order; a parameter several
    nodes declare alike (the same Param, the same default) is one row naming them all, after the others."""
    rows: dict[tuple[int, str], tuple[list[str], str, str, bool, str]] = {}
    for node in NODES:
        module, defaults = schema_module(node), load_defaults(node)
        for param in module.PARAMS:
            if param.name in SHOWN[node] or param.name in SHOWN[""]:
                live = getattr(module, "LIVE", False) and not param.read_only
                default = format_value(defaults[param.name])
                row = rows.setdefault((id(param), default), ([], param.name, default, live, param.description))
                row[0].append(node)
    return sorted(rows.values(), key=lambda row: len(row[0]) > 1)


def parameter_table() -> str:
    """The markdown table: node, parameter, default (config/), live (settable at run time), what it does."""
    lines = ["| node | parameter | default | live | what it does |", "|---|---|---|---|---|"]
    previous = None
    for nodes, name, default, live, description in _rows():
        label = ", ".join(nodes)
        lines.append(f"| {label if label != previous else ''} | `{name}` | `{_cell(default)}` | "
                     f"{'yes' if live else ''} | {_cell(description)} |")
        previous = label
    return "\n".join(lines)


def with_table(text: str, table: str) -> str:
    """`text` (the README) with `table` between the markers."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"{README} lacks the markers of the parameter table ({BEGIN} ... {END})")
    head, rest = text.split(BEGIN, 1)
    return f"{head}{BEGIN}\n{table}\n{END}{rest.split(END, 1)[1]}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help=f"put the table into {README}")
    mode.add_argument("--check", action="store_true", help=f"exit 1 when {README}'s table is not current")
    args = parser.parse_args(argv)
    table = parameter_table()
    if not (args.write or args.check):
        print(table)
        return 0
    text = README.read_text()
    current = with_table(text, table)
    if args.write:
        Path(README).write_text(current)
        return 0
    if current != text:
        print(f"{README}'s parameter table is not current: python -m perception_nodes.params.readme --write",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
