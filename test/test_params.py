"""perception_nodes.params: each config/<node>.yaml against its schema, the flags built from the schema, the README's
parameter table generated from it, and the cores configured from a node's parameters."""
from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from perception_nodes.params import NODES, check_value, load_defaults, node_params
from perception_nodes.params.flags import add_param_flags, defaults_with_flags
from perception_nodes.params.schema import Param

PLAIN = [n for n in NODES if n not in ("recorder", "bag_player")]  # those two: schemas still in rclpy modules


def _nodes_importable() -> list[str]:
    try:
        import rclpy  # noqa: F401
    except ImportError:
        return PLAIN
    return list(NODES)


@pytest.mark.parametrize("node", _nodes_importable())
def test_every_yaml_has_the_schemas_keys_with_values_of_its_type_in_range(node: str) -> None:
    params, defaults = node_params(node), load_defaults(node)
    names = [p.name for p in params]
    assert len(set(names)) == len(names), f"{node}: a parameter declared twice"
    only_yaml, only_schema = sorted(set(defaults) - set(names)), sorted(set(names) - set(defaults))
    assert not only_yaml and not only_schema, \
        f"config/{node}.yaml and the schema differ: only in the YAML {only_yaml}, only in the schema {only_schema}"
    for param in params:
        check_value(param, defaults[param.name])  # type (where declared), range, choices


@pytest.mark.parametrize("node", PLAIN)
def test_every_parameter_of_the_plain_schemas_has_a_type_and_a_description(node: str) -> None:
    for param in node_params(node):
        assert param.type is not None and param.description, f"{node}.{param.name}"
        assert (param.min is None) == (param.max is None), f"{node}.{param.name}: a range needs both ends"


def test_the_schemas_and_flags_import_no_rclpy() -> None:
    probe = ("import sys; import perception_nodes.params.flags; from perception_nodes.params import node_params; "
             f"[node_params(n) for n in {PLAIN!r}]; "
             "print(sorted(m for m in ('rclpy', 'torch') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"


@pytest.mark.parametrize("param, value, error", [
    (Param("n", "", 0, 10, type=int), True, "expected int"),          # a bool is no int (ROS: BOOL)
    (Param("x", "", 0.0, 1.0, type=float), 1, "expected float"),      # 1 is an INTEGER to ROS
    (Param("x", "", 0.0, 1.0, type=float), 1.5, r"outside \[0.0, 1.0\]"),
    (Param("s", "", type=str, choices=("a", "b")), "c", "not one of a, b"),
    (Param("band", "", 0.0, 1.0, type=list[float], size=4), [0.1, 0.2], "expected 4 values"),
    (Param("band", "", 0.0, 1.0, type=list[float], size=4), [0.1, 0.2, 0.3, 1.2], "outside"),
    (Param("names", "", type=list[str]), "vehicle", r"expected list\[str\]"),
])
def test_check_value_names_the_parameter_and_what_is_wrong(param: Param, value, error: str) -> None:
    with pytest.raises(ValueError, match=rf"parameter '{param.name}'.*{error}"):
        check_value(param, value)


def _parse(node: str, argv: list[str], **kwargs) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_param_flags(parser, node, **kwargs)
    return parser.parse_args(argv)


def test_a_flag_left_out_keeps_the_yaml_value_and_a_flag_given_replaces_it() -> None:
    yaml = load_defaults("detection_node")
    assert defaults_with_flags("detection_node", _parse("detection_node", [])) == yaml
    args = _parse("detection_node", ["--conf-objects", "0.3", "--no-lights", "--zoom-band", "0.1,0.2,0.8,0.7",
                                     "--far-zoom-classes", "pedestrian,vehicle", "--mode", "two_models"],
                  rename={"light_classifier": "lights"})
    p = defaults_with_flags("detection_node", args)
    assert p == {**yaml, "conf_objects": 0.3, "light_classifier": False, "zoom_band": [0.1, 0.2, 0.8, 0.7],
                 "far_zoom_classes": ["pedestrian", "vehicle"], "mode": "two_models"}


def test_flags_refuse_what_the_node_refuses(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        _parse("detection_node", ["--mode", "three_models"])  # not a choice
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"parameter 'conf_objects' = 1.5 is outside"):
        defaults_with_flags("detection_node", _parse("detection_node", ["--conf-objects", "1.5"]))
    with pytest.raises(ValueError, match="lane_node has no parameter.*conf_objects"):
        _parse("lane_node", [], names=("conf_objects",))


def test_a_flags_help_says_the_yaml_default() -> None:
    parser = argparse.ArgumentParser()
    add_param_flags(parser, "sgdepth_node", ("camera_height_m",), rename={"camera_height_m": "camera_height"})
    text = parser.format_help()
    assert "--camera-height" in text and "(config/sgdepth_node.yaml: 1.5)" in " ".join(text.split())


def test_the_cli_flags_of_eval_detection_are_the_schemas() -> None:
    from perception_nodes import cli

    parser = cli.build_parser()
    args = parser.parse_args(["eval", "detection", "--no-pedestrian-refiner", "--sign-refiner-conf", "0.5"])
    p = defaults_with_flags("detection_node", args)
    assert p == {**load_defaults("detection_node"), "pedestrian_refiner": False, "sign_refiner_conf": 0.5}
    bench = parser.parse_args(["bench", "detection"])
    assert bench.threads is None and defaults_with_flags("detection_node", bench)["threads"] == 2  # the YAML's


def test_the_readmes_parameter_table_is_current() -> None:
    pytest.importorskip("rclpy")  # the recorder's and bag_player's schemas are in their node modules
    from perception_nodes.params import readme

    text = readme.README.read_text()
    assert readme.with_table(text, readme.parameter_table()) == text, \
        "README.md's parameter table is stale: python -m perception_nodes.params.readme --write"
    for node, names in readme.SHOWN.items():
        known = {p.name for n in (NODES if node == "" else (node,)) for p in node_params(n)}
        assert set(names) <= known, f"readme.SHOWN[{node!r}] names {sorted(set(names) - known)}"


def test_the_table_shows_each_default_from_the_yaml() -> None:
    pytest.importorskip("rclpy")
    from perception_nodes.params import readme

    table = readme.parameter_table()
    assert "| detection_node | `mode` |" in table
    assert "|  | `threads` | `2` |" in table  # detection_node's own row (config/detection_node.yaml)
    assert "| sgdepth_node, lane_node | `follow_frames` | `false` |" in table


def test_lane_evals_configure_the_detector_from_lane_node_parameters(tiny_pinet_weights) -> None:
    """eval / bench lane and the graph baseline build lane_detector(p) from lane_node's parameters."""
    from perception_nodes.core.ego_mask import EgoMask
    from perception_nodes.lanes.pipeline import lane_detector

    p = {**load_defaults("lane_node"), "weights": str(tiny_pinet_weights), "threshold_instance": 0.2,
         "polyline_degree": 3, "static_roi_top_y": 0.6}
    cfg = lane_detector(p).cfg
    assert (cfg.threshold_instance, cfg.polyline_degree, cfg.static_roi[0]) == (0.2, 3, 0.6)
    assert cfg.ego_mask is None  # auto: none until the node has estimated it
    own = lane_detector({**p, "threshold_point": 0.0, "min_points": 0}).weights_defaults
    assert lane_detector({**p, "threshold_point": 0.0}).cfg.threshold_point == own["threshold_point"]
    assert lane_detector({**p, "threshold_point": 0.5}).cfg.threshold_point == 0.5
    masked = lane_detector({**p, "ego_mask": "band:0.1"}).cfg.ego_mask
    assert isinstance(masked, EgoMask)


def test_fusion_config_is_built_beside_its_core() -> None:
    from perception_nodes.fusion.engine import fusion_config

    p = load_defaults("distance_node")
    cfg = fusion_config({**p, "method": "median", "alpha": 0.5})
    assert cfg.method == "median" and cfg.tracker.alpha == 0.5 and cfg.distance.quantile == p["quantile"]
