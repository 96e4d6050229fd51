"""What every roadsense node shares: parameters from config/ YAML, QoS, safe callbacks, main(), and
ManagedNode: the lifecycle (configure / activate / deactivate / cleanup / shutdown) of every processing node.

Parameter defaults live in config/<node>.yaml (a plain ROS params file); each parameter's type, range
and description in perception_nodes/params/ (no rclpy). A params file given with
--ros-args --params-file overrides the defaults as usual.
"""
from __future__ import annotations

import atexit
import contextlib
import functools
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterator, NoReturn, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from perception_nodes.core.diagnostics import ERROR, OK, HealthLimits, NodeHealth
from perception_nodes.core.ego_mask import EgoMask, EgoMaskSource
from perception_nodes.core.launch_dir import PARENT_PID_ENV, process_alive
from perception_nodes.core.stamp_sync import FrameGate

from perception_nodes.params.schema import Param, check_value, load_defaults

# Perception inputs: a slow node skips frames instead of building a queue.
LATEST_ONLY = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Inputs of a node that follows another's frames (follow_frames): it must still hold the frame the
# leader announces after a busy spell, so a few are queued (decoding them is cheap, processing is not).
FOLLOWED_FRAMES = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# The stamps detection_node starts on (std_msgs/Header): sgdepth_node and lane_node with
# follow_frames process exactly those frames, so the fusion gets every result for the same frames.
FRAMES_TAKEN_TOPIC = "perception/frames_taken"
# Results: small queue so a consumer that is briefly busy still gets every frame's result.
RESULTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)


def declare_parameters(node: Node, config_name: str, params: Sequence[Param], live: bool = False) -> dict[str, Any]:
    """Declare params with descriptions / ranges, defaults from config; return their values.

    live: the node applies the params not marked read_only when they are set at run time (its own
    on-set callback). Without it every param is read-only, so `ros2 param set` is refused rather than
    accepted and ignored.
    """
    defaults = load_defaults(config_name)
    values: dict[str, Any] = {}
    for param in params:
        if param.name not in defaults:
            raise ValueError(f"config/{config_name}.yaml has no default for parameter '{param.name}'")
        default = defaults[param.name]
        descriptor = ParameterDescriptor(description=param.description, read_only=param.read_only or not live)
        if param.min is not None and isinstance(default, (int, float)) and not isinstance(default, bool):
            if isinstance(default, int):
                descriptor.integer_range = [IntegerRange(
                    from_value=int(param.min), to_value=int(param.max), step=0)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(param.min), to_value=float(param.max), step=0.0)]
        value = node.declare_parameter(param.name, default, descriptor).value
        check_value(param, value)
        values[param.name] = value
    return values


DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute: every node of a robot reports on the one topic
DIAGNOSTICS_PERIOD_S = 1.0


def attach_health(node: Node, p: dict[str, Any], **info: Any) -> NodeHealth:
    """node.health (core.diagnostics.NodeHealth, limits from the diagnostics_* parameters) and its report on
    /diagnostics once a second. `info`: constant facts shown with it (weights file, back-end, ...).
    guarded() callbacks record their errors in it; subscribe_camera counts the frames in and those skipped.
    A managed node (ManagedNode) adds its lifecycle state; while not active it reports OK "<state>: not
    processing" rather than STALE (an ERROR, e.g. a failed configure, stays ERROR)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    health = NodeHealth(HealthLimits(budget_ms=float(p["diagnostics_budget_ms"]),
                                     stale_s=float(p["diagnostics_stale_s"])))
    health.info.update({key: str(value) for key, value in info.items()})
    publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
    name = node.get_fully_qualified_name()

    def publish() -> None:
        report = health.report()
        level, message, values = report.level, report.message, list(report.values)
        state = getattr(node, "lifecycle_state", None)
        if state is not None:
            values.append(("lifecycle state", state))
            if state != "active" and level != ERROR:
                level, message = OK, f"{state}: not processing"
        status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="roadsense",
                                  values=[KeyValue(key=k, value=v) for k, v in values])
        publisher.publish(DiagnosticArray(header=Header(stamp=node.get_clock().now().to_msg()), status=[status]))

    node.create_timer(DIAGNOSTICS_PERIOD_S, publish)
    node.health = health
    return health


def _health(node: Node) -> NodeHealth | None:
    return getattr(node, "health", None)


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def latency_ms(node: Node, stamp) -> float:
    """Milliseconds from a source stamp to now on the node's clock."""
    return (node.get_clock().now().nanoseconds - stamp_to_ns(stamp)) / 1e6


def _resolved(node: Node, topic: str) -> str:
    """The full topic name (namespace and remaps applied), for messages a user can act on."""
    try:
        return node.resolve_topic_name(topic)
    except Exception:  # a label that is not a valid topic name
        return topic


def guarded(topic: str) -> Callable:
    """Wrap a subscription callback: a bad message is logged with its topic and dropped; the node lives on."""

    def decorate(callback: Callable) -> Callable:
        @functools.wraps(callback)
        def wrapper(self: Node, msg: Any) -> None:
            try:
                callback(self, msg)
            except Exception as error:  # a bad message must never kill the node
                count = getattr(self, "_bad_messages", 0) + 1
                self._bad_messages = count
                if _health(self) is not None:
                    _health(self).error(f"{_resolved(self, topic)}: {type(error).__name__}: {error}")
                self.get_logger().error(
                    f"dropped message on {_resolved(self, topic)} ({type(error).__name__}: {error}); "
                    f"{count} bad message(s) so far")

        return wrapper

    return decorate


def subscribe_camera(node: Node, callback: Callable[[Image], None], follow_frames: bool) -> FrameGate | None:
    """Subscribe callback(Image) to camera/image_raw: latest-only, or with follow_frames only the frames
    detection_node announces on FRAMES_TAKEN_TOPIC (frame and announcement in either order).
    Returns the FrameGate (its `skipped` counts the frames not taken), or None without following."""
    def counted(msg: Image) -> None:
        if _health(node) is not None:
            _health(node).frame_in()
        callback(msg)

    if not follow_frames:
        node.create_subscription(Image, "camera/image_raw", counted, LATEST_ONLY)
        return None
    gate = FrameGate()
    if _health(node) is not None:
        _health(node).skipped_source = lambda: gate.skipped

    def on_image(msg: Image) -> None:
        if _health(node) is not None:
            _health(node).frame_in()
        if gate.add_frame(stamp_to_ns(msg.header.stamp), msg) is not None:
            callback(msg)

    def on_taken(header: Header) -> None:
        msg = gate.announce(stamp_to_ns(header.stamp))
        if msg is not None:
            callback(msg)

    node.create_subscription(Image, "camera/image_raw", on_image, FOLLOWED_FRAMES)
    node.create_subscription(Header, FRAMES_TAKEN_TOPIC, on_taken, RESULTS)
    return gate


def ego_mask_source(node: Node, p: dict[str, Any]) -> EgoMaskSource:
    """The node's ego mask from its ego_mask / ego_mask_frames parameters (a bad spec stops the node, named)."""
    try:
        source = EgoMaskSource(str(p["ego_mask"]), int(p["ego_mask_frames"]))
    except ValueError as error:
        raise ValueError(f"parameter 'ego_mask': {error}") from None
    node.get_logger().info(source.describe())
    return source


def update_ego_mask(node: Node, source: EgoMaskSource, image: Any) -> EgoMask | None:
    """Feed a frame to an 'auto' ego mask (logging its progress once per event); the mask to apply now."""
    line = source.update(image)
    if line:
        node.get_logger().info(line)
    return source.mask


def followed_summary(gate: FrameGate | None) -> str:
    """The close() log's note on following: "" when the node does not follow."""
    return f"; {gate.skipped} not taken by detection_node, skipped" if gate is not None else ""


class Stopwatch:
    """Wall-clock milliseconds of a block: `with Stopwatch() as sw: ...; sw.ms`."""

    def __enter__(self) -> "Stopwatch":
        self._start = time.perf_counter()
        self.ms = 0.0
        return self

    def __exit__(self, *exc: Any) -> None:
        self.ms = (time.perf_counter() - self._start) * 1e3


def remapped_node_name(argv: Sequence[str], default: str) -> str:
    """The node name a `-r __node:=NAME` remapping in argv gives, else `default`."""
    names = [a.split(":=", 1)[1] for a in argv if a.startswith(("__node:=", "__name:="))]
    return names[-1] if names else default


# --- main(): spin until a stop signal, then close() with the context still valid ----------------
SPIN_WAKE_S = 0.1  # the wait returns this often, so a signal's Python handler runs within it
PARENT_POLL_S = 0.2  # how often a node under the launcher checks that the launcher lives
TEARDOWN_S = 1.0  # longest wait for destroy_node + shutdown at a stop (_finish)


class NodeStop(BaseException):
    """Raised in the main thread by SIGINT / SIGTERM (the parent's death too), wherever it is: in the
    wait or mid-callback (an inference), so a busy node stops at once. A BaseException: @guarded
    callbacks do not swallow it."""


class _StopState:
    """Module state of the node's stop: one node per process (run_node)."""

    requested = threading.Event()  # request_stop(): the spin loop ends at its next wake-up
    stopping = False               # on the way out: further signals are ignored, close() must finish
    shield_depth = 0               # > 0 inside deferred_stop(): a signal is held until the block ends
    pending: int | None = None     # the signal held


def request_stop() -> None:
    """End run_node's spin loop from any thread (a finite source that is done), close() then runs."""
    _StopState.requested.set()


@contextlib.contextmanager
def deferred_stop() -> Iterator[None]:
    """A block a stop signal must not cut in half (one message into a file): the stop comes at its end."""
    _StopState.shield_depth += 1
    try:
        yield
    finally:
        _StopState.shield_depth -= 1
    if _StopState.shield_depth == 0 and _StopState.pending is not None:
        _StopState.stopping = True
        raise NodeStop(_StopState.pending)


def _on_stop_signal(signum: int, _frame: Any) -> None:
    if _StopState.stopping:
        return
    if _StopState.shield_depth:
        _StopState.pending = signum
        return
    _StopState.stopping = True
    raise NodeStop(signum)


def _install_stop_signals() -> None:
    # Ours, not rclpy's: rclpy's handler shuts the context down at once, and close() would then log
    # into a dead context ("Failed to publish log message to rosout").
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_stop_signal)


def _parent_gone(pid: int, was_child: bool) -> bool:
    # A dead parent's children are re-parented at once; a zombie launcher still answers kill(pid, 0).
    return (was_child and os.getppid() != pid) or not process_alive(pid)


def _watch_parent() -> None:
    """Under the launcher (PARENT_PID_ENV): stop when it is gone, even if its parent-death signal was
    lost (a node started through a wrapper, or the launcher died between fork and prctl)."""
    try:
        pid = int(os.environ.get(PARENT_PID_ENV, ""))
    except ValueError:
        return
    if pid <= 0:
        return
    was_child = os.getppid() == pid

    def watch() -> None:
        while not _parent_gone(pid, was_child):
            time.sleep(PARENT_POLL_S)
        print(f"launcher (pid {pid}) is gone: stopping", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _spin(node: Node) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # spin_once with a timeout, not spin(): a wait without one never returns to Python on an idle
    # node, and a Python signal handler runs only there
    while rclpy.ok() and not _StopState.requested.is_set() and _StopState.pending is None:
        executor.spin_once(timeout_sec=SPIN_WAKE_S)


def _tear_down(node: Node | None) -> None:
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()


def _finish(node: Node | None, label: str) -> bool:
    """close() (files are finished there), then destroy the node, then shut down: in this order the
    node's logger is valid throughout. False when close() failed.

    The ROS teardown gets TEARDOWN_S: each endpoint destroyed is announced over DDS discovery, which under
    load was seen to block for 1-2 s per endpoint (a stop must take under 2 s). Past that the process ends
    without it; peers then drop its endpoints when its lease runs out."""
    _StopState.stopping = True
    ok = True
    if node is not None:
        close = getattr(node, "close", None)
        try:
            if callable(close):
                close()
        except Exception as error:  # still destroy and shut down; the exit code says it
            print(f"[{label}] close failed: {type(error).__name__}: {error}", file=sys.stderr, flush=True)
            ok = False
    teardown = threading.Thread(target=_tear_down, args=(node,), name="ros-teardown", daemon=True)
    teardown.start()
    teardown.join(TEARDOWN_S)
    if teardown.is_alive():
        print(f"[{label}] ROS teardown still busy after {TEARDOWN_S:g} s: exiting without it",
              file=sys.stderr, flush=True)
    return ok


def _exit_now(code: int) -> NoReturn:
    """Leave without the interpreter's teardown, the node being closed: with torch loaded the teardown
    alone takes 0.7-0.9 s here (measured), half of what a stop may take. atexit handlers still run."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def run_node(node_factory: Callable[[], Node], args: Sequence[str] | None = None, name: str = "node") -> int:
    """Standard main(): init, build the node, spin until SIGINT / SIGTERM / request_stop(), close it.

    A stop signal ends the node within SPIN_WAKE_S when idle, at once when busy (NodeStop). A node that
    cannot start (missing file, bad parameter) logs why, under its (remapped) name, and exits 1; one
    whose `exit_code` attribute is set after close() exits with it. As the program's main (args None)
    this does not return: the process exits with the code.
    """
    argv = list(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    label = remapped_node_name(argv, name)
    node = None
    code = 0
    try:
        _install_stop_signals()  # in the try: a signal from here on is a stop like any other
        _watch_parent()
        node = node_factory()
        label = node.get_name()
        start = getattr(node, "start", None)  # ManagedNode: autostart's configure / activate
        if callable(start):
            start()
        _spin(node)
    except (NodeStop, KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as error:
        # Not fatal: the context was shut down (by another thread) while spin_once was building its
        # wait set, where rclpy raises RCLError instead of ExternalShutdownException; or a stop signal's
        # NodeStop was raised inside one of rclpy's C++ calls, which pybind11 turns into a RuntimeError.
        if not _StopState.stopping and (node is None or rclpy.ok()):
            print(f"[{label}] fatal: {type(error).__name__}: {error}", file=sys.stderr, flush=True)
            code = 1
    finally:
        if not _finish(node, label):
            code = 1
    code = code or int(getattr(node, "exit_code", 0) or 0)
    if args is None:
        _exit_now(code)
    return code


# --- managed (lifecycle) nodes ----------------------------------------------------------------
# Each transition's entities, in the order they are released: (Node property, Node.destroy_* method).
_ENTITY_KINDS = (("timers", "destroy_timer"), ("subscriptions", "destroy_subscription"),
                 ("publishers", "destroy_publisher"), ("services", "destroy_service"), ("clients", "destroy_client"))
FINALIZED_EXIT_S = 0.3  # a finalized node exits this long after its shutdown (the answer goes out first)


class _Built:
    """What configure() or activate() made: ROS entities, on-set callbacks, attributes set on the node."""

    def __init__(self) -> None:
        self.entities: list[tuple[str, Any]] = []  # (destroy method, entity), in creation order
        self.on_set: list[Callable] = []
        self.attributes: set[str] = set()
        self.release_due = False  # configure returned (a stop signal may cut it short), release() not yet run


class ManagedNode(LifecycleNode):
    """A roadsense managed (lifecycle) node. A subclass names its parameters and says what two transitions do:

        class MyNode(ManagedNode):
            NAME = "my_node"              # config/my_node.yaml, default node name
            SCHEMA = params.my_node       # PARAMS (with AUTOSTART_PARAMS, DIAGNOSTICS_PARAMS), LIVE
            def configure(self, p): ...   # load weights, build the pipeline; raise = the transition fails
            def activate(self, p): ...    # publishers, subscriptions (subscribe_camera), timers
            def release(self): ...        # optional, at cleanup / shutdown: non-ROS resources configure
                                          # opened (files, sockets) and the node's summary log line

    The parameters are declared and /diagnostics attached (attach_health) at construction, in every state;
    `self.describe(weights=..., backend=...)` in configure adds facts to the report. Whatever configure /
    activate create is recorded and released here, so no node repeats it: deactivate destroys activate's
    publishers / subscriptions / timers; cleanup runs release(), destroys configure's entities, removes its
    on-set parameter callbacks and deletes every attribute set since configure began (the pipeline with
    them); shutdown does what the state it comes from needs, then the process ends (exit 0).
    A failed configure (a bad weights file) logs `configure failed: <reason>`, records it on /diagnostics
    and leaves the node alive in 'unconfigured'. With `autostart` (the default) the node configures and
    activates itself in start(), which run_node calls once the node is built; a failure raises the error, so
    run_node exits 1 naming it.
    """

    NAME = "node"
    SCHEMA: Any = None

    def __init__(self) -> None:
        super().__init__(self.NAME)
        self._built: dict[str, _Built] = {}
        self._recording: str | None = None
        self._raise_failures = False
        self.failure: Exception | None = None  # the last failed transition's error
        self.p = declare_parameters(self, self.NAME, self.SCHEMA.PARAMS, live=getattr(self.SCHEMA, "LIVE", False))
        attach_health(self, self.p)
        self._base_info = dict(self.health.info)

    def start(self) -> None:
        """run_node calls this once the node exists (so a stop that comes in the middle still closes it):
        with autostart, configure and activate now; a failure raises its error."""
        if not self.p["autostart"]:
            return
        self._raise_failures = True
        try:
            for trigger in (self.trigger_configure, self.trigger_activate):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    raise self.failure or RuntimeError("lifecycle transition failed")
        finally:
            self._raise_failures = False

    # --- what a node says ---------------------------------------------------------------------
    def configure(self, p: dict[str, Any]) -> None:
        """Load weights and build the pipeline (raise to fail the transition)."""

    def activate(self, p: dict[str, Any]) -> None:
        """Create the publishers, subscriptions and timers."""

    def release(self) -> None:
        """At cleanup: close what configure opened outside ROS; log the summary."""

    def describe(self, **info: Any) -> None:
        """Facts shown on /diagnostics until cleanup (weights file, back-end, ...)."""
        self.health.info.update({key: str(value) for key, value in info.items()})

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active', 'finalized' (or a transition's label while in one)."""
        return self._state_machine.current_state[1]

    # --- bookkeeping --------------------------------------------------------------------------
    def add_on_set_parameters_callback(self, callback: Callable) -> None:
        super().add_on_set_parameters_callback(callback)
        if getattr(self, "_recording", None):
            self._built[self._recording].on_set.append(callback)

    def _build(self, phase: str, step: Callable[[dict[str, Any]], None]) -> None:
        """Run configure / activate, recording what it creates (also when it raises)."""
        before = {kind: set(getattr(self, kind)) for kind, _ in _ENTITY_KINDS}
        attributes = set(vars(self))
        built = self._built.setdefault(phase, _Built())
        self._recording = phase
        try:
            step(dict(self.p))
            built.release_due = phase == "configure"
        finally:
            self._recording = None
            built.entities += [(destroy, entity) for kind, destroy in _ENTITY_KINDS
                               for entity in getattr(self, kind) if entity not in before[kind]]
            built.attributes |= set(vars(self)) - attributes

    def _release(self, phase: str) -> None:
        built = self._built.pop(phase, None)
        if built is None:
            return
        for destroy, entity in reversed(built.entities):
            getattr(self, destroy)(entity)
        for callback in built.on_set:
            self.remove_on_set_parameters_callback(callback)
        if phase == "activate":  # its attributes (a gate, a publisher) stay until cleanup: release() may read them
            self._built.setdefault("configure", _Built()).attributes |= built.attributes
            return
        for name in built.attributes:
            self.__dict__.pop(name, None)
        self.health.info = dict(self._base_info)

    def _deactivate_now(self) -> None:
        self._release("activate")

    def _cleanup_now(self, run_release: bool = True) -> None:
        built = self._built.get("configure")
        if built is None:
            return
        try:
            if run_release and built.release_due:  # release() may read whatever configure sets
                self.release()
        finally:
            self._release("configure")

    def _failed(self, transition: str, error: Exception) -> TransitionCallbackReturn:
        self.failure = error
        self.health.error(f"{transition} failed: {type(error).__name__}: {error}")
        if not self._raise_failures:  # with autostart run_node reports it (fatal, exit 1)
            self.get_logger().error(f"{transition} failed: {type(error).__name__}: {error}")
        return TransitionCallbackReturn.FAILURE

    # --- the transitions (rclpy.lifecycle callbacks) ------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._build("configure", self.configure)
        except Exception as error:  # the node stays alive, unconfigured, the reason logged
            if _StopState.stopping:  # a stop signal, turned into a RuntimeError by a C++ call on its way
                raise NodeStop() from error
            self._deactivate_now()
            self._cleanup_now(run_release=False)
            return self._failed("configure", error)
        self.failure = None
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._build("activate", self.activate)
        except Exception as error:  # back to inactive
            if _StopState.stopping:
                raise NodeStop() from error
            self._deactivate_now()
            return self._failed("activate", error)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate_now()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate_now()
        try:
            self._cleanup_now()
        except Exception as error:  # released all the same (unconfigured); the log says what did not close
            self.get_logger().error(f"cleanup: release failed: {type(error).__name__}: {error}")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.close()
            self._deactivate_now()  # no callback runs in the moment before the process ends
            self._cleanup_now()
        except Exception as error:  # finalized all the same; the log says what did not close
            self.get_logger().error(f"shutdown: release failed: {type(error).__name__}: {error}")
        stop = threading.Timer(FINALIZED_EXIT_S, request_stop)  # nothing left to do: run_node ends
        stop.daemon = True
        stop.start()
        return super().on_shutdown(state)

    def close(self) -> None:
        """run_node's stop: release() (the summary line, files), once. The ROS entities go with the node
        (run_node's bounded teardown): destroying them one by one here could hold the stop up."""
        built = self._built.get("configure")
        if built is not None and built.release_due:
            built.release_due = False  # a later cleanup does not run it again
            self.release()
