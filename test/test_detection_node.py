"""detection_node as a real process: detections carry the source stamp, bad input is survived."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from perception_msgs.msg import DetectionArray
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from harness import node, poll_until
from perception_nodes import classes
from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns


@pytest.fixture
def tiny_weights(tiny_detector_weights: Path) -> Path:
    """A small random-weight bundle of the 'all' class set (the test checks plumbing, not accuracy)."""
    return tiny_detector_weights


def detection_graph(**parameters) -> dict:
    # backend torch: random weights at threshold 0 give near-tied scores, whose top max_det the back-ends'
    # 1e-5 differences reorder; these tests are about the node, test_inference.py about the back-ends
    base = {"input_width": 320, "input_height": 192, "threads": 1, "light_classifier": False, "backend": "torch",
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
    before = 3
    for k in range(before):            # nobody reads the debug topic: no debug image may be drawn or sent
        pub.publish(frame(k, 1_000 + k))
        results.wait_for(k + 1, timeout=30)
    debug = probe.subscribe("/perception/detections/debug", Image, info=True,
                            transform=lambda m: (stamp_to_ns(m.header.stamp), m.width, m.height, m.encoding))
    k = before
    while debug.count == 0:            # until the node has matched the new reader (slow on a loaded machine)
        assert k < before + 60, f"no debug image for frames {before}..{k - 1}: {launcher.logs('detection')}"
        pub.publish(frame(k, 1_000 + k))
        results.wait_for(k + 1, timeout=30)
        poll_until(lambda: debug.count > 0, 1.0)
        k += 1
    stamp_ns, width, height, encoding = debug.items[0]
    assert (width, height, encoding) == (640, 360, "bgr8")
    seq = debug.infos[0]["publication_sequence_number"]
    assert 0 < seq < 2**63, f"this RMW gives no publication sequence numbers: {debug.infos[0]}"
    # the writer counts every debug image the node sent, read or not. The frames before the reader existed
    # sent none: at most the frames from the last of them on (the node checks for readers after publishing
    # that frame's results, when this reader may already be there) up to this one can have
    index = stamp_ns - 1_000
    assert before - 1 <= index < k and seq <= index - (before - 1) + 1, (stamp_ns, seq)
    assert launcher.status()["detection"].exit_codes == ()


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
    # scene 2,000,000: every object of its ground truth in plain view (occlusion under 0.5) - the car, 3
    # pedestrians, the near traffic light (green) - has a box of its class with IoU >= 0.5, the light its colour
    from perception_nodes.metrics import box_iou

    visible = [o for o in scene.objects if o.occlusion < 0.5 and o.label in ("vehicle", "pedestrian", "traffic_light")]
    assert sorted(o.label for o in visible) == ["pedestrian"] * 3 + ["traffic_light", "vehicle"]
    for o in visible:
        same = [b for b in boxes if b[4] == o.label and box_iou(b[:4], o.box) >= 0.5]
        assert same, (o, boxes)
        if o.label == "traffic_light":
            assert same[0][7] == o.light_state == classes.LIGHT_GREEN, (o, same)


def _demo_frames(first: int, last: int) -> list[Image]:
    """Frames first..last of the bundled demo drive (bags/demo_drive), decoded to bgr8 Images."""
    from perception_nodes.bag import BagReader
    from perception_nodes.core.image_codec import any_image_to_bgr
    from perception_nodes.paths import bags_dir

    out = []
    with BagReader(bags_dir() / "demo_drive") as bag:
        for i, m in enumerate(bag.messages(["/camera/image_raw/compressed"])):
            if first <= i <= last:
                msg = bag.to_ros(m)
                out.append(numpy_to_image(any_image_to_bgr(msg), "bgr8", msg.header))
            if i >= last:
                break
    return out


@pytest.mark.parametrize("hysteresis_frames, reported", [
    (1, [1, 1, 1, 1, 3, 3, 3, 3]),     # off: the classifier's reading of each frame
    (3, [1, 1, 1, 1, 1, 1, 3, 3]),     # the new colour reported once it has held for 3 frames
])
def test_light_colour_hysteresis_in_the_node(probe, ros_graph, hysteresis_frames: int, reported: list) -> None:
    """The bundled detector and light classifier on demo-drive frames 199-206: the near light (right of the
    image, ~26 x 55 px) turns from red to green at frame 203 (bags/demo_drive_gt.json; the classifier reads
    red on 199-202 and green on 203-206). detection_node's LightSmoother must hold red for 2 more frames."""
    from perception_nodes.paths import WEIGHTS_DIR

    if not (WEIGHTS_DIR / "yolov5_synth.pt").is_file():
        pytest.skip("bundled perception_nodes/weights/yolov5_synth.pt is absent")
    frames = _demo_frames(199, 206)
    results = probe.subscribe("/perception/detections", DetectionArray, transform=summary)
    pub = probe.publisher("/camera/image_raw", Image)
    fast = {"threads": 1, "backend": "torch", "zoom_factor": 1.0, "far_zoom_factor": 1.0, "pedestrian_refiner": False,
            "sign_refiner": False, "sign_classifier": False, "ego_mask": ""}   # lights only: quicker
    launcher = ros_graph({"nodes": [node("detection_node", "detection", restart="never", parameters={
        **fast, "light_classifier": True, "hysteresis_frames": hysteresis_frames})]})
    assert launcher.wait_for_log("detection", "detecting with", timeout=120), launcher.logs("detection")
    probe.wait_for_subscribers(pub, timeout=30)
    for k, msg in enumerate(frames):      # one at a time: the node's input is latest-only
        pub.publish(msg)
        results.wait_for(k + 1, timeout=120)
    near = []
    for stamp_ns, _, _, _, boxes in results.items:
        lights = [b for b in boxes if b[4] == "traffic_light" and b[0] > 900]
        assert len(lights) == 1, boxes
        near.append(lights[0][7])
    assert [r[0] for r in results.items] == [stamp_to_ns(m.header.stamp) for m in frames]
    assert near == reported
