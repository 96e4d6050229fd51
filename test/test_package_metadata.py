"""package.xml and setup.py declare what the package imports; launch/perception.launch.py starts full.yaml's graph."""
from __future__ import annotations

import ast
import importlib.util
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from perception_nodes.core.launcher import load_graph
from perception_nodes.paths import config_dir

ROOT = Path(__file__).resolve().parents[1]
# third-party imports -> the package.xml key that provides it (None: pip only) and the setup.py requirement
PYTHON_DEPS = {"numpy": ("python3-numpy", "numpy"), "cv2": ("python3-opencv", "opencv-python-headless"),
               "yaml": ("python3-yaml", "PyYAML"), "torch": ("python3-torch", "torch"),
               "rosbags": (None, "rosbags"), "mcap": (None, "mcap"),
               "foxglove": (None, "foxglove-sdk"), "onnxruntime": (None, "onnxruntime"),
               "openvino": (None, "openvino"), "ray": (None, "ray")}


def imported_modules(folder: Path) -> set[str]:
    """Top-level names of every absolute import under folder."""
    names = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"perception_nodes"}


def declared_ros_keys() -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for tag in ("depend", "exec_depend", "build_depend") for e in root.iter(tag)}


def install_requires() -> set[str]:
    """setup.py's install_requires and every extra's (an optional import is declared as an extra)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    keywords = {k.arg: k.value for k in call.keywords}
    extras = ast.literal_eval(keywords["extras_require"]) if "extras_require" in keywords else {}
    return set(ast.literal_eval(keywords["install_requires"])).union(*extras.values())


def test_every_import_is_declared() -> None:
    ros_keys, requires = declared_ros_keys(), install_requires()
    problems = []
    for name in sorted(imported_modules(ROOT / "perception_nodes") | imported_modules(ROOT / "launch")):
        if name in PYTHON_DEPS:
            key, requirement = PYTHON_DEPS[name]
            if key is not None and key not in ros_keys:
                problems.append(f"{name}: package.xml lacks <exec_depend>{key}</exec_depend>")
            if requirement not in requires:
                problems.append(f"{name}: setup.py's install_requires (or an extra) lacks {requirement}")
        elif name not in ros_keys:  # a ROS package: imported under its own name
            problems.append(f"{name}: package.xml declares no <depend> / <exec_depend> for it")
    assert not problems, problems


def _stub_launch(monkeypatch: pytest.MonkeyPatch) -> None:
    """Minimal stand-ins for ros2 launch's modules: each action keeps its keyword arguments."""
    class Action:
        def __init__(self, *args, **kwargs) -> None:
            self.args, self.kwargs = args, kwargs

    modules = {name: types.ModuleType(name) for name in
               ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    modules["launch"].LaunchDescription = type("LaunchDescription", (Action,), {})
    modules["launch.actions"].DeclareLaunchArgument = type("DeclareLaunchArgument", (Action,), {})
    modules["launch.substitutions"].LaunchConfiguration = type("LaunchConfiguration", (Action,), {})
    modules["launch_ros.actions"].Node = type("Node", (Action,), {})
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr("ament_index_python.packages.get_package_share_directory", lambda _: str(config_dir().parent))


def test_the_launch_file_starts_the_graph_of_full_yaml(monkeypatch: pytest.MonkeyPatch) -> None:
    _stub_launch(monkeypatch)
    spec = importlib.util.spec_from_file_location("perception_launch", ROOT / "launch" / "perception.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    bag_argument, *nodes = description.args[0]
    assert bag_argument.args == ("bag",)
    graph = load_graph(config_dir() / "graphs" / "full.yaml")
    assert [n.kwargs["name"] for n in nodes] == [s.name for s in graph.nodes]
    for node, spec in zip(nodes, graph.nodes):
        kwargs = node.kwargs
        assert (kwargs["package"], kwargs["executable"], kwargs["namespace"]) == ("perception_nodes", spec.executable,
                                                                                  spec.namespace)
        inline = kwargs["parameters"][-1] if spec.parameters else {}
        assert set(inline) == set(spec.parameters), spec.name
        assert all(inline[k] == v for k, v in spec.parameters.items() if k != "bag"), spec.name
        assert kwargs["respawn"] == (spec.policy.restart != "never")
        assert kwargs["remappings"] == list(spec.remaps.items())
    player = nodes[[s.name for s in graph.nodes].index("bag_player")].kwargs["parameters"][-1]
    assert player["bag"].args == ("bag",)  # the launch argument
    respawning = next(n.kwargs for n in nodes if n.kwargs["respawn"])
    assert respawning["respawn_max_retries"] == 2  # full.yaml's defaults: max_restarts 2


def test_setup_installs_the_launch_file() -> None:
    assert 'glob("launch/*.launch.py")' in (ROOT / "setup.py").read_text()
