"""perception batch: small bags (MCAP and sqlite3, one corrupt) through the local and the Ray engine, the
same bytes from both, a killed run resumed (nothing redone, nothing missing), an image-less bag failing
alone, the exit status, the index, the progress display."""
from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from perception_nodes.batch.drives import write_drive_bag
from perception_nodes.batch.engines import RAY_INSTALL, failed_count, run_batch
from perception_nodes.batch.index import INDEX_CSV, INDEX_JSON, ProgressDisplay, find_bags, output_names
from perception_nodes.batch.pipeline import RESULT_TOPICS
from perception_nodes.batch.task import RESULTS_FILE, SUMMARY_FILE

FRAMES = 2  # per bag: each frame costs about a second of CPU here
GOOD = ("drive_000", "drive_001", "drive_002")


def _ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """drive_000 / drive_002 MCAP, drive_001 sqlite3 (all with ground truth), drive_bad a truncated MCAP."""
    folder = tmp_path_factory.mktemp("bags")
    for index, (name, storage) in enumerate(zip(GOOD, ("mcap", "sqlite3", "mcap"))):
        write_drive_bag(folder / name, FRAMES, seed=2_600_000 + index, size=(320, 180), storage=storage)
    bad = write_drive_bag(folder / "drive_bad", FRAMES, seed=2_600_010, ground_truth=False)
    mcap = next(bad.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return folder


@pytest.fixture(scope="module")
def local_run(bags: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("local")
    return out, run_batch([bags], out, engine="local", workers=1)


def _results(out: Path) -> dict[str, bytes]:
    return {name: (out / name / RESULTS_FILE).read_bytes() for name in GOOD}


def test_every_good_bag_has_results_and_the_corrupt_one_fails_alone(local_run: tuple[Path, dict]) -> None:
    from perception_nodes.bag import BagReader
    from perception_nodes.core.launcher import load_graph
    from perception_nodes.paths import config_dir

    out, index = local_run
    status = {r["name"]: r["status"] for r in index["bags"]}
    assert status == {**{n: "ok" for n in GOOD}, "drive_bad": "failed"}, index["bags"]
    assert failed_count(index) == 1
    bad = next(r for r in index["bags"] if r["name"] == "drive_bad")
    assert "drive_bad" in bad["error"], bad["error"]
    # the topics and types of perception run's results (full.yaml's recorder), every frame
    recorder = next(n for n in load_graph(config_dir() / "graphs" / "full.yaml").nodes if n.name == "recorder")
    assert [t for t, _ in RESULT_TOPICS] == recorder.parameters["topics"]
    with BagReader(out / "drive_001" / RESULTS_FILE) as reader:
        topics = {t.name: (t.msgtype, t.count) for t in reader.topics}
        scene = reader.deserialize(next(reader.messages(["/perception/scene"])))
    assert topics == {t: (m, 1 if t == "/bag_player/done" else FRAMES) for t, m in RESULT_TOPICS}
    assert [s.stage for s in scene.latency] == ["detection", "depth_seg", "lanes", "fusion"]
    # the index: every bag, the ground-truth figures of the good ones
    listed = json.loads((out / INDEX_JSON).read_text())
    assert listed["totals"] == {"bags": 4, "ok": 3, "failed": 1, "pending": 0, "skipped": 0, "frames": 3 * FRAMES}
    good = next(r for r in listed["bags"] if r["name"] == "drive_000")
    assert good["frames"] == FRAMES and good["fps"] > 0 and good["ground_truth"]["frames_with_results"] == FRAMES
    assert 0.0 <= good["ground_truth"]["lane"]["mean_iou"] <= 1.0
    rows = (out / INDEX_CSV).read_text().splitlines()
    assert rows[0].startswith("name,status,frames,fps") and len(rows) == 5
    assert json.loads((out / "drive_bad" / SUMMARY_FILE).read_text())["status"] == "failed"


def test_an_image_less_bag_fails_alone_and_the_exit_status_counts_failures(
        bags: Path, local_run: tuple[Path, dict], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from perception_nodes import cli
    from perception_nodes.bag import BagWriter
    from perception_nodes.bag.types import typestore

    imageless = tmp_path / "no_images"
    with BagWriter(imageless) as writer:
        writer.add_topic("/chatter", "std_msgs/msg/String")
        writer.write("/chatter", 1, typestore().types["std_msgs/msg/String"](data="no camera here"))
    out, _ = local_run
    before = (out / "drive_000" / RESULTS_FILE).stat().st_mtime_ns
    status = cli.main(["batch", str(imageless), str(bags / "drive_000"), "--out", str(out), "--workers", "1"])
    assert status == 1, capsys.readouterr()
    index = json.loads((out / INDEX_JSON).read_text())
    records = {r["name"]: r for r in index["bags"]}
    assert records["no_images"]["status"] == "failed" and "no image topics" in records["no_images"]["error"]
    assert records["drive_000"]["status"] == "ok" and records["drive_000"]["skipped"]  # done: not redone
    assert (out / "drive_000" / RESULTS_FILE).stat().st_mtime_ns == before
    assert "1 of 2 bags failed" in capsys.readouterr().err


@pytest.mark.skipif(not _ray_available(), reason="Ray is not installed (pip install -r requirements/ray.txt)")
def test_the_ray_engine_gives_the_same_bytes(bags: Path, local_run: tuple[Path, dict], tmp_path: Path) -> None:
    # in its own process, as a user runs it: a Ray driver leaves native threads behind after ray.shutdown(),
    # which must not live on in the test process beside the later tests
    run = subprocess.run([sys.executable, "-m", "perception_nodes.cli", "batch", str(bags), "--out", str(tmp_path),
                          "--engine", "ray", "--workers", "2"], capture_output=True, text=True, timeout=900)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]  # the one corrupt bag
    index = json.loads((tmp_path / INDEX_JSON).read_text())
    assert {r["name"]: r["status"] for r in index["bags"]} == {**{n: "ok" for n in GOOD}, "drive_bad": "failed"}
    assert _results(tmp_path) == _results(local_run[0])


def _done(out: Path) -> int:
    try:
        return json.loads((out / INDEX_JSON).read_text())["totals"]["ok"]
    except (OSError, ValueError, KeyError):
        return 0


def test_a_killed_run_goes_on_where_it_stopped(bags: Path, local_run: tuple[Path, dict], tmp_path: Path) -> None:
    driver = subprocess.Popen([sys.executable, "-m", "perception_nodes.cli", "batch", str(bags), "--out",
                               str(tmp_path), "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              start_new_session=True)
    deadline = time.monotonic() + 300
    while _done(tmp_path) < 1 and driver.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(driver.pid, signal.SIGKILL)  # mid-way: the first bag done, the second under way
    driver.wait()
    assert (tmp_path / GOOD[0] / SUMMARY_FILE).exists(), driver.stderr.read().decode()[-2000:]
    time.sleep(1.5)  # its worker notices and exits
    index = json.loads((tmp_path / INDEX_JSON).read_text())
    assert index["totals"]["ok"] == 1 and index["totals"]["pending"] == 3, index["totals"]
    done_before = (tmp_path / GOOD[0] / RESULTS_FILE).stat().st_mtime_ns
    assert not (tmp_path / GOOD[2] / RESULTS_FILE).exists()

    again = run_batch([bags], tmp_path, workers=1)
    records = {r["name"]: r for r in again["bags"]}
    assert records[GOOD[0]]["skipped"] and not any(records[n]["skipped"] for n in GOOD[1:])  # nothing redone
    assert (tmp_path / GOOD[0] / RESULTS_FILE).stat().st_mtime_ns == done_before
    assert _results(tmp_path) == _results(local_run[0])  # nothing missing, the same bytes
    assert not list(tmp_path.glob("*/*.partial")) and not list(tmp_path.glob("*/.progress"))


def test_a_changed_input_is_processed_again(bags: Path, local_run: tuple[Path, dict], tmp_path: Path) -> None:
    from perception_nodes.batch.task import Settings, config_hash, input_stats, is_done
    from perception_nodes.commands.launch import resolve_graph_path
    from perception_nodes.synth.demo_bag import ground_truth_path

    out, _ = local_run
    config = config_hash(Settings(graph=str(resolve_graph_path("full.yaml"))))
    assert is_done(bags / "drive_002", out / "drive_002", config) is not None
    assert is_done(bags / "drive_002", out / "drive_002", "another configuration") is None
    copy = tmp_path / "drive_002"  # a copy: other file times, the same content: still done
    shutil.copytree(bags / "drive_002", copy, copy_function=shutil.copy)
    shutil.copy(ground_truth_path(bags / "drive_002"), ground_truth_path(copy))
    assert input_stats(copy) != input_stats(bags / "drive_002")
    assert is_done(copy, out / "drive_002", config) is not None
    truth = ground_truth_path(bags / "drive_002")
    text = truth.read_text()
    try:
        truth.write_text(text.replace('"fps":10.0', '"fps":10.5'))
        assert is_done(bags / "drive_002", out / "drive_002", config) is None
    finally:
        truth.write_text(text)


def test_finding_bags_and_naming_their_outputs(bags: Path, tmp_path: Path) -> None:
    found = find_bags([bags])
    assert [b.name for b in found] == [*GOOD, "drive_bad"]
    assert find_bags([bags / "drive_001", bags])[0].name == "drive_001" and len(find_bags([bags, bags])) == 4
    (tmp_path / "a" / "drive_000").mkdir(parents=True)
    (tmp_path / "a" / "drive_000" / "metadata.yaml").write_text("")
    names = output_names([bags / "drive_000", tmp_path / "a" / "drive_000", bags / "drive_001"])
    assert names[bags / "drive_001"] == "drive_001" and len(set(names.values())) == 3
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no bag"):
        find_bags([tmp_path / "empty"])


def test_the_ray_engine_without_ray_says_how_to_install_it(bags: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(SystemExit, match="requirements/ray.txt"):
        run_batch([bags / "drive_000"], tmp_path, engine="ray")
    assert "pip install" in RAY_INSTALL


def test_the_progress_display_falls_back_to_plain_lines() -> None:
    stream = io.StringIO()
    display = ProgressDisplay(total=3, skipped=1, stream=stream)
    display.finished({"name": "a", "status": "ok", "frames": 10, "fps": 2.0})
    display.finished({"name": "b", "status": "failed", "error": "BagError: truncated"})
    display.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and lines[0] == "  a: 10 frames, 2.00 FPS"
    assert lines[1] == "  b: FAILED BagError: truncated"
    assert lines[-1].startswith("batch: 2/3 done (1 already), 1 failed, 0 remaining")


def test_messages_serialise_without_rclpy() -> None:
    from perception_msgs.msg import Detection, DetectionArray
    from std_msgs.msg import Empty

    from perception_nodes.bag.messages import ns_to_time, to_cdr
    from perception_nodes.bag.types import to_ros, typestore

    msg = DetectionArray(model="m", processing_ms=1.5, detections=[Detection(label="car", x_max=3.0, score=0.5)])
    msg.header.stamp = ns_to_time(1_767_225_600_123_456_789)
    back = to_ros(typestore().deserialize_cdr(to_cdr(msg, "perception_msgs/msg/DetectionArray"),
                                              "perception_msgs/msg/DetectionArray"))
    assert back == msg and back.header.stamp.nanosec == 123_456_789
    assert to_cdr(Empty(), "std_msgs/msg/Empty")
