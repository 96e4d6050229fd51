"""models/weights_file.py, the checkpoint helper every network loads through: one report (LoadReport) and one
error (WeightsError) naming the file and the keys, for a missing key, an unexpected key, a wrong shape, an
unreadable or absent file; every network's loader raises it; the bundled weights are named in one place."""
from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch
from torch import nn

from perception_nodes.models.weights_file import (Checkpoint, MissingWeightsFile, WeightsError, compare_state,
                                                  for_parameter, load_strict, load_torch_file, state_dict_of)


class Tiny(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.bn = nn.BatchNorm2d(4)


def state() -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in Tiny().state_dict().items()}


def refused(broken: dict, tmp_path: Path) -> WeightsError:
    with pytest.raises(WeightsError) as info:
        load_strict(Tiny(), broken, tmp_path / "tiny.pt", "Tiny", "a Tiny state dict")
    error = info.value
    assert error.file == str(tmp_path / "tiny.pt")
    assert str(error).startswith(f"{tmp_path / 'tiny.pt'} does not fit Tiny")
    assert str(error).endswith("; expected a Tiny state dict")
    return error


def test_an_exact_state_dict_loads_and_fp16_is_cast_to_the_network(tmp_path: Path) -> None:
    sd = {k: v.half() if v.is_floating_point() else v for k, v in state().items()}
    model = Tiny()
    report = load_strict(model, sd, tmp_path / "tiny.pt", "Tiny")
    assert report.ok and report.loaded == len(sd) and report.problems() == [] and report.counts() == (
        "0 missing, 0 unexpected, 0 mis-shaped")
    assert model.conv.weight.dtype == torch.float32 and torch.equal(model.conv.weight, sd["conv.weight"].float())


def test_a_missing_key_is_named_with_the_file(tmp_path: Path) -> None:
    broken = state()
    del broken["bn.running_var"]
    error = refused(broken, tmp_path)
    assert error.keys == ("bn.running_var",)
    assert "(1 missing, 0 unexpected, 0 mis-shaped)" in str(error)
    assert "1 key(s) missing from the checkpoint: bn.running_var [4]" in str(error)


def test_an_unexpected_key_is_named_with_the_file(tmp_path: Path) -> None:
    error = refused({**state(), "head.weight": torch.zeros(2, 5)}, tmp_path)
    assert error.keys == ("head.weight",)
    assert "1 unexpected key(s), in the checkpoint but not in the network: head.weight [2, 5]" in str(error)


def test_a_wrong_shape_is_named_with_both_shapes(tmp_path: Path) -> None:
    error = refused({**state(), "conv.weight": torch.zeros(4, 3, 5, 5)}, tmp_path)
    assert error.keys == ("conv.weight",)
    assert "wrong shape for conv.weight: checkpoint has [4, 3, 5, 5], network needs [4, 3, 3, 3]" in str(error)


def test_skipped_entries_are_counted_not_loaded_and_long_lists_are_cut() -> None:
    extra = {f"pose.{i}": torch.zeros(1) for i in range(12)}
    report = compare_state(Tiny(), {**state(), **extra}, skip=set(extra), skip_note="{n} pose entries skipped")
    assert report.ok and len(report.skipped) == 12 and "12 pose entries skipped" in report.describe()
    checkpoint = Checkpoint("f.pt", "Tiny", Tiny(), {**state(), **extra}, skip=set(extra))
    assert checkpoint.load().ok  # the skipped ones are not handed to load_state_dict
    wide = compare_state(Tiny(), {**state(), **{f"x{i}": torch.zeros(1) for i in range(12)}})
    assert "... (4 more)" in wide.describe() and "x11" in wide.describe(limit=None)


def test_an_unreadable_file_is_named_with_what_was_expected(tmp_path: Path) -> None:
    text = tmp_path / "notes.pt"
    text.write_text("these are not weights\n")
    with pytest.raises(WeightsError, match=rf"^{text} is not a readable torch weights file .*; expected a thing$"):
        load_torch_file(text, "a thing")
    with pytest.raises(MissingWeightsFile, match=rf"^{tmp_path / 'absent.pt'} does not exist; expected a thing$"):
        load_torch_file(tmp_path / "absent.pt", "a thing")
    assert issubclass(MissingWeightsFile, FileNotFoundError)  # callers catching FileNotFoundError still do


def test_entries_that_are_not_tensors_are_named(tmp_path: Path) -> None:
    with pytest.raises(WeightsError) as info:
        state_dict_of({"format": "x", "names": [], "w": torch.zeros(1)}, tmp_path / "b.pt", "a Tiny state dict")
    assert str(info.value) == f"{tmp_path / 'b.pt'} is not a Tiny state dict: format, names are not tensors"
    assert info.value.keys == ("format", "names")
    with pytest.raises(WeightsError, match="holds a list, not a Tiny state dict"):
        state_dict_of([1], tmp_path / "b.pt", "a Tiny state dict")


def test_for_parameter_names_the_parameter_and_says_expected_once(tmp_path: Path) -> None:
    with pytest.raises(WeightsError) as info:
        with for_parameter("weights", tmp_path / "t.pt", "a Tiny file"):
            load_strict(Tiny(), {}, tmp_path / "t.pt", "Tiny", "a Tiny state dict")
    text = str(info.value)
    assert text.startswith(f"parameter 'weights': {tmp_path / 't.pt'} does not fit Tiny") and "a Tiny file" not in text
    assert info.value.parameter == "weights" and "conv.weight" in info.value.keys
    error = pickle.loads(pickle.dumps(info.value))  # batch workers hand errors back through pickle
    assert str(error) == text and error.keys == info.value.keys


def test_every_network_raises_the_one_error_naming_the_file_and_keys(tmp_path: Path) -> None:
    from perception_nodes.detection.detector import load_yolov5
    from perception_nodes.detection.lights import load_classifier
    from perception_nodes.detection.refiner import BoxRefiner, save_refiner
    from perception_nodes.detection.signs import SignTypeClassifier, save_sign_classifier
    from perception_nodes.models.box_refiner import RefinerNet
    from perception_nodes.models.pinet import PINet, build_from_checkpoint
    from perception_nodes.models.regnety import RegNetY
    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig, load_sgdepth
    from perception_nodes.models.sign_type import SignTypeNet
    from perception_nodes.models.yolov5 import YOLOv5

    def without(model: nn.Module, key: str) -> dict:
        assert key in model.state_dict()
        return {k: v for k, v in model.state_dict().items() if k != key}

    files = {"sgdepth": without(SGDepth(SGDepthConfig.slim(8)), "seg.multires.convs.0.bias"),
             "pinet": without(PINet(n_blocks=1, width=16), "layer1.re1.conv1.cbr_unit.0.bias"),
             "yolov5": without(YOLOv5(nc=3, size="n", width_multiple=0.125), "model.0.conv.weight"),
             "lights": without(RegNetY(num_classes=4), "head.fc.bias")}
    loaders = {"sgdepth": lambda p: load_sgdepth(p, SGDepthConfig.slim(8)), "pinet": build_from_checkpoint,
               "yolov5": load_yolov5, "lights": load_classifier}
    for name, sd in files.items():
        path = tmp_path / f"{name}.pt"
        torch.save(sd, path)
        with pytest.raises(WeightsError) as info:
            loaders[name](path)
        key = next(k for k in info.value.keys)
        assert info.value.file == str(path) and str(path) in str(info.value) and key in str(info.value), name
        assert "1 missing" in str(info.value) and info.value.expected, name
    save_sign_classifier(tmp_path / "signs.pt", SignTypeNet(width=8), 16)  # a width the file does not hold
    with pytest.raises(WeightsError, match=r"signs.pt does not fit SignTypeNet\(width=16\)"):
        SignTypeClassifier(tmp_path / "signs.pt")
    save_refiner(tmp_path / "refiner.pt", RefinerNet(8, (64, 32)), "pedestrian")
    bundle = torch.load(tmp_path / "refiner.pt", weights_only=True)
    bundle["state_dict"].pop("head.3.bias")
    torch.save(bundle, tmp_path / "refiner.pt")
    with pytest.raises(WeightsError, match=r"refiner.pt does not fit RefinerNet.*head\.3\.bias"):
        BoxRefiner(tmp_path / "refiner.pt")


def test_the_bundled_weights_are_named_in_one_place() -> None:
    from perception_nodes import classes, paths
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS as SGDEPTH
    from perception_nodes.detection.lights import DEFAULT_WEIGHTS as LIGHTS
    from perception_nodes.lanes.pipeline import DEFAULT_WEIGHTS as PINET

    assert (SGDEPTH, PINET, LIGHTS) == tuple(paths.bundled_weights(n) for n in ("sgdepth", "pinet", "lights"))
    assert {f"refiner_{c}" for c in classes.REFINER_CATEGORIES} <= set(paths.BUNDLED_WEIGHTS)
    on_disk = {p.name for p in paths.WEIGHTS_DIR.glob("*.pt")}
    if on_disk:  # every bundled file is listed, and every listed one is there (with its card)
        assert on_disk == set(paths.BUNDLED_WEIGHTS.values())
        assert all((paths.WEIGHTS_DIR / n).with_suffix(".md").is_file() for n in on_disk)
    with pytest.raises(KeyError, match="no bundled weights for 'nope'"):
        paths.bundled_weights("nope")
