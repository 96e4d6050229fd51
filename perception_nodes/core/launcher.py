"""Process supervisor for roadsense node graphs (launch / launch_ros are not in the ROS wheels).

Each node of a YAML graph runs as its own process, in its own process group, as

    <executable> <args...> --ros-args -r __node:=<name> -r __ns:=<namespace>
        --params-file <file>... -r <from>:=<to>...

Every output line of a node is prefixed with ``[<name>]``. A node that crashes is
reported with its exit code (or signal) and restarted with exponential back-off,
a bounded number of times. ``stop()`` (Ctrl-C / SIGTERM in ``perception launch``)
sends SIGINT to each process group, then SIGTERM, then SIGKILL after timeouts.
A launcher that dies without stop() (SIGKILL) leaves nothing behind: each node gets SIGTERM as
its parent-death signal and watches the launcher's pid itself (PARENT_PID_ENV, see run_node), and
the temporary params folder is removed by its janitor (core/launch_dir.py); a starting launcher
also removes the folders of launchers that are gone.

Managed (lifecycle) nodes: given a lifecycle client (``Launcher(graph, lifecycle=client)``, e.g.
nodes/lifecycle_client.LifecycleClient, which `perception launch` passes) and a graph with ``lifecycle: true``
(the default), the managed nodes start with ``-p autostart:=false`` and ``bring_up()`` configures each in graph
order, then activates each, reporting every transition; a failed one is reported with the node's reason and
bring_up() returns False. ``stop()`` first deactivates, then shuts down the managed nodes in reverse order
(a finalized node exits by itself), then signals what is left. A managed node that crashes is restarted with
autostart (it configures and activates itself: the rest of the graph is up). Without a client every node
starts as a plain node (autostart), as the tests' and `perception run`'s launchers do.

Graph schema (all keys but ``nodes`` / ``name`` / ``executable`` optional)::

    env:                          # environment for every node (values become strings)
      ROS_DOMAIN_ID: 7
    lifecycle: true               # drive the managed nodes' transitions (when the launcher has a client)
    defaults:                     # restart policy for every node (a node may override each key)
      restart: on-failure         # on-failure | always | never
      max_restarts: 3             # consecutive restarts before the node is given up (FAILED)
      backoff_s: 0.5              # delay before the first restart, doubled each time ...
      backoff_max_s: 8.0          # ... up to this
      stable_s: 30.0              # a node that ran this long before it crashed starts its count afresh
    nodes:
      - name: camera              # ROS node name, unique in the graph, also the log prefix
        executable: camera_node   # console script (venv bin/ first, then PATH) or a path
        params: camera_node.yaml  # params file(s) relative to config/ (or absolute): str or list
        parameters: {rate: 30.0}  # inline overrides, written to a temporary params file ("/**" section)
        namespace: /              # -r __ns:=...
        remaps: {/camera/image_raw: /cam0/image_raw}
        args: []                  # extra program arguments, placed before --ros-args
        env: {}                   # this node's environment on top of the graph's
        ros_args: true            # false: a plain program, nothing is appended
        lifecycle: true           # a managed node (default: the roadsense nodes of MANAGED_EXECUTABLES)

Core library: no rclpy here, only subprocess / threads.
"""
from __future__ import annotations

import ctypes
import functools
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, TextIO

import yaml

from perception_nodes.core.launch_dir import PARENT_PID_ENV, LaunchDir, remove_stale

RESTART_POLICIES = ("on-failure", "always", "never")
NODE_KEYS = {"name", "executable", "params", "parameters", "namespace", "remaps", "args", "env",
             "ros_args", "lifecycle", "restart", "max_restarts", "backoff_s", "backoff_max_s", "stable_s"}
POLICY_KEYS = {"restart", "max_restarts", "backoff_s", "backoff_max_s", "stable_s"}
LOG_LINES_KEPT = 2000
# The roadsense nodes that are managed (nodes/common.ManagedNode); a graph node may say `lifecycle:` itself.
MANAGED_EXECUTABLES = ("camera_node", "sgdepth_node", "lane_node", "detection_node", "distance_node", "gui_node")
AUTOSTART_OFF = ["-p", "autostart:=false"]
LIFECYCLE_READY_S = 120.0   # longest wait for a started node's lifecycle services
TRANSITION_S = 600.0        # longest configure / activate (loading weights, a first ONNX export)
STOP_TRANSITION_S = 5.0     # longest deactivate / shutdown while stopping (then the signals)
REASON_WAIT_S = 2.0         # how long a failed transition's reason may take to reach the node's log
# Each lifecycle transition (lifecycle_msgs/Transition label) and the primary state it leads to.
GOALS = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
         "shutdown": "finalized"}

# Node states
PENDING, RUNNING, RESTARTING, EXITED, FAILED, STOPPED = (
    "pending", "running", "restarting", "exited", "failed", "stopped")
FINAL_STATES = (EXITED, FAILED, STOPPED)


class GraphError(ValueError):
    """A graph file that does not follow the schema."""


@dataclass(frozen=True)
class RestartPolicy:
    restart: str = "on-failure"
    max_restarts: int = 3
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    stable_s: float = 30.0

    def delay(self, attempt: int) -> float:
        """Back-off before consecutive restart number `attempt` (1-based)."""
        return min(self.backoff_s * 2 ** (attempt - 1), self.backoff_max_s)

    def wants_restart(self, code: int) -> bool:
        return self.restart == "always" or (self.restart == "on-failure" and code != 0)


@dataclass(frozen=True)
class NodeSpec:
    name: str
    executable: str
    params: tuple[str, ...] = ()
    parameters: dict[str, Any] = field(default_factory=dict)
    namespace: str = "/"
    remaps: dict[str, str] = field(default_factory=dict)
    args: tuple[str, ...] = ()
    env: dict[str, str] = field(default_factory=dict)
    ros_args: bool = True
    managed: bool = False
    policy: RestartPolicy = RestartPolicy()

    @property
    def fqn(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"


@dataclass
class Graph:
    nodes: list[NodeSpec]
    env: dict[str, str] = field(default_factory=dict)
    source: str = "<dict>"
    lifecycle: bool = True

    def with_env(self, **env: Any) -> "Graph":
        """A copy with more graph-wide environment (e.g. ROS_DOMAIN_ID for a test)."""
        return Graph(self.nodes, {**self.env, **_str_env(env)}, self.source, self.lifecycle)


@dataclass(frozen=True)
class NodeStatus:
    """Snapshot of one supervised node."""

    name: str
    state: str
    pid: int | None
    restarts: int            # total restarts since start()
    exit_codes: tuple[int, ...]  # every exit seen, oldest first (negative: killed by that signal)


def _str_env(env: dict[str, Any] | None) -> dict[str, str]:
    return {str(k): str(v) for k, v in (env or {}).items()}


def _as_tuple(value: Any, what: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, (str, Path)):
        return (str(value),)
    if isinstance(value, (list, tuple)):
        return tuple(str(v) for v in value)
    raise GraphError(f"{what} must be a string or a list, got {type(value).__name__}")


def _parse_policy(data: dict[str, Any], base: RestartPolicy, where: str) -> RestartPolicy:
    fields = {k: data[k] for k in POLICY_KEYS if k in data}
    policy = replace(base, **fields)
    if policy.restart not in RESTART_POLICIES:
        raise GraphError(f"{where}: restart must be one of {RESTART_POLICIES}, got '{policy.restart}'")
    if policy.max_restarts < 0 or policy.backoff_s < 0 or policy.backoff_max_s < 0:
        raise GraphError(f"{where}: max_restarts / backoff_s / backoff_max_s must be >= 0")
    return policy


def _parse_node(data: Any, index: int, defaults: RestartPolicy) -> NodeSpec:
    where = f"nodes[{index}]"
    if not isinstance(data, dict):
        raise GraphError(f"{where} must be a mapping")
    unknown = set(data) - NODE_KEYS
    if unknown:
        raise GraphError(f"{where}: unknown key(s) {sorted(unknown)} (known: {sorted(NODE_KEYS)})")
    for key in ("name", "executable"):
        if not data.get(key):
            raise GraphError(f"{where}: '{key}' is required")
    namespace = str(data.get("namespace") or "/")
    if not namespace.startswith("/"):
        namespace = "/" + namespace
    return NodeSpec(
        name=str(data["name"]), executable=str(data["executable"]),
        params=_as_tuple(data.get("params"), f"{where}.params"),
        parameters=dict(data.get("parameters") or {}), namespace=namespace,
        remaps={str(k): str(v) for k, v in (data.get("remaps") or {}).items()},
        args=_as_tuple(data.get("args"), f"{where}.args"), env=_str_env(data.get("env")),
        ros_args=bool(data.get("ros_args", True)),
        managed=bool(data.get("lifecycle", Path(str(data["executable"])).name in MANAGED_EXECUTABLES))
        and bool(data.get("ros_args", True)),
        policy=_parse_policy(data, defaults, f"{where} ({data['name']})"))


def parse_graph(data: dict[str, Any], source: str = "<dict>") -> Graph:
    """Validate a graph mapping (the YAML schema above) into a Graph."""
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list) or not data["nodes"]:
        raise GraphError(f"{source}: a graph needs a non-empty 'nodes' list")
    unknown = set(data) - {"env", "defaults", "nodes", "lifecycle"}
    if unknown:
        raise GraphError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    defaults = _parse_policy(data.get("defaults") or {}, RestartPolicy(), f"{source}: defaults")
    nodes = [_parse_node(node, i, defaults) for i, node in enumerate(data["nodes"])]
    names = [n.fqn for n in nodes]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise GraphError(f"{source}: duplicate node name(s) {duplicates}")
    return Graph(nodes, _str_env(data.get("env")), source, bool(data.get("lifecycle", True)))


def load_graph(graph: Graph | dict[str, Any] | str | Path) -> Graph:
    """A Graph from a Graph, a mapping, a YAML file path, or YAML text."""
    if isinstance(graph, Graph):
        return graph
    if isinstance(graph, dict):
        return parse_graph(graph)
    text, source = str(graph), "<yaml>"
    if isinstance(graph, Path) or "\n" not in text and text.endswith((".yaml", ".yml")):
        path = Path(graph)
        if not path.is_file():
            raise FileNotFoundError(f"graph file {path} does not exist")
        text, source = path.read_text(), str(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise GraphError(f"{source}: not valid YAML: {error}") from None
    return parse_graph(data, source)


def resolve_executable(name: str) -> str:
    """A console script from the running interpreter's bin/ (the venv), then PATH; or a path."""
    if os.sep in name:
        if not os.access(name, os.X_OK):
            raise FileNotFoundError(f"executable {name} does not exist or is not executable")
        return name
    candidate = Path(sys.executable).parent / name
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"executable '{name}' not found in {candidate.parent} or on PATH")
    return found


def _params_file_keys(path: Path) -> set[str]:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise GraphError(f"params file {path} is not valid YAML: {error}") from None
    return set(data) if isinstance(data, dict) else set()


def _section_applies(keys: Iterable[str], spec: NodeSpec) -> bool:
    names = {spec.name, spec.fqn, spec.fqn.lstrip("/")}
    return any("*" in key or key in names for key in keys)


_PR_SET_PDEATHSIG = 1
try:
    _LIBC = ctypes.CDLL("libc.so.6", use_errno=True)
except OSError:  # not glibc Linux: no parent-death signal, stop() still cleans up
    _LIBC = None


def _child_setup(launcher_pid: int) -> None:
    # A launcher started in the background by a shell (`perception run &`, a CI script) inherits
    # SIGINT ignored, and so would every node: stop()'s SIGINT, the graceful step in which nodes
    # flush their files, would be lost. Each node gets the default disposition back.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    # If the supervising thread dies without stop() (launcher SIGKILLed), the kernel sends
    # SIGTERM to the node, so a hard-killed launcher leaves no orphan behind.
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != launcher_pid:  # it died between the fork and the prctl: no signal will come
        os._exit(1)


def _without(argv: list[str], part: list[str]) -> list[str]:
    """argv with the first occurrence of the sequence `part` removed."""
    for i in range(len(argv) - len(part) + 1):
        if argv[i:i + len(part)] == part:
            return argv[:i] + argv[i + len(part):]
    return list(argv)


def _signal_group(pid: int, sig: int) -> bool:
    """Send sig to the process group led by pid; False when the group is gone."""
    try:
        os.killpg(pid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


class _Supervisor:
    """One node: spawn, pump its output, restart on crash, stop on request."""

    def __init__(self, spec: NodeSpec, command: list[str], env: dict[str, str],
                 emit: Callable[[str, str], None], restart_command: list[str] | None = None) -> None:
        self.spec = spec
        self.command = command
        self.restart_command = restart_command or command  # a managed node restarts with autostart
        self.env = env
        self._emit = emit
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._changed = threading.Condition(self._lock)
        self.proc: subprocess.Popen | None = None
        self.state = PENDING
        self.restarts = 0
        self.exit_codes: list[int] = []
        self.pids: list[int] = []  # every process this node has had, oldest first
        self.lines: deque[str] = deque(maxlen=LOG_LINES_KEPT)
        self.line_count = 0
        self.thread = threading.Thread(target=self._run, name=f"supervise-{spec.name}", daemon=True)

    # --- called from the Launcher -------------------------------------------------
    def status(self) -> NodeStatus:
        with self._lock:
            pid = self.proc.pid if self.proc is not None and self.state == RUNNING else None
            return NodeStatus(self.spec.name, self.state, pid, self.restarts, tuple(self.exit_codes))

    def begin_stop(self) -> None:
        with self._lock:
            self._stopping.set()
            self._changed.notify_all()

    def signal(self, sig: int) -> bool:
        """Signal the running process group; False when nothing is running."""
        with self._lock:
            proc = self.proc
        if proc is None or proc.poll() is not None:
            return False
        return _signal_group(proc.pid, sig)

    def wait_for(self, predicate: Callable[["_Supervisor"], bool], timeout: float | None) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: predicate(self), timeout)

    # --- the supervising thread ---------------------------------------------------
    def _set_state(self, state: str) -> None:
        with self._changed:
            self.state = state
            self._changed.notify_all()

    def _spawn(self) -> subprocess.Popen | None:
        with self._changed:
            if self._stopping.is_set():
                return None
            self.proc = subprocess.Popen(
                self.restart_command if self.pids else self.command, env=self.env, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=functools.partial(_child_setup, os.getpid()))
            self.pids.append(self.proc.pid)
            self.state = RUNNING
            self._changed.notify_all()
            return self.proc

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for raw in iter(proc.stdout.readline, b""):
            line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
            with self._changed:
                self.lines.append(line)
                self.line_count += 1
                self._changed.notify_all()
            self._emit(self.spec.name, line)
        proc.stdout.close()

    def _run(self) -> None:
        consecutive = 0
        while True:
            try:
                proc = self._spawn()
            except OSError as error:
                self._emit("launch", f"node '{self.spec.name}' cannot start: {error}")
                self._set_state(FAILED)
                return
            if proc is None:
                self._set_state(STOPPED)
                return
            started = time.monotonic()
            pump = threading.Thread(target=self._pump, args=(proc,), daemon=True)
            pump.start()
            code = proc.wait()
            _signal_group(proc.pid, signal.SIGKILL)  # leftovers the node started must not outlive it
            pump.join(timeout=2.0)
            with self._changed:
                self.exit_codes.append(code)
            if self._stopping.is_set():
                self._set_state(STOPPED)
                return
            if time.monotonic() - started >= self.spec.policy.stable_s:
                consecutive = 0
            if not self._after_exit(code, consecutive):
                return
            consecutive += 1

    def _after_exit(self, code: int, consecutive: int) -> bool:
        """Report an exit; wait out the back-off. True when the node should be started again."""
        policy, name = self.spec.policy, self.spec.name
        if not policy.wants_restart(code):
            self._emit("launch", f"node '{name}' {describe_exit(code)}")
            self._set_state(EXITED if code == 0 else FAILED)
            return False
        if consecutive >= policy.max_restarts:
            self._emit("launch", f"node '{name}' {describe_exit(code)}; giving up after "
                                 f"{consecutive} restart(s) (max_restarts {policy.max_restarts})")
            self._set_state(FAILED)
            return False
        delay = policy.delay(consecutive + 1)
        self._emit("launch", f"node '{name}' {describe_exit(code)}; restart "
                             f"{consecutive + 1}/{policy.max_restarts} in {delay:.2g} s")
        self._set_state(RESTARTING)
        if self._stopping.wait(delay):
            self._set_state(STOPPED)
            return False
        with self._changed:
            self.restarts += 1
        return True


class Launcher:
    """Run a graph: ``Launcher(graph).start()``, ``.status()``, ``.wait()``, ``.stop()``.

    `output` receives the prefixed log lines (default: the current sys.stdout, looked up
    per line so pytest's capture sees them); `env` is laid over the graph's env.
    `lifecycle`: a factory of a lifecycle client (get_state / change_state / wait_ready, e.g.
    nodes/lifecycle_client.LifecycleClient), called once by bring_up(): the managed nodes are then started
    unconfigured and driven by bring_up() and stop(); None: every node starts as a plain node.
    """

    def __init__(self, graph: Graph | dict[str, Any] | str | Path, *, env: dict[str, Any] | None = None,
                 output: TextIO | None = None, config_root: Path | None = None,
                 lifecycle: Callable[[], Any] | None = None, transition_timeout_s: float = TRANSITION_S) -> None:
        self.graph = load_graph(graph)
        self._env = _str_env(env)
        self._output = output
        self._config_root = config_root
        self._write_lock = threading.Lock()
        self._tmpdir: LaunchDir | None = None
        self._sups: dict[str, _Supervisor] = {}
        self.warnings: list[str] = []
        self._lifecycle_factory = lifecycle
        self._client: Any = None
        self._transition_timeout_s = transition_timeout_s
        self._reached: set[str] = set()  # fqn of the managed nodes whose lifecycle services answered

    # --- building the commands ----------------------------------------------------
    def _config_dir(self) -> Path:
        if self._config_root is None:
            from perception_nodes.paths import config_dir

            self._config_root = config_dir()
        return self._config_root

    def _params_path(self, name: str) -> Path:
        path = Path(name)
        path = path if path.is_absolute() else self._config_dir() / path
        if not path.is_file():
            raise FileNotFoundError(f"params file {path} does not exist")
        return path

    def _inline_params(self, spec: NodeSpec) -> Path:
        if self._tmpdir is None:
            self._tmpdir = LaunchDir()
        path = self._tmpdir.path / f"{spec.fqn.strip('/').replace('/', '__')}.yaml"
        path.write_text(yaml.safe_dump({"/**": {"ros__parameters": spec.parameters}}))
        return path

    def command(self, spec: NodeSpec) -> list[str]:
        """The argv that starts one node (its params files checked to exist)."""
        argv = [resolve_executable(spec.executable), *spec.args]
        if not spec.ros_args:
            return argv
        argv += ["--ros-args", "-r", f"__node:={spec.name}", "-r", f"__ns:={spec.namespace}"]
        for name in spec.params:
            path = self._params_path(name)
            if not _section_applies(_params_file_keys(path), spec):
                self.warnings.append(f"params file {path} has no section for node '{spec.fqn}' "
                                     f"(use '/**:' or '{spec.name}:'); it will not apply")
            argv += ["--params-file", str(path)]
        if spec.parameters:
            argv += ["--params-file", str(self._inline_params(spec))]
        if spec.fqn in {m.fqn for m in self.managed()}:
            argv += AUTOSTART_OFF  # bring_up() drives it
        for source, target in spec.remaps.items():
            argv += ["-r", f"{source}:={target}"]
        return argv

    def _node_env(self, spec: NodeSpec) -> dict[str, str]:
        env = {**os.environ, **self.graph.env, **self._env, **spec.env}
        env.setdefault("PYTHONUNBUFFERED", "1")  # log lines arrive as they are written
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        env[PARENT_PID_ENV] = str(os.getpid())  # run_node stops when this process is gone
        return env

    # --- lifecycle ----------------------------------------------------------------
    def emit(self, prefix: str, line: str) -> None:
        out = self._output or sys.stdout
        with self._write_lock:
            try:
                out.write(f"[{prefix}] {line}\n")
                out.flush()
            except (ValueError, OSError):  # output closed (interpreter exit): drop the line
                pass

    def start(self) -> "Launcher":
        """Start every node. Raises (and starts nothing) if an executable or params file is missing."""
        if self._sups:
            raise RuntimeError("launcher already started")
        for folder in remove_stale():
            self.emit("launch", f"removed {folder}, left behind by a launcher that is gone")
        commands = {spec.name: self.command(spec) for spec in self.graph.nodes}
        if self._tmpdir is not None:
            self._tmpdir.guard()  # removed even if this process is SIGKILLed
        for warning in self.warnings:
            self.emit("launch", f"warning: {warning}")
        for spec in self.graph.nodes:
            command = commands[spec.name]
            sup = _Supervisor(spec, command, self._node_env(spec), self.emit, _without(command, AUTOSTART_OFF))
            self._sups[spec.name] = sup
        for sup in self._sups.values():
            sup.thread.start()
        return self

    def stop(self, sigint_timeout_s: float = 5.0, sigterm_timeout_s: float = 3.0) -> None:
        """Deactivate, then shut down the managed nodes (reverse graph order); then SIGINT each node's
        group, then SIGTERM, then SIGKILL; wait for all supervisors."""
        sups = list(self._sups.values())
        for sup in sups:
            sup.begin_stop()  # a node that ends now (a finalized one) is not restarted
        self._bring_down()
        for sig, timeout in ((signal.SIGINT, sigint_timeout_s), (signal.SIGTERM, sigterm_timeout_s),
                             (signal.SIGKILL, 5.0)):
            signalled = [sup for sup in sups if sup.signal(sig)]
            if sig != signal.SIGINT and signalled:
                self.emit("launch", f"{signal.Signals(sig).name} to " + ", ".join(s.spec.name for s in signalled))
            deadline = time.monotonic() + timeout
            for sup in sups:
                sup.thread.join(max(0.0, deadline - time.monotonic()))
            if not any(sup.thread.is_alive() for sup in sups):
                break
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
        if self._client is not None:
            self._client.close()
            self._client = None

    # --- managed nodes: the lifecycle transitions ---------------------------------
    def managed(self) -> list[NodeSpec]:
        """The nodes this launcher drives through their transitions, in graph order (none without a client
        or with `lifecycle: false`)."""
        if self._lifecycle_factory is None or not self.graph.lifecycle:
            return []
        return [spec for spec in self.graph.nodes if spec.managed]

    def bring_up(self, stop: threading.Event | None = None) -> bool:
        """Configure every managed node in graph order, then activate each, reporting each transition.
        False, reported with the node's reason, when one fails, a node dies or `stop` is set; stop() then
        brings down, in reverse order, what came up."""
        managed = self.managed()
        if not managed:
            return True
        if self._client is None:
            self._client = self._lifecycle_factory()
        for transition in ("configure", "activate"):
            for spec in managed:
                if (stop is not None and stop.is_set()) or not self._transition(spec, transition, stop):
                    return False
        self.emit("launch", f"lifecycle: {len(managed)} managed node(s) active")
        return True

    def _bring_down(self) -> None:
        if self._client is None:
            return
        down = [spec for spec in reversed(self.managed()) if spec.fqn in self._reached]
        for transition in ("deactivate", "shutdown"):
            for spec in down:
                sup = self._sups[spec.name]
                if sup.status().state != RUNNING:
                    continue
                state = self._client.get_state(spec.fqn, STOP_TRANSITION_S, lambda: sup.status().state == RUNNING)
                if state == "active" or (transition == "shutdown" and state in ("unconfigured", "inactive")):
                    self._transition(spec, transition, timeout=STOP_TRANSITION_S)
        for spec in down:  # a finalized node exits by itself: give it the moment it takes
            self._sups[spec.name].wait_for(lambda s: s.state != RUNNING, 2.0)

    def _transition(self, spec: NodeSpec, transition: str, stop: threading.Event | None = None,
                    timeout: float | None = None) -> bool:
        """One transition of one node, reported: `lifecycle: NAME TRANSITION -> STATE (T s)` or why not."""
        sup, name = self._sups[spec.name], spec.name
        timeout = self._transition_timeout_s if timeout is None else timeout

        def alive() -> bool:
            return sup.status().state == RUNNING and not (stop is not None and stop.is_set())

        if spec.fqn not in self._reached:
            if not self._client.wait_ready(spec.fqn, LIFECYCLE_READY_S, alive):
                self.emit("launch", f"lifecycle: {name} {transition} not possible: {self._why_not(sup, stop)}")
                return False
            self._reached.add(spec.fqn)
        mark, started = sup.line_count, time.monotonic()

        def waiting() -> bool:  # a failure it logged ends the wait: its answer may have been lost
            return alive() and not self._logged_failure(sup, mark, transition)

        done = self._client.change_state(spec.fqn, transition, timeout, waiting)
        took = time.monotonic() - started
        exited = sup.status().exit_codes
        if done is None and transition == "shutdown" and not alive() and exited and exited[-1] == 0:
            done = True  # it finalized and exited before its answer reached us
        if done is None and alive() and self._logged_failure(sup, mark, transition):
            done = False
        if done:
            self.emit("launch", f"lifecycle: {name} {transition} -> {GOALS[transition]} ({took:.1f} s)")
            return True
        if done is None:
            why = f"no answer within {timeout:g} s" if alive() else self._why_not(sup, stop)
            self.emit("launch", f"lifecycle: {name} {transition} FAILED: {why}")
            return False
        state = self._client.get_state(spec.fqn, STOP_TRANSITION_S, alive) or "unknown"
        self.emit("launch", f"lifecycle: {name} {transition} FAILED (now {state}): "
                            f"{self._reason(sup, mark, transition)}")
        return False

    @staticmethod
    def _why_not(sup: _Supervisor, stop: threading.Event | None) -> str:
        if stop is not None and stop.is_set():
            return "interrupted"
        status = sup.status()
        if status.state == RUNNING:
            return f"its lifecycle services did not come up within {LIFECYCLE_READY_S:g} s"
        last = sup.lines[-1] if sup.lines else ""
        exit_text = describe_exit(status.exit_codes[-1]) if status.exit_codes else f"is {status.state}"
        return f"the node {exit_text}" + (f" ({last.strip()})" if last else "")

    @staticmethod
    def _failure_lines(sup: _Supervisor, mark: int, transition: str) -> list[str]:
        """The `<transition> failed: <reason>` lines the node logged (nodes/common.ManagedNode) since line `mark`
        (call with sup._lock held)."""
        fresh = list(sup.lines)[-(sup.line_count - mark):] if sup.line_count > mark else []
        return [line for line in fresh if f"{transition} failed: " in line]

    def _logged_failure(self, sup: _Supervisor, mark: int, transition: str) -> bool:
        with sup._lock:
            return bool(self._failure_lines(sup, mark, transition))

    def _reason(self, sup: _Supervisor, mark: int, transition: str) -> str:
        """The reason of the node's last `<transition> failed: <reason>` line since `mark`."""
        sup.wait_for(lambda s: bool(self._failure_lines(s, mark, transition)), REASON_WAIT_S)
        with sup._lock:
            lines = self._failure_lines(sup, mark, transition)
        return lines[-1].split(f"{transition} failed: ", 1)[1].strip() if lines else "the node gave no reason"

    def wait(self, timeout: float | None = None) -> int | None:
        """Block until every node has ended; 0 when none FAILED, else 1; None on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        for sup in self._sups.values():
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not sup.wait_for(lambda s: s.state in FINAL_STATES, left):
                return None
        return 1 if any(s.state == FAILED for s in self._sups.values()) else 0

    def __enter__(self) -> "Launcher":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # --- inspection (tests, perception run) ---------------------------------------
    def status(self) -> dict[str, NodeStatus]:
        return {name: sup.status() for name, sup in self._sups.items()}

    def pids(self) -> list[int]:
        """Pids of the node processes running now."""
        return [s.pid for s in self.status().values() if s.pid is not None]

    def spawned_pids(self) -> list[int]:
        """Every pid (= process group id) any node has had since start()."""
        return [pid for sup in self._sups.values() for pid in list(sup.pids)]

    def logs(self, name: str) -> list[str]:
        """The last lines a node printed (all its runs), oldest first."""
        sup = self._sups[name]
        with sup._lock:
            return list(sup.lines)

    def wait_for_state(self, name: str, states: str | Iterable[str], timeout: float,
                       min_restarts: int = 0) -> bool:
        """True once node `name` is in one of `states` with at least `min_restarts` restarts."""
        wanted = (states,) if isinstance(states, str) else tuple(states)
        return self._sups[name].wait_for(
            lambda s: s.state in wanted and s.restarts >= min_restarts, timeout)

    def wait_for_log(self, name: str, text: str, timeout: float) -> bool:
        """True once a line of node `name` contains `text`."""
        return self._sups[name].wait_for(lambda s: any(text in line for line in s.lines), timeout)
