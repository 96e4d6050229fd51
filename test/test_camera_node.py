"""camera_node as a real process: frame count, size, encoding, stamps, camera info, bad input."""
from __future__ import annotations

from pathlib import Path

import pytest
from sensor_msgs.msg import CameraInfo, Image

from harness import node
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
    assert launcher.wait_for_log("camera", "end of video file", timeout=60), launcher.logs("camera")
    frames = images.wait_quiet(1.0, timeout=10)
    assert len(frames) == VIDEO_FRAMES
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
