"""core/launcher.py and `perception launch`: graph schema, restarts, exit codes, clean shutdown."""
from __future__ import annotations

import io
import os
import queue
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from sensor_msgs.msg import Image

from harness import alive, node, processes_in_groups, start_logged, wait_for_line, wait_until
from perception_nodes.core.launcher import (FAILED, RUNNING, STOPPED, GraphError, Launcher, RestartPolicy,
                                            load_graph)

PY = sys.executable


def program(code: str, name: str, **fields) -> dict:
    """A plain Python program as a graph node (no --ros-args): fast to start, easy to crash."""
    return node(PY, name, args=["-c", textwrap.dedent(code)], ros_args=False, **fields)


# --- schema and commands (no processes) -----------------------------------------------------

def test_command_has_name_namespace_params_and_remaps(tmp_path: Path) -> None:
    params = tmp_path / "cam.yaml"
    params.write_text("/**:\n  ros__parameters: {rate: 5.0}\n")
    graph = load_graph(textwrap.dedent(f"""
        nodes:
          - name: cam0
            executable: camera_node
            namespace: front
            params: {params}
            parameters: {{source: test_pattern}}
            remaps: {{/camera/image_raw: /cam0/image}}
            args: [--flag]
    """))
    launcher = Launcher(graph)
    argv = launcher.command(graph.nodes[0])
    assert Path(argv[0]).name == "camera_node" and argv[1] == "--flag"
    tail = argv[2:]
    assert tail[:5] == ["--ros-args", "-r", "__node:=cam0", "-r", "__ns:=/front"]
    files = [tail[i + 1] for i, a in enumerate(tail) if a == "--params-file"]
    assert files[0] == str(params)
    assert yaml.safe_load(Path(files[1]).read_text()) == {"/**": {"ros__parameters": {"source": "test_pattern"}}}
    assert tail[-2:] == ["-r", "/camera/image_raw:=/cam0/image"]
    assert launcher.warnings == []
    launcher.stop()  # removes the temporary params file
    assert not Path(files[1]).exists()


def test_params_file_without_a_matching_section_warns(tmp_path: Path) -> None:
    params = tmp_path / "p.yaml"
    params.write_text("camera_node:\n  ros__parameters: {rate: 5.0}\n")
    launcher = Launcher({"nodes": [node("camera_node", "camera", params=str(params))]})
    launcher.command(launcher.graph.nodes[0])
    assert len(launcher.warnings) == 1 and "no section for node '/camera'" in launcher.warnings[0]


@pytest.mark.parametrize("graph, message", [
    ({}, "non-empty 'nodes'"),
    ({"nodes": [{"name": "a"}]}, "'executable' is required"),
    ({"nodes": [{"name": "a", "executable": "x", "remap": {}}]}, "unknown key(s) ['remap']"),
    ({"nodes": [{"name": "a", "executable": "x"}, {"name": "a", "executable": "y"}]}, "duplicate node name"),
    ({"nodes": [{"name": "a", "executable": "x", "restart": "sometimes"}]}, "restart must be one of"),
    ({"nodes": [{"name": "a", "executable": "x"}], "node": []}, "unknown top-level key"),
])
def test_bad_graphs_are_rejected_with_the_reason(graph: dict, message: str) -> None:
    with pytest.raises(GraphError) as error:
        load_graph(graph)
    assert message in str(error.value)


def test_missing_executable_or_params_file_starts_nothing() -> None:
    with pytest.raises(FileNotFoundError, match="no_such_node_exe"):
        Launcher({"nodes": [node("no_such_node_exe")]}).start()
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        Launcher({"nodes": [node("camera_node", params="nope.yaml")]}).start()


def test_backoff_doubles_up_to_the_cap() -> None:
    policy = RestartPolicy(backoff_s=0.5, backoff_max_s=3.0)
    assert [policy.delay(n) for n in (1, 2, 3, 4, 5)] == [0.5, 1.0, 2.0, 3.0, 3.0]


# --- real processes --------------------------------------------------------------------------

def test_crashing_node_is_reported_and_retried_a_bounded_number_of_times() -> None:
    out = io.StringIO()
    crash = program("import sys; print('boom', flush=True); sys.exit(3)", "crasher",
                    max_restarts=2, backoff_s=0.05, backoff_max_s=0.1)
    launcher = Launcher({"nodes": [crash]}, output=out).start()
    try:
        assert launcher.wait(timeout=20) == 1
    finally:
        launcher.stop()
    status = launcher.status()["crasher"]
    assert (status.state, status.restarts, status.exit_codes) == (FAILED, 2, (3, 3, 3))
    text = out.getvalue()
    assert text.count("[crasher] boom") == 3
    assert "[launch] node 'crasher' exited with code 3; restart 1/2" in text
    assert "exited with code 3; giving up after 2 restart(s)" in text


def test_exit_zero_is_not_restarted_and_never_policy_is_respected() -> None:
    graph = {"nodes": [program("pass", "done"), program("raise SystemExit(4)", "once", restart="never")]}
    launcher = Launcher(graph, output=io.StringIO()).start()
    assert launcher.wait(timeout=20) == 1
    status = launcher.status()
    assert (status["done"].state, status["done"].exit_codes) == ("exited", (0,))
    assert (status["once"].state, status["once"].exit_codes, status["once"].restarts) == (FAILED, (4,), 0)


def test_sigkilled_ros_node_is_restarted_and_publishes_again(probe, ros_graph) -> None:
    images = probe.subscribe("/camera/image_raw", Image, transform=lambda m: m.header.stamp.sec)
    launcher = ros_graph({"nodes": [node("camera_node", "camera", backoff_s=0.1, parameters={
        "source": "test_pattern", "width": 64, "height": 48, "rate": 20.0})]})
    images.wait_for(1, timeout=30)
    first_pid = launcher.status()["camera"].pid
    os.kill(first_pid, signal.SIGKILL)
    assert launcher.wait_for_state("camera", RUNNING, timeout=20, min_restarts=1)
    status = launcher.status()["camera"]
    assert status.exit_codes == (-signal.SIGKILL,) and status.pid != first_pid
    assert launcher.wait_for_log("camera", "publishing", timeout=20)
    before = images.count
    images.wait_for(before + 3, timeout=30)  # the restarted process publishes


@pytest.fixture(params=["sigint_default", "sigint_ignored"])
def launcher_sigint(request):
    """Run the launcher with SIGINT as usual, and as a shell's background job has it: ignored, which
    every node would inherit unless the launcher gives them the default back."""
    before = signal.getsignal(signal.SIGINT)
    if request.param == "sigint_ignored":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    yield request.param
    signal.signal(signal.SIGINT, before)


def test_stop_escalates_and_leaves_no_process_behind(launcher_sigint) -> None:
    # a well-behaved node with a child, one that ignores SIGINT, one that ignores SIGINT and SIGTERM
    with_child = program("""
        import subprocess, time
        subprocess.Popen(["sleep", "300"]); print("ready", flush=True); time.sleep(300)""", "parent")
    stubborn = program("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN); print("ready", flush=True); time.sleep(300)""", "stubborn")
    deaf = program("""
        import signal, time
        for s in (signal.SIGINT, signal.SIGTERM): signal.signal(s, signal.SIG_IGN)
        print("ready", flush=True); time.sleep(300)""", "deaf")
    out = io.StringIO()
    launcher = Launcher({"nodes": [with_child, stubborn, deaf]}, output=out).start()
    for name in ("parent", "stubborn", "deaf"):
        assert launcher.wait_for_log(name, "ready", timeout=20), name
    groups = launcher.spawned_pids()
    assert len(processes_in_groups(groups)) == 4  # three nodes + the sleep child
    started = time.monotonic()
    launcher.stop(sigint_timeout_s=0.5, sigterm_timeout_s=0.5)
    # the escalation is the behaviour: ~1 s of timeouts, then SIGKILL (the nodes would sleep 300 s); 15 s
    # leaves a loaded machine room to deliver the signals and reap the processes
    assert time.monotonic() - started < 15.0
    assert processes_in_groups(groups) == []
    assert {s.state for s in launcher.status().values()} == {STOPPED}
    assert "SIGTERM to stubborn, deaf" in out.getvalue() and "SIGKILL to deaf" in out.getvalue()


def _start_cli(graph: Path, **popen) -> tuple[subprocess.Popen, "queue.Queue[str]"]:
    return start_logged([str(Path(PY).parent / "perception"), "launch", str(graph)], **popen)


def _pid_of(lines: list[str]) -> int:
    return int(next(line for line in lines if "pid=" in line).split("pid=")[1])


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_perception_launch_cli_leaves_no_orphans(tmp_path: Path, how: str) -> None:
    graph = tmp_path / "g.yaml"
    graph.write_text(yaml.safe_dump({"nodes": [program(
        "import os, time; print(f'pid={os.getpid()}', flush=True); time.sleep(300)", "sleeper")]}))
    proc, lines = _start_cli(graph)
    try:
        child = _pid_of(wait_for_line(lines, "pid=", timeout=30))
        proc.send_signal(getattr(signal, how))
        code = proc.wait(timeout=20)
        assert code == (0 if how == "SIGTERM" else -signal.SIGKILL)
        # SIGTERM: the launcher stops its nodes; SIGKILL: the kernel's parent-death signal does
        wait_until(lambda: not alive(child), 10, f"node pid {child} to end after {how} of the launcher")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_perception_launch_dry_run_prints_the_commands() -> None:
    result = subprocess.run([str(Path(PY).parent / "perception"), "launch", "camera", "--dry-run"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "[camera] " in result.stdout and "camera_node --ros-args -r __node:=camera" in result.stdout


def test_graph_env_reaches_every_node_and_node_env_wins() -> None:
    show = "import os; print('env', os.environ['ROS_DOMAIN_ID'], os.environ['ROADSENSE_X'], flush=True)"
    graph = {"env": {"ROS_DOMAIN_ID": 42, "ROADSENSE_X": "graph"},
             "nodes": [program(show, "a"), program(show, "b", env={"ROADSENSE_X": "node"})]}
    launcher = Launcher(graph, output=io.StringIO()).start()
    assert launcher.wait(timeout=20) == 0
    assert launcher.logs("a") == ["env 42 graph"] and launcher.logs("b") == ["env 42 node"]


def test_a_node_that_ran_stably_starts_its_restart_count_afresh() -> None:
    flaky = program("import time; time.sleep(0.3); raise SystemExit(5)", "flaky",
                    max_restarts=1, backoff_s=0.01, stable_s=0.2)
    launcher = Launcher({"nodes": [flaky]}, output=io.StringIO()).start()
    try:
        # with max_restarts 1 it would be given up after one restart if runs did not count as stable
        assert launcher.wait_for_state("flaky", RUNNING, timeout=20, min_restarts=3)
        assert launcher.status()["flaky"].state != FAILED
    finally:
        launcher.stop()


def test_core_modules_do_not_import_rclpy() -> None:
    code = ("import sys, perception_nodes.core.launcher, perception_nodes.core.frame_sources; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    result = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
