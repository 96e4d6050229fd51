"""YOLOv5 (v6.x / v7.0 layout) in plain torch.

Module and attribute names follow ultralytics/yolov5 models/common.py and models/yolo.py
exactly, so `YOLOv5(...).state_dict()` has the official keys (`model.<i>.*`) and a
converted official checkpoint loads with strict=True.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

# Official anchors in pixels, per stride 8 / 16 / 32 (yolov5 v6+ yaml).
ANCHORS_PX = (
    ((10, 13), (16, 30), (33, 23)),
    ((30, 61), (62, 45), (59, 119)),
    ((116, 90), (156, 198), (373, 326)),
)
STRIDES = (8.0, 16.0, 32.0)
# (depth_multiple, width_multiple) of the official sizes
SIZES = {"n": (0.33, 0.25), "s": (0.33, 0.50), "m": (0.67, 0.75), "l": (1.0, 1.0)}
BN_EPS, BN_MOMENTUM = 1e-3, 0.03


def _make_divisible(x: float, divisor: int = 8) -> int:
    return int(math.ceil(x / divisor) * divisor)


class Conv(nn.Module):
    """Conv2d (no bias, 'same' padding) -> BatchNorm2d(eps 1e-3) -> SiLU."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, p: int | None = None) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=BN_EPS, momentum=BN_MOMENTUM)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    def __init__(self, c1: int, c2: int, shortcut: bool = True, e: float = 1.0) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_, c2, 3)
        self.add = shortcut and c1 == c2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """CSP bottleneck with 3 convs: cv3(cat(m(cv1(x)), cv2(x)))."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = True) -> None:
        super().__init__()
        c_ = c2 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c1, c_, 1)
        self.cv3 = Conv(2 * c_, c2, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, c_, shortcut, e=1.0) for _ in range(n)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained 5x5 max-pools."""

    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1)
        self.cv2 = Conv(c_ * 4, c2, 1)
        self.m = nn.MaxPool2d(kernel_size=k, stride=1, padding=k // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat((x, y1, y2, self.m(y2)), 1))


class Concat(nn.Module):
    def __init__(self, dimension: int = 1) -> None:
        super().__init__()
        self.d = dimension

    def forward(self, xs: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(xs, self.d)


class Detect(nn.Module):
    """Three 1x1 heads; eval mode decodes to [bs, N, 5 + nc] like the official layer."""

    def __init__(self, nc: int, ch: Sequence[int], anchors_px=ANCHORS_PX, strides=STRIDES) -> None:
        super().__init__()
        self.nc, self.no = nc, nc + 5
        self.nl, self.na = len(anchors_px), len(anchors_px[0])
        stride = torch.tensor(strides, dtype=torch.float32)
        self.register_buffer("stride", stride, persistent=False)
        # official buffer: anchors in grid units (pixels / stride)
        anchors = torch.tensor(anchors_px, dtype=torch.float32) / stride.view(-1, 1, 1)
        self.register_buffer("anchors", anchors)
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in ch)

    def raw(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        """Per level (bs, na, ny, nx, no) raw logits."""
        out = []
        for i, x in enumerate(feats):
            x = self.m[i](x)
            bs, _, ny, nx = x.shape
            out.append(x.view(bs, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2).contiguous())
        return out

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        z = []
        for i, x in enumerate(raw):
            bs, na, ny, nx, no = x.shape
            grid, anchor_grid = self._grid(nx, ny, i, x.dtype, x.device)
            y = x.sigmoid()
            xy = (y[..., :2] * 2 - 0.5 + grid) * self.stride[i]
            wh = (y[..., 2:4] * 2) ** 2 * anchor_grid
            z.append(torch.cat((xy, wh, y[..., 4:]), -1).view(bs, na * ny * nx, no))
        return torch.cat(z, 1)

    def _grid(self, nx: int, ny: int, i: int, dtype: torch.dtype, device: torch.device):
        yv, xv = torch.meshgrid(torch.arange(ny, device=device, dtype=dtype),
                                torch.arange(nx, device=device, dtype=dtype), indexing="ij")
        grid = torch.stack((xv, yv), 2).view(1, 1, ny, nx, 2)
        anchor_grid = (self.anchors[i] * self.stride[i]).to(dtype).view(1, self.na, 1, 1, 2)
        return grid, anchor_grid

    def forward(self, feats: list[torch.Tensor]):
        raw = self.raw(feats)
        if self.training:
            return raw
        return self.decode(raw), raw


class YOLOv5(nn.Module):
    """The official yolov5{n,s,m,l}.yaml network; `model` is an nn.Sequential like upstream."""

    def __init__(self, nc: int = 80, size: str = "n", depth_multiple: float | None = None,
                 width_multiple: float | None = None) -> None:
        super().__init__()
        gd, gw = SIZES[size]
        gd = gd if depth_multiple is None else depth_multiple
        gw = gw if width_multiple is None else width_multiple
        self.nc, self.size = nc, size
        self.depth_multiple, self.width_multiple = gd, gw
        w = lambda c: _make_divisible(c * gw, 8)  # noqa: E731  channel scaling rule of parse_model
        d = lambda n: max(round(n * gd), 1) if n > 1 else n  # noqa: E731
        c64, c128, c256, c512, c1024 = w(64), w(128), w(256), w(512), w(1024)
        layers: list[nn.Module] = [
            Conv(3, c64, 6, 2, 2), Conv(c64, c128, 3, 2), C3(c128, c128, d(3)),          # 0-2
            Conv(c128, c256, 3, 2), C3(c256, c256, d(6)),                                # 3-4  P3
            Conv(c256, c512, 3, 2), C3(c512, c512, d(9)),                                # 5-6  P4
            Conv(c512, c1024, 3, 2), C3(c1024, c1024, d(3)), SPPF(c1024, c1024, 5),      # 7-9  P5
            Conv(c1024, c512, 1, 1), nn.Upsample(scale_factor=2.0, mode="nearest"), Concat(),  # 10-12
            C3(c1024, c512, d(3), False),                                                # 13
            Conv(c512, c256, 1, 1), nn.Upsample(scale_factor=2.0, mode="nearest"), Concat(),   # 14-16
            C3(c512, c256, d(3), False),                                                 # 17 out P3
            Conv(c256, c256, 3, 2), Concat(), C3(c512, c512, d(3), False),               # 18-20 out P4
            Conv(c512, c512, 3, 2), Concat(), C3(c1024, c1024, d(3), False),             # 21-23 out P5
            Detect(nc, (c256, c512, c1024)),                                             # 24
        ]
        self.model = nn.Sequential(*layers)
        # which earlier outputs each Concat / Detect consumes (the yaml "from" column)
        self._from = {12: (-1, 6), 16: (-1, 4), 19: (-1, 14), 22: (-1, 10), 24: (17, 20, 23)}
        self._save = {4, 6, 10, 14, 17, 20, 23}
        self._init_biases()

    @property
    def detect(self) -> Detect:
        return self.model[-1]  # type: ignore[return-value]

    @property
    def stride(self) -> torch.Tensor:
        return self.detect.stride

    def _init_biases(self) -> None:
        # official prior: ~8 objects per 640 image, uniform classes
        det = self.detect
        for mi, s in zip(det.m, STRIDES):
            b = mi.bias.view(det.na, -1)
            with torch.no_grad():
                b[:, 4] += math.log(8 / (640 / s) ** 2)
                b[:, 5:] += math.log(0.6 / (det.nc - 0.99999))

    def forward(self, x: torch.Tensor):
        """Train mode: list of raw level maps. Eval mode: (pred [bs, N, 5+nc], raw maps)."""
        outputs: dict[int, torch.Tensor] = {}
        for i, layer in enumerate(self.model):
            if i in self._from:
                x = [x if j == -1 else outputs[j] for j in self._from[i]]
            x = layer(x)
            if i in self._save:
                outputs[i] = x
        return x


def build_yolov5(size: str = "n", nc: int = 80, width_multiple: float | None = None) -> YOLOv5:
    """Convenience constructor used by the CLI, training and the node."""
    return YOLOv5(nc=nc, size=size, width_multiple=width_multiple)
