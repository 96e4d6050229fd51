"""Box-refiner network: an enlarged crop around a candidate box -> how well a re-fitted box fits an
object there, and the re-fit. Used by detection.refiner.BoxRefiner (bundles refiner_*.pt)."""
from __future__ import annotations

import torch
from torch import nn

from perception_nodes.models.sign_type import conv_bn_silu

WINDOW_HEIGHTS = 1.5     # default crop window: this many box heights tall, as wide as the crop's aspect


class RefinerNet(nn.Module):
    """H x W RGB crop -> [score logit (how well the re-fitted box fits an object), dx, dy, dlog w, dlog h]
    (see encode_deltas); H and W multiples of 8."""

    def __init__(self, width: int = 16, crop_hw: tuple[int, int] = (64, 32),
                 window_heights: float = WINDOW_HEIGHTS) -> None:
        super().__init__()
        self.width, self.crop_hw, self.window_heights = width, tuple(crop_hw), float(window_heights)
        w, layer = width, conv_bn_silu
        self.features = nn.Sequential(layer(3, w, 1), layer(w, 2 * w, 2), layer(2 * w, 2 * w, 1),
                                      layer(2 * w, 4 * w, 2), layer(4 * w, 4 * w, 1), layer(4 * w, 4 * w, 2))
        # flattened, not pooled: where the object is in the crop is what the box needs
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(4 * w * (crop_hw[0] // 8) * (crop_hw[1] // 8), 128),
                                  nn.SiLU(), nn.Linear(128, 5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))
