"""ResNet-18 encoder with torchvision's key names (conv1, bn1, layer1..4, downsample.0/1), no fc.

torchvision is not importable beside our torch, so this is written out. `base_width` scales every
stage (64 -> the published layout; 32 or 16 give slim variants that are cheap enough to train and
bundle on a CPU). The encoder returns the five feature maps SGDepth's decoder consumes, like
monodepth2's ResnetEncoder: stem (1/2), layer1 (1/4), layer2 (1/8), layer3 (1/16), layer4 (1/32).
"""
from __future__ import annotations

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; a 1x1 conv + BN `downsample` when the shape changes."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """The torchvision resnet18 trunk (no avgpool / fc), `in_channels` 3 (depth) or 6 (pose)."""

    def __init__(self, base_width: int = 64, in_channels: int = 3) -> None:
        super().__init__()
        w = base_width
        self.channels = (w, w, 2 * w, 4 * w, 8 * w)
        self.conv1 = nn.Conv2d(in_channels, w, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._stage(w, w, 1)
        self.layer2 = self._stage(w, 2 * w, 2)
        self.layer3 = self._stage(2 * w, 4 * w, 2)
        self.layer4 = self._stage(4 * w, 8 * w, 2)
        self._init_weights()

    @staticmethod
    def _stage(in_ch: int, out_ch: int, stride: int) -> nn.Sequential:
        return nn.Sequential(BasicBlock(in_ch, out_ch, stride), BasicBlock(out_ch, out_ch, 1))

    def _init_weights(self) -> None:
        # torchvision's init: Kaiming for convs, BN weight 1 / bias 0
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        stem = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(stem))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [stem, f1, f2, f3, f4]


class ResnetEncoder(nn.Module):
    """Wrapper so keys read `<prefix>.encoder.encoder.*` exactly as SGDepth's checkpoint."""

    def __init__(self, base_width: int = 64, in_channels: int = 3) -> None:
        super().__init__()
        self.encoder = ResNet18(base_width, in_channels)
        self.num_ch_enc = self.encoder.channels

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.encoder(x)
