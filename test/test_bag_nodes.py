"""bag_player and recorder as real processes: byte-equal round trips in both storage formats,
lockstep replay that loses no frame to a slow latest-only consumer, offset / rate / clock / done,
and clear failures on bad bags."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from harness import node, wait_until
from rosbags.rosbag2 import StoragePlugin, Writer
from rosgraph_msgs.msg import Clock
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, TimeReference
from std_msgs.msg import Empty, Header

from perception_nodes.bag import BagReader, typestore
from perception_nodes.nodes.common import LATEST_ONLY, stamp_to_ns

N_FRAMES = 20
PERIOD_NS = 50_000_000  # 20 fps recording
START_NS = 1_700_000_000 * 10**9
T = typestore().types
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def frames() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(N_FRAMES)]


def stamp_ns(i: int) -> int:
    return START_NS + i * PERIOD_NS


def _header(i: int):
    ns = stamp_ns(i)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id="cam")


def write_source_bag(path: Path, storage: str, compressed: bool) -> list[np.ndarray]:
    """A bag written by rosbags' own writer (not ours): images plus an unrelated topic."""
    import cv2

    images = frames()
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    msgtype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        images_conn = writer.add_connection("/cam/image", msgtype, typestore=typestore())
        other = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=typestore())
        for i, image in enumerate(images):
            if compressed:  # png: lossless, so the decoded frames must equal the originals
                msg = T[msgtype](header=_header(i), format="png",
                                 data=np.frombuffer(cv2.imencode(".png", image)[1].tobytes(), np.uint8))
            else:
                msg = T[msgtype](header=_header(i), height=48, width=64, encoding="bgr8", is_bigendian=0,
                                 step=64 * 3, data=image.reshape(-1))
            writer.write(images_conn, stamp_ns(i), typestore().serialize_cdr(msg, msgtype))
            writer.write(other, stamp_ns(i) + 1, typestore().serialize_cdr(T["std_msgs/msg/String"](data="x"),
                                                                           "std_msgs/msg/String"))
    return images


def player(bag: Path, **parameters) -> dict:
    return node("bag_player", "player", parameters={"bag": str(bag), **parameters}, restart="never")


@pytest.mark.parametrize("storage,compressed,rate", [("sqlite3", False, 8.0), ("mcap", True, 4.0)])
def test_round_trip_through_player_and_recorder(ros_graph, tmp_path: Path, storage: str, compressed: bool,
                                                rate: float) -> None:
    source = tmp_path / "source"
    images = write_source_bag(source, storage, compressed)
    recorded = tmp_path / "recorded"
    launcher = ros_graph({"nodes": [
        node("recorder", parameters={"output": str(recorded), "topics": ["/camera/image_raw"]}, restart="never"),
        player(source, rate=rate, min_subscribers=1)]})
    assert launcher.wait_for_state("player", "exited", timeout=60), launcher.logs("player")
    assert launcher.status()["player"].exit_codes == (0,)
    assert any(f"done: {N_FRAMES} frames sent" in line for line in launcher.logs("player"))
    launcher.stop()  # SIGINT: the recorder must finish the bag with every message it got
    assert any("closed" in line for line in launcher.logs("recorder")), launcher.logs("recorder")
    with BagReader(recorded) as bag:
        assert bag.storage == "mcap"
        assert [(t.name, t.msgtype, t.count) for t in bag.topics] == [
            ("/camera/image_raw", "sensor_msgs/msg/Image", N_FRAMES)]
        got = [bag.to_ros(m) for m in bag.messages()]
    assert [stamp_to_ns(m.header.stamp) for m in got] == [stamp_ns(i) for i in range(N_FRAMES)]
    assert all(m.encoding == "bgr8" and m.header.frame_id == "cam" for m in got)
    assert [bytes(m.data) for m in got] == [image.tobytes() for image in images]


def _slow_consumer(probe, delay_s: float):
    """A latest-only consumer that takes delay_s per frame and answers each with its header."""
    answers = probe.publisher("/fake/answer", Header)

    def work(msg: Image) -> int:
        time.sleep(delay_s)
        answers.publish(msg.header)
        return stamp_to_ns(msg.header.stamp)

    return probe.subscribe("/camera/image_raw", Image, qos=LATEST_ONLY, transform=work)


def test_lockstep_loses_no_frame_to_a_slow_consumer(ros_graph, probe, tmp_path: Path) -> None:
    source = tmp_path / "source"
    write_source_bag(source, "mcap", compressed=True)
    consumer = _slow_consumer(probe, 0.08)
    launcher = ros_graph({"nodes": [player(source, rate=0.0, wait_for=["/fake/answer"], wait_timeout_s=5.0,
                                           min_subscribers=1)]})
    assert launcher.wait_for_state("player", "exited", timeout=60), launcher.logs("player")
    assert consumer.wait_for(N_FRAMES, timeout=10) == [stamp_ns(i) for i in range(N_FRAMES)]
    assert any("0 lockstep timeouts" in line for line in launcher.logs("player")), launcher.logs("player")


def test_unpaced_without_lockstep_does_drop_frames(ros_graph, probe, tmp_path: Path) -> None:
    # the control case: proves the lockstep test above can fail
    source = tmp_path / "source"
    write_source_bag(source, "sqlite3", compressed=False)
    consumer = _slow_consumer(probe, 0.08)
    launcher = ros_graph({"nodes": [player(source, rate=0.0, min_subscribers=1)]})
    assert launcher.wait_for_state("player", "exited", timeout=60), launcher.logs("player")
    got = consumer.wait_quiet(0.5, timeout=10)
    assert 0 < len(got) < N_FRAMES


def test_offset_rate_clock_restamp_and_done(ros_graph, probe, tmp_path: Path) -> None:
    source = tmp_path / "source"
    write_source_bag(source, "sqlite3", compressed=False)
    frames_in = probe.subscribe("/cam0/image", Image, transform=lambda m: stamp_to_ns(m.header.stamp))
    infos = probe.subscribe("/camera/camera_info", CameraInfo, transform=lambda m: (m.width, m.height,
                                                                                   stamp_to_ns(m.header.stamp)))
    clock = probe.subscribe("/clock", Clock, transform=lambda m: stamp_to_ns(m.clock))
    done = probe.subscribe("/bag_player/done", Empty, qos=LATCHED)
    launcher = ros_graph({"nodes": [player(source, rate=2.0, start_offset_s=0.5, max_frames=8, publish_clock=True,
                                           output_topic="/cam0/image", min_subscribers=1)]})
    assert launcher.wait_for_state("player", "exited", timeout=60), launcher.logs("player")
    done.wait_for(1, timeout=5)
    expected = [stamp_ns(i) for i in range(10, 18)]  # 0.5 s into a 20 fps bag, 8 frames
    assert frames_in.wait_for(len(expected), timeout=5) == expected
    assert clock.wait_for(len(expected), timeout=5) == expected
    assert infos.wait_for(len(expected), timeout=5) == [(64, 48, s) for s in expected]  # no CameraInfo in the bag
    span = frames_in.arrivals[-1] - frames_in.arrivals[0]
    assert span >= 0.6 * (len(expected) - 1) * PERIOD_NS / 1e9 / 2.0  # paced at 2x (unpaced: ~0.01 s)

    restamped = probe.subscribe("/cam1/image", Image, transform=lambda m: stamp_to_ns(m.header.stamp))
    refs = probe.subscribe("/bag_player/time_reference", TimeReference,
                           transform=lambda m: (stamp_to_ns(m.header.stamp), stamp_to_ns(m.time_ref)))
    before = time.time_ns()
    # paced: an unpaced writer outruns a busy reader (keep-last 10), which is what lockstep is for
    launcher2 = ros_graph({"nodes": [player(source, rate=2.0, restamp=True, loop=True,
                                            output_topic="/cam1/image", min_subscribers=1)]})
    stamps = restamped.wait_for(2 * N_FRAMES + 1, timeout=20)  # looping: more frames than the bag has
    assert all(s >= before for s in stamps) and stamps == sorted(stamps)
    launcher2.stop()
    pairs = dict(refs.wait_for(2 * N_FRAMES, timeout=5))  # sent stamp -> recorded stamp
    # (either subscription may miss the first frames while discovery completes, not later ones)
    recorded = [(pairs[s] - START_NS) // PERIOD_NS for s in stamps if s in pairs]
    assert len(recorded) >= 2 * N_FRAMES - 5
    assert recorded == [(recorded[0] + k) % N_FRAMES for k in range(len(recorded))]  # the bag, again and again


def test_lockstep_gives_up_on_a_silent_consumer(ros_graph, tmp_path: Path) -> None:
    source = tmp_path / "source"
    write_source_bag(source, "sqlite3", compressed=False)
    launcher = ros_graph({"nodes": [player(source, rate=0.0, wait_for=["/nobody"], wait_timeout_s=0.2,
                                           max_consecutive_timeouts=3, startup_timeout_s=0.5)]})
    assert launcher.wait_for_state("player", ("exited", "failed"), timeout=60), launcher.logs("player")
    assert launcher.status()["player"].exit_codes == (1,)
    assert any("3 frames in a row got no answer from /nobody" in line for line in launcher.logs("player"))


def test_recorder_keeps_every_message_on_sigterm(probe, tmp_path: Path) -> None:
    import signal

    from perception_msgs.msg import Scene

    exe = Path(sys.executable).with_name("recorder")
    out = tmp_path / "rec"
    pub = probe.publisher("/perception/scene", Scene)
    recorder = subprocess.Popen([str(exe), "--ros-args", "-p", f"output:={out}", "-p", "topics:=['/perception/scene']"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        probe.wait_for_subscribers(pub, timeout=30)
        for i in range(30):
            pub.publish(Scene(header=Header(stamp=ns_to_time(stamp_ns(i)), frame_id="cam"), warnings=i,
                              warning_texts=[f"w{i}"], nearest_distance_m=float(i)))
            time.sleep(0.01)  # a 100 Hz publisher (the pace of the input)
        # every message taken by the recorder: it flushes at least twice a second, so its file gets them all
        wait_until(lambda: _mcap_messages_so_far(out) >= 30, 30,
                   lambda: f"30 messages in {out}, {_mcap_messages_so_far(out)} there")
        recorder.send_signal(signal.SIGTERM)
        log, _ = recorder.communicate(timeout=20)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    assert recorder.returncode == 0, log
    with BagReader(out) as bag:
        scenes = [bag.to_ros(m) for m in bag.messages(["/perception/scene"])]
    assert [s.warnings for s in scenes] == list(range(30)) and scenes[-1].warning_texts == ["w29"]
    assert type(scenes[0]).__module__.startswith("perception_msgs.msg")


def _mcap_messages_so_far(folder: Path) -> int:
    """Messages in the complete records of the MCAP files a recorder is still writing (no summary yet)."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    count = 0
    for path in folder.glob("*.mcap"):
        with open(path, "rb") as handle:
            try:
                for record in StreamReader(handle, skip_magic=False).records:
                    if isinstance(record, Chunk):
                        count += sum(isinstance(r, Message) for r in breakup_chunk(record))
                    elif isinstance(record, Message):
                        count += 1
            except Exception:  # the record being written is cut short: count the complete ones
                pass
    return count


def ns_to_time(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


BAD_CASES = ["missing", "no_images", "truncated"]


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_bags_exit_non_zero_naming_the_bag(ros_domain_id, shared_dir: Path, tmp_path: Path, case: str) -> None:
    official = shared_dir / "realdata" / "rosbag2_official"
    if case == "missing":
        bag, why = tmp_path / "nope", "does not exist"
    elif case == "no_images":
        bag, why = official / "talker_mcap", "has no image topics"
    else:
        bag = tmp_path / "cut"
        write_source_bag(bag, "mcap", compressed=True)
        data = (bag / "cut.mcap").read_bytes()
        (bag / "cut.mcap").write_bytes(data[: len(data) // 3])
        why = "may be truncated or corrupt"
    exe = Path(sys.executable).with_name("bag_player")
    result = subprocess.run([str(exe), "--ros-args", "-p", f"bag:={bag}"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 1
    assert f"bag {bag}" in result.stderr and why in result.stderr, result.stderr
