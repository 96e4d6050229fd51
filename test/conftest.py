"""Shared pytest fixtures for roadsense. Integration tests start REAL nodes as separate processes.

Fixtures
--------
ros_domain_id   int. A ROS_DOMAIN_ID no other test process on this machine holds right now
                (flock in /tmp/roadsense-ros-domains), fresh for every test; also set in
                os.environ for the test, so plain subprocesses inherit it. Discovery is
                localhost-only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set here for all).
probe           harness.Probe: an rclpy node in the test process on that domain (own Context,
                spun in a background thread, shut down after the test).
                    col = probe.subscribe("/camera/image_raw", Image, transform=lambda m: m.header)
                    headers = col.wait_for(10, timeout=15)    # AssertionError naming the topic on timeout
                    col.wait_quiet(1.0)                        # until nothing arrived for 1 s
                    pub = probe.publisher("/x", Image); probe.wait_for_subscribers(pub); pub.publish(msg)
                Use `transform=` (or `keep=`) for images: the probe stores every item.
ros_graph       factory: ros_graph(graph) -> a started core.launcher.Launcher, graph being a
                dict, a YAML path or YAML text (schema: config/graphs/README.md). ROS_DOMAIN_ID
                of the test is put in the graph env. After the test every launcher is stopped
                and the test FAILS if any process of it is still alive.
                    from harness import node
                    launcher = ros_graph({"nodes": [node("camera_node", "camera",
                                         parameters={"source": "test_pattern", "rate": 50.0})]})
                    launcher.wait_for_log("camera", "publishing", timeout=20)
                    launcher.status()["camera"].restarts; launcher.logs("camera")
shared_dir      pathlib.Path of ../shared; skips the test with a clear reason when absent.
tiny_detector_weights / tiny_sgdepth_weights / tiny_pinet_weights
                pathlib.Path of a small random-weight file in our format (YOLOv5 'all' classes at
                320x192; slim SGDepth; one-block PINet): node mechanics, not accuracy.

Counting every frame: a RELIABLE KEEP_LAST publisher overwrites samples a busy reader has not
acknowledged yet (measured here: 2-5 % of 960x540 frames lost at 50-100 Hz under load), so a
test that needs every message uses KEEP_ALL on the sender (camera_node `qos_depth: 0`).
Start the probe's subscriptions BEFORE the graph (or let the node wait, e.g. camera_node's
`wait_for_subscribers`), since VOLATILE topics drop what is sent before discovery.
Always pass timeouts: there is no per-test timeout plugin.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # `from harness import ...` in every test

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# exported networks and back-end measurements (inference/): the tests' own, kept between runs (build/ is ignored)
os.environ.setdefault("ROADSENSE_CACHE", str(Path(__file__).resolve().parents[1] / "build" / "test-cache"))
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")

from harness import DomainLease, Probe, processes_in_groups  # noqa: E402


@pytest.fixture
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    lease = DomainLease()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(lease.domain_id))
    try:
        yield lease.domain_id
    finally:
        lease.release()


@pytest.fixture
def probe(ros_domain_id: int) -> Iterator[Probe]:
    instance = Probe(ros_domain_id)
    try:
        yield instance
    finally:
        instance.close()


@pytest.fixture
def ros_graph(ros_domain_id: int) -> Iterator[Callable[..., Any]]:
    from perception_nodes.core.launcher import Launcher

    launchers: list[Launcher] = []

    def start(graph: Any, **kwargs: Any) -> Launcher:
        env = {"ROS_DOMAIN_ID": ros_domain_id, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
               **kwargs.pop("env", {})}
        launcher = Launcher(graph, env=env, **kwargs)
        launchers.append(launcher)
        return launcher.start()

    yield start
    leftovers: list[int] = []
    for launcher in launchers:
        launcher.stop()
        leftovers += processes_in_groups(launcher.spawned_pids())
    assert not leftovers, f"processes left behind by the graph: {leftovers}"


@pytest.fixture
def tiny_detector_weights(tmp_path: Path) -> Path:
    import torch

    from perception_nodes import classes
    from perception_nodes.detection.detector import save_bundle
    from perception_nodes.models.yolov5 import YOLOv5

    torch.manual_seed(0)
    model = YOLOv5(nc=len(classes.ALL_CLASSES), size="n", width_multiple=0.125)
    path = tmp_path / "tiny_all.pt"
    save_bundle(path, model, classes.ALL_CLASSES, "all", (192, 320))
    return path


@pytest.fixture
def tiny_sgdepth_weights(tmp_path: Path) -> Path:
    import torch

    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig, save_checkpoint

    torch.manual_seed(0)
    path = tmp_path / "tiny_sgdepth.pt"
    save_checkpoint(SGDepth(SGDepthConfig.slim(8)), path)
    return path


@pytest.fixture
def tiny_pinet_weights(tmp_path: Path) -> Path:
    import torch

    from perception_nodes.models.pinet import PINet

    torch.manual_seed(0)
    model = PINet(n_blocks=1, width=16)
    path = tmp_path / "tiny_pinet.pt"
    torch.save({"state_dict": model.state_dict(),
                "config": {"n_blocks": 1, "width": 16, "input_hw": [128, 256]}}, path)
    return path


@pytest.fixture
def shared_dir() -> Path:
    from perception_nodes.paths import shared_dir as find_shared

    path = find_shared()
    if not path.is_dir():
        pytest.skip(f"{path} (the shared real-data folder beside the checkout) is absent")
    return path
