"""PINet (key-point lane detector), CULane variant, re-implemented from the published layout.

Module names and registration order follow koyeongmin/PINet_new CULane/ so that a released
`<epoch>_<loss>_lane_detection_network.pkl` state dict loads with strict=True (see
../shared/compat/README.md and pinet_culane_state_dict_manifest.json):

    resizing            stem: three stride-2 3x3 convs (x8 down), BN + PReLU between them
    layer1 .. layerN    hourglass blocks; each returns [confidence, offset, instance] at stride 8

`PINet(n_blocks=4, width=128)` is the published network (input Nx3x256x512 BGR / 255,
grid 32x64). The network can be cut: `PINet(n_blocks=2)` keeps the first two blocks, and
`load_pinet_state_dict` accepts a full checkpoint for a cut network (the extra blocks'
keys are reported as unused, never silently). `width` scales every channel count for a
small bundled model; the published layout needs width=128.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import torch
from torch import nn

from perception_nodes.models.weights_file import (Checkpoint, WeightsError, compare_state, load_torch_file,
                                                state_dict_of)

Results = list[list[torch.Tensor]]  # per block: [confidence Nx1xHxW, offset Nx2xHxW, instance NxKxHxW]

FEATURE_SIZE = 4     # instance embedding channels (p.feature_size)
GRID_STRIDE = 8      # p.resize_ratio: one output cell = 8x8 input pixels
INPUT_HW = (256, 512)  # published input size (H, W)


class ConvBnPrelu(nn.Module):
    """Conv2D_BatchNorm_Relu: conv -> BN -> PReLU in `cbr_unit`, or a bare conv when acti=False."""

    def __init__(self, cin: int, cout: int, k: int, pad: int, stride: int, acti: bool = True) -> None:
        super().__init__()
        conv = nn.Conv2d(cin, cout, k, padding=pad, stride=stride, bias=True)
        self.cbr_unit = nn.Sequential(conv, nn.BatchNorm2d(cout), nn.PReLU()) if acti else conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cbr_unit(x)


class Bottleneck(nn.Module):
    """Same-resolution bottleneck (1x1 -> 3x3 -> 1x1), no identity; PReLU after unless residual=True."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        mid = cin // 4 if cin >= 4 else cin
        self.conv1 = ConvBnPrelu(cin, mid, 1, 0, 1)
        self.conv2 = ConvBnPrelu(mid, mid, 3, 1, 1)
        self.conv3 = nn.Conv2d(mid, cout, 1)  # a bare conv here (key conv3.weight, no cbr_unit)
        self.prelu = nn.PReLU()

    def forward(self, x: torch.Tensor, residual: bool = False) -> torch.Tensor:
        out = self.conv3(self.conv2(self.conv1(x)))  # the original adds no identity here
        return out if residual else self.prelu(out)


class BottleneckDown(nn.Module):
    """Stride-2 bottleneck (3x3 s2 -> 3x3 -> 1x1). As a skip branch (residual=True) the PReLU is skipped."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        mid = cin // 4 if cin >= 4 else cin
        self.conv1 = ConvBnPrelu(cin, mid, 3, 1, 2)
        self.conv2 = ConvBnPrelu(mid, mid, 3, 1, 1)
        self.conv3 = nn.Conv2d(mid, cout, 1)  # a bare conv here (key conv3.weight, no cbr_unit)
        self.prelu = nn.PReLU()

    def forward(self, x: torch.Tensor, residual: bool = False) -> torch.Tensor:
        out = self.conv3(self.conv2(self.conv1(x)))
        return out if residual else self.prelu(out)


class BottleneckUp(nn.Module):
    """x2 up bottleneck: transposed 3x3 s2 (+BN+PReLU) -> 3x3 -> 1x1; conv3's output as is.

    `prelu` is in the published state dict but the original's forward never applies it here.
    """

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        mid = cin // 4 if cin >= 4 else cin
        self.conv1 = nn.Sequential(nn.ConvTranspose2d(cin, mid, 3, 2, 1, 1), nn.BatchNorm2d(mid), nn.PReLU())
        self.conv2 = ConvBnPrelu(mid, mid, 3, 1, 1)
        self.conv3 = nn.Conv2d(mid, cout, 1)  # a bare conv here (key conv3.weight, no cbr_unit)
        self.prelu = nn.PReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv3(self.conv2(self.conv1(x)))


class Output(nn.Module):
    """Head: 3x3 (C/2) -> 3x3 (C/4) -> 1x1 to out_size, no activation on the last conv."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv1 = ConvBnPrelu(cin, cin // 2, 3, 1, 1)
        self.conv2 = ConvBnPrelu(cin // 2, cin // 4, 3, 1, 1)
        self.conv3 = ConvBnPrelu(cin // 4, cout, 1, 0, 1, acti=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv3(self.conv2(self.conv1(x)))


class HourglassSame(nn.Module):
    """Four downs, four same-resolution bottlenecks, four ups, each up fed a stride-2 skip branch.

    residual1 reads down3's output and residual4 the hourglass input (so residual4 has cin inputs);
    bn .. bn4 / prelu sit between the stages, none after up4.
    """

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.down1 = BottleneckDown(cin, cout)
        self.down2 = BottleneckDown(cout, cout)
        self.down3 = BottleneckDown(cout, cout)
        self.down4 = BottleneckDown(cout, cout)
        self.same1 = Bottleneck(cout, cout)
        self.same2 = Bottleneck(cout, cout)
        self.same3 = Bottleneck(cout, cout)
        self.same4 = Bottleneck(cout, cout)
        self.up1 = BottleneckUp(cout, cout)
        self.up2 = BottleneckUp(cout, cout)
        self.up3 = BottleneckUp(cout, cout)
        self.up4 = BottleneckUp(cout, cout)
        self.residual1 = BottleneckDown(cout, cout)
        self.residual2 = BottleneckDown(cout, cout)
        self.residual3 = BottleneckDown(cout, cout)
        self.residual4 = BottleneckDown(cin, cout)
        self.bn = nn.BatchNorm2d(cout)
        self.bn1 = nn.BatchNorm2d(cout)
        self.bn2 = nn.BatchNorm2d(cout)
        self.bn3 = nn.BatchNorm2d(cout)
        self.bn4 = nn.BatchNorm2d(cout)
        self.prelu = nn.PReLU()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d1 = self.down1(x)
        d2 = self.down2(d1)
        d3 = self.down3(d2)
        d4 = self.down4(d3)
        feature = self.same2(self.same1(d4), residual=True)  # returned beside the results
        out = self.same4(self.same3(self.prelu(self.bn(feature))), residual=True)
        out = self.up1(self.prelu(self.bn1(out + self.residual1(d3, residual=True))))
        out = self.up2(self.prelu(self.bn2(out + self.residual2(d2, residual=True))))
        out = self.up3(self.prelu(self.bn3(out + self.residual3(d1, residual=True))))
        out = self.up4(self.prelu(self.bn4(out + self.residual4(x, residual=True))))
        return out, feature


class HourglassBlock(nn.Module):
    """Hourglass + three heads; the confidence is fed back (re3) into the block's output."""

    def __init__(self, cin: int, cout: int, feature_size: int = FEATURE_SIZE, input_re: bool = True) -> None:
        super().__init__()
        self.layer1 = HourglassSame(cin, cout)
        self.re1 = Bottleneck(cout, cout)
        self.re2 = nn.Conv2d(cout, cout, 1, padding=0, stride=1, bias=True)
        self.re3 = nn.Conv2d(1, cout, 1, padding=0, stride=1, bias=True)
        self.out_confidence = Output(cout, 1)
        self.out_offset = Output(cout, 2)
        self.out_instance = Output(cout, feature_size)
        self.bn1 = nn.BatchNorm2d(cout)
        self.bn2 = nn.BatchNorm2d(cout)
        self.bn3 = nn.BatchNorm2d(1)
        self.prelu = nn.PReLU()
        self.input_re = input_re

    def forward(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        out, feature = self.layer1(self.prelu(self.bn1(x)))
        out_a = self.re1(self.prelu(self.bn2(out)))
        out = self.re2(out_a)
        confidence = self.out_confidence(out_a)
        offset = self.out_offset(out_a)
        instance = self.out_instance(out_a)
        fed_back = self.re3(self.prelu(self.bn3(confidence)))
        out = out + fed_back + x if self.input_re else out + fed_back
        return [confidence, offset, instance], out, feature


class ResizeLayer(nn.Module):
    """Stem: 3 -> C/4 -> C/2 -> C, each a stride-2 3x3 conv. bn3 exists in the checkpoint but is unused."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv1 = ConvBnPrelu(cin, cout // 4, 3, 1, 2, acti=False)
        self.conv2 = ConvBnPrelu(cout // 4, cout // 2, 3, 1, 2, acti=False)
        self.conv3 = ConvBnPrelu(cout // 2, cout, 3, 1, 2, acti=False)
        self.bn1 = nn.BatchNorm2d(cout // 4)
        self.bn2 = nn.BatchNorm2d(cout // 2)
        self.bn3 = nn.BatchNorm2d(cout)
        self.prelu = nn.PReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.prelu(self.bn1(self.conv1(x)))
        out = self.prelu(self.bn2(self.conv2(out)))
        return self.conv3(out)


def check_input(x: torch.Tensor) -> None:
    if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % 128 or x.shape[3] % 128:
        raise ValueError(f"PINet input must be Nx3xHxW with H, W multiples of 128, got {tuple(x.shape)}")


class PINet(nn.Module):
    """lane_detection_network: stem + n_blocks hourglass blocks (layer1..layerN)."""

    def __init__(self, n_blocks: int = 4, width: int = 128, feature_size: int = FEATURE_SIZE) -> None:
        super().__init__()
        if not 1 <= n_blocks <= 8:
            raise ValueError(f"n_blocks must be in 1..8, got {n_blocks}")
        if width % 8 or width < 16:
            raise ValueError(f"width must be a multiple of 8 and >= 16, got {width}")
        self.n_blocks, self.width, self.feature_size = n_blocks, width, feature_size
        self.resizing = ResizeLayer(3, width)
        for i in range(1, n_blocks + 1):
            self.add_module(f"layer{i}", HourglassBlock(width, width, feature_size))

    def blocks(self) -> list[HourglassBlock]:
        return [getattr(self, f"layer{i}") for i in range(1, self.n_blocks + 1)]

    def forward(self, x: torch.Tensor) -> tuple[Results, list[torch.Tensor]]:
        """x: Nx3xHxW BGR in [0, 1], H and W multiples of 128. Returns (results, features) per block."""
        check_input(x)
        out = self.resizing(x)
        results: Results = []
        features: list[torch.Tensor] = []
        for block in self.blocks():
            result, out, feature = block(out)
            results.append(result)
            features.append(feature)
        return results, features


OUTPUT_NAMES = ("confidence", "offset", "instance")


def named_outputs(model: PINet, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Every output under the reference's key names: `resizing` (the stem), `block{i}.confidence` /
    `.offset` / `.instance` / `.feature` for each block, and the last block's three without a prefix."""
    check_input(x)
    out = model.resizing(x)
    named = {"resizing": out}
    for i, block in enumerate(model.blocks(), 1):
        result, out, feature = block(out)
        named.update({f"block{i}.{name}": t for name, t in zip(OUTPUT_NAMES, result)})
        named[f"block{i}.feature"] = feature
    return {**dict(zip(OUTPUT_NAMES, result)), **named}


PINET_EXPECTED = "a PINet checkpoint: a roadsense .pt or a published CULane .pkl"
CUT_NOTE = "{n} entries of the cut-off blocks not used"


def network_name(model: PINet) -> str:
    return f"PINet(n_blocks={model.n_blocks}, width={model.width})"


def _fitted(model: PINet, state: Mapping[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """(state without a DataParallel "module." prefix, the keys of blocks beyond model.n_blocks: a cut)."""
    state = dict(state)
    if any(k.startswith("module.") for k in state):  # DataParallel-saved: strip the prefix
        state = {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}
    cut = {f"layer{i}." for i in range(model.n_blocks + 1, 64)}
    unused = sorted(k for k in state if any(k.startswith(p) for p in cut))
    if unused and not any(k.startswith(f"layer{model.n_blocks}.") for k in state):
        unused = []  # not a cut: those keys are plainly unexpected
    return state, unused


def pinet_checkpoint_of(model: PINet, state: Mapping[str, torch.Tensor], source: str = "checkpoint",
                        info: dict | None = None) -> Checkpoint:
    """`state` matched with `model`; blocks beyond model.n_blocks may be present (cut network): not used."""
    state, unused = _fitted(model, state)
    return Checkpoint(source, network_name(model), model, state, PINET_EXPECTED, unused, CUT_NOTE, info or {})


def load_pinet_state_dict(model: PINet, state: Mapping[str, torch.Tensor], source: str = "checkpoint") -> list[str]:
    """Strictly load `state` into `model`; blocks beyond model.n_blocks may be present (cut network).

    Returns the unused keys of the cut-off blocks. Raises WeightsError naming missing, unexpected
    and mis-shaped keys in plain words.
    """
    return pinet_checkpoint_of(model, state, source).load().skipped


def check_state_dict(model: nn.Module, state: Mapping[str, torch.Tensor], limit: int = 5) -> list[str]:
    """Plain-words list of mismatches between `state` and model.state_dict() (empty when it loads strictly)."""
    return compare_state(model, state).problems(limit)


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict, dict]:
    """A published .pkl (flat state dict) or our .pt ({'state_dict', 'config', 'meta'}) -> (state, config, meta)."""
    obj = load_torch_file(path, PINET_EXPECTED)
    if isinstance(obj, Mapping) and "state_dict" in obj:
        state, config, meta = obj["state_dict"], dict(obj.get("config", {})), dict(obj.get("meta") or {})
    else:
        state, config, meta = obj, {}, {}
    return state_dict_of(state, path, "a PINet state dict or a dict with 'state_dict'", PINET_EXPECTED), config, meta


def infer_config(state: Mapping[str, torch.Tensor], source: str | Path = "the state dict") -> dict:
    """n_blocks and width read off a state dict's keys and shapes."""
    blocks = {int(k.split(".")[0][5:]) for k in state if k.startswith("layer") and k.split(".")[0][5:].isdigit()}
    conv3 = state.get("resizing.conv3.cbr_unit.weight")
    if not blocks or conv3 is None:
        raise WeightsError(source, "is not a PINet state dict: no 'resizing.conv3.cbr_unit.weight' / 'layerN.' keys",
                           ("resizing.conv3.cbr_unit.weight",), PINET_EXPECTED)
    return {"n_blocks": max(blocks), "width": int(conv3.shape[0])}


def pinet_checkpoint(path: str | Path, n_blocks: int | None = None) -> Checkpoint:
    """The file matched with the PINet its keys and shapes describe (cut to n_blocks), not loaded yet;
    info: {"config": the file's config with n_blocks and width, "entries": how many the file holds,
    "blocks": how many hourglass blocks it holds}."""
    state, config, _ = read_checkpoint(path)
    config = {**config, **infer_config(state, path)}  # the keys and shapes are authoritative
    blocks = config["n_blocks"]
    if n_blocks is not None:
        if n_blocks > config["n_blocks"]:
            raise WeightsError(path, f"has {config['n_blocks']} hourglass block(s); cannot run {n_blocks}")
        config["n_blocks"] = n_blocks
    model = PINet(n_blocks=config["n_blocks"], width=config["width"])
    return pinet_checkpoint_of(model, state, str(path), {"config": config, "entries": len(state),
                                                        "blocks": blocks})


def build_from_checkpoint(path: str | Path, n_blocks: int | None = None) -> tuple[PINet, dict]:
    """Build a PINet matching the checkpoint (optionally cut to n_blocks), load strictly, eval mode."""
    checkpoint = pinet_checkpoint(path, n_blocks)
    checkpoint.load()
    return checkpoint.model.eval(), checkpoint.info["config"]
