"""Crash-safe bags without a ROS graph (issue 28, item 3 and 8): our writer's split files as rosbag2 lays them
out, MCAP chunk compression, a writer SIGKILLed mid-recording recovered (everything older than 1 s back,
in order, once), MCAP files cut at any byte or corrupted, sqlite3 write-ahead logs, `perception bag info`
and the messages that say a bag needs recovering."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from perception_nodes.bag import BagError, BagNeedsRecoveryError, BagReader, BagWriter, typestore
from perception_nodes.bag.info import bag_info
from perception_nodes.bag.recover import recover_bag

T = typestore().types
START_NS = 1_800_000_000 * 10**9


def _string(i: int):
    return T["std_msgs/msg/String"](data=str(i))


def _image(i: int, size: tuple[int, int] = (90, 160)):
    h, w = size
    stamp = T["builtin_interfaces/msg/Time"](sec=i, nanosec=0)
    pixels = np.full((h, w, 3), i % 256, np.uint8)  # flat: compresses well, as a depth map's sky does
    return T["sensor_msgs/msg/Image"](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam"), height=h,
                                      width=w, encoding="bgr8", is_bigendian=0, step=3 * w, data=pixels.reshape(-1))


def _write(path: Path, n: int = 300, **writer) -> BagWriter:
    """n strings 10 ms apart, an image every 10th."""
    with BagWriter(path, **writer) as bag:
        bag.add_topic("/s", "std_msgs/msg/String")
        bag.add_topic("/img", "sensor_msgs/msg/Image")
        for i in range(n):
            bag.write("/s", START_NS + i * 10_000_000, _string(i))
            if i % 10 == 0:
                bag.write("/img", START_NS + i * 10_000_000 + 1, _image(i))
    return bag


def _strings(path: Path) -> list[int]:
    with BagReader(path) as bag:
        return [int(bag.deserialize(m).data) for m in bag.messages(["/s"])]


def _metadata(path: Path) -> dict:
    return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_split_by_size_as_rosbag2_lays_it_out(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "rec"
    writer = _write(bag, storage=storage, max_bag_size=120_000, chunk_size=20_000)
    names = [p.name for p in writer.files]
    suffix = ".mcap" if storage == "mcap" else ".db3"
    assert len(names) >= 3 and names == [f"rec_{i}{suffix}" for i in range(len(names))]
    meta = _metadata(bag)
    assert meta["relative_file_paths"] == names and [f["path"] for f in meta["files"]] == names
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"] == 330
    starts = [f["starting_time"]["nanoseconds_since_epoch"] for f in meta["files"]]
    assert starts == sorted(starts) and starts[0] == START_NS
    assert all((bag / n).stat().st_size < 120_000 + 60_000 for n in names[:-1])  # past it by at most a chunk
    assert _strings(bag) == list(range(300))  # every file read, in order, nothing twice


def test_split_by_duration(tmp_path: Path) -> None:
    bag = tmp_path / "rec"
    _write(bag, n=300, max_bag_duration_s=1.0)  # 3 s of log time
    meta = _metadata(bag)
    assert len(meta["files"]) == 3
    assert all(f["duration"]["nanoseconds"] < 1_000_000_000 for f in meta["files"])
    assert [f["message_count"] for f in meta["files"]] == [110, 110, 110]
    assert _strings(bag) == list(range(300))


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_chunk_compression_is_smaller_and_reads_back(tmp_path: Path, compression: str) -> None:
    _write(tmp_path / "plain", compression="none")
    _write(tmp_path / "packed", compression=compression)
    plain, packed = bag_info(tmp_path / "plain"), bag_info(tmp_path / "packed")
    assert plain["compression"] == "none" and packed["compression"] == compression
    assert packed["bytes"] < plain["bytes"] / 5
    assert packed["files"][0]["uncompressed_bytes"] > 5 * packed["files"][0]["compressed_bytes"]
    assert _strings(tmp_path / "packed") == list(range(300))
    with BagReader(tmp_path / "packed") as bag:
        images = [bag.deserialize(m) for m in bag.messages(["/img"])]
    assert [int(im.data[0]) for im in images] == [i % 256 for i in range(0, 300, 10)]
    assert {t["topic"]: t["messages"] for t in packed["topics"]} == {"/s": 300, "/img": 30}


def test_bad_compression_or_storage_is_named(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="unknown compression 'brotli' \\(choose none, zstd, lz4\\)"):
        BagWriter(tmp_path / "a", compression="brotli")
    with pytest.raises(BagError, match="compression zstd applies to MCAP chunks"):
        BagWriter(tmp_path / "b", storage="sqlite3", compression="zstd")


# A writer that SIGKILLs itself mid-recording: strings at ~100 Hz, an image every 10th, each line
# printed once its message is written (`i monotonic`), a flush due every 0.3 s, files split every second.
KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys, time
    import numpy as np
    from perception_nodes.bag import BagWriter, typestore
    T = typestore().types
    storage, out, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    writer = BagWriter(out, storage=storage, compression="zstd" if storage == "mcap" else "none",
                       flush_interval_s=0.3, max_bag_duration_s=1.0)
    writer.add_topic("/s", "std_msgs/msg/String")
    writer.add_topic("/img", "sensor_msgs/msg/Image")
    pixels = np.zeros((360, 640, 3), np.uint8)
    started, i = time.monotonic(), 0
    while time.monotonic() - started < seconds:
        writer.write("/s", time.time_ns(), T["std_msgs/msg/String"](data=str(i)))
        if i % 10 == 0:
            pixels[:] = i % 256
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="c")
            writer.write("/img", time.time_ns(), T["sensor_msgs/msg/Image"](
                header=header, height=360, width=640, encoding="bgr8", is_bigendian=0, step=1920,
                data=pixels.reshape(-1)))
        print(i, time.monotonic(), flush=True)
        i += 1
        time.sleep(0.01)
    print("kill", time.monotonic(), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_killed_writer_is_recovered_up_to_the_last_second(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "killed"
    run = subprocess.run([sys.executable, "-c", KILLED_WRITER, storage, str(bag), "3.0"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr[-2000:]
    lines = [line.split() for line in run.stdout.splitlines()]
    killed_at = float(lines[-1][1])
    written = {int(i): float(t) for i, t in lines[:-1]}
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagNeedsRecoveryError, match=f"run `perception bag recover {bag}`"):
        BagReader(bag).open()

    recovery = recover_bag(bag)
    states = [f.state for f in recovery.files]
    assert len(states) >= 3 and states[-1] in ("salvaged", "committed rows kept"), recovery.files
    assert set(states[:-1]) == {"complete"}  # the files closed at each split stay as they are
    got = _strings(bag)
    old_enough = [i for i, t in written.items() if t < killed_at - 1.0]
    print(f"{storage}: {len(written)} written, {len(got)} recovered, {len(old_enough)} older than 1 s")
    assert got == list(range(len(got)))           # in order, nothing twice, no gap
    assert len(got) >= len(old_enough) > 50       # everything older than 1 s before the kill
    with BagReader(bag) as reader:
        images = [reader.deserialize(m) for m in reader.messages(["/img"])]
        assert reader.message_count == len(got) + len(images)
    assert [im.header.stamp.sec for im in images] == [i for i in range(0, len(got), 10)][:len(images)]
    assert len(images) >= len([i for i in old_enough if i % 10 == 0])


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_quiet_topic_reaches_the_file_on_the_flush_timer(tmp_path: Path, storage: str) -> None:
    import time

    writer = BagWriter(tmp_path / "quiet", storage=storage, flush_interval_s=0.05)
    writer.add_topic("/s", "std_msgs/msg/String")
    writer.write("/s", START_NS, _string(7))  # the only message: no next write flushes it
    assert not writer.flush_if_due()
    time.sleep(0.1)
    assert writer.flush_if_due()  # what the recorder's timer calls
    copy = tmp_path / "copy"  # the files as a SIGKILL now would leave them
    shutil.copytree(tmp_path / "quiet", copy)
    writer.close()
    for path in copy.iterdir():
        path.rename(copy / path.name.replace("quiet_", "copy_"))
    recover_bag(copy)
    assert _strings(copy) == [7]


def test_an_mcap_cut_anywhere_keeps_its_complete_chunks(tmp_path: Path) -> None:
    source = tmp_path / "whole"
    _write(source, compression="zstd", chunk_size=8_000)
    data = (source / "whole_0.mcap").read_bytes()
    previous = -1
    for fraction in (0.15, 0.4, 0.41, 0.7, 0.99):
        bag = tmp_path / f"cut{fraction}"
        bag.mkdir()
        (bag / "cut_0.mcap").write_bytes(data[: int(len(data) * fraction)])
        recovery = recover_bag(bag)
        got = _strings(bag)
        assert got == list(range(len(got))) and len(got) >= previous  # a prefix, longer the later the cut
        assert recovery.files[0].state == "salvaged" and recovery.files[0].messages >= len(got)
        previous = len(got)
    assert previous > 250  # cut inside the summary: every chunk was complete


def test_a_cut_recording_of_the_previous_writer_is_recovered(tmp_path: Path) -> None:
    """rosbags' own MCAP writer (what the recorder used before): its schemas and channels sit in its first chunk."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "old"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        images = writer.add_connection("/img", "sensor_msgs/msg/Image", typestore=typestore())
        strings = writer.add_connection("/s", "std_msgs/msg/String", typestore=typestore())
        cdr = typestore().serialize_cdr
        for i in range(60):
            writer.write(images, START_NS + i, cdr(_image(i, (240, 320)), "sensor_msgs/msg/Image"))
            writer.write(strings, START_NS + i, cdr(_string(i), "std_msgs/msg/String"))
    data = (bag / "old.mcap").read_bytes()
    (bag / "old.mcap").write_bytes(data[: len(data) * 2 // 3])
    (bag / "metadata.yaml").unlink()
    recovery = recover_bag(bag)
    assert recovery.files[0].state == "salvaged" and recovery.files[0].dropped_bytes > 0
    got = _strings(bag)
    assert 20 < len(got) < 60 and got == list(range(len(got)))
    meta = _metadata(bag)
    assert meta["relative_file_paths"] == ["old.mcap"]
    assert {t["topic_metadata"]["type_description_hash"][:7] for t in meta["topics_with_message_count"]} == {"RIHS01_"}


def test_a_corrupt_chunk_ends_the_salvage_there(tmp_path: Path) -> None:
    bag = tmp_path / "bad"
    _write(bag, compression="none", chunk_size=8_000)
    path = bag / "bad_0.mcap"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a chunk: its CRC no longer matches
    path.write_bytes(bytes(data[: len(data) * 3 // 4]))
    (bag / "metadata.yaml").unlink()
    recovery = recover_bag(bag)
    got = _strings(bag)
    assert 0 < len(got) < 300 and got == list(range(len(got)))
    assert "crc" in recovery.files[0].reason.lower()


def test_recovering_a_whole_bag_changes_nothing(tmp_path: Path) -> None:
    bag = tmp_path / "whole"
    _write(bag, max_bag_size=100_000)
    before = {p.name: p.read_bytes() for p in bag.glob("*.mcap")}
    old = _metadata(bag)
    recovery = recover_bag(bag)
    assert {f.state for f in recovery.files} == {"complete"}
    assert {p.name: p.read_bytes() for p in bag.glob("*.mcap")} == before
    new = _metadata(bag)
    for key in ("relative_file_paths", "message_count", "duration", "starting_time", "files"):
        assert new[key] == old[key], key
    assert new["topics_with_message_count"] == old["topics_with_message_count"]


def test_a_sqlite3_file_keeps_its_committed_rows(tmp_path: Path) -> None:
    bag = tmp_path / "db"
    writer = BagWriter(bag, storage="sqlite3")
    writer.add_topic("/s", "std_msgs/msg/String")
    for i in range(50):
        writer.write("/s", START_NS + i, _string(i))
    writer.flush()  # committed: 0..49
    for i in range(50, 80):
        writer.write("/s", START_NS + i, _string(i))  # in flight: lost with the process
    copy = tmp_path / "copy"  # the files as a SIGKILL would leave them (the writer still holds them)
    copy.mkdir()
    for path in bag.iterdir():
        shutil.copy2(path, copy / path.name.replace("db_", "copy_"))
    assert (copy / "copy_0.db3-wal").exists()
    writer.close()
    recovery = recover_bag(copy, keep_damaged=True)
    assert recovery.files[0].state == "committed rows kept" and recovery.files[0].messages == 50
    assert _strings(copy) == list(range(50))
    assert not (copy / "copy_0.db3-wal").exists() and (copy / "copy_0.db3.damaged").exists()


def test_nothing_to_recover_is_said(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="has no .mcap or .db3 file"):
        recover_bag(tmp_path)
    (tmp_path / "x_0.mcap").write_bytes(b"")
    recovery = recover_bag(tmp_path)  # killed before its header was written: nothing to keep
    assert recovery.files[0].state == "nothing complete" and recovery.messages == 0
    info = bag_info(tmp_path)  # a bag of no file, but a bag
    assert info["messages"] == 0 and info["storage"] == "mcap" and info["files"] == []


def test_player_and_run_say_how_to_recover(tmp_path: Path) -> None:
    from perception_nodes.commands.graph import _unclosed_results, replay

    bag = tmp_path / "killed"
    _write(bag)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagNeedsRecoveryError, match="needs recovering.*no metadata.yaml.*perception bag recover"):
        replay(bag, tmp_path / "out")  # before any node starts
    assert f"perception bag recover {bag}" in _unclosed_results(bag)
    data = (bag / "killed_0.mcap").read_bytes()
    recover_bag(bag)
    (bag / "killed_0.mcap").write_bytes(data[: len(data) // 2])  # listed, but cut
    with pytest.raises(BagError, match="may be truncated or corrupt.*perception bag recover"):
        with BagReader(bag) as reader:
            list(reader.messages())


def test_bag_commands(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from perception_nodes.cli import main

    bag = tmp_path / "rec"
    _write(bag, compression="zstd", max_bag_duration_s=1.0)
    (bag / "metadata.yaml").unlink()
    assert main(["bag", "info", str(bag)]) == 2  # the error says to recover it
    assert "perception bag recover" in capsys.readouterr().err
    assert main(["bag", "recover", str(bag), "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "330 messages" in out and "complete" in out
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "mcap, 3 file(s)" in out and "compression zstd" in out and "std_msgs/msg/String" in out
    assert "rec_2.mcap" in out and "3.00 s" not in out and "2.99 s" in out
    assert os.path.exists(tmp_path / "r.json")
