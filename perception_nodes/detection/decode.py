"""Box decoding of YOLOv5 raw head outputs and box format helpers (torch)."""
from __future__ import annotations

import torch


def xywh_to_xyxy(xywh: torch.Tensor) -> torch.Tensor:
    xy, wh = xywh[..., :2], xywh[..., 2:4] / 2
    return torch.cat((xy - wh, xy + wh), -1)


def xyxy_to_xywh(xyxy: torch.Tensor) -> torch.Tensor:
    return torch.cat(((xyxy[..., :2] + xyxy[..., 2:4]) / 2, xyxy[..., 2:4] - xyxy[..., :2]), -1)


def decode_level(raw: torch.Tensor, anchors_px: torch.Tensor, stride: float) -> torch.Tensor:
    """One level (bs, na, ny, nx, no) logits -> (bs, na*ny*nx, no) decoded like official Detect.

    Sigmoid on every channel; xy = (2s - 0.5 + cell) * stride; wh = (2s)^2 * anchor_px.
    """
    bs, na, ny, nx, no = raw.shape
    yv, xv = torch.meshgrid(torch.arange(ny, dtype=raw.dtype), torch.arange(nx, dtype=raw.dtype),
                            indexing="ij")
    grid = torch.stack((xv, yv), -1).view(1, 1, ny, nx, 2)
    s = raw.sigmoid()
    xy = (s[..., :2] * 2 - 0.5 + grid) * stride
    wh = (s[..., 2:4] * 2) ** 2 * anchors_px.view(1, na, 1, 1, 2).to(raw.dtype)
    return torch.cat((xy, wh, s[..., 4:]), -1).view(bs, na * ny * nx, no)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes: (N,4) x (M,4) -> (N,M), areas without the +1 convention."""
    area_a = (a[:, 2] - a[:, 0]).clamp(min=0) * (a[:, 3] - a[:, 1]).clamp(min=0)
    area_b = (b[:, 2] - b[:, 0]).clamp(min=0) * (b[:, 3] - b[:, 1]).clamp(min=0)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)
