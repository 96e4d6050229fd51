"""bag/: the real rosbag2 files (sqlite3 metadata v4 / v7, mcap) read; our writer's bags read back;
bad bags fail with a message that names the bag. No ROS graph here."""
from __future__ import annotations

import array
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from perception_nodes.bag import (BagError, BagNotFoundError, BagReader, BagWriter, NoImageTopicError,
                                  read_messages, to_ros, typestore)

TALKER_TOPICS = {("/topic", "std_msgs/msg/String", 10), ("/rosout", "rcl_interfaces/msg/Log", 10),
                 ("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 0)}
CDR_TOPICS = {("/array_topic", "test_msgs/msg/Arrays", 4), ("/test_topic", "test_msgs/msg/BasicTypes", 3)}
T = typestore().types


@pytest.fixture
def official(shared_dir: Path) -> Path:
    path = shared_dir / "realdata" / "rosbag2_official"
    if not path.is_dir():
        pytest.skip(f"{path} is absent")
    return path


def _header(i: int):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=i * 1000), frame_id="cam")


def _compressed(i: int):
    return T["sensor_msgs/msg/CompressedImage"](header=_header(i), format="jpeg",
                                                 data=np.full(7 + i, i, dtype=np.uint8))


@pytest.mark.parametrize("name,storage", [("talker_sqlite3", "sqlite3"), ("talker_mcap", "mcap")])
def test_talker_bags_list_and_read(official: Path, name: str, storage: str) -> None:
    with BagReader(official / name) as bag:
        assert bag.storage == storage
        assert {(t.name, t.msgtype, t.count) for t in bag.topics} == TALKER_TOPICS
        assert bag.message_count == 20
        messages = list(bag.messages(["/topic"]))
        strings = [bag.to_ros(m) for m in messages]
        logs = [bag.to_ros(m) for m in bag.messages(["/rosout"])]
    assert [s.data for s in strings] == [f"Hello, world! {i}" for i in range(10)]
    assert type(strings[0]).__module__.startswith("std_msgs.msg")  # a real ROS message object
    assert len(logs) == 10 and logs[0].name == "minimal_publisher"
    stamps = [m.timestamp_ns for m in messages]
    assert stamps == sorted(stamps) and stamps[0] >= 1585866235112411371


@pytest.mark.parametrize("name,storage", [("cdr_test_sqlite3", "sqlite3"), ("cdr_test_mcap", "mcap")])
def test_cdr_test_bags_decode_from_their_own_definitions(official: Path, name: str, storage: str) -> None:
    # test_msgs is not installed: the types are decoded from the definitions the bag carries
    with BagReader(official / name) as bag:
        assert bag.storage == storage
        assert {(t.name, t.msgtype, t.count) for t in bag.topics} == CDR_TOPICS
        basics = [bag.deserialize(m) for m in bag.messages(["/test_topic"])]
        arrays = [bag.deserialize(m) for m in bag.messages(["/array_topic"])]
    assert [b.int32_value for b in basics] == [123, 123, 123]
    assert len(arrays) == 4 and list(arrays[0].string_values) == [f"Complex Hello{i}" for i in (1, 2, 3)]
    assert list(arrays[0].bool_values) == [True, False, True]


def test_time_window_and_unknown_topic(official: Path) -> None:
    with BagReader(official / "talker_mcap") as bag:
        stamps = [m.timestamp_ns for m in bag.messages(["/topic"])]
        window = [m.timestamp_ns for m in bag.messages(["/topic"], start_ns=stamps[3], stop_ns=stamps[6])]
        assert window == stamps[3:6]
        with pytest.raises(BagError, match="no topic.*/nope.*its topics: /topic"):
            list(bag.messages(["/nope"]))


def test_missing_path_is_named() -> None:
    with pytest.raises(BagNotFoundError, match="bag /no/such/bag does not exist"):
        BagReader("/no/such/bag")
    assert issubclass(BagNotFoundError, FileNotFoundError)


def test_directory_without_metadata(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=f"bag {tmp_path} is not a rosbag2 directory"):
        BagReader(tmp_path).open()


@pytest.mark.parametrize("name,file", [("talker_mcap", "talker.mcap"), ("talker_sqlite3", "talker.db3"),
                                       ("cdr_test_mcap", "cdr_test_0.mcap")])
def test_truncated_bag_fails_clearly(official: Path, tmp_path: Path, name: str, file: str) -> None:
    bag_dir = tmp_path / name
    shutil.copytree(official / name, bag_dir)
    data = (bag_dir / file).read_bytes()
    (bag_dir / file).chmod(0o644)
    (bag_dir / file).write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=f"bag {bag_dir} cannot be read, it may be truncated or corrupt"):
        with BagReader(bag_dir) as bag:
            list(bag.messages())


def test_bag_without_image_topics_lists_its_topics(official: Path) -> None:
    with BagReader(official / "talker_sqlite3") as bag:
        with pytest.raises(NoImageTopicError) as info:
            bag.image_topic()
    text = str(info.value)
    assert str(official / "talker_sqlite3") in text and "has no image topics" in text
    assert "/topic (std_msgs/msg/String, 10 msgs)" in text and "/rosout (rcl_interfaces/msg/Log" in text


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_write_read_round_trip(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "bag"
    scene = T["perception_msgs/msg/Scene"]
    with BagWriter(path, storage=storage) as writer:
        writer.add_topic("/cam/compressed", "sensor_msgs/msg/CompressedImage")
        writer.add_topic("/perception/scene", "perception_msgs/msg/Scene")
        for i in range(5):
            writer.write("/cam/compressed", 1_000 + i, _compressed(i))
        writer.write("/perception/scene", 2_000, scene(
            header=_header(9), light_state=3, light_confidence=0.5, signs_ahead=np.array([1, 9], np.uint8),
            vehicle_ahead=True, nearest_track_id=4, nearest_distance_m=12.5, nearest_ttc_s=float("inf"),
            warnings=8, warning_texts=["red light"], latency=[]))
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage and meta["message_count"] == 6 and meta["version"] == 9
    with BagReader(path) as bag:
        assert {(t.name, t.count) for t in bag.topics} == {("/cam/compressed", 5), ("/perception/scene", 1)}
        assert bag.image_topic().name == "/cam/compressed"
        images = [bag.to_ros(m) for m in bag.messages(["/cam/compressed"])]
        (got_scene,) = [bag.to_ros(m) for m in bag.messages(["/perception/scene"])]
    assert [bytes(im.data) for im in images] == [bytes([i] * (7 + i)) for i in range(5)]
    assert isinstance(images[0].data, array.array) and images[4].header.stamp.nanosec == 4000
    assert type(got_scene).__module__.startswith("perception_msgs.msg")
    assert list(got_scene.signs_ahead) == [1, 9] and got_scene.warning_texts == ["red light"]
    assert got_scene.nearest_distance_m == 12.5 and got_scene.nearest_ttc_s == float("inf")


def test_mcap_carries_schemas(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic("/perception/detections", "perception_msgs/msg/DetectionArray")
        writer.write("/perception/detections", 1, T["perception_msgs/msg/DetectionArray"](
            header=_header(0), detections=[], model="m.pt", processing_ms=1.0))
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as stream:  # rosbag2's name for the first file
        summary = make_reader(stream).get_summary()
    (schema,) = summary.schemas.values()
    assert schema.name == "perception_msgs/msg/DetectionArray" and schema.encoding == "ros2msg"
    assert b"MSG: perception_msgs/Detection\n" in schema.data  # dependencies travel with it
    (channel,) = summary.channels.values()
    assert channel.message_encoding == "cdr"


def test_writer_refuses_existing_path_and_unknown_type(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path)
    with BagWriter(tmp_path / "b") as writer:
        with pytest.raises(BagError, match="cannot record /x.*no message definition for nope_msgs/msg/X"):
            writer.add_topic("/x", "nope_msgs/msg/X")


def test_two_image_topics_need_a_choice(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b", storage="sqlite3") as writer:
        for topic in ("/a", "/b"):
            writer.add_topic(topic, "sensor_msgs/msg/CompressedImage")
            writer.write(topic, 1, _compressed(0))
    with BagReader(tmp_path / "b") as bag:
        with pytest.raises(NoImageTopicError, match="has 2 image topics, choose one"):
            bag.image_topic()
        assert bag.image_topic("/b").name == "/b"
        with pytest.raises(NoImageTopicError, match="no image topic '/c'"):
            bag.image_topic("/c")


def test_to_ros_fixed_arrays_and_nested_sequences() -> None:
    info = T["sensor_msgs/msg/CameraInfo"](
        header=_header(1), height=720, width=1280, distortion_model="plumb_bob", d=np.zeros(5),
        k=np.arange(9, dtype=np.float64), r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=1, y_offset=2, height=3, width=4, do_rectify=False))
    ros = to_ros(info)
    assert list(ros.k) == list(range(9)) and ros.roi.width == 4 and ros.header.frame_id == "cam"
    point = T["geometry_msgs/msg/Point32"]
    polygon = T["geometry_msgs/msg/Polygon"](points=[point(x=1.0, y=2.0, z=0.0), point(x=3.0, y=4.0, z=0.0)])
    assert [(p.x, p.y) for p in to_ros(polygon).points] == [(1.0, 2.0), (3.0, 4.0)]


def test_read_messages_helper(official: Path) -> None:
    items = list(read_messages(official / "talker_mcap", ["/topic"]))
    assert len(items) == 10 and items[-1][1].data == "Hello, world! 9"


def test_demo_bag_small(tmp_path: Path) -> None:
    from perception_nodes.synth.demo_bag import IMAGE_TOPIC, INFO_TOPIC, ground_truth_path, load_ground_truth, write_demo_bag
    from perception_nodes.synth import CameraModel

    out = tmp_path / "demo"
    summary = write_demo_bag(out, seconds=0.6, seed=2_500_000, fps=10.0, camera=CameraModel().scaled(160, 90),
                             candidates=1, log=lambda _: None)
    assert summary["frames"] == 6 and [s["name"] for s in summary["segments"]] == ["city", "approach", "unmarked"]
    gt = load_ground_truth(ground_truth_path(out))
    with BagReader(out) as bag:
        assert bag.image_topic().name == IMAGE_TOPIC
        assert {t.name: t.count for t in bag.topics} == {IMAGE_TOPIC: 6, INFO_TOPIC: 6}
        images = [bag.to_ros(m) for m in bag.messages([IMAGE_TOPIC])]
    stamps = [im.header.stamp.sec * 10**9 + im.header.stamp.nanosec for im in images]
    assert stamps == [f["stamp_ns"] for f in gt["frames"]] and set(gt["by_stamp"]) == set(stamps)
    assert np.all(np.diff(stamps) == 100_000_000)  # 10 fps, continuous across segments
    assert images[0].format == "jpeg" and bytes(images[0].data[:2]) == b"\xff\xd8"
    assert [f["segment"] for f in gt["frames"]] == ["city"] * 2 + ["approach"] * 2 + ["unmarked"] * 2
    assert all({"box", "label", "distance_m", "track_id"} <= set(o) for f in gt["frames"] for o in f["objects"])


def test_results_summary(tmp_path: Path) -> None:
    from perception_nodes.bag.results import summarize_results

    stage = T["perception_msgs/msg/StageLatency"]
    with BagWriter(tmp_path / "results") as writer:
        writer.add_topic("/perception/detections", "perception_msgs/msg/DetectionArray")
        writer.add_topic("/perception/scene", "perception_msgs/msg/Scene")
        for i in range(4):  # 4 of 5 frames detected; scenes 100 ms apart; stamp = send time
            stamp = 10**9 + i * 100_000_000
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=i * 100_000_000),
                                              frame_id="c")
            writer.write("/perception/detections", stamp + 40_000_000, T["perception_msgs/msg/DetectionArray"](
                header=header, detections=[], model="m", processing_ms=30.0 + i))
            writer.write("/perception/scene", stamp + 50_000_000, T["perception_msgs/msg/Scene"](
                header=header, light_state=0, light_confidence=0.0, signs_ahead=np.zeros(0, np.uint8),
                vehicle_ahead=False, nearest_track_id=0, nearest_distance_m=float("nan"), nearest_ttc_s=float("nan"),
                warnings=32 if i == 3 else 0, warning_texts=[],
                latency=[stage(stage="detection", latency_ms=40.0 + i, processing_ms=30.0),
                         stage(stage="fusion", latency_ms=50.0 + i, processing_ms=1.0)]))
    summary = summarize_results(tmp_path / "results", frames_in=5)
    assert summary["nodes"]["detection_node"]["processed"] == 4 and summary["nodes"]["detection_node"]["skipped"] == 1
    assert summary["nodes"]["sgdepth_node"]["processed"] == 0
    assert summary["nodes"]["detection_node"]["processing_ms"]["p50"] == pytest.approx(31.5)
    assert summary["stage_latency_ms"]["fusion"]["p50"] == pytest.approx(51.5)
    assert summary["scenes"] == 4 and summary["partial_scenes"] == 1
    assert summary["graph_fps"] == pytest.approx(4 / 0.35)  # first stamp 1.0 s, last scene received 1.35 s


@pytest.mark.parametrize("name,file", [("talker_sqlite3", "talker.db3"), ("talker_mcap", "talker.mcap")])
def test_bare_storage_file_reads_too(official: Path, name: str, file: str) -> None:
    with BagReader(official / name / file) as bag:  # no metadata.yaml: topics come from the file itself
        assert {(t.name, t.count) for t in bag.topics} >= {("/topic", 10), ("/rosout", 10)}
        assert [bag.to_ros(m).data for m in bag.messages(["/topic"])][-1] == "Hello, world! 9"
