"""Second stage for traffic signs: a small CNN that reads the sign type from a full-resolution crop.

Why: at 1280x720 the median sign is ~9 px; the detector finds signs well but telling "50" from
"80" at that size needs all the pixels of the original frame and more training on the glyphs
than the CPU budget gives the detector. The classifier is trained on the renderer's own sign
textures (and rendered sign crops) at the sizes they appear, for a fraction of the cost.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from perception_nodes import classes
from perception_nodes.detection.letterbox import padded_window
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.sign_type import SignTypeNet
from perception_nodes.models.weights_file import load_strict, load_torch_file, require_keys, state_dict_of

CROP = 32        # classifier input (square, px)
PAD = 0.15       # box grown by this share of its size on each side before cropping
SIGN_TYPES = np.arange(1, classes.NUM_SIGN_TYPES + 1)  # output index -> SIGN_*
SIGN_WEIGHTS_EXPECTED = "a sign-type classifier bundle {state_dict, width} (as the bundled yolov5_synth_signs_cls.pt)"


def crop_sign(image_bgr: np.ndarray, box: Sequence[float], pad: float = PAD) -> np.ndarray:
    """The grown box, clipped (grey outside the image), resized to CROP x CROP BGR."""
    x0, y0, x1, y1 = (float(v) for v in box)
    pw, ph = pad * (x1 - x0), pad * (y1 - y0)
    xa, ya, xb, yb = int(np.floor(x0 - pw)), int(np.floor(y0 - ph)), int(np.ceil(x1 + pw)), int(np.ceil(y1 + ph))
    out = padded_window(image_bgr, xa, ya, max(xb, xa + 1), max(yb, ya + 1))
    shrink = out.shape[0] > CROP or out.shape[1] > CROP
    return cv2.resize(out, (CROP, CROP), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def crops_to_tensor(crops_bgr: np.ndarray) -> torch.Tensor:
    """N x 32 x 32 x 3 uint8 BGR -> N x 3 x 32 x 32 float RGB in [0, 1]."""
    rgb = np.ascontiguousarray(np.asarray(crops_bgr)[..., ::-1])
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div_(255.0)


class SignTypeClassifier:
    """Sign type (classes.SIGN_*) and its probability for each sign box of a frame."""

    def __init__(self, weights: str | Path) -> None:
        path = Path(weights)
        bundle = require_keys(load_torch_file(path, SIGN_WEIGHTS_EXPECTED), path, ("state_dict",),
                              SIGN_WEIGHTS_EXPECTED)
        width = int(bundle.get("width", 32))
        self.model = SignTypeNet(width=width)
        load_strict(self.model, state_dict_of(bundle["state_dict"], path, "a state dict", SIGN_WEIGHTS_EXPECTED),
                    path, f"SignTypeNet(width={width})", SIGN_WEIGHTS_EXPECTED)
        prepare_for_inference(self.model)

    @torch.inference_mode()
    def classify(self, image_bgr: np.ndarray, boxes_xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        boxes = np.asarray(boxes_xyxy, np.float64).reshape(-1, 4)
        if not len(boxes):
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        crops = np.stack([crop_sign(image_bgr, b) for b in boxes])
        probs = self.model(crops_to_tensor(crops)).softmax(1).numpy()
        return SIGN_TYPES[probs.argmax(1)].astype(np.int64), probs.max(1).astype(np.float32)


def save_sign_classifier(path: str | Path, model: SignTypeNet, width: int, extra: dict | None = None) -> None:
    sd = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    torch.save({"format": "roadsense-signtype", "state_dict": sd, "width": width, **(extra or {})}, path)
