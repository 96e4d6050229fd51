"""`perception synth export`, `synth contact-sheet` and `bench synth` through the CLI entry point."""
import json

import cv2
import numpy as np
import pytest

from perception_nodes.cli import main
from perception_nodes.synth.dataset import SynthDataset


def test_export_split_and_loader(tmp_path):
    out = tmp_path / "ds"
    assert main(["synth", "export", "--out", str(out), "--frames", "3", "--split", "val",
                 "--width", "160", "--height", "90"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 1_000_000 and meta["split"] == "val" and meta["frames"] == 3
    ds = SynthDataset(out)
    assert len(ds) == 3 and ds[2].meta["seed"] == 1_000_002
    assert ds[0].image.shape == (90, 160, 3) and ds[0].depth.dtype == np.float32


def test_export_rejects_seeds_outside_split(tmp_path):
    assert main(["synth", "export", "--out", str(tmp_path / "x"), "--frames", "2", "--split", "test",
                 "--seed", "5"]) == 2


def test_export_drive(tmp_path):
    out = tmp_path / "drive"
    assert main(["synth", "export", "--out", str(out), "--frames", "2", "--seed", "4", "--drive",
                 "--width", "160", "--height", "90"]) == 0
    ds = SynthDataset(out)
    assert ds.meta["drive"] and ds[1].meta["frame_index"] == 1


def test_contact_sheet(tmp_path):
    png = tmp_path / "sheet.png"
    assert main(["synth", "contact-sheet", "--out", str(png), "--rows", "2", "--cell-width", "160"]) == 0
    img = cv2.imread(str(png))
    assert img.shape[1] == 3 * 160 and img.shape[0] > 2 * 90


def test_bench_json(tmp_path, monkeypatch):
    import perception_nodes.synth.bench as bench

    monkeypatch.setattr(bench, "pin_one_core", lambda: None)   # keep the test process' affinity
    out = tmp_path / "bench.json"
    assert main(["bench", "synth", "--frames", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert (figures["frames"], figures["seed"]) == (1, 2_000_000)   # one frame of the test split's first scene
    for key, (w, h, drive) in {"scenes_1280x720": (1280, 720, False), "drive_1280x720": (1280, 720, True),
                               "scenes_320x180": (320, 180, False)}.items():
        r = figures[key]
        assert (r["width"], r["height"], r["drive"]) == (w, h, drive), key
        # one frame: frames/s is 1000 / its ms, on both clocks
        assert r["fps_cpu"] == pytest.approx(1000.0 / r["ms_per_frame_cpu"]) and r["ms_per_frame_cpu"] > 0
        assert r["fps_wall"] == pytest.approx(1000.0 / r["ms_per_frame_wall"]) and r["ms_per_frame_wall"] > 0
