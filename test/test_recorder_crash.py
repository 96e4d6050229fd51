"""The recorder SIGKILLed mid-recording (issue 28, item 3), as a real process: strings at ~100 Hz and an image
every 10th published into it (split every second), SIGKILL; the player refuses the bag and names the
recovery command; after recovery everything published more than 1 s before the kill is there, in order,
once. Also: the recorder's parameters and their config/recorder.yaml defaults agree."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

from harness import start_logged, wait_for_line
from perception_nodes.bag import BagReader
from perception_nodes.bag.recover import recover_bag

# KEEP_ALL on the sender: a busy reader must not lose samples to the sender's history (conftest.py)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
PERIOD_S = 0.01
PUBLISH_S = 4.0
W, H = 320, 240  # under Fast DDS's shared-memory segment (512 kB): a bigger image goes in UDP fragments
MATCH_SETTLE_S = 2.0  # the publisher sees the recorder before the recorder has matched it (~1 s loaded)


def _image(i: int) -> Image:
    msg = Image(height=H, width=W, encoding="bgr8", step=3 * W, data=bytes([i % 256]) * (3 * W * H))
    msg.header.stamp.sec = i
    return msg


def _publish_until_killed(probe, recorder: subprocess.Popen) -> tuple[dict[int, float], float]:
    """Strings every PERIOD_S (an image with every 10th) for PUBLISH_S, then SIGKILL: (i -> send time, kill time)."""
    strings = probe.publisher("/crash/strings", String, KEEP_ALL)
    images = probe.publisher("/crash/image", Image, KEEP_ALL)
    probe.wait_for_subscribers(strings, timeout=60)
    probe.wait_for_subscribers(images, timeout=60)
    time.sleep(MATCH_SETTLE_S)  # what goes out before the recorder has matched us never reaches it
    sent: dict[int, float] = {}
    started = time.monotonic()
    i = 0
    while time.monotonic() - started < PUBLISH_S:
        strings.publish(String(data=str(i)))
        if i % 10 == 0:
            images.publish(_image(i))
        sent[i] = time.monotonic()
        i += 1
        time.sleep(max(0.0, started + i * PERIOD_S - time.monotonic()))
    killed_at = time.monotonic()
    os.kill(recorder.pid, signal.SIGKILL)
    recorder.wait(timeout=10)
    return sent, killed_at


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_killed_recorder_loses_at_most_the_last_second(probe, tmp_path: Path, storage: str) -> None:
    out = tmp_path / "rec"
    exe = Path(sys.executable).with_name("recorder")
    recorder, lines = start_logged([str(exe), "--ros-args", "-p", f"output:={out}", "-p", f"storage:={storage}",
                                    "-p", "topics:=['/crash/strings', '/crash/image']", "-p", "max_bag_duration:=1"])
    try:
        started = "".join(wait_for_line(lines, "recording /crash/", timeout=60))
        assert ("zstd compression" if storage == "mcap" else "no compression") in started, started
        assert "flushed within 0.5 s, split at 1 s" in started, started
        sent, killed_at = _publish_until_killed(probe, recorder)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait(timeout=10)
    assert recorder.returncode == -signal.SIGKILL and not (out / "metadata.yaml").exists()

    if storage == "mcap":  # the player says what to do, naming the command
        player = subprocess.run([str(exe.with_name("bag_player")), "--ros-args", "-p", f"bag:={out}"],
                                capture_output=True, text=True, timeout=60)
        assert player.returncode == 1
        assert "needs recovering" in player.stderr and f"perception bag recover {out}" in player.stderr

    recovery = recover_bag(out)
    assert len(recovery.files) >= 3, recovery.files  # split every second of the ~5 s
    with BagReader(out) as bag:
        got = [int(bag.deserialize(m).data) for m in bag.messages(["/crash/strings"])]
        frames = [bag.deserialize(m).header.stamp.sec for m in bag.messages(["/crash/image"])]
    old = [i for i, t in sent.items() if t < killed_at - 1.0]
    print(f"{storage}: {len(sent)} sent, {len(got)} recovered, {len(old)} sent over 1 s before the kill; "
          f"{len(frames)} images recovered; files {[(f.path.name, f.state, f.messages) for f in recovery.files]}")
    assert got == sorted(set(got)) == list(range(len(got)))  # in order, once each, no gap
    assert set(old) <= set(got)
    assert set(i for i in old if i % 10 == 0) <= set(frames) and frames == sorted(set(frames))


def test_recorder_params_and_defaults_agree() -> None:
    from perception_nodes.nodes import recorder
    from perception_nodes.params import load_defaults

    defaults = load_defaults("recorder")
    assert [p.name for p in recorder.PARAMS] == list(defaults)
    assert defaults["compression"] == "zstd" and 0 < defaults["flush_interval_s"] <= 1.0
    for param in recorder.PARAMS:
        if param.min is not None:
            assert param.min <= defaults[param.name] <= param.max, param.name
