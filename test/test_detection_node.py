"""detection_node as a real process: detections carry the source stamp, bad input is survived."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from perception_msgs.msg import DetectionArray
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from harness import node
from perception_nodes import classes
from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns


@pytest.fixture
def tiny_weights(tiny_detector_weights: Path) -> Path:
    """A small random-weight bundle of the 'all' class set (the test checks plumbing, not accuracy)."""
    return tiny_detector_weights


def detection_graph(**parameters) -> dict:
    base = {"input_width": 320, "input_height": 192, "threads": 1, "light_classifier": False,
            "sign_classifier": False,
            "conf_objects": 0.0, "conf_pedestrians": 0.0, "conf_lights": 0.0, "conf_signs": 0.0, "max_det": 10,
            **{f"{c}_refiner_conf": 0.0 for c in classes.REFINER_CATEGORIES}}
    return {"nodes": [node("detection_node", "detection", parameters={**base, **parameters},
                           restart="never")]}


def started_with_tiny_weights(probe, ros_graph, tiny_weights: Path) -> tuple:
    """(detections collector, image publisher, launcher) of a running node, ready for frames."""
    results = probe.subscribe("/perception/detections", DetectionArray, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph(detection_graph(weights=str(tiny_weights)))
    assert launcher.wait_for_log("detection", "detecting with", timeout=60), launcher.logs("detection")
    probe.wait_for_subscribers(pub, timeout=20)
    return results, pub, launcher


def frame(seed: int, stamp_ns: int) -> Image:
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 255, (360, 640, 3), dtype=np.uint8)
    msg = numpy_to_image(image, "bgr8")
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "camera"
    return msg


def summary(msg: DetectionArray) -> tuple:
    boxes = [(d.x_min, d.y_min, d.x_max, d.y_max, d.label, d.category, d.sign_type, d.light_state)
             for d in msg.detections]
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id, msg.model, msg.processing_ms, boxes


def test_detections_keep_source_stamp_and_survive_bad_message(probe, ros_graph, tiny_weights: Path) -> None:
    results = probe.subscribe("/perception/detections", DetectionArray, transform=summary)
    taken = probe.subscribe("/perception/frames_taken", Header, transform=lambda h: stamp_to_ns(h.stamp))
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph(detection_graph(weights=str(tiny_weights)))
    assert launcher.wait_for_log("detection", "detecting with", timeout=60), launcher.logs("detection")
    probe.wait_for_subscribers(pub, timeout=20)
    probe.wait_for_publishers("/perception/frames_taken", timeout=20)
    stamps = [1_700_000_000_000_000_000 + k * 100_000_000 for k in range(3)]
    sent = []
    for k, stamp in enumerate(stamps[:2]):
        pub.publish(frame(k, stamp))
        sent.append(stamp)
        results.wait_for(len(sent), timeout=30)
    bad = frame(9, 1_700_000_000_900_000_000)
    bad.data = bytes(10)  # far too short for 640x360 bgr8
    pub.publish(bad)
    assert launcher.wait_for_log("detection", "dropped message on /camera/image_raw", timeout=20), \
        launcher.logs("detection")
    pub.publish(frame(2, stamps[2]))
    got = results.wait_for(3, timeout=30)
    assert [g[0] for g in got] == stamps  # one result per good frame, each with its source stamp
    assert taken.wait_for(3, timeout=10) == stamps  # each good frame announced for the followers
    for stamp_ns, frame_id, model, processing_ms, boxes in got:
        assert frame_id == "camera" and model == tiny_weights.name and processing_ms > 0
        assert 0 < len(boxes) <= 10
        for x0, y0, x1, y1, label, category, sign_type, light in boxes:
            assert 0 <= x0 <= x1 <= 640 and 0 <= y0 <= y1 <= 360
            assert label in classes.ALL_CLASSES and category == classes.category_of_class(label)
            assert sign_type == classes.sign_type_of_class(label) and light == classes.LIGHT_UNKNOWN
    assert launcher.status()["detection"].exit_codes == ()  # still running


def test_debug_image_only_while_subscribed(probe, ros_graph, tiny_weights: Path) -> None:
    results, pub, launcher = started_with_tiny_weights(probe, ros_graph, tiny_weights)
    pub.publish(frame(0, 1_000))
    results.wait_for(1, timeout=30)
    debug = probe.subscribe("/perception/detections/debug", Image,
                            transform=lambda m: (stamp_to_ns(m.header.stamp), m.width, m.height, m.encoding))
    deadline = time.monotonic() + 30   # generous: discovery is slow on a loaded 2-core machine
    k = 1
    while debug.count == 0 and time.monotonic() < deadline:  # discovery of the new reader takes a moment
        pub.publish(frame(k, 1_000 + k))
        k += 1
        time.sleep(0.5)
    first = debug.wait_for(1, timeout=10)[0]
    # frame 0's own debug image may come too: the node checks for readers after publishing its results,
    # and on a loaded machine this reader can be discovered in between
    assert first[1:] == (640, 360, "bgr8") and first[0] >= 1_000


def test_thresholds_set_at_run_time_apply_to_the_next_frame(probe, ros_graph, tiny_weights: Path) -> None:
    results, pub, launcher = started_with_tiny_weights(probe, ros_graph, tiny_weights)
    pub.publish(frame(0, 1_000))
    assert len(results.wait_for(1, timeout=30)[0][4]) > 0   # thresholds 0: the random network's boxes
    everything = {"conf_objects": 1.0, **{f"{c}_refiner_conf": 1.0 for c in classes.REFINER_CATEGORIES}}
    assert all(r.successful for r in probe.set_parameters("detection", everything))
    pub.publish(frame(0, 2_000))
    assert results.wait_for(2, timeout=30)[1][4] == []      # same image, nothing is that sure
    refused = probe.set_parameters("detection", {"conf_objects": 1.5})   # outside [0, 1]
    assert not refused[0].successful
    assert not probe.set_parameters("detection", {"mode": "two_models"})[0].successful  # read-only
    assert launcher.status()["detection"].exit_codes == ()


def test_missing_weights_exit_nonzero_naming_file(ros_graph, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_yolo.pt"
    launcher = ros_graph(detection_graph(weights=str(missing)))
    assert launcher.wait(timeout=60) == 1
    assert any(str(missing) in line for line in launcher.logs("detection")), launcher.logs("detection")


def test_mismatched_weights_exit_nonzero(ros_graph, tiny_weights: Path) -> None:
    launcher = ros_graph(detection_graph(weights=str(tiny_weights), class_set="objects"))
    assert launcher.wait(timeout=60) == 1
    assert any(str(tiny_weights) in line for line in launcher.logs("detection")), launcher.logs("detection")


def test_bundled_weights_detect_synthetic_scene(probe, ros_graph) -> None:
    from perception_nodes.paths import WEIGHTS_DIR
    from perception_nodes.synth import CameraModel, render_scene

    if not (WEIGHTS_DIR / "yolov5_synth.pt").is_file():
        pytest.skip("bundled perception_nodes/weights/yolov5_synth.pt is absent")
    scene = render_scene(2_000_000, camera=CameraModel())
    results = probe.subscribe("/perception/detections", DetectionArray, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    launcher = ros_graph({"nodes": [node("detection_node", "detection", restart="never",
                                         parameters={"threads": 1})]})
    assert launcher.wait_for_log("detection", "detecting with", timeout=90), launcher.logs("detection")
    probe.wait_for_subscribers(pub, timeout=20)
    msg = numpy_to_image(scene.image, "bgr8")
    msg.header.stamp = ns_to_stamp(42_000_000_123)
    msg.header.frame_id = "camera"
    pub.publish(msg)
    stamp, frame_id, model, _, boxes = results.wait_for(1, timeout=90)[0]
    assert (stamp, frame_id, model) == (42_000_000_123, "camera", "yolov5_synth.pt")
    found = {b[4] for b in boxes}
    # scene 2,000,000 has several clearly visible pedestrians and a near traffic light
    assert found & {"pedestrian", "traffic_light"}, boxes
