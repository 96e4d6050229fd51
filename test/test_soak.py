"""`perception bench soak` (issue 28, item 6): the RSS and per-minute helpers on their own, and a short soak
(a few seconds) through the stand-in graph of test_bag_run (player -> fake perception node -> recorder)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from perception_nodes.bag.results import per_minute
from perception_nodes.commands.soak import RssWatch, read_rss_kb, rss_rows


def test_read_rss_of_a_live_and_a_gone_process() -> None:
    assert 1_000 < read_rss_kb(os.getpid()) < 50_000_000  # this interpreter: some MB
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert read_rss_kb(child.pid) is None


class _Launcher:
    def __init__(self, pids: dict[str, int | None]) -> None:
        self.pids = pids

    def status(self) -> dict[str, SimpleNamespace]:
        return {name: SimpleNamespace(pid=pid) for name, pid in self.pids.items()}


def test_rss_watch_starts_with_the_first_scene_and_ends_with_the_latest() -> None:
    clock = iter(float(t) for t in range(0, 1000, 20))  # each call 20 s after the one before
    watch = RssWatch(every_s=60.0, clock=lambda: next(clock))
    launcher = _Launcher({"me": os.getpid(), "gone": None})
    watch(launcher, SimpleNamespace(scenes=0))  # the networks still load: no sample
    assert watch.series() == []
    for _ in range(5):  # 0, 20, 40, 60, 80 s after the first scene
        watch(launcher, SimpleNamespace(scenes=3))
    series = watch.series()
    assert [s["t_s"] for s in series] == [0.0, 60.0, 80.0] and set(series[0]["rss_kb"]) == {"me"}
    rows = rss_rows(series, {"me": {"processed": 12, "skipped": 3}})
    assert rows[0][0] == "me" and rows[0][5:] == [12, 3] and rows[0][1] > 1


def test_rss_rows_growth_per_minute() -> None:
    series = [{"t_s": 0.0, "rss_kb": {"a": 102400}}, {"t_s": 120.0, "rss_kb": {"a": 112640}}]
    (row,) = rss_rows(series, {})
    assert row[1:5] == [100.0, 110.0, 10.0, 5.0]


def test_per_minute_buckets() -> None:
    receive = [100.0 + t for t in (0, 10, 59.9, 60, 61, 125)]
    rows = per_minute(receive, [10, 20, 30, 100, 200, 7])
    assert [(r["minute"], r["n"], r["p50"]) for r in rows] == [(1, 3, 20.0), (2, 2, 150.0), (3, 1, 7.0)]
    assert per_minute([], []) == []


def test_a_short_soak_through_a_stand_in_graph(ros_domain_id, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from test_bag_run import _graph_file, _source_bag

    from perception_nodes.commands.soak import _print_soak, soak

    _source_bag(tmp_path / "source")
    summary = soak(tmp_path / "source", tmp_path / "out", minutes=0.1, graph=str(_graph_file(tmp_path)),
                   every_s=2.0)
    assert summary["problem"] == "", (tmp_path / "out" / "graph.log").read_text()[-3000:]
    series = summary["rss"]
    assert len(series) >= 2 and {"bag_player", "fake", "recorder"} <= set(series[-1]["rss_kb"])
    assert series[-1]["t_s"] >= 4.0  # sampled from the first scene to the end of the 6 s
    assert summary["frames_in"] > 12  # the 12-frame bag looped
    assert summary["end_to_end_per_minute"][0]["n"] == summary["scenes"] > 0
    _print_soak(summary, series, 0.1)
    out = capsys.readouterr().out
    assert "RSS start MB" in out and "recorder" in out and "per minute" in out and "ms / min" in out
