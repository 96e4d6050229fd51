"""`perception bench detection` / `bench sgdepth` on the bundled weights: figures and the inference-preparation gain."""
import json

from perception_nodes.cli import main


def test_bench_detection_reports_every_stage_and_the_folding_gain(tmp_path, capsys):
    out = tmp_path / "det.json"
    assert main(["bench", "detection", "--frames", "1", "--threads", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["fps"] > 0 and figures["net_ms"] > 0 and figures["lights_ms"] >= 0
    gain = figures["inference_gain"]
    assert gain["layers_folded"] > 0 and min(gain["deployed_ms"], gain["folded_ms"], gain["unfolded_ms"]) > 0
    assert "folded / deployed" in capsys.readouterr().out


def test_bench_sgdepth_reports_both_scale_methods_and_the_folding_gain(tmp_path):
    out = tmp_path / "sg.json"
    assert main(["bench", "sgdepth", "--frames", "1", "--threads", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["fixed"]["fps"] > 0 and figures["ground_plane"]["fps"] > 0
    assert figures["inference_gain"]["layers_folded"] > 0
