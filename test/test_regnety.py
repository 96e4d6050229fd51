"""RegNetY-200MF: timm regnety_002 key layout, strict loading, shapes."""
from __future__ import annotations

import json

import pytest
import torch

from perception_nodes.models.regnety import RegNetY, compare_state_dict, load_strict
from perception_nodes.paths import shared_dir

torch.set_num_threads(1)
MANIFEST = shared_dir() / "compat" / "regnety_002_state_dict_manifest.json"


@pytest.fixture(scope="module")
def model() -> RegNetY:
    return RegNetY(num_classes=4).eval()


@pytest.fixture(scope="module")
def manifest() -> list:
    if not MANIFEST.is_file():
        pytest.skip(f"{MANIFEST} absent (../shared not mounted): cannot check the timm layout")
    return json.loads(MANIFEST.read_text())["entries"]


def _state_from_manifest(entries: list) -> dict[str, torch.Tensor]:
    """A state-dict built only from the manifest's keys, shapes and dtypes (as a timm file would be)."""
    generator = torch.Generator().manual_seed(0)
    return {key: (torch.randn(shape, generator=generator) if dtype == "float32"
                  else torch.zeros(shape, dtype=getattr(torch, dtype)))
            for key, shape, dtype in entries}


def test_keys_shapes_and_order_match_timm_manifest(model: RegNetY, manifest: list) -> None:
    ours = [[k, list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in model.state_dict().items()]
    assert ours == manifest


def test_strict_load_of_manifest_state_dict(manifest: list) -> None:
    state = _state_from_manifest(manifest)
    model = RegNetY(num_classes=4)
    load_strict(model, state)
    assert torch.equal(model.state_dict()["s4.b7.conv3.conv.weight"], state["s4.b7.conv3.conv.weight"])
    assert torch.equal(model.head.fc.bias, state["head.fc.bias"])


def test_mismatch_is_reported(model: RegNetY, manifest: list) -> None:
    state = _state_from_manifest(manifest)
    del state["s3.b2.se.fc1.bias"]
    state["extra.weight"] = torch.zeros(1)
    state["head.fc.weight"] = torch.zeros(10, 368)
    missing, unexpected, misshaped = compare_state_dict(model, state)
    assert missing == ["s3.b2.se.fc1.bias"] and unexpected == ["extra.weight"]
    assert len(misshaped) == 1 and misshaped[0].startswith("head.fc.weight")
    with pytest.raises(ValueError, match="1 missing, 1 unexpected, 1 mis-shaped"):
        load_strict(RegNetY(num_classes=4), state)


def test_parameter_count_matches_published(model: RegNetY) -> None:
    assert sum(p.numel() for p in model.parameters()) == 2_795_472


def test_forward_shape_at_56x28(model: RegNetY) -> None:
    with torch.inference_mode():
        x = torch.randn(3, 3, 56, 28)
        assert model.forward_features(x).shape == (3, 368, 2, 1)
        assert model(x).shape == (3, 4)


def test_se_width_follows_block_input(model: RegNetY) -> None:
    # timm rounds 0.25 x the block's *input* channels: 56 -> 14 in s3.b1, 152 -> 38 after.
    assert model.s3.b1.se.fc1.out_channels == 14
    assert model.s3.b2.se.fc1.out_channels == 38
    assert model.s4.b1.conv2.conv.groups == 46
