"""Managed (lifecycle) nodes, nodes/common.ManagedNode, and `perception launch` driving them.

Every managed node walks configure -> activate -> deactivate -> cleanup -> shutdown through its lifecycle
services (the launcher's client, nodes/lifecycle_client.py): its outputs exist and flow only while active,
the process ends by itself once finalized, nothing is left behind. A bad weights file fails configure with
the reason (log, /diagnostics) and leaves the node alive in 'unconfigured'. `perception launch` of a graph
with lifecycle on reports each transition in graph order, and a failed configure stops the graph (exit 1).
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from perception_msgs.msg import DepthSegmentation, DetectionArray, LaneArray, ObjectArray
from sensor_msgs.msg import Image

from harness import alive, children_of, node, processes_in_groups, start_logged, wait_for_line
from perception_nodes import classes
from perception_nodes.core.launcher import EXITED, RUNNING, Launcher

PERCEPTION = str(Path(sys.executable).parent / "perception")
PATTERN = {"source": "test_pattern", "rate": 4.0, "width": 320, "height": 192}
DETECTION = {"input_width": 320, "input_height": 192, "threads": 1, "light_classifier": False,
             "sign_classifier": False, "conf_objects": 0.0, "conf_pedestrians": 0.0, "conf_lights": 0.0,
             "conf_signs": 0.0, "max_det": 10, **{f"{c}_refiner_conf": 0.0 for c in classes.REFINER_CATEGORIES}}
# node name -> (executable, the topic only it publishes, its message type)
OUTPUTS = {"camera": ("camera_node", "/camera/image_raw", Image),
           "sgdepth": ("sgdepth_node", "/perception/depth_seg", DepthSegmentation),
           "lane": ("lane_node", "/perception/lanes", LaneArray),
           "detection": ("detection_node", "/perception/detections", DetectionArray),
           "distance": ("distance_node", "/perception/objects", ObjectArray),
           "gui": ("gui_node", "/perception/hud/image", Image)}


@pytest.fixture
def lifecycle(ros_domain_id: int):
    from perception_nodes.nodes.lifecycle_client import LifecycleClient

    client = LifecycleClient(ros_domain_id, name="test_lifecycle")
    yield client
    client.close()


def managed(name: str, **parameters) -> dict:
    """A graph entry of a managed node that waits, unconfigured, for its transitions."""
    return node(OUTPUTS[name][0], name, parameters={"autostart": False, **parameters}, restart="never")


def publishers_of(probe, topic: str, name: str) -> int:
    return sum(1 for info in probe.node.get_publishers_info_by_topic(topic) if info.node_name == name)


def wait_until(condition, timeout: float, what) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout} s: {what() if callable(what) else what}"
        time.sleep(0.05)


def walk(lifecycle, launcher, names: list[str], transition: str, expected: str, timeout: float = 120.0) -> None:
    for name in names:
        assert lifecycle.change_state(f"/{name}", transition, timeout) is True, \
            (name, transition, launcher.logs(name)[-5:])
        if expected != "finalized":
            assert lifecycle.get_state(f"/{name}") == expected, (name, transition)


def test_every_managed_node_walks_configure_activate_deactivate_cleanup_shutdown(
        probe, ros_graph, lifecycle, tiny_sgdepth_weights: Path, tiny_pinet_weights: Path,
        tiny_detector_weights: Path) -> None:
    results = {name: probe.subscribe(topic, kind, transform=lambda m: m.header.stamp.sec, keep=50)
               for name, (_, topic, kind) in OUTPUTS.items() if name != "gui"}
    names = list(OUTPUTS)
    launcher = ros_graph({"nodes": [
        managed("camera", **PATTERN),
        managed("sgdepth", weights=str(tiny_sgdepth_weights), input_width=160, input_height=96),
        managed("lane", weights=str(tiny_pinet_weights), threads=1, roi_timeout_s=0.5),
        managed("detection", weights=str(tiny_detector_weights), **DETECTION),
        managed("distance"),
        managed("gui")]})
    for name in names:
        assert lifecycle.wait_ready(f"/{name}", timeout=90), (name, launcher.logs(name))
        assert lifecycle.get_state(f"/{name}") == "unconfigured"
    time.sleep(1.0)
    assert all(publishers_of(probe, OUTPUTS[n][1], n) == 0 for n in names), "a publisher before activate"
    assert all(r.count == 0 for r in results.values())

    walk(lifecycle, launcher, names, "configure", "inactive")
    time.sleep(1.0)
    assert all(publishers_of(probe, OUTPUTS[n][1], n) == 0 for n in names), "a publisher while inactive"
    walk(lifecycle, launcher, names, "activate", "active")
    for name in names:
        wait_until(lambda n=name: publishers_of(probe, OUTPUTS[n][1], n) == 1, 20, f"{name}'s publisher")
    for name, collector in results.items():  # the camera's frames flow through the whole graph
        collector.wait_for(1, timeout=90)

    walk(lifecycle, launcher, list(reversed(names)), "deactivate", "inactive")
    for name in names:
        wait_until(lambda n=name: publishers_of(probe, OUTPUTS[n][1], n) == 0, 20, f"{name}'s publisher gone")
    results["camera"].wait_quiet(1.0, timeout=20)
    counts = {name: r.count for name, r in results.items()}
    time.sleep(1.0)
    assert {name: r.count for name, r in results.items()} == counts, "output after deactivate"

    walk(lifecycle, launcher, names, "cleanup", "unconfigured")
    assert any("frames: " in line for line in launcher.logs("sgdepth")), "cleanup releases (summary logged)"
    walk(lifecycle, launcher, names, "shutdown", "finalized", timeout=20)
    for name in names:  # a finalized node has nothing left to do: its process ends, exit 0
        assert launcher.wait_for_state(name, EXITED, timeout=20), (name, launcher.status()[name])
        assert launcher.status()[name].exit_codes == (0,), (name, launcher.logs(name)[-5:])
    assert processes_in_groups(launcher.spawned_pids()) == []


def test_a_bad_weights_file_fails_configure_and_the_node_stays_unconfigured(
        probe, ros_graph, lifecycle, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_weights.pt"
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    diagnostics = probe.subscribe("/diagnostics", DiagnosticArray,
                                  transform=lambda m: [(s.name, s.level[0], s.message) for s in m.status])
    launcher = ros_graph({"nodes": [managed("sgdepth", weights=str(missing)),
                                    managed("detection", weights=str(broken), **DETECTION)]})
    for name, path in (("sgdepth", missing), ("detection", broken)):
        assert lifecycle.wait_ready(f"/{name}", timeout=90), launcher.logs(name)
        assert lifecycle.change_state(f"/{name}", "configure", timeout=120) is False
        assert lifecycle.get_state(f"/{name}") == "unconfigured"
        assert launcher.wait_for_log(name, "configure failed: ", timeout=10), launcher.logs(name)
        line = next(line for line in launcher.logs(name) if "configure failed: " in line)
        assert str(path) in line, line
        wait_until(lambda n=name: any(s[0] == f"/{n}" and s[1] == 2 and "configure failed" in s[2]
                                      for statuses in diagnostics.items for s in statuses), 15,
                   lambda: diagnostics.items[-3:])
    time.sleep(1.0)
    assert {s.state for s in launcher.status().values()} == {RUNNING}  # alive, waiting for a good configure
    assert lifecycle.change_state("/sgdepth", "activate", timeout=10) is False  # not from unconfigured
    walk(lifecycle, launcher, ["sgdepth", "detection"], "shutdown", "finalized", timeout=20)
    for name in ("sgdepth", "detection"):
        assert launcher.wait_for_state(name, EXITED, timeout=20), launcher.status()[name]


class AnswerLost:
    """A stand-in managed node whose change_state carries out the transition but never answers, as when
    Fast DDS drops the response ("failed to send response (timeout)"); get_state answers, but for the first."""

    def __init__(self, domain_id: int) -> None:
        import threading

        import rclpy
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.callback_groups import ReentrantCallbackGroup
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor

        self.state, self.released = "unconfigured", threading.Event()
        self.answers, self.answered, self.get_requests = 0, threading.Condition(), 0
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("lost", context=self.context)
        group = ReentrantCallbackGroup()
        self.node.create_service(ChangeState, "/lost/change_state", self._change, callback_group=group)
        self.node.create_service(GetState, "/lost/get_state", self._get, callback_group=group)
        self.executor = MultiThreadedExecutor(num_threads=6, context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _change(self, request, response):
        self.state = {"configure": "inactive", "activate": "active"}.get(request.transition.label, self.state)
        self._hold()
        response.success = True
        return response

    def _get(self, request, response):
        self.get_requests += 1
        if self.get_requests == 1:  # the first get_state's answer is lost too
            self._hold()
        response.current_state.label = self.state
        return response

    def _hold(self) -> None:
        """The answer comes only after the client has given up on it."""
        with self.answered:
            self.answers += 1
        self.released.wait(60.0)
        with self.answered:
            self.answers -= 1
            self.answered.notify_all()

    def close(self) -> None:
        self.released.set()
        with self.answered:  # each held answer goes out before the service goes
            self.answered.wait_for(lambda: self.answers == 0, timeout=10.0)
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def test_lost_answers_a_transition_counts_once_the_node_is_in_its_goal_state_get_state_asks_again(
        lifecycle, ros_domain_id: int) -> None:
    from perception_nodes.nodes.lifecycle_client import CONFIRM_S

    server = AnswerLost(ros_domain_id)
    try:
        assert lifecycle.wait_ready("/lost", timeout=30)
        assert lifecycle.get_state("/lost", timeout=30) == "unconfigured" and server.get_requests >= 2  # asked again
        for transition, goal in (("configure", "inactive"), ("activate", "active")):
            started = time.monotonic()
            assert lifecycle.change_state("/lost", transition, timeout=30) is True, (transition, server.state)
            assert server.state == goal and time.monotonic() - started < 30  # not the timeout's None
        assert lifecycle.change_state("/lost", "deactivate", timeout=3 * CONFIRM_S) is None  # never in 'inactive'
    finally:
        server.close()


def test_the_launcher_starts_only_the_managed_nodes_unconfigured() -> None:
    graph = {"nodes": [node("camera_node", "camera"), node("recorder", "recorder"),
                       node("gui_node", "gui", lifecycle=False)]}
    plain = Launcher(graph)
    assert all("autostart:=false" not in plain.command(spec) for spec in plain.graph.nodes)
    driven = Launcher(graph, lifecycle=lambda: None)
    assert [spec.name for spec in driven.managed()] == ["camera"]
    argv = driven.command(driven.graph.nodes[0])
    assert argv[-2:] == ["-p", "autostart:=false"]
    off = Launcher({**graph, "lifecycle": False}, lifecycle=lambda: None)
    assert off.managed() == [] and "autostart:=false" not in off.command(off.graph.nodes[0])


def _launch(tmp_path: Path, nodes: list[dict], domain: int):
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"nodes": nodes}))
    return start_logged([PERCEPTION, "launch", str(graph), "--domain-id", str(domain)])


def _lifecycle_lines(lines: list[str]) -> list[tuple[str, str]]:
    """(node, transition) of each `[launch] lifecycle: NODE TRANSITION -> STATE` line."""
    found = []
    for line in lines:
        if line.startswith("[launch] lifecycle: ") and " -> " in line:
            name, transition = line.split("lifecycle: ", 1)[1].split()[:2]
            found.append((name, transition))
    return found


def test_perception_launch_drives_the_transitions_in_graph_order(tmp_path: Path, ros_domain_id: int) -> None:
    recording = {"output": str(tmp_path / "bag"), "topics": ["/camera/image_raw"]}
    nodes = [node("camera_node", "camera", parameters=PATTERN), node("distance_node", "distance"),
             node("gui_node", "gui"), node("recorder", "recorder", parameters=recording)]
    proc, lines = _launch(tmp_path, nodes, ros_domain_id)
    try:
        seen = wait_for_line(lines, "managed node(s) active", timeout=120)
        order = ["camera", "distance", "gui"]
        assert _lifecycle_lines(seen) == [(n, "configure") for n in order] + [(n, "activate") for n in order], seen
        assert "[launch] lifecycle: camera configure -> inactive (" in "".join(seen)
        node_pids = children_of(proc.pid)
        assert len(node_pids) >= 4, node_pids  # the four nodes (and the params folder's janitor)
        proc.send_signal(signal.SIGINT)
        rest = seen + wait_for_line(lines, "lifecycle: camera shutdown", timeout=60)
        assert proc.wait(timeout=60) == 0
        down = [(n, t) for n, t in _lifecycle_lines(rest) if t in ("deactivate", "shutdown")]
        back = list(reversed(order))
        assert down == [(n, "deactivate") for n in back] + [(n, "shutdown") for n in back], rest
        assert not any("recorder" in name for name, _ in _lifecycle_lines(rest))  # a plain node
        wait_until(lambda: not any(alive(pid) for pid in node_pids), 10, "the nodes to end")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_perception_launch_stops_the_graph_when_a_configure_fails(tmp_path: Path, ros_domain_id: int) -> None:
    missing = tmp_path / "no_such_weights.pt"
    nodes = [node("camera_node", "camera", parameters=PATTERN),
             node("sgdepth_node", "sgdepth", parameters={"weights": str(missing)}), node("distance_node", "distance")]
    proc, lines = _launch(tmp_path, nodes, ros_domain_id)
    try:
        seen = wait_for_line(lines, "configure FAILED", timeout=120)
        assert "[launch] lifecycle: sgdepth configure FAILED (now unconfigured): " in seen[-1], seen[-1]
        assert str(missing) in seen[-1]
        rest = "".join(seen + wait_for_line(lines, "lifecycle: camera shutdown", timeout=60))
        assert proc.wait(timeout=60) == 1
        assert "error: the graph did not come up" in rest
        assert "lifecycle: camera shutdown -> finalized" in rest and "distance configure" not in rest, rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
