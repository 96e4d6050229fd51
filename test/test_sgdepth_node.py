"""sgdepth_node as a real process: synthetic frames in, DepthSegmentation out with the source stamps;
a bad message is dropped and the node lives on; a missing / mismatched weights file stops it, named."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from harness import node
from perception_msgs.msg import DepthSegmentation
from perception_nodes.core.image_codec import image_to_numpy, numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns

SOURCE_SIZE = (640, 360)


@pytest.fixture
def tiny_weights(tiny_sgdepth_weights: Path) -> Path:
    """A random slim network in our format: the node's mechanics, not the bundled weights' accuracy."""
    return tiny_sgdepth_weights


def synthetic_frames(n: int) -> list[np.ndarray]:
    try:
        from perception_nodes.synth import CameraModel, render_scene
    except ImportError:
        pytest.skip("perception_nodes.synth is not available in this checkout")
    camera = CameraModel().scaled(*SOURCE_SIZE)
    return [render_scene(2_000_000 + i, camera=camera).image for i in range(n)]


def summary(msg: DepthSegmentation) -> dict:
    depth = image_to_numpy(msg.depth)
    return {"stamp": stamp_to_ns(msg.header.stamp), "frame_id": msg.header.frame_id,
            "depth": (msg.depth.encoding, msg.depth.width, msg.depth.height, stamp_to_ns(msg.depth.header.stamp)),
            "ids": (msg.class_ids.encoding, msg.class_ids.width, msg.class_ids.height),
            "depth_finite_positive": bool(np.all(np.isfinite(depth)) and depth.min() > 0),
            "scale_method": msg.scale_method, "scale_factor": msg.scale_factor, "ms": msg.processing_ms,
            "road_points": len(msg.road_polygon.points)}


def sgdepth_graph(weights: Path | str, **extra) -> dict:
    params = {"weights": str(weights), "input_width": 160, "input_height": 96, **extra}
    return {"nodes": [node("sgdepth_node", "sgdepth", parameters=params, restart="never")]}


def send(pub, image: np.ndarray | Image, stamp_ns: int) -> None:
    header = Header(stamp=ns_to_stamp(stamp_ns), frame_id="camera")
    msg = image if isinstance(image, Image) else numpy_to_image(image, "bgr8", header)
    msg.header = header
    pub.publish(msg)


def test_frames_in_depth_seg_out_with_source_stamps(probe, ros_graph, tiny_weights: Path) -> None:
    frames = synthetic_frames(3)
    results = probe.subscribe("/perception/depth_seg", DepthSegmentation, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph(sgdepth_graph(tiny_weights, scale_method="fixed"))
    probe.wait_for_subscribers(pub, timeout=60)
    stamps = [1_700_000_000_000_000_000 + i * 100_000_000 for i in range(len(frames))]
    for i, (frame, stamp) in enumerate(zip(frames, stamps)):
        send(pub, frame, stamp)  # lockstep: the input is latest-only
        results.wait_for(i + 1, timeout=30)
    got = results.wait_quiet(0.5, timeout=10)
    assert [r["stamp"] for r in got] == stamps, launcher.logs("sgdepth")
    first = got[0]
    assert first["frame_id"] == "camera"
    assert first["depth"] == ("32FC1", 160, 90, stamps[0])  # network width, source aspect
    assert first["ids"] == ("mono8", 160, 90)
    assert first["depth_finite_positive"] and first["ms"] > 0
    assert first["scale_method"] == DepthSegmentation.SCALE_FIXED_FACTOR


def test_bad_messages_are_dropped_and_the_node_keeps_running(probe, ros_graph, tiny_weights: Path) -> None:
    frame = synthetic_frames(1)[0]
    results = probe.subscribe("/perception/depth_seg", DepthSegmentation, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph(sgdepth_graph(tiny_weights))
    probe.wait_for_subscribers(pub, timeout=60)
    bad_encoding = numpy_to_image(frame, "bgr8")
    bad_encoding.encoding = "yuv422"
    send(pub, bad_encoding, 1)
    assert launcher.wait_for_log("sgdepth", "unsupported image encoding 'yuv422'", timeout=20), launcher.logs("sgdepth")
    send(pub, np.zeros((1, 1, 3), np.uint8), 2)
    assert launcher.wait_for_log("sgdepth", "too small", timeout=20), launcher.logs("sgdepth")
    send(pub, frame, 3)
    assert results.first(timeout=30)["stamp"] == 3
    assert launcher.status()["sgdepth"].state == "running"


def test_missing_weights_file_exits_nonzero_naming_it(ros_graph, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_weights.pt"
    launcher = ros_graph(sgdepth_graph(missing))
    assert launcher.wait(timeout=60) == 1
    # named as launched (the graph's name, remapped), not by its Python class
    assert any("[sgdepth] fatal" in line and str(missing) in line for line in launcher.logs("sgdepth")), \
        launcher.logs("sgdepth")


def test_mismatched_weights_file_exits_nonzero_naming_it(ros_graph, tmp_path: Path) -> None:
    wrong = tmp_path / "wrong.pt"
    torch.save({"common.encoder.encoder.conv1.weight": torch.zeros(8, 3, 7, 7)}, wrong)
    launcher = ros_graph(sgdepth_graph(wrong))
    assert launcher.wait(timeout=60) == 1
    logs = launcher.logs("sgdepth")
    assert any(str(wrong) in line and "does not fit" in line for line in logs), logs
