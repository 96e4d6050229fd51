"""`perception run` machinery (commands/graph.replay) end to end with a stand-in perception node:
bag_player (lockstep) -> fake node (detections + scene per frame) -> recorder -> summary.

Run as a script, this file IS the stand-in node: `python test_bag_run.py --ros-args ...`.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import yaml

FAKE_WORK_S = 0.03


def fake_node_main() -> int:
    from perception_msgs.msg import DetectionArray, Scene, StageLatency
    from sensor_msgs.msg import Image

    from perception_nodes.nodes.common import LATEST_ONLY, RESULTS, latency_ms, run_node
    from rclpy.node import Node

    class FakePerception(Node):
        """Takes FAKE_WORK_S per frame; answers each with detections and a scene carrying its stamp."""

        def __init__(self) -> None:
            super().__init__("fake_perception")
            self.detections = self.create_publisher(DetectionArray, "/perception/detections", RESULTS)
            self.scene = self.create_publisher(Scene, "/perception/scene", RESULTS)
            self.create_subscription(Image, "/camera/image_raw", self.on_image, LATEST_ONLY)

        def on_image(self, msg: Image) -> None:
            time.sleep(FAKE_WORK_S)
            self.detections.publish(DetectionArray(header=msg.header, model="fake", processing_ms=FAKE_WORK_S * 1e3))
            stage = StageLatency(stage="fusion", latency_ms=float(latency_ms(self, msg.header.stamp)),
                                 processing_ms=0.1)
            self.scene.publish(Scene(header=msg.header, nearest_distance_m=float("nan"), latency=[stage]))

    return run_node(FakePerception)


if __name__ == "__main__":
    sys.exit(fake_node_main())


import pytest  # noqa: E402  (the stand-in node above must not need pytest)

from perception_nodes.bag import BagReader, BagWriter, typestore  # noqa: E402

N_FRAMES = 12


def _source_bag(path: Path) -> None:
    import cv2

    types = typestore().types
    with BagWriter(path) as writer:
        writer.add_topic("/cam/compressed", "sensor_msgs/msg/CompressedImage")
        for i in range(N_FRAMES):
            ns = 1_000_000_000 + i * 100_000_000
            header = types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="cam")
            image = np.full((36, 64, 3), i * 10, np.uint8)
            data = np.frombuffer(cv2.imencode(".jpg", image)[1].tobytes(), np.uint8)
            writer.write("/cam/compressed", ns, types["sensor_msgs/msg/CompressedImage"](
                header=header, format="jpeg", data=data))


def _graph_file(tmp_path: Path) -> Path:
    graph = {"nodes": [
        {"name": "bag_player", "executable": "bag_player", "restart": "never",
         "parameters": {"rate": 0.0, "wait_for": ["/perception/scene"], "wait_timeout_s": 5.0, "restamp": True,
                        "min_subscribers": 1, "startup_timeout_s": 30.0}},
        {"name": "fake", "executable": sys.executable, "args": [str(Path(__file__).resolve())]},
        {"name": "recorder", "executable": "recorder",
         "parameters": {"topics": ["/perception/detections", "/perception/scene", "/bag_player/time_reference"]}},
    ]}
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    return path


def test_replay_writes_results_and_summary(ros_domain_id, tmp_path: Path) -> None:
    from perception_nodes.commands.graph import replay

    _source_bag(tmp_path / "source")
    out = tmp_path / "out"
    summary = replay(tmp_path / "source", out, graph_name=str(_graph_file(tmp_path)), frames=10, timeout_s=120)
    assert summary["problem"] == "", (out / "graph.log").read_text()[-3000:]
    assert summary["frames_in"] == 10 and summary["scenes"] == 10  # lockstep: nothing skipped
    assert summary["nodes"]["detection_node"]["processed"] == 10 and summary["nodes"]["detection_node"]["skipped"] == 0
    assert summary["nodes"]["sgdepth_node"]["processed"] == 0  # not in this graph
    assert summary["stage_latency_ms"]["fusion"]["p50"] >= FAKE_WORK_S * 1e3
    assert 0 < summary["graph_fps"] < 1.0 / FAKE_WORK_S
    with BagReader(out / "results") as bag:
        counts = {t.name: t.count for t in bag.topics}
        refs = [bag.deserialize(m) for m in bag.messages(["/bag_player/time_reference"])]
    assert counts["/perception/scene"] == 10 and counts["/bag_player/time_reference"] == 10
    assert [r.time_ref.nanosec for r in refs] == [i * 100_000_000 for i in range(10)]
    assert "done: 10 frames sent" in summary["player"][0]


def test_replay_refuses_a_bag_without_images(ros_domain_id, shared_dir: Path, tmp_path: Path) -> None:
    from perception_nodes.bag import NoImageTopicError
    from perception_nodes.commands.graph import replay

    with pytest.raises(NoImageTopicError, match="has no image topics"):
        replay(shared_dir / "realdata" / "rosbag2_official" / "cdr_test_sqlite3", tmp_path / "out")


def test_timed_replay_at_a_rate_loops_and_reports_the_latency_trend(ros_domain_id, tmp_path: Path) -> None:
    from perception_nodes.commands.graph import replay

    _source_bag(tmp_path / "source")
    # real time (10 fps): 30 ms of work in each 100 ms frame keeps up even on a loaded machine
    summary = replay(tmp_path / "source", tmp_path / "out", graph_name=str(_graph_file(tmp_path)),
                     rate=1.0, duration_s=3.0, timeout_s=120)
    assert summary["problem"] == ""
    assert summary["frames_in"] > N_FRAMES  # looped (~30 frames); counted from the recorded time references
    assert summary["scenes"] >= 0.8 * summary["frames_in"]  # kept up
    trend = summary["end_to_end_trend_ms"]
    assert trend["last_third_p50"] < trend["first_third_p50"] + 100  # no queue builds up
