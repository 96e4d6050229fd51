"""Stopping (issue 28): every node leaves within 2 s of SIGTERM / SIGINT, idle or under input, closing what
it writes and without rosout noise; a SIGKILLed launcher leaves no node and no temporary folder behind.

Run as a script, this file IS a stand-in node (`python test_shutdown.py busy|shielded --ros-args ...`):
its callback computes without end in Python, as a long inference does, or inside deferred_stop().
"""
from __future__ import annotations

import sys
import time


def _compute_for(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sum(range(1000))


def managed_stand_in(mode: str) -> int:
    """activating: a managed node whose autostart's activate computes until a signal comes; stuck_teardown:
    one whose destroy_node hangs (a DDS endpoint announcement that does not get through)."""
    from perception_nodes.nodes.common import ManagedNode, run_node
    from perception_nodes.params import distance_node

    class Managed(ManagedNode):
        NAME, SCHEMA = "distance_node", distance_node  # any node's parameters will do

        def configure(self, p: dict) -> None:
            self.frames = 0
            print("configured", flush=True)

        def activate(self, p: dict) -> None:
            print("activating", flush=True)
            if mode == "activating":
                _compute_for(3600.0)

        def release(self) -> None:
            print(f"released: {self.frames} frames", flush=True)

        def start(self) -> None:
            super().start()
            print("started", flush=True)

        def destroy_node(self) -> None:
            if mode == "stuck_teardown":
                time.sleep(3600.0)
            super().destroy_node()

    return run_node(Managed)


def stand_in_main(mode: str) -> int:
    from rclpy.node import Node

    from perception_nodes.nodes.common import deferred_stop, run_node

    if mode in ("activating", "stuck_teardown"):
        return managed_stand_in(mode)

    class Worker(Node):
        def __init__(self) -> None:
            super().__init__("worker")
            self.create_timer(0.05, self.work)

        def work(self) -> None:
            if mode == "busy":
                print("working", flush=True)
                _compute_for(3600.0)  # only a stop signal ends this callback
            with deferred_stop():
                print("block started", flush=True)
                _compute_for(0.5)
                print("block done", flush=True)

        def close(self) -> None:
            print("closed", flush=True)

    return run_node(Worker)


if __name__ == "__main__":
    sys.exit(stand_in_main(sys.argv[1]))


import os  # noqa: E402  (the stand-in node above needs none of this)
import signal  # noqa: E402
import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import yaml  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from perception_msgs.msg import Scene  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from harness import alive, children_of, node, start_logged, wait_for_line  # noqa: E402
from perception_nodes.core.launch_dir import OWNER_FILE, PREFIX, process_start_ticks, remove_stale  # noqa: E402
from perception_nodes.core.launcher import FINAL_STATES, Launcher  # noqa: E402
from test_bag_nodes import write_source_bag  # noqa: E402
from test_detection_node import detection_graph  # noqa: E402
from test_lane_node import lane_graph  # noqa: E402
from test_sgdepth_node import sgdepth_graph  # noqa: E402

PY = sys.executable
STOP_WITHIN_S = 2.0
NOISE = ("Failed to publish log message to rosout", "Traceback")
# the line each node logs once it is up
READY = {"camera": "publishing", "sgdepth": "SGDepth from", "detection": "detecting with", "lane": "PINet from",
         "distance": "fusing with", "gui": "rendering HUD", "recorder": "recording", "player": "playing"}
# the line close() logs (what it writes is checked too, where the test has it)
CLOSED = {"sgdepth": "frames:", "lane": "frames:", "recorder": "closed"}


def every_node_kind(tmp_path: Path, weights: dict[str, Path], busy: bool) -> dict:
    """One node of each kind. Idle: nothing reaches them (the camera waits for a reader it never gets, the
    player for readers of a topic nobody reads). Busy: the camera feeds the whole graph at 10 Hz and the
    player loops a bag onto a topic the probe reads."""
    never = {"restart": "never"}
    bag = tmp_path / "source_bag"
    write_source_bag(bag, "mcap", compressed=True)
    camera = {"source": "test_pattern", "width": 640, "height": 360, "rate": 10.0}
    if not busy:
        camera["wait_for_subscribers"] = 1
    player = {"bag": str(bag), "output_topic": "/replay/image", "camera_info_topic": "", "loop": True,
              "rate": 2.0, **({} if busy else {"min_subscribers": 5, "startup_timeout_s": 600.0})}
    return {"nodes": [
        node("camera_node", "camera", parameters=camera, namespace="/" if busy else "/idle", **never),
        sgdepth_graph(weights["sgdepth"])["nodes"][0],
        detection_graph(weights=str(weights["detection"]))["nodes"][0],
        lane_graph(weights=str(weights["lane"]))["nodes"][0],
        node("distance_node", "distance", **never),
        node("gui_node", "gui", parameters={"video_path": str(tmp_path / "hud.mp4")}, **never),
        node("recorder", parameters={"output": str(tmp_path / "rec"), "topics": ["/perception/scene"]}, **never),
        node("bag_player", "player", parameters=player, **never)]}


@pytest.fixture
def tiny_weights(tiny_sgdepth_weights: Path, tiny_detector_weights: Path, tiny_pinet_weights: Path) -> dict:
    return {"sgdepth": tiny_sgdepth_weights, "detection": tiny_detector_weights, "lane": tiny_pinet_weights}


def wait_until_up(launcher: Launcher, names: list[str], timeout: float = 180.0) -> None:
    for name in names:
        assert launcher.wait_for_log(name, READY[name], timeout), (name, launcher.logs(name)[-10:])


def stop_and_time(launcher: Launcher, name: str, sig: signal.Signals, timeout: float = 15.0) -> float:
    """Signal node `name`; seconds until its process has exited."""
    pid = launcher.status()[name].pid
    assert pid, f"{name} is not running: {launcher.logs(name)[-10:]}"
    started = time.monotonic()
    os.kill(pid, sig)
    assert launcher.wait_for_state(name, FINAL_STATES, timeout), f"{name} alive {timeout} s after {sig.name}"
    return time.monotonic() - started


def written_by_recorder(msg: DiagnosticArray) -> int:
    """The messages the recorder has written, from its /diagnostics status (-1 in another node's)."""
    for status in msg.status:
        if status.name == "/recorder":
            return int(next((v.value for v in status.values if v.key == "frames processed"), "0"))
    return -1


def check_stopped_cleanly(launcher: Launcher, times: dict[str, float]) -> None:
    print("seconds from the signal to the exit: " + ", ".join(f"{n} {t:.2f}" for n, t in times.items()))
    slow = {name: round(t, 2) for name, t in times.items() if t >= STOP_WITHIN_S}
    assert not slow, f"not stopped within {STOP_WITHIN_S} s: {slow}; all: {times}"
    for name in times:
        logs = launcher.logs(name)
        assert launcher.status()[name].exit_codes == (0,), (name, logs[-10:])
        assert not [line for line in logs if any(n in line for n in NOISE)], (name, logs)
        if name in CLOSED:
            assert any(CLOSED[name] in line for line in logs), (name, logs[-10:])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_idle_nodes_stop_within_2_s(ros_graph, tmp_path: Path, tiny_weights: dict, sig: signal.Signals) -> None:
    launcher = ros_graph(every_node_kind(tmp_path, tiny_weights, busy=False))
    wait_until_up(launcher, list(READY))
    times = {name: stop_and_time(launcher, name, sig) for name in READY}
    check_stopped_cleanly(launcher, times)


def test_nodes_under_input_stop_within_2_s_and_finish_their_files(probe, ros_graph, tmp_path: Path,
                                                                  tiny_weights: dict) -> None:
    scenes = probe.subscribe("/perception/scene", Scene, transform=lambda m: m.header.stamp.sec)
    replayed = probe.subscribe("/replay/image", Image, transform=lambda m: m.header.stamp.sec)
    recorded = probe.subscribe("/diagnostics", DiagnosticArray, transform=written_by_recorder)
    launcher = ros_graph(every_node_kind(tmp_path, tiny_weights, busy=True))
    wait_until_up(launcher, list(READY))
    scenes.wait_for(3, timeout=180)  # camera -> the three networks -> distance: the graph is flowing
    # its subscription matched and scenes written (its /diagnostics count them): not only subscribed
    recorded.wait_until(lambda written: written >= 2, timeout=180)
    replayed.wait_for(2, timeout=30)
    # downstream first, so each node still has its input when it is stopped
    order = ["recorder", "gui", "distance", "lane", "sgdepth", "detection", "player", "camera"]
    times = {name: stop_and_time(launcher, name, signal.SIGTERM) for name in order}
    check_stopped_cleanly(launcher, times)
    from perception_nodes.bag import BagReader
    from perception_nodes.commands.graph import _video_frames

    with BagReader(tmp_path / "rec") as bag:  # finished: metadata and every message written
        assert sum(t.count for t in bag.topics) > 0 and list(bag.messages())
    assert _video_frames(tmp_path / "hud.mp4") > 0  # the MP4 was finished (a cut one has no index)


@pytest.mark.parametrize("mode, sig", [("busy", signal.SIGTERM), ("busy", signal.SIGINT),
                                       ("shielded", signal.SIGTERM)], ids=["busy-SIGTERM", "busy-SIGINT",
                                                                          "shielded-SIGTERM"])
def test_a_busy_callback_is_cut_short_but_a_deferred_block_is_not(ros_graph, mode: str,
                                                                   sig: signal.Signals) -> None:
    launcher = ros_graph({"nodes": [node(PY, "worker", args=[str(Path(__file__).resolve()), mode],
                                         restart="never")]})
    started_line = "working" if mode == "busy" else "block started"
    assert launcher.wait_for_log("worker", started_line, timeout=60), launcher.logs("worker")
    took = stop_and_time(launcher, "worker", sig)
    logs = launcher.logs("worker")
    assert took < STOP_WITHIN_S and launcher.status()["worker"].exit_codes == (0,), (took, logs)
    assert logs[-1] == "closed", logs
    if mode == "shielded":  # the block the signal came in was finished, and no other began
        assert logs[-2] == "block done", logs


@pytest.mark.parametrize("mode, ready", [("activating", "activating"), ("stuck_teardown", "started")])
def test_a_managed_node_stopped_mid_start_or_with_a_stuck_teardown_still_closes_in_time(
        ros_graph, mode: str, ready: str) -> None:
    launcher = ros_graph({"nodes": [node(PY, "managed", args=[str(Path(__file__).resolve()), mode],
                                         restart="never")]})
    assert launcher.wait_for_log("managed", ready, timeout=60), launcher.logs("managed")
    took = stop_and_time(launcher, "managed", signal.SIGTERM)
    logs = launcher.logs("managed")
    assert took < STOP_WITHIN_S and launcher.status()["managed"].exit_codes == (0,), (took, logs)
    assert "released: 0 frames" in logs, logs  # its summary, though the stop came before the start was done
    stuck = [line for line in logs if "ROS teardown still busy" in line]
    assert bool(stuck) == (mode == "stuck_teardown"), logs


# --- no orphans ------------------------------------------------------------------------------

def launch_dirs(root: Path) -> list[Path]:
    return sorted(root.glob(f"{PREFIX}*"))


def test_sigkilled_launcher_leaves_no_node_and_no_temp_folder(ros_domain_id, tmp_path: Path,
                                                              tiny_sgdepth_weights: Path) -> None:
    temp = tmp_path / "tmp"
    temp.mkdir()
    graph = tmp_path / "g.yaml"
    graph.write_text(yaml.safe_dump({"nodes": [
        node("camera_node", "camera", parameters={"source": "test_pattern", "width": 64, "height": 48}),
        sgdepth_graph(tiny_sgdepth_weights)["nodes"][0]]}))  # sgdepth: the node that survived in issue 28
    proc, lines = start_logged([str(Path(PY).parent / "perception"), "launch", str(graph)],
                               env={**os.environ, "TMPDIR": str(temp)})
    try:
        seen = wait_for_line(lines, "publishing", timeout=120)
        if not any("SGDepth from" in line for line in seen):
            wait_for_line(lines, "SGDepth from", timeout=120)
        spawned = children_of(proc.pid)  # the two nodes and the folder's janitor
        assert len(spawned) == 3 and len(launch_dirs(temp)) == 1, (spawned, launch_dirs(temp))
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and ([p for p in spawned if alive(p)] or launch_dirs(temp)):
            time.sleep(0.05)
        assert not [p for p in spawned if alive(p)] and not launch_dirs(temp), \
            ([p for p in spawned if alive(p)], launch_dirs(temp))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_a_node_whose_launcher_died_stops_without_the_parent_death_signal(ros_domain_id) -> None:
    # a wrapper in between: the node has no parent-death signal, only the launcher pid to watch
    wrapper = ("import os, subprocess, sys, time\n"
               "env = {**os.environ, 'ROADSENSE_LAUNCHER_PID': str(os.getpid())}\n"
               "child = subprocess.Popen(sys.argv[1:], env=env)\n"
               "print(f'pid={child.pid}', flush=True)\n"
               "time.sleep(300)\n")
    camera = [str(Path(PY).parent / "camera_node"), "--ros-args", "-p", "source:=test_pattern"]
    proc, lines = start_logged([PY, "-c", wrapper, *camera])
    try:
        seen = wait_for_line(lines, "pid=", timeout=30)
        child = int(next(line for line in seen if "pid=" in line).split("pid=")[1])
        wait_for_line(lines, "publishing", timeout=60)
        proc.kill()
        proc.wait(timeout=10)
        started = time.monotonic()
        while alive(child) and time.monotonic() - started < 10:
            time.sleep(0.05)
        assert not alive(child), f"node {child} still running 10 s after its launcher died"
        assert time.monotonic() - started < STOP_WITHIN_S + 0.5  # the watchdog polls every 0.2 s
        wait_for_line(lines, "is gone: stopping", timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        if alive(child):
            os.kill(child, signal.SIGKILL)


def _owned(root: Path, name: str, pid: int, ticks: int) -> Path:
    folder = root / f"{PREFIX}{name}"
    folder.mkdir()
    (folder / OWNER_FILE).write_text(f"{pid} {ticks}\n")
    (folder / "camera.yaml").write_text("{}\n")
    return folder


def test_stale_launch_folders_are_removed_only_when_their_owner_is_dead(tmp_path: Path) -> None:
    done = subprocess.run([PY, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    me, my_ticks = os.getpid(), process_start_ticks(os.getpid())
    dead = _owned(tmp_path, "dead", int(done.stdout), 0)
    reused = _owned(tmp_path, "reused", me, my_ticks + 1)  # our pid, another start time: its owner is gone
    live = _owned(tmp_path, "live", me, my_ticks)
    unowned = tmp_path / f"{PREFIX}unowned"  # no owner file: perhaps a launcher that is starting
    unowned.mkdir()
    assert sorted(remove_stale(tmp_path)) == sorted([dead, reused])
    assert launch_dirs(tmp_path) == sorted([live, unowned])


def test_a_starting_launcher_removes_folders_of_dead_launchers(tmp_path: Path, monkeypatch) -> None:
    import io
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    done = subprocess.run([PY, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    stale = _owned(tmp_path, "stale", int(done.stdout), 0)
    out = io.StringIO()
    launcher = Launcher({"nodes": [node(PY, "done", args=["-c", "pass"], ros_args=False)]}, output=out).start()
    try:
        assert launcher.wait(timeout=30) == 0
    finally:
        launcher.stop()
    assert not stale.exists() and f"removed {stale}" in out.getvalue()
