"""Sign-type classifier network: a 32x32 RGB crop of a traffic sign -> logits over the 15 types.
Used by detection.signs.SignTypeClassifier (bundle yolov5_synth_signs_cls.pt). Also the small
conv-BN-SiLU layer the second-stage networks are built of."""
from __future__ import annotations

import torch
from torch import nn

from perception_nodes import classes


def conv_bn_silu(c1: int, c2: int, stride: int) -> nn.Sequential:
    """3x3 conv (no bias), BatchNorm, SiLU: the layer of the small second-stage networks."""
    return nn.Sequential(nn.Conv2d(c1, c2, 3, stride, 1, bias=False), nn.BatchNorm2d(c2), nn.SiLU())


class SignTypeNet(nn.Module):
    """32x32 RGB crop -> logits over the 15 sign types."""

    def __init__(self, n_types: int = classes.NUM_SIGN_TYPES, width: int = 32) -> None:
        super().__init__()
        w = width
        layer = conv_bn_silu
        self.features = nn.Sequential(layer(3, w, 1), layer(w, w, 1), layer(w, 2 * w, 2),
                                      layer(2 * w, 2 * w, 1), layer(2 * w, 4 * w, 2), layer(4 * w, 4 * w, 1),
                                      layer(4 * w, 4 * w, 2))
        self.head = nn.Linear(4 * w, n_types)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x).mean((2, 3)))
