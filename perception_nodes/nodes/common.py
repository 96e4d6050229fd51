"""What every roadsense node shares: parameters from config/ YAML, QoS, safe callbacks, main().

Parameter defaults live in config/<node>.yaml (a plain ROS params file); the code
declares each parameter's description and range. A params file given with
--ros-args --params-file overrides the defaults as usual.
"""
from __future__ import annotations

import functools
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from perception_nodes.core.ego_mask import EgoMask, EgoMaskSource
from perception_nodes.core.stamp_sync import FrameGate
from perception_nodes.paths import config_dir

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


@dataclass(frozen=True)
class Param:
    """Declaration of one parameter; its default comes from config/<node>.yaml."""

    name: str
    description: str
    min: float | None = None
    max: float | None = None
    read_only: bool = False


# The ego vehicle's hood / dashboard (perception_nodes.core.ego_mask): every node that reads images or boxes
# declares these (their defaults are in its config/<node>.yaml).
EGO_MASK_PARAM = Param("ego_mask", "the car's own hood / dashboard in the frame: no detection, lane point or distance "
                       "from it. '' = off | band:F (bottom fraction) | polygon:x1,y1,x2,y2,... (image fractions) | "
                       "calibration:PATH (the ego_mask: key of a camera_info YAML) | auto (estimated from the first "
                       "frames that move; logged as a polygon to paste here)", read_only=True)
EGO_MASK_FRAMES_PARAM = Param("ego_mask_frames", "ego_mask auto: frames the estimate is made from", 2, 10000,
                              read_only=True)


def load_defaults(node_name: str, config_file: Path | None = None) -> dict[str, Any]:
    path = config_file or config_dir() / f"{node_name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"parameter defaults file {path} is missing")
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return dict(data[node_name]["ros__parameters"])
    except (KeyError, TypeError):
        raise ValueError(f"{path}: expected '{node_name}: ros__parameters: {{...}}'") from None


def defaults_with_flags(node_name: str, args: Any) -> dict[str, Any]:
    """The node's config/ defaults, each replaced by the CLI flag of the same name where one was given
    (a flag left at None keeps the YAML value)."""
    params = load_defaults(node_name)
    for key in params:
        value = getattr(args, key, None)
        if value is not None:
            params[key] = value
    return params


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
        if param.min is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
            if not param.min <= value <= param.max:
                raise ValueError(f"parameter '{param.name}' = {value} is outside [{param.min}, {param.max}]")
        values[param.name] = value
    return values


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
                self.get_logger().error(
                    f"dropped message on {_resolved(self, topic)} ({type(error).__name__}: {error}); "
                    f"{count} bad message(s) so far")

        return wrapper

    return decorate


def subscribe_camera(node: Node, callback: Callable[[Image], None], follow_frames: bool) -> FrameGate | None:
    """Subscribe callback(Image) to camera/image_raw: latest-only, or with follow_frames only the frames
    detection_node announces on FRAMES_TAKEN_TOPIC (frame and announcement in either order).
    Returns the FrameGate (its `skipped` counts the frames not taken), or None without following."""
    if not follow_frames:
        node.create_subscription(Image, "camera/image_raw", callback, LATEST_ONLY)
        return None
    gate = FrameGate()

    def on_image(msg: Image) -> None:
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


def run_node(node_factory: Callable[[], Node], args: Sequence[str] | None = None, name: str = "node") -> int:
    """Standard main(): init, build the node, spin until Ctrl-C / SIGTERM, shut down cleanly.

    A node that cannot start (missing file, bad parameter) logs why, under its (remapped) name, and exits 1.
    """
    argv = list(sys.argv if args is None else args)
    rclpy.init(args=argv)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    node = None
    code = 0
    try:
        node = node_factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as error:
        # Not fatal: another thread shut the context down (bag_player when done) while spin() was
        # building its wait set, where rclpy raises RCLError instead of ExternalShutdownException.
        shut_down_mid_spin = node is not None and not rclpy.ok()
        if not shut_down_mid_spin:
            label = node.get_name() if node is not None else remapped_node_name(argv, name)
            print(f"[{label}] fatal: {type(error).__name__}: {error}", file=sys.stderr, flush=True)
            code = 1
    finally:
        # A second Ctrl-C must not interrupt close() (e.g. finishing an MP4 or a bag).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
