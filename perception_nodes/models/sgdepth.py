"""SGDepth ("SGDepth full", split_pos 1) in torch, with the published model.pth key layout.

    common.encoder.encoder.*        ResNet-18 (torchvision names)
    common.decoder.blocks.step_0    the first decoder conv, shared by both tasks
    depth.decoder.blocks.step_1..9  depth decoder tail      depth.multires.convs.0..3  sigmoid disparity heads
    seg.decoder.blocks.step_1..9    segmentation tail       seg.multires.convs.0       20 logits
    pose.*                          training-only pose network (optional here)

Decoder (monodepth2's, split into 10 "steps"): for macro step m = 0..4, step 2m is a conv on the
current map, then nearest x2 upsampling and concatenation with the encoder skip of the next finer
scale; step 2m+1 is a conv on that concatenation. Every conv is 3x3 with reflection padding and ELU.
Heads: disp_r comes from step 9 - 2r (r = 0 full, 1 half, 2 quarter, 3 eighth resolution).

The network does not normalise its input (ImageNet normalisation is done outside, as upstream).
`load_sgdepth` loads a checkpoint strictly for every inference key; pose.* is skipped with one log line.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from perception_nodes.models.resnet import ResnetEncoder
from perception_nodes.models.weights_file import (Checkpoint, LoadReport, WeightsError, compare_state, load_strict,
                                                load_torch_file, state_dict_of)

LOG = logging.getLogger(__name__)
PUBLISHED_DEC_CHANNELS = (16, 32, 64, 128, 256)  # fine -> coarse, as monodepth2's num_ch_dec
NUM_DEPTH_SCALES = 4
NUM_SEG_CHANNELS = 20
TRAINING_ONLY_PREFIX = "pose."
OUTPUT_KEYS = tuple(f"disp_{r}" for r in range(NUM_DEPTH_SCALES)) + ("segmentation_logits_0",)


@dataclass(frozen=True)
class SGDepthConfig:
    """Widths of the network; the defaults are the published layout."""

    base_width: int = 64
    decoder_channels: tuple[int, ...] = PUBLISHED_DEC_CHANNELS
    seg_channels: int = NUM_SEG_CHANNELS
    with_pose: bool = False

    @classmethod
    def slim(cls, base_width: int) -> "SGDepthConfig":
        """Encoder and decoder scaled together by base_width / 64 (at least 8 channels a conv)."""
        dec = tuple(max(8, c * base_width // 64) for c in PUBLISHED_DEC_CHANNELS)
        return cls(base_width=base_width, decoder_channels=dec)

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "decoder_channels": list(self.decoder_channels)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SGDepthConfig":
        return cls(base_width=int(data["base_width"]),
                   decoder_channels=tuple(int(c) for c in data["decoder_channels"]),
                   seg_channels=int(data.get("seg_channels", NUM_SEG_CHANNELS)),
                   with_pose=bool(data.get("with_pose", False)))


def _conv3x3(in_ch: int, out_ch: int) -> nn.Conv2d:
    # reflection padding inside the conv keeps the key names `<...>.conv.weight` of the checkpoint
    return nn.Conv2d(in_ch, out_ch, 3, padding=1, padding_mode="reflect")


class ConvBlock(nn.Module):
    """3x3 reflection-padded conv + ELU (key `conv`)."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.conv = _conv3x3(in_ch, out_ch)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class PartialDecoder(nn.Module):
    """Steps [start, end) of the 10-step decoder; keeps the skip bookkeeping across the split."""

    def __init__(self, enc_channels: tuple[int, ...], dec_channels: tuple[int, ...],
                 start: int, end: int) -> None:
        super().__init__()
        self.start, self.end = start, end
        enc = tuple(reversed(enc_channels))  # coarse -> fine: 512, 256, 128, 64, 64
        dec = tuple(reversed(dec_channels))  # coarse -> fine: 256, 128, 64, 32, 16
        self.out_channels: dict[int, int] = {}
        self.blocks = nn.ModuleDict()
        for step in range(start, end):
            macro, mini = divmod(step, 2)
            if mini == 0:
                in_ch = enc[0] if macro == 0 else dec[macro - 1]
            else:
                in_ch = dec[macro] + (enc[macro + 1] if macro + 1 < len(enc) else 0)
            self.blocks[f"step_{step}"] = ConvBlock(in_ch, dec[macro])
            self.out_channels[step] = dec[macro]

    def forward(self, x: torch.Tensor, skips: list[torch.Tensor]) -> dict[int, torch.Tensor]:
        """x: output of step start-1 (or layer4); skips: encoder maps fine -> coarse. Returns odd-step maps."""
        outputs: dict[int, torch.Tensor] = {}
        for step in range(self.start, self.end):
            macro, mini = divmod(step, 2)
            if mini == 0:
                x = self.blocks[f"step_{step}"](x)
            else:
                x = _upsample_and_skip(x, skips, macro)
                x = self.blocks[f"step_{step}"](x)
                outputs[step] = x
        outputs[-1] = x
        return outputs


def _upsample_and_skip(x: torch.Tensor, skips: list[torch.Tensor], macro: int) -> torch.Tensor:
    """Nearest x2, then concatenate the encoder map of that scale (none at full resolution)."""
    x = nn.functional.interpolate(x, scale_factor=2.0, mode="nearest")
    skip_index = len(skips) - 2 - macro  # macro 0 -> layer3 (1/16), ..., macro 3 -> stem (1/2)
    if skip_index >= 0:
        x = torch.cat([x, skips[skip_index]], dim=1)
    return x


class MultiResHeads(nn.Module):
    """3x3 reflection-padded convs on the odd-step maps; `convs.r` at resolution 1/2^r."""

    def __init__(self, in_channels: list[int], out_ch: int) -> None:
        super().__init__()
        self.convs = nn.ModuleList([_conv3x3(c, out_ch) for c in in_channels])


class Common(nn.Module):
    def __init__(self, cfg: SGDepthConfig) -> None:
        super().__init__()
        self.encoder = ResnetEncoder(cfg.base_width)
        self.decoder = PartialDecoder(self.encoder.num_ch_enc, cfg.decoder_channels, 0, 1)


class TaskBranch(nn.Module):
    """Decoder steps 1..9 plus heads on the odd steps 9, 7, 5, 3 (first `n_heads` of them)."""

    def __init__(self, cfg: SGDepthConfig, enc_channels: tuple[int, ...], out_ch: int, n_heads: int) -> None:
        super().__init__()
        self.decoder = PartialDecoder(enc_channels, cfg.decoder_channels, 1, 10)
        self.head_steps = [9 - 2 * r for r in range(n_heads)]
        self.multires = MultiResHeads([self.decoder.out_channels[s] for s in self.head_steps], out_ch)

    def forward(self, x: torch.Tensor, skips: list[torch.Tensor]) -> list[torch.Tensor]:
        maps = self.decoder(x, skips)
        return [conv(maps[s]) for conv, s in zip(self.multires.convs, self.head_steps)]


class PoseDecoder(nn.Module):
    """monodepth2's pose decoder (1 input feature, 1 frame): axis-angle and translation, scaled 0.01."""

    def __init__(self, enc_ch: int, width: int) -> None:
        super().__init__()
        self.squeeze = nn.Conv2d(enc_ch, width, 1)
        self.conv_1 = nn.Conv2d(width, width, 3, 1, 1)
        self.conv_2 = nn.Conv2d(width, width, 3, 1, 1)
        self.conv_3 = nn.Conv2d(width, 6, 1)

    def forward(self, feature: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.relu(self.squeeze(feature))
        x = torch.relu(self.conv_1(x))
        x = torch.relu(self.conv_2(x))
        out = 0.01 * self.conv_3(x).mean(dim=(2, 3))
        return out[:, :3], out[:, 3:]


class PoseNetwork(nn.Module):
    """Separate 6-channel ResNet-18 on a frame pair (training-only; keys pose.*)."""

    def __init__(self, base_width: int) -> None:
        super().__init__()
        self.encoder = ResnetEncoder(base_width, in_channels=6)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1], 4 * base_width)

    def forward(self, pair: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.decoder(self.encoder(pair)[-1])


class SGDepth(nn.Module):
    """Image (N,3,H,W normalised RGB, H and W multiples of 32) -> disp_0..3 (sigmoid), segmentation_logits_0."""

    def __init__(self, config: SGDepthConfig | None = None) -> None:
        super().__init__()
        self.config = config or SGDepthConfig()
        self.common = Common(self.config)
        enc = self.common.encoder.num_ch_enc
        self.depth = TaskBranch(self.config, enc, 1, NUM_DEPTH_SCALES)
        self.seg = TaskBranch(self.config, enc, self.config.seg_channels, 1)
        if self.config.with_pose:
            self.pose = PoseNetwork(self.config.base_width)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        skips = self.common.encoder(image)
        shared = self.common.decoder(skips[-1], skips)[-1]
        disps = self.depth(shared, skips)
        out = {f"disp_{r}": torch.sigmoid(d) for r, d in enumerate(disps)}
        out["segmentation_logits_0"] = self.seg(shared, skips)[0]
        return out


# ---------------------------------------------------------------- checkpoints
# Read, matched and loaded through models/weights_file.py; here only the layout: the file's widths (ours) or
# the published ones, and pose.*, the training-only network, left out.

SGDEPTH_EXPECTED = "an SGDepth checkpoint: a roadsense bundle or the published model.pth"
POSE_NOTE = "{n} training-only pose.* entries skipped"
CheckpointMismatchError = WeightsError  # the name this module's callers used


def network_name(model: nn.Module) -> str:
    return f"SGDepth(base_width={getattr(model, 'config', SGDepthConfig()).base_width})"


def training_only(model: nn.Module, state_dict: Mapping[str, torch.Tensor]) -> list[str]:
    """The pose.* entries of `state_dict` when `model` has no pose network: left out, not loaded."""
    if any(k.startswith(TRAINING_ONLY_PREFIX) for k in model.state_dict()):
        return []
    return [k for k in state_dict if k.startswith(TRAINING_ONLY_PREFIX)]


def compare_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor]) -> LoadReport:
    """What loading `state_dict` into `model` would do, without loading it."""
    return compare_state(model, state_dict, training_only(model, state_dict), POSE_NOTE)


def load_state_dict_strict(model: nn.Module, state_dict: Mapping[str, torch.Tensor],
                           source: str = "checkpoint") -> LoadReport:
    """Load every inference key strictly; skip pose.* (one log line); raise WeightsError otherwise."""
    report = load_strict(model, state_dict, source, network_name(model), SGDEPTH_EXPECTED,
                         training_only(model, state_dict), POSE_NOTE)
    if report.skipped:
        LOG.info("%s: skipped %d training-only pose.* entries", source, len(report.skipped))
    return report


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], SGDepthConfig, dict]:
    """A published model.pth (flat state dict -> published widths, meta {}) or ours ({config, state_dict, meta})."""
    data = load_torch_file(path, SGDEPTH_EXPECTED)
    if isinstance(data, Mapping) and "state_dict" in data and "config" in data:
        state, config, meta = data["state_dict"], SGDepthConfig.from_dict(data["config"]), data.get("meta")
    else:
        state, config, meta = data, SGDepthConfig(), {}
    return state_dict_of(state, path, "an SGDepth state dict", SGDEPTH_EXPECTED), config, dict(meta or {})


def sgdepth_checkpoint(path: str | Path, config: SGDepthConfig | None = None) -> Checkpoint:
    """The file matched with SGDepth(config, else the file's own), not loaded yet; info: {"meta"}."""
    state_dict, file_config, meta = read_checkpoint(path)
    model = SGDepth(config or file_config)
    return Checkpoint(path, network_name(model), model, state_dict, SGDEPTH_EXPECTED,
                      training_only(model, state_dict), POSE_NOTE, {"meta": meta})


def load_sgdepth(path: str | Path, config: SGDepthConfig | None = None) -> tuple[SGDepth, LoadReport]:
    """Build the network (from the file's config unless given) and load the file strictly, eval mode, fp32."""
    checkpoint = sgdepth_checkpoint(path, config)
    report = checkpoint.load()
    if report.skipped:
        LOG.info("%s: skipped %d training-only pose.* entries", path, len(report.skipped))
    report.meta = checkpoint.info["meta"]
    return checkpoint.model.eval(), report


def save_checkpoint(model: SGDepth, path: str | Path, half: bool = True, meta: dict | None = None) -> None:
    """Our format: {format, config, state_dict (fp16 unless half=False), meta}; pose.* is not bundled."""
    state = {k: (v.half() if half and v.is_floating_point() else v).clone()
             for k, v in model.state_dict().items() if not k.startswith(TRAINING_ONLY_PREFIX)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = {**model.config.to_dict(), "with_pose": False}
    torch.save({"format": "roadsense-sgdepth-1", "config": config,
                "state_dict": state, "meta": meta or {}}, path)
