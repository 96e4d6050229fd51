"""camera_node as a real process: frame count, size, encoding, stamps, camera info, bad input."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from sensor_msgs.msg import CameraInfo, Image

from harness import node
from perception_nodes.core.frame_sources import (Intrinsics, SourceError, VideoFileSource, open_source,
                                                 output_size, resize_frame)
from perception_nodes.nodes.common import stamp_to_ns

VIDEO = "realdata/road_video/solidWhiteRight.mp4"
VIDEO_FRAMES, VIDEO_SIZE = 221, (960, 540)


def image_summary(msg: Image) -> tuple[int, int, int, str, int, str]:
    # keep the metadata only: 221 full frames would hold ~340 MB in the test process
    return stamp_to_ns(msg.header.stamp), msg.width, msg.height, msg.encoding, len(msg.data), msg.header.frame_id


def camera(**parameters) -> dict:
    return {"nodes": [node("camera_node", "camera", parameters=parameters, restart="never")]}


def test_video_file_delivers_every_frame(probe, ros_graph, shared_dir: Path) -> None:
    video = shared_dir / VIDEO
    if not video.is_file():
        pytest.skip(f"{video} is absent")
    images = probe.subscribe("/camera/image_raw", Image, transform=image_summary)
    infos = probe.subscribe("/camera/camera_info", CameraInfo)
    launcher = ros_graph(camera(source=str(video), loop=False, rate=100.0, wait_for_subscribers=1, qos_depth=0))
    images.wait_for(VIDEO_FRAMES, timeout=90)
    assert launcher.wait_for_log("camera", f"end of video file {video} after {VIDEO_FRAMES} frame(s)", timeout=10)
    frames = images.wait_quiet(0.5, timeout=10)
    assert len(frames) == VIDEO_FRAMES  # and not one more
    stamps = [f[0] for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must rise"
    assert {f[1:] for f in frames} == {(*VIDEO_SIZE, "bgr8", VIDEO_SIZE[0] * VIDEO_SIZE[1] * 3, "camera")}
    info = infos.wait_for(VIDEO_FRAMES, timeout=5)[-1]
    assert (info.width, info.height) == VIDEO_SIZE
    assert stamp_to_ns(info.header.stamp) == stamps[-1]  # same header as its image
    assert info.k[2] == pytest.approx(480.0) and info.k[5] == pytest.approx(270.0)


def test_missing_video_file_exits_nonzero_naming_it(ros_graph, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_drive.mp4"
    launcher = ros_graph(camera(source=str(missing)))
    assert launcher.wait(timeout=30) == 1
    status = launcher.status()["camera"]
    assert status.exit_codes == (1,)
    assert any(str(missing) in line for line in launcher.logs("camera")), launcher.logs("camera")


def test_image_folder_in_name_order_resized_with_calibration_file(probe, ros_graph, tmp_path: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in (3, 1, 2, 0):  # written out of order; published in name order
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), np.full((48, 64, 3), 40 * (i + 1), np.uint8))
    (folder / "notes.txt").write_text("not an image")
    calibration = tmp_path / "cam.yaml"
    calibration.write_text(yaml.safe_dump({
        "image_width": 64, "image_height": 48, "camera_name": "test",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [50.0, 0, 30.0, 0, 52.0, 20.0, 0, 0, 1]},
        "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5,
                                                                     "data": [0.1, 0, 0, 0, 0]}}))
    images = probe.subscribe("/camera/image_raw", Image,
                             transform=lambda m: (m.width, m.height, int(np.frombuffer(m.data, np.uint8).mean())))
    infos = probe.subscribe("/camera/camera_info", CameraInfo)
    ros_graph(camera(source=str(folder), loop=False, width=32, rate=50.0, wait_for_subscribers=1, qos_depth=0,
                     calibration_file=str(calibration)))
    assert images.wait_for(4, timeout=30) == [(32, 24, 40), (32, 24, 80), (32, 24, 120), (32, 24, 160)]
    info = infos.first(timeout=5)
    assert (info.width, info.height) == (32, 24)
    assert list(info.k) == pytest.approx([25.0, 0, 15.0, 0, 26.0, 10.0, 0, 0, 1])  # scaled by 1/2
    assert list(info.d)[0] == pytest.approx(0.1)


def test_runs_alone_with_params_file_namespace_and_remap(probe, tmp_path: Path) -> None:
    params = tmp_path / "front.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "source": "test_pattern", "width": 80, "height": 60, "rate": 20.0, "frame_id": "front"}}}))
    images = probe.subscribe("/veh/front/image", Image, transform=lambda m: (m.width, m.height, m.header.frame_id))
    infos = probe.subscribe("/veh/camera/camera_info", CameraInfo, keep=1)
    exe = Path(sys.executable).parent / "camera_node"
    proc = subprocess.Popen([str(exe), "--ros-args", "-r", "__ns:=/veh", "-r", "__node:=front_cam",
                             "--params-file", str(params), "-r", "camera/image_raw:=front/image"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        assert images.wait_for(3, timeout=30)[0] == (80, 60, "front")
        assert infos.first(timeout=10).header.frame_id == "front"
        assert ("front_cam", "/veh") in probe.node.get_node_names_and_namespaces()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        proc.stdout.close()


def test_bad_parameter_value_exits_nonzero(ros_graph) -> None:
    launcher = ros_graph(camera(source="test_pattern", rate=5000.0))
    assert launcher.wait(timeout=30) == 1
    assert any("rate" in line and "out of range" in line for line in launcher.logs("camera")), launcher.logs("camera")


# --- frame sources and intrinsics (no ROS) ------------------------------------------------

def test_default_intrinsics_come_from_a_65_degree_field_of_view() -> None:
    intr = Intrinsics.from_fov(960, 540, 65.0)
    fx = 480.0 / math.tan(math.radians(32.5))
    assert intr.k == pytest.approx((fx, 0, 480.0, 0, fx, 270.0, 0, 0, 1))
    assert intr.projection() == pytest.approx((fx, 0, 480.0, 0, 0, fx, 270.0, 0, 0, 0, 1, 0))
    half = intr.scaled(480, 270)
    assert half.k[0] == pytest.approx(fx / 2) and half.k[5] == pytest.approx(135.0)


def test_test_pattern_moves_and_has_the_requested_size() -> None:
    source, note = open_source("test_pattern", width=64, height=32, fps=10.0)
    first, second = source.read(), source.read()
    assert note is None and first.shape == (32, 64, 3) and first.dtype == np.uint8
    assert not np.array_equal(first, second)


def test_video_loops_when_asked(tmp_path: Path) -> None:
    path = tmp_path / "tiny.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 24))
    for value in (30, 130, 230):
        writer.write(np.full((24, 32, 3), value, np.uint8))
    writer.release()
    looping = VideoFileSource(path, loop=True)
    means = [int(looping.read().mean()) for _ in range(4)]
    assert [abs(m - v) <= 3 for m, v in zip(means, (30, 130, 230, 30))] == [True] * 4
    once = VideoFileSource(path, loop=False)
    assert [once.read() is None for _ in range(4)] == [False, False, False, True]
    assert once.fps == pytest.approx(10.0)


@pytest.mark.parametrize("spec, message", [
    ("/no/such/video.mp4", "/no/such/video.mp4 does not exist"),
    ("/dev/video97", "camera device /dev/video97 does not exist"),
    ("v4l2:/dev/video98", "camera device /dev/video98 does not exist"),
])
def test_missing_sources_are_named(spec: str, message: str) -> None:
    with pytest.raises(FileNotFoundError, match=message):
        open_source(spec)


def test_empty_folder_and_bad_calibration_are_reported(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="has no images"):
        open_source(str(tmp_path))
    bad = tmp_path / "cal.yaml"
    bad.write_text(yaml.safe_dump({"image_width": 64, "image_height": 48, "camera_matrix": {"data": [1, 2]}}))
    with pytest.raises(ValueError, match="camera_matrix.data' needs 9 numbers"):
        Intrinsics.from_file(bad)
    with pytest.raises(FileNotFoundError, match="calibration file .*nope.yaml"):
        Intrinsics.from_file(tmp_path / "nope.yaml")


def test_output_size_keeps_the_aspect_ratio_when_one_side_is_zero() -> None:
    assert output_size((960, 540), 0, 0) == (960, 540)
    assert output_size((960, 540), 480, 0) == (480, 270)
    assert output_size((960, 540), 0, 135) == (240, 135)
    assert resize_frame(np.zeros((540, 960, 3), np.uint8), 320, 200).shape == (200, 320, 3)


def test_synthetic_source_publishes_at_the_requested_size(probe, ros_graph) -> None:
    images = probe.subscribe("/camera/image_raw", Image, transform=lambda m: (m.width, m.height, m.encoding))
    infos = probe.subscribe("/camera/camera_info", CameraInfo, keep=1)
    launcher = ros_graph(camera(source="synthetic", width=320, height=180, rate=10.0))
    assert set(images.wait_for(2, timeout=60)) == {(320, 180, "bgr8")}, launcher.logs("camera")
    info = infos.first(timeout=10)
    assert 200.0 < info.k[0] < 300.0 and info.k[2] == pytest.approx(160.0)  # ~65 deg FOV at 320 px
    try:
        import perception_nodes.synth.camera_source  # noqa: F401
    except ImportError:  # until the synthetic world provides it: the test pattern, with a warning
        assert any("using the test pattern" in line for line in launcher.logs("camera"))
    else:  # the synthetic camera's own intrinsics (fx = 1000 at 1280 px), not the FOV estimate
        assert info.k[0] == pytest.approx(250.0) and info.k[4] == pytest.approx(250.0)
        assert any("synthetic drive seed 0 320x180" in line for line in launcher.logs("camera"))


def test_parameters_it_does_not_apply_at_run_time_are_refused(probe, ros_graph) -> None:
    images = probe.subscribe("/camera/image_raw", Image, transform=image_summary)
    ros_graph(camera(source="test_pattern", rate=20.0, width=64, height=48))
    images.wait_for(1, timeout=30)
    (result,) = probe.set_parameters("camera", {"rate": 5.0})
    assert not result.successful and "read-only" in result.reason   # rather than accepted and ignored
