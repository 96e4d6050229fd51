"""`perception weights check NET CKPT --input --save-outputs --reference` for every network, on the bundled
weights: its own saved outputs pass, a perturbed or incomplete reference fails, and bad arguments say why."""
from __future__ import annotations

import pytest
import torch

from perception_nodes.cli import main
from perception_nodes.models.reference import compare_outputs, describe_comparison
from perception_nodes.paths import WEIGHTS_DIR

torch.set_num_threads(1)

NETWORKS = {  # name: (bundled file, an input its network takes, an output key it saves)
    "pinet": ("pinet_synth.pt", (1, 3, 128, 256), "confidence"),
    "sgdepth": ("sgdepth_synth.pt", (1, 3, 64, 128), "disp_0"),
    "yolov5": ("yolov5_synth.pt", (1, 3, 64, 96), "pred"),
    "regnety": ("regnety_lights.pt", (2, 3, 56, 28), "logits"),
}


@pytest.fixture(params=sorted(NETWORKS))
def network(request, tmp_path):
    name = request.param
    file, shape, key = NETWORKS[name]
    weights = WEIGHTS_DIR / file
    if not weights.is_file():
        pytest.skip(f"{weights} is absent")
    x = tmp_path / "x.pt"
    torch.save(torch.rand(shape, generator=torch.Generator().manual_seed(0)), x)
    return name, str(weights), str(x), key


def test_own_saved_outputs_pass_and_a_perturbed_key_fails(network, tmp_path, capsys):
    name, weights, x, key = network
    saved = tmp_path / "outputs.pt"
    assert main(["weights", "check", name, weights, "--input", x, "--save-outputs", str(saved)]) == 0
    outputs = torch.load(saved, weights_only=True)
    assert key in outputs
    assert main(["weights", "check", name, weights, "--input", x, "--reference", str(saved)]) == 0
    out = capsys.readouterr().out
    assert f"{len(outputs)} of {len(outputs)} key(s) within atol=0.0001" in out and "FAIL" not in out

    perturbed = dict(outputs)
    perturbed[key] = outputs[key] + 1e-3 * (1 + outputs[key].abs())  # just over atol + rtol * |ref|
    torch.save(perturbed, tmp_path / "perturbed.pt")
    assert main(["weights", "check", name, weights, "--input", x, "--reference", str(tmp_path / "perturbed.pt")]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines if "FAIL (over tolerance)" in line] == [key]
    # the same difference passes with a looser tolerance
    assert main(["weights", "check", name, weights, "--input", x, "--reference", str(tmp_path / "perturbed.pt"),
                 "--atol", "0.01", "--rtol", "0.01"]) == 0


def test_a_reference_key_we_do_not_produce_fails(network, tmp_path, capsys):
    name, weights, x, key = network
    saved = tmp_path / "outputs.pt"
    assert main(["weights", "check", name, weights, "--input", x, "--save-outputs", str(saved)]) == 0
    outputs = torch.load(saved, weights_only=True)
    torch.save({**outputs, "not_an_output": torch.zeros(1)}, tmp_path / "extra.pt")
    assert main(["weights", "check", name, weights, "--input", x, "--reference", str(tmp_path / "extra.pt")]) == 1
    assert "not_an_output" in capsys.readouterr().out


def test_reference_without_input_and_bad_files_are_refused_with_the_file_named(tmp_path, capsys):
    weights = str(WEIGHTS_DIR / "regnety_lights.pt")

    def refused(*extra: str) -> str:
        assert main(["weights", "check", "regnety", weights, *extra]) == 2
        return capsys.readouterr().err

    assert "--reference and --save-outputs need --input" in refused("--reference", str(tmp_path / "r.pt"))
    torch.save(torch.zeros(3, 8, 8), tmp_path / "flat.pt")
    assert "flat.pt: expected an N x 3 x H x W tensor, got (3, 8, 8)" in refused("--input", str(tmp_path / "flat.pt"))
    (tmp_path / "text.pt").write_text("not a tensor")
    assert "text.pt is not a readable torch tensor file" in refused("--input", str(tmp_path / "text.pt"))
    torch.save(torch.zeros(1, 3, 56, 28), tmp_path / "x.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    assert "list.pt: expected a non-empty dict of key -> tensor" in refused(
        "--input", str(tmp_path / "x.pt"), "--reference", str(tmp_path / "list.pt"))
    assert "reference outputs file" in refused("--input", str(tmp_path / "x.pt"), "--reference",
                                               str(tmp_path / "absent.pt"))


def test_comparison_names_shape_mismatch_and_tolerance_edges():
    ref = {"a": torch.tensor([1.0, 100.0]), "b": torch.zeros(2, 2), "c": torch.ones(1)}
    ours = {"a": torch.tensor([1.0 + 1.9e-4, 100.0 + 0.0100]), "b": torch.zeros(4)}
    rows = {r.key: r for r in compare_outputs(ours, ref, atol=1e-4, rtol=1e-4)}
    assert rows["a"].ok and rows["a"].max_abs_diff == pytest.approx(0.01, rel=1e-3)  # within atol + rtol * 100
    assert not rows["b"].ok and rows["b"].problem == "our shape (4,)"
    assert not rows["c"].ok and rows["c"].problem == "missing from our outputs"
    text = describe_comparison(list(rows.values()), 1e-4, 1e-4)
    assert "1 of 3 key(s) within atol=0.0001, rtol=0.0001; 2 FAILED" in text
    tight = compare_outputs(ours, {"a": ref["a"]}, atol=1e-4, rtol=1e-5)
    assert not tight[0].ok
