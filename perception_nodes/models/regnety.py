"""RegNetY-200MF with timm's `regnety_002` state-dict layout.

Written from the published architecture (see ../shared/compat/README.md, RegNetY section) so a
timm `regnety_002` state-dict loads strictly: stem, stages s1..s4 (depths 1, 1, 4, 7; widths
24, 56, 152, 368; group width 8), Y-blocks with squeeze-excitation sized on the *block input*
width, a 1x1 conv + BN downsample in each stage's first block, and `head.fc`.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import torch
from torch import nn

from perception_nodes.models import weights_file
from perception_nodes.models.weights_file import compare_state

STEM_WIDTH = 32
DEPTHS = (1, 1, 4, 7)
WIDTHS = (24, 56, 152, 368)
GROUP_WIDTH = 8
SE_RATIO = 0.25
BN_EPS = 1e-5
# The classifier's pre-processing (ImageNet statistics, RGB in [0, 1]).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ConvNormAct(nn.Module):
    """timm ConvNormAct: conv (no bias) -> BN -> optional ReLU; keys `.conv`, `.bn`."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, groups: int = 1,
                 act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=BN_EPS)
        self.act = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class SqueezeExcite(nn.Module):
    """SE gate: global pool -> fc1 (1x1 conv) -> ReLU -> fc2 -> sigmoid, scales the input."""

    def __init__(self, channels: int, reduced: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(channels, reduced, 1, bias=True)
        self.act = nn.ReLU(inplace=True)
        self.fc2 = nn.Conv2d(reduced, channels, 1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.fc2(self.act(self.fc1(x.mean((2, 3), keepdim=True))))
        return x * gate.sigmoid()


class YBlock(nn.Module):
    """RegNetY bottleneck (bottle ratio 1): 1x1 -> grouped 3x3 -> SE -> 1x1, plus shortcut."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = ConvNormAct(cin, cout, 1)
        self.conv2 = ConvNormAct(cout, cout, 3, stride, groups=cout // GROUP_WIDTH)
        # timm sizes the SE reduction on the block's input width, not its output (e.g. 14 in s3.b1).
        self.se = SqueezeExcite(cout, int(round(cin * SE_RATIO)))
        self.conv3 = ConvNormAct(cout, cout, 1, act=False)
        self.downsample = (ConvNormAct(cin, cout, 1, stride, act=False)
                           if stride != 1 or cin != cout else nn.Identity())
        self.act3 = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv3(self.se(self.conv2(self.conv1(x))))
        return self.act3(out + self.downsample(x))


class RegStage(nn.Sequential):
    """A stage of blocks named b1..bN (timm's naming); the first block strides by 2."""

    def __init__(self, cin: int, cout: int, depth: int) -> None:
        super().__init__()
        for i in range(depth):
            self.add_module(f"b{i + 1}", YBlock(cin if i == 0 else cout, cout, 2 if i == 0 else 1))


class ClassifierHead(nn.Module):
    """Global average pool -> Linear (`head.fc`)."""

    def __init__(self, features: int, num_classes: int) -> None:
        super().__init__()
        self.fc = nn.Linear(features, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x.mean((2, 3)))


class RegNetY(nn.Module):
    """RegNetY-200MF (timm `regnety_002`). Input N x 3 x H x W (normalised RGB); output logits."""

    def __init__(self, num_classes: int = 4, depths: Sequence[int] = DEPTHS,
                 widths: Sequence[int] = WIDTHS) -> None:
        super().__init__()
        self.stem = ConvNormAct(3, STEM_WIDTH, 3, 2)
        cin = STEM_WIDTH
        for i, (depth, width) in enumerate(zip(depths, widths)):
            self.add_module(f"s{i + 1}", RegStage(cin, width, depth))
            cin = width
        self.num_features = cin
        self.head = ClassifierHead(cin, num_classes)
        self._init_weights()

    def _init_weights(self) -> None:
        # timm's init: He-normal on fan_out (per group), Linear std 0.01, conv3 BN zeroed so each
        # residual block starts as identity (helps training from scratch).
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                fan_out = module.kernel_size[0] * module.kernel_size[1] * module.out_channels
                nn.init.normal_(module.weight, 0.0, (2.0 / (fan_out // module.groups)) ** 0.5)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, 0.0, 0.01)
                nn.init.zeros_(module.bias)
        for module in self.modules():
            if isinstance(module, YBlock):
                nn.init.zeros_(module.conv3.bn.weight)

    def forward_features(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        for name in ("s1", "s2", "s3", "s4"):
            x = getattr(self, name)(x)
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.forward_features(x))


def regnety_002(num_classes: int = 4) -> RegNetY:
    """The timm-named constructor."""
    return RegNetY(num_classes=num_classes)


def extract_state_dict(obj: object) -> Mapping[str, torch.Tensor]:
    """A plain state-dict from a checkpoint object: the dict itself, or under a common wrapper key."""
    if isinstance(obj, Mapping):
        for key in ("state_dict", "model", "model_state_dict"):
            inner = obj.get(key)
            if isinstance(inner, Mapping):
                return inner
        return obj
    raise ValueError(f"checkpoint is a {type(obj).__name__}, not a state-dict")


def compare_state_dict(model: nn.Module, state: Mapping[str, torch.Tensor]
                       ) -> tuple[list[str], list[str], list[str]]:
    """(missing, unexpected, mis-shaped) keys of `state` against `model`; mis-shaped as text."""
    report = compare_state(model, state)
    return report.missing, report.unexpected, [f"{k}: checkpoint {list(got)} vs model {list(want)}"
                                               for k, got, want in report.mismatched]


def load_strict(model: nn.Module, state: Mapping[str, torch.Tensor], source: str = "state-dict",
                expected: str = "") -> None:
    """Load with every key and shape matching (fp16 tensors are cast to the model's dtype); a mismatch is a
    WeightsError naming `source` and the keys."""
    weights_file.load_strict(model, state, source, "RegNetY-200MF", expected)
