"""Traffic-light colour: a RegNetY-200MF classifier on each light crop, and temporal hysteresis.

Pure numpy / torch (no rclpy). The detector gives light boxes; `TrafficLightClassifier.classify`
returns one classes.LIGHT_* state (red 1, yellow 2, green 3, off 4) and a confidence per box;
`LightStateHysteresis` keeps the reported state of each light steady across frames.
"""
from __future__ import annotations

from pathlib import Path
from typing import Hashable, Mapping, Sequence

import cv2
import numpy as np
import torch

from perception_nodes import classes
from perception_nodes.models.fold_bn import prepare_for_inference
from perception_nodes.models.regnety import IMAGENET_MEAN, IMAGENET_STD, RegNetY, extract_state_dict
from perception_nodes.models.weights_file import Checkpoint, WeightsError, load_torch_file, state_dict_of
from perception_nodes.paths import bundled_weights

DEFAULT_WEIGHTS = bundled_weights("lights")
LIGHT_WEIGHTS_EXPECTED = "a RegNetY traffic-light colour state dict (plain, or {state_dict, input_hw})"
INPUT_HW = (56, 28)  # a vertical light: twice as tall as wide
MIN_INPUT_SIDE = 16  # px: below this the network's stride-32 stages see a single padded pixel
STATES = np.array(classes.CLASSIFIER_LIGHT_STATES, dtype=np.int64)  # classifier index -> LIGHT_*


def resize_crop(crop_bgr: np.ndarray, size_hw: tuple[int, int] = INPUT_HW) -> np.ndarray:
    """Resize a BGR crop to size_hw: area averaging when shrinking (no aliasing), bilinear otherwise."""
    h, w = size_hw
    shrink = crop_bgr.shape[0] > h or crop_bgr.shape[1] > w
    return cv2.resize(crop_bgr, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def crops_to_tensor(crops_bgr: np.ndarray) -> torch.Tensor:
    """N x H x W x 3 uint8 BGR crops -> N x 3 x H x W float RGB, /255, ImageNet-normalised."""
    rgb = torch.from_numpy(np.ascontiguousarray(crops_bgr[..., ::-1])).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (rgb - mean) / std


def flip_averaged_softmax(model: torch.nn.Module, batch: torch.Tensor) -> torch.Tensor:
    """Softmax of the model on N x 3 x H x W crops, averaged with their mirror images.

    Why: a light's colour does not change in a mirror, so two views are a free ensemble (on the real
    validation crops: 0.933 -> 0.939 with lights_v4, regnety_lights.md).
    """
    both = model(torch.cat([batch, batch.flip(-1)])).float().softmax(1)
    return (both[:len(batch)] + both[len(batch):]) / 2


def crop_box(image_bgr: np.ndarray, box_xyxy: Sequence[float], pad: float) -> np.ndarray | None:
    """The box grown by `pad` x its size on each side, clipped to the image; None if empty."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    if not np.isfinite([x0, y0, x1, y1]).all():
        return None
    pw, ph = pad * (x1 - x0), pad * (y1 - y0)
    height, width = image_bgr.shape[:2]
    xa, ya = max(int(np.floor(x0 - pw)), 0), max(int(np.floor(y0 - ph)), 0)
    xb, yb = min(int(np.ceil(x1 + pw)), width), min(int(np.ceil(y1 + ph)), height)
    if xb - xa < 1 or yb - ya < 1:
        return None
    return image_bgr[ya:yb, xa:xb]


def classifier_input_hw(checkpoint: object) -> tuple[int, int]:
    """The crop size a weight file was trained at: its "input_hw" entry, else INPUT_HW (a plain state-dict)."""
    hw = checkpoint.get("input_hw") if isinstance(checkpoint, dict) else None
    if hw is None:
        return INPUT_HW
    if len(hw) != 2 or min(int(v) for v in hw) < MIN_INPUT_SIDE:
        raise ValueError(f"input_hw must be [height, width] of at least {MIN_INPUT_SIDE} px, got {hw!r}")
    return int(hw[0]), int(hw[1])


def classifier_checkpoint(weights_path: str | Path | None = None, num_classes: int = len(STATES)) -> Checkpoint:
    """The file (default: the bundled one) matched with RegNetY-200MF of `num_classes` outputs, not loaded yet;
    info: {"file": what the file holds (for classifier_input_hw)}."""
    path = Path(weights_path) if weights_path is not None else DEFAULT_WEIGHTS
    checkpoint = load_torch_file(path, LIGHT_WEIGHTS_EXPECTED)
    state = extract_state_dict(checkpoint) if isinstance(checkpoint, Mapping) else checkpoint
    state = state_dict_of(state, path, "a RegNetY state-dict", LIGHT_WEIGHTS_EXPECTED)
    return Checkpoint(path, f"RegNetY-200MF({num_classes} classes)", RegNetY(num_classes=num_classes), state,
                      LIGHT_WEIGHTS_EXPECTED, info={"file": checkpoint})


def load_classifier(weights_path: str | Path | None = None, device: str = "cpu") -> RegNetY:
    """RegNetY with 4 outputs, strictly loaded from a state-dict (fp16 or fp32), in eval mode.

    The file is a plain state-dict or {"state_dict": ..., "input_hw": [H, W]}; the model's `input_hw`
    attribute is the crop size to resize to (classifier_input_hw).
    """
    checkpoint = classifier_checkpoint(weights_path)
    checkpoint.load()
    model = checkpoint.model
    try:
        model.input_hw = classifier_input_hw(checkpoint.info["file"])
    except ValueError as error:
        raise WeightsError(checkpoint.file, f"has a bad input_hw: {error}", ("input_hw",),
                           LIGHT_WEIGHTS_EXPECTED) from None
    return model.to(device).eval()


class TrafficLightClassifier:
    """Colour of each traffic-light box: red / yellow / green / off (classes.LIGHT_*)."""

    def __init__(self, weights_path: str | Path | None = None, device: str = "cpu",
                 pad: float = 0.08) -> None:
        self.device = torch.device(device)
        self.model = load_classifier(weights_path, device)
        prepare_for_inference(self.model)
        self.pad = pad

    def classify(self, image_bgr: np.ndarray, boxes_xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(states int64 [N] as LIGHT_*, confidences float32 [N]) for N boxes (x0, y0, x1, y1) px.

        A box that is empty after clipping gets LIGHT_UNKNOWN with confidence 0.
        """
        if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
            raise ValueError(f"expected an HxWx3 uint8 BGR image, got {image_bgr.shape} {image_bgr.dtype}")
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        states = np.full(len(boxes), classes.LIGHT_UNKNOWN, dtype=np.int64)
        confidences = np.zeros(len(boxes), dtype=np.float32)
        crops, kept = [], []
        for i, box in enumerate(boxes):
            crop = crop_box(image_bgr, box, self.pad)
            if crop is not None:
                crops.append(resize_crop(crop, self.model.input_hw))
                kept.append(i)
        if crops:
            probs = self.probabilities(np.stack(crops))
            states[kept] = STATES[probs.argmax(1)]
            confidences[kept] = probs.max(1)
        return states, confidences

    @torch.inference_mode()
    def probabilities(self, crops_bgr: np.ndarray) -> np.ndarray:
        """Softmax over the 4 classifier outputs for N x H x W x 3 BGR crops at self.model.input_hw (order STATES)."""
        return flip_averaged_softmax(self.model, crops_to_tensor(crops_bgr).to(self.device)).cpu().numpy()


class LightStateHysteresis:
    """Temporal hysteresis of the reported state of each light.

    Each light is identified by a key: a track id the caller gives, or LightTracks.keys(boxes).
    Per key, the reported state changes only after a different state has been observed on `frames`
    consecutive updates; a single flicker (one misclassified frame) therefore never reaches the
    output (frames=1 disables the hysteresis). A key seen for the first time reports its first
    reading at once: waiting for it to win `frames` frames left every new light "unknown" for that
    long (val drives 1 000 000..: lights' F1 0.820 against 0.889 at frames 3, 0.891 without
    hysteresis). A key not seen for more than `max_missed` updates is forgotten.
    """

    def __init__(self, frames: int = 3, max_missed: int = 10) -> None:
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.frames = frames
        self.max_missed = max_missed
        # key -> [reported, candidate, candidate_count, last_frame_seen]
        self._tracks: dict[Hashable, list[int]] = {}
        self._frame = 0

    def update(self, keys: Sequence[Hashable], states: Sequence[int]) -> np.ndarray:
        """Feed this frame's observed states; returns the reported state per key (int64)."""
        if len(keys) != len(states):
            raise ValueError(f"{len(keys)} keys but {len(states)} states")
        self._frame += 1
        reported = np.array([self._observe(k, int(s)) for k, s in zip(keys, states)], dtype=np.int64)
        self._forget_stale()
        return reported

    def reset(self) -> None:
        self._tracks.clear()
        self._frame = 0

    def _observe(self, key: Hashable, state: int) -> int:
        track = self._tracks.get(key)
        if track is None or track[3] < self._frame - 1 - self.max_missed:  # a new light (or a gap too long)
            self._tracks[key] = [state, state, 0, self._frame]
            return state
        track[3] = self._frame
        if state == track[0]:
            track[1], track[2] = state, 0  # the reported state holds; any challenger loses its streak
            return track[0]
        track[2] = track[2] + 1 if state == track[1] else 1
        track[1] = state
        if track[2] >= self.frames:
            track[0], track[2] = state, 0
        return track[0]

    def _forget_stale(self) -> None:
        stale = [k for k, t in self._tracks.items() if t[3] < self._frame - self.max_missed]
        for key in stale:
            del self._tracks[key]


class LightTracks:
    """Which light each box is, frame to frame, while the camera moves: keys for LightStateHysteresis.

    A box continues the light whose last box (seen at most `max_missed` frames ago) has the nearest
    centre within `reach` of the larger box height (at least `min_reach_px`); each light takes at most
    one box per frame, nearest pairs first. Any other box starts a new light (a new integer key).
    Why: lights drift across the image as the car approaches them, so a key from the box position
    alone (the box centre's 32 px grid cell, as before) changed every few frames and restarted the
    hysteresis each time: lights' F1 on val drives 0.522 instead of 0.889.
    """

    def __init__(self, reach: float = 1.5, min_reach_px: float = 8.0, max_missed: int = 10) -> None:
        self.reach, self.min_reach_px, self.max_missed = reach, min_reach_px, max_missed
        self._last: dict[int, tuple[np.ndarray, int]] = {}   # key -> (last box, frame it was seen)
        self._frame = 0
        self._next_key = 0

    def keys(self, boxes_xyxy: np.ndarray) -> list[int]:
        """One key per box of this frame (call it on every frame, also with no boxes)."""
        boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
        self._frame += 1
        self._last = {k: v for k, v in self._last.items() if v[1] >= self._frame - 1 - self.max_missed}
        known = list(self._last)
        pairs = []
        for i, box in enumerate(boxes):
            for key in known:
                last = self._last[key][0]
                gap = np.hypot(*((box[:2] + box[2:]) / 2 - (last[:2] + last[2:]) / 2))
                height = max(box[3] - box[1], last[3] - last[1])
                if gap <= max(self.reach * height, self.min_reach_px):
                    pairs.append((gap, i, key))
        out: list[int | None] = [None] * len(boxes)
        taken = set()
        for _, i, key in sorted(pairs):
            if out[i] is None and key not in taken:
                out[i] = key
                taken.add(key)
        for i in range(len(boxes)):
            if out[i] is None:
                out[i], self._next_key = self._next_key, self._next_key + 1
            self._last[out[i]] = (boxes[i], self._frame)
        return out


class LightSmoother:
    """The colour of each detected light held steady over a sequence of frames (detection_node's
    temporal stage): LightTracks says which light a box is, LightStateHysteresis what it reports."""

    def __init__(self, frames: int = 3) -> None:
        self.tracks, self.hysteresis = LightTracks(), LightStateHysteresis(frames)

    def __call__(self, dets) -> None:
        """Replace the light_states of dets' traffic lights (detector.Detections) in place; call it on
        every frame, with or without lights (a frame without one counts towards forgetting)."""
        lights = np.array([n == "traffic_light" for n in dets.labels], dtype=bool)
        keys = self.tracks.keys(dets.boxes[lights])
        dets.light_states[lights] = self.hysteresis.update(keys, dets.light_states[lights])
