"""Real footage as a replayable bag (bag/footage.py) and `perception run`'s choice between bag and footage."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from perception_nodes.bag import BagReader
from perception_nodes.bag.reader import read_messages
from perception_nodes.bag.footage import IMAGE_TOPIC, INFO_TOPIC, is_bag, is_footage, write_footage_bag


def _folder(tmp_path: Path, sizes: list[tuple[int, int]]) -> Path:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, (w, h) in enumerate(sizes):
        image = np.full((h, w, 3), 40 * i, np.uint8)
        cv2.putText(image, str(i), (5, h - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
        cv2.imwrite(str(folder / f"{i:03d}.png"), image)
    return folder


def _calibration(tmp_path: Path, width: int, height: int) -> Path:
    path = tmp_path / "camera.yaml"
    path.write_text(yaml.safe_dump({
        "image_width": width, "image_height": height,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [100.0, 0, width / 2, 0, 100.0, height / 2, 0, 0, 1]},
        "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0, 0, 0, 0]},
    }))
    return path


def test_an_image_folder_becomes_a_bag_of_its_frames_in_name_order(tmp_path: Path) -> None:
    folder = _folder(tmp_path, [(64, 48)] * 3)
    summary = write_footage_bag(folder, tmp_path / "bag")
    assert summary["frames"] == 3 and summary["fps"] == 10.0 and summary["camera_info"] is False
    with BagReader(tmp_path / "bag") as reader:
        assert [t.name for t in reader.topics] == [IMAGE_TOPIC]
    messages = list(read_messages(tmp_path / "bag", [IMAGE_TOPIC]))
    stamps = [m.timestamp_ns for m, _ in messages]
    assert np.allclose(np.diff(stamps), 1e8)  # 10 fps
    means = [cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR).mean() for _, msg in messages]
    assert means == sorted(means)  # frame i is brighter than frame i - 1: the name order is kept


def test_a_calibration_file_sends_camera_info_scaled_to_the_frames(tmp_path: Path) -> None:
    folder = _folder(tmp_path, [(64, 48)] * 2)
    write_footage_bag(folder, tmp_path / "bag", fps=5.0, calibration=_calibration(tmp_path, 128, 96))
    infos = [msg for _, msg in read_messages(tmp_path / "bag", [INFO_TOPIC])]
    assert len(infos) == 2
    assert (infos[0].width, infos[0].height) == (64, 48)
    assert infos[0].k[0] == pytest.approx(50.0) and infos[0].k[2] == pytest.approx(32.0)
    assert infos[0].d[0] == pytest.approx(0.1)


def test_a_video_keeps_its_own_frame_rate_and_max_frames_stops_early(tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    for i in range(6):
        writer.write(np.full((48, 64, 3), 30 * i, np.uint8))
    writer.release()
    summary = write_footage_bag(video, tmp_path / "bag", max_frames=4)
    assert summary["frames"] == 4 and summary["fps"] == pytest.approx(25.0)


def test_frames_of_another_size_are_refused_naming_the_frame(tmp_path: Path) -> None:
    folder = _folder(tmp_path, [(64, 48), (64, 48), (32, 24)])
    with pytest.raises(ValueError, match=r"frame 2 is 32x24, the first was 64x48"):
        write_footage_bag(folder, tmp_path / "bag")


def test_unreadable_footage_is_refused_naming_it(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(Exception, match="junk.mp4"):
        write_footage_bag(junk, tmp_path / "bag")
    with pytest.raises(ValueError, match="JPEG quality"):
        write_footage_bag(_folder(tmp_path, [(8, 8)]), tmp_path / "bag2", quality=0)


def test_bags_and_footage_are_told_apart(tmp_path: Path) -> None:
    folder = _folder(tmp_path, [(16, 16)])
    write_footage_bag(folder, tmp_path / "bag")
    (tmp_path / "empty").mkdir()
    assert is_bag(tmp_path / "bag") and not is_footage(tmp_path / "bag")
    assert is_footage(folder) and not is_bag(folder)
    assert not is_footage(tmp_path / "empty") and not is_footage(tmp_path / "missing.mp4")
    assert is_bag(tmp_path / "x.mcap") and not is_footage(tmp_path / "x.mcap")


def test_perception_run_converts_footage_into_the_output_folder(tmp_path: Path) -> None:
    from perception_nodes.commands.graph import footage_bag

    folder = _folder(tmp_path, [(64, 48)] * 3)
    out = tmp_path / "out"
    bag = footage_bag(folder, out, fps=0.0, calibration=None, frames=2)
    assert bag == out / "input_bag"
    with BagReader(bag) as reader:
        assert reader.image_topic().count == 2
    assert footage_bag(bag, out, fps=0.0, calibration=None, frames=0) == bag  # a bag is replayed as it is
    with pytest.raises(SystemExit, match="--fps / --calibration apply to a video"):
        footage_bag(bag, out, fps=5.0, calibration=None, frames=0)
