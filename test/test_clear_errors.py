"""Clear errors for the weak cases of issue 28: a weights file that cannot be used names the file, the
parameter and what was expected (every node, the detector's second stages too); an image of an extreme
aspect ratio is refused with a message saying what is supported, and detection_node lives on; a bag
whose image topic has no messages stops `perception run` (exit 1) before any node starts."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp
from test_detection_node import frame, started_with_tiny_weights

BIN = Path(sys.executable).parent


@pytest.fixture
def bad_files(tmp_path: Path, tiny_detector_weights: Path, tiny_sgdepth_weights: Path) -> dict:
    """A text file, and for each node a torch file of another network."""
    text = tmp_path / "notes.txt"
    text.write_text("these are not weights\n")
    return {"text": {n: text for n in ("sgdepth_node", "lane_node", "detection_node")},
            "other_network": {"sgdepth_node": tiny_detector_weights, "lane_node": tiny_sgdepth_weights,
                              "detection_node": tiny_sgdepth_weights}}


@pytest.mark.parametrize("kind", ["text", "other_network"])
@pytest.mark.parametrize("executable", ["sgdepth_node", "lane_node", "detection_node"])
def test_unusable_weights_name_file_parameter_and_expectation(ros_domain_id, bad_files: dict, executable: str,
                                                              kind: str) -> None:
    path = bad_files[kind][executable]
    result = subprocess.run([str(BIN / executable), "--ros-args", "-p", f"weights:={path}"],
                            capture_output=True, text=True, timeout=120)
    fatal = [line for line in result.stderr.splitlines() if "fatal" in line]
    assert result.returncode == 1 and len(fatal) == 1, result.stderr
    assert str(path) in fatal[0] and "parameter 'weights'" in fatal[0] and "expected" in fatal[0], fatal[0]


def test_second_stage_weights_that_do_not_load_are_named_in_the_warning(tmp_path: Path,
                                                                        tiny_detector_weights: Path) -> None:
    from perception_nodes.detection.detector import load_light_classifier, load_refiner, load_sign_classifier

    text = tmp_path / "notes.txt"
    text.write_text("these are not weights\n")
    cases = [(lambda p: load_refiner("pedestrian", p), "pedestrian_refiner_weights"),
             (load_sign_classifier, "sign_weights"), (load_light_classifier, "light_weights")]
    for load, param in cases:
        for path in (text, tiny_detector_weights, tmp_path / "missing.pt"):
            stage, warning = load(path)
            assert stage is None and str(path) in warning and f"parameter '{param}'" in warning, warning
            assert "expected" in warning, warning


def test_extreme_aspect_ratios_are_refused_saying_what_is_supported(tiny_detector_weights: Path) -> None:
    from perception_nodes.detection.detector import ModelSpec, UnsupportedImageError, build_detector

    detector = build_detector(ModelSpec(tiny_detector_weights, "all"), (192, 320), coarse_scale=0.5)
    for w, h in ((10000, 10), (10, 10000), (700, 10)):
        with pytest.raises(UnsupportedImageError) as error:
            detector(np.zeros((h, w, 3), np.uint8))
        text = str(error.value)
        # the coarse pass (160x96) is the narrowest: 160 / 8 px = 20:1 at most
        assert f"{w}x{h} px" in text and "from 1:12 to 20:1" in text, text
    for w, h in ((400, 20), (20, 200), (3, 3)):  # within the range: detected on, no OpenCV assertion
        detector(np.zeros((h, w, 3), np.uint8))


def test_detection_node_logs_the_refusal_and_lives_on(probe, ros_graph, tiny_detector_weights: Path) -> None:
    results, pub, launcher = started_with_tiny_weights(probe, ros_graph, tiny_detector_weights)
    strip = numpy_to_image(np.zeros((10, 10000, 3), np.uint8), "bgr8")
    strip.header.stamp = ns_to_stamp(1_000)
    pub.publish(strip)
    assert launcher.wait_for_log("detection", "dropped message on /camera/image_raw", timeout=30), \
        launcher.logs("detection")
    refusal = [line for line in launcher.logs("detection") if "dropped message" in line][-1]
    assert "10000x10 px" in refusal and "supported are aspect ratios" in refusal, refusal
    assert not [line for line in launcher.logs("detection") if "cv2.error" in line or "-215" in line]
    pub.publish(frame(0, 2_000))
    assert results.wait_for(1, timeout=30)[0][0] == 2_000  # the strip got no result, the next frame did
    assert launcher.status()["detection"].exit_codes == ()


def test_perception_run_refuses_a_bag_without_image_messages(ros_domain_id, tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    from perception_nodes.bag import typestore

    bag = tmp_path / "empty_camera"
    with Writer(bag, version=9) as writer:
        writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=typestore())
        chatter = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=typestore())
        msg = typestore().types["std_msgs/msg/String"](data="hello")
        writer.write(chatter, 1, typestore().serialize_cdr(msg, "std_msgs/msg/String"))
    out = tmp_path / "out"
    result = subprocess.run([str(BIN / "perception"), "run", str(bag), "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, (result.stdout, result.stderr)
    assert f"bag {bag}" in result.stderr and "/cam/image" in result.stderr and "0 messages" in result.stderr
    assert not (out / "graph.log").exists()  # no node was started


def test_unreadable_torch_file_error_helpers(tmp_path: Path) -> None:
    from perception_nodes.models.weights_file import WeightsFileError, for_parameter, load_torch_file

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00\x01 not a pickle")
    with pytest.raises(WeightsFileError, match=f"{junk}.*expected a thing"):
        load_torch_file(junk, "a thing")
    torch.save({"x": torch.zeros(1)}, tmp_path / "ok.pt")
    assert set(load_torch_file(tmp_path / "ok.pt", "a thing")) == {"x"}
    with pytest.raises(WeightsFileError, match=r"parameter 'w' = /some/file: no key 'k' \(expected a k file\)"):
        with for_parameter("w", "/some/file", "a k file"):
            raise KeyError("no key 'k'")
