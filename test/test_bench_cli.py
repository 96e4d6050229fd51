"""`perception bench detection` / `bench sgdepth` on the bundled weights: figures and the inference-preparation gain.

One frame each: the median of one frame is that frame, so the stage times must add up exactly and the FPS
is 1000 / the module's ms; the folding gain printed is the ratio of the times written."""
import json

import pytest

from perception_nodes.cli import main


def test_bench_detection_reports_every_stage_and_the_folding_gain(tmp_path, capsys):
    out = tmp_path / "det.json"
    assert main(["bench", "detection", "--frames", "1", "--threads", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert (figures["frames"], figures["threads"], figures["input"]) == (1, 1, "1280x720")
    assert figures["network_input"] == "1280x736"                     # the bundled weights' input, padded to 32
    assert figures["light_classifier"] and figures["sign_classifier"]  # config/detection_node.yaml
    assert sorted(figures["refiners"]) == ["pedestrian", "sign", "traffic_light"]
    passes = ("net_full_ms", "net_coarse_ms", "net_zoom_2x_ms", "net_zoom_3x_ms")
    assert figures["net_ms"] == pytest.approx(sum(figures[k] for k in passes), rel=1e-6)   # the passes make the net
    assert min(figures[k] for k in passes) > 0 and figures["lights_ms"] > 0
    parts = ("pre_ms", "net_ms", "post_ms", "refiners_ms", "signs_ms", "lights_ms")
    assert figures["total_ms"] >= sum(figures[k] for k in parts) * (1 - 1e-6)   # the module includes every stage
    assert figures["fps"] == pytest.approx(1000.0 / figures["total_ms"], rel=1e-6)
    gain = figures["inference_gain"]
    assert gain["layers_folded"] > 0 and min(gain["deployed_ms"], gain["folded_ms"], gain["unfolded_ms"]) > 0
    text = capsys.readouterr().out
    assert f"folded / deployed {gain['folded_ms'] / gain['deployed_ms']:.2f}" in text
    assert f"unfolded / deployed {gain['unfolded_ms'] / gain['deployed_ms']:.2f}" in text
    assert f"BatchNorm folded in {gain['layers_folded']} layers" in text


def test_bench_sgdepth_reports_both_scale_methods_and_the_folding_gain(tmp_path, capsys):
    out = tmp_path / "sg.json"
    assert main(["bench", "sgdepth", "--frames", "1", "--threads", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert (figures["frames"], figures["threads"], figures["input"]) == (1, 1, "1280x720")
    for method in ("fixed", "ground_plane"):
        m = figures[method]
        assert m["total_ms"] == pytest.approx(m["network_ms"] + m["post_ms"], rel=1e-6), method
        assert m["fps"] == pytest.approx(1000.0 / m["total_ms"], rel=1e-6) and m["network_ms"] > 0
    gain = figures["inference_gain"]
    assert gain["layers_folded"] > 0
    text = capsys.readouterr().out
    assert f"folded / deployed {gain['folded_ms'] / gain['deployed_ms']:.2f}" in text
    assert f"BatchNorm folded in {gain['layers_folded']} layers" in text
