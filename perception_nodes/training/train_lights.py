"""Train the traffic-light colour classifier (RegNetY-200MF, 56x28 input by default) on real + synthetic crops.

Data:
- real: ../shared/realdata/traffic_light_crops_train.npz (`images_bgr` N x 32 x 32 x 3 uint8 BGR,
  `labels` strings "red" / "yellow" / "green" / "off"). A fixed stratified split (`split_indices`,
  seed 0, 20 % of each class) is held out for validation and never trained on.
- synthetic: lights cropped from perception_nodes.synth scenes (train seeds 0.., cropped like a
  detector box; cached under the run directory), and crops rendered here (`render_light_crop`):
  housing, three lamps, one lit (none when off), day / dusk / night lighting with glow, blur, noise.
Each batch is 70 % real and 30 % synthetic (half scene crops, half rendered); in every source the
classes follow the real training split's shares (--balance 1; 0.5 measured no better).
Augmentation: scale / shift / aspect jitter, left-right flips, resolution loss, saturation /
brightness / gamma jitter in HSV that keeps the hue (so a red stays red), blur and noise.

More real crops: --extra-crops DIR[,DIR...] adds class-per-folder crops (DIR/red/*.jpg, DIR/yellow/..., names
of CLASS_NAMES; `load_crop_folders`) to the training part only: the validation split (and with --folds the
held-out fold) are the npz's alone. They are resized to the npz crops' size (32x32: the npz stores each light
box stretched to a square, so a tall crop is stretched alike) and sampled among the npz training crops of
their class, each --extra-weight times as often as one of those; the class shares of a batch stay the npz
training split's.

Label noise: --drop-suspects RUN_DIR... leaves out the training crops that the models of a finished
--folds K cross-validation call another colour, out of fold, with probability >= --suspect-confidence
(the bundled weights were trained so; regnety_lights.md has the commands).

Seeded, resumable (runs/lights/last.pt holds model, optimiser, step and RNG states) and
time-boxed (--max-minutes); run it again with the same arguments to continue.
"""
from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from perception_nodes import classes
from perception_nodes.datasets import DatasetError
from perception_nodes.detection.lights import (INPUT_HW, MIN_INPUT_SIDE, crop_box, crops_to_tensor,
                                               flip_averaged_softmax, load_classifier, resize_crop)
from perception_nodes.models.regnety import RegNetY
from perception_nodes.paths import REPO_DIR, bundled_weights, shared_dir
from perception_nodes.training.real_data import refuse_validation
from perception_nodes.training.run_args import add_run_arguments

NUM_CLASSES = len(classes.CLASSIFIER_LIGHT_STATES)
CLASS_NAMES = tuple(classes.LIGHT_NAMES[s] for s in classes.CLASSIFIER_LIGHT_STATES)  # red yellow green off
SPLIT_SEED = 0
VAL_FRACTION = 0.2
SYNTH_TEST_SEED = 2_000_000  # the synthetic test range (docs/SYNTH_API.md)
SYNTH_TRAIN_SEED = 0


def default_real_npz() -> Path:
    return shared_dir() / "realdata" / "traffic_light_crops_train.npz"


# ----------------------------------------------------------------------------------- real data
def labels_to_indices(labels: np.ndarray) -> np.ndarray:
    """Classifier indices (order CLASSIFIER_LIGHT_STATES) from label names or LIGHT_* integers."""
    labels = np.asarray(labels)
    if labels.dtype.kind in "US":
        lookup = {name: i for i, name in enumerate(CLASS_NAMES)}
        unknown = sorted(set(labels.tolist()) - set(lookup))
        if unknown:
            raise ValueError(f"unknown light labels {unknown}; expected {CLASS_NAMES}")
        return np.array([lookup[str(v)] for v in labels], dtype=np.int64)
    lookup = {state: i for i, state in enumerate(classes.CLASSIFIER_LIGHT_STATES)}
    if not set(labels.tolist()) <= set(lookup):
        raise ValueError(f"integer labels must be LIGHT_* values {sorted(lookup)}")
    return np.array([lookup[int(v)] for v in labels], dtype=np.int64)


def load_crops(npz_path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(images N x H x W x 3 uint8 BGR, classifier indices N) from a file in the real-crops format."""
    with np.load(npz_path, allow_pickle=False) as data:
        if "images_bgr" not in data or "labels" not in data:
            raise ValueError(f"{npz_path}: needs arrays 'images_bgr' and 'labels', has {data.files}")
        images, labels = data["images_bgr"], data["labels"]
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8 or len(images) != len(labels):
        raise ValueError(f"{npz_path}: images_bgr must be N x H x W x 3 uint8 with one label each")
    return images, labels_to_indices(labels)


CROP_SUFFIXES = (".png", ".jpg", ".jpeg")


def load_crop_folders(root: str | Path, size_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Crops in one folder per class (root/red/*.jpg, root/yellow/..., root/green/..., root/off/...; any
    subset of CLASS_NAMES), each resized to size_hw with resize_crop. Returns (images N x H x W x 3 uint8
    BGR, classifier indices N, crops per class name), in sorted file order. Hidden files (.DS_Store) are
    skipped; anything else that is not a readable PNG / JPEG in a class folder is a DatasetError naming it."""
    root = Path(root)
    expected = f"expected a folder of class folders named {' / '.join(CLASS_NAMES)} holding PNG / JPEG crops"
    if not root.is_dir():
        raise DatasetError(root, f"{'is not a folder' if root.exists() else 'does not exist'} ({expected})")
    refuse_validation(root)
    entries = sorted(p for p in root.iterdir() if not p.name.startswith("."))
    strays = [p.name for p in entries if not p.is_dir()]
    if strays:
        raise DatasetError(root / strays[0], f"a file beside the class folders ({expected})")
    unknown = [p.name for p in entries if p.name not in CLASS_NAMES]
    if unknown:
        raise DatasetError(root / unknown[0], f"unknown class folder '{unknown[0]}' ({expected})")
    images, targets, counts = [], [], {}
    for folder in entries:
        files = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
        if not files:
            raise DatasetError(folder, f"class folder holds no images ({expected})")
        for path in files:
            if not path.is_file() or path.suffix.lower() not in CROP_SUFFIXES:
                raise DatasetError(path, f"not a PNG / JPEG crop (expected {' / '.join(CROP_SUFFIXES)} files "
                                         "in a class folder)")
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise DatasetError(path, "not a readable image (expected PNG / JPEG)")
            images.append(resize_crop(image, size_hw))
        targets += [CLASS_NAMES.index(folder.name)] * len(files)
        counts[folder.name] = len(files)
    if not images:
        raise DatasetError(root, f"holds no crops ({expected})")
    return np.stack(images), np.array(targets, np.int64), counts


def load_extra_crops(spec: str, size_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """--extra-crops DIR[,DIR...]: load_crop_folders of each, joined; and a record of each folder and its counts."""
    items = [item.strip() for item in spec.split(",")]
    if not all(items):
        raise ValueError(f"--extra-crops {spec!r}: an empty item; expected DIR[,DIR...] (folders of class folders)")
    images, targets, record = [], [], []
    for folder in (Path(item).expanduser() for item in items):
        folder_images, folder_targets, counts = load_crop_folders(folder, size_hw)
        images.append(folder_images)
        targets.append(folder_targets)
        record.append({"path": str(folder.resolve()), "n": int(len(folder_targets)), "per_class": counts})
    return np.concatenate(images), np.concatenate(targets), record


def split_indices(targets: np.ndarray, val_fraction: float = VAL_FRACTION,
                  seed: int = SPLIT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Stratified split: per class (in index order) a seeded permutation; the first
    round(val_fraction * n) go to validation. Returns sorted (train, val) indices."""
    rng = np.random.default_rng(seed)
    train, val = [], []
    for cls in range(NUM_CLASSES):
        members = rng.permutation(np.flatnonzero(targets == cls))
        n_val = int(round(val_fraction * len(members)))
        val.append(members[:n_val])
        train.append(members[n_val:])
    return np.sort(np.concatenate(train)), np.sort(np.concatenate(val))


def fold_indices(train_idx: np.ndarray, targets: np.ndarray, folds: int, fold: int,
                 seed: int = SPLIT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Fold `fold` of `folds` of the training split, stratified: per class a seeded permutation of its
    training crops, dealt out to the folds in turn. Returns sorted (rest, fold) indices into the file,
    so a recipe can be compared by cross-validation without touching the validation split."""
    if not 0 <= fold < folds:
        raise ValueError(f"--fold {fold}: expected 0 <= fold < --folds {folds}")
    rng = np.random.default_rng(seed + 1)
    held = [rng.permutation(train_idx[targets[train_idx] == cls])[fold::folds] for cls in range(NUM_CLASSES)]
    held = np.sort(np.concatenate(held))
    return np.setdiff1d(train_idx, held), held


# ------------------------------------------------------------------------------ synthetic crops
# Lit lamp colours, RGB ranges (low, high) per channel.
LIT_RGB = {
    0: ((230, 0, 0), (255, 90, 60)),        # red
    1: ((235, 150, 0), (255, 215, 60)),     # yellow / amber
    2: ((0, 200, 90), (110, 255, 210)),     # green (real ones are often blue-green)
}


def _background(rng: np.random.Generator, h: int, w: int, night: bool) -> np.ndarray:
    top = rng.uniform(0, 60, 3) if night else rng.uniform(40, 230, 3)
    bottom = np.clip(top + rng.uniform(-50, 50, 3), 0, 255)
    ramp = np.linspace(0.0, 1.0, h)[:, None, None]
    image = (1 - ramp) * top + ramp * bottom + rng.normal(0, rng.uniform(1, 12), (h, w, 3))
    return np.broadcast_to(image, (h, w, 3)).astype(np.float32)


def _lamp_colour(rng: np.random.Generator, cls: int) -> np.ndarray:
    low, high = LIT_RGB[cls]
    return rng.uniform(low, high)[::-1].astype(np.float32)  # RGB range -> BGR colour


def _clipped_core(rng: np.random.Generator, cls: int) -> np.ndarray:
    """BGR of a saturated lamp centre: white, or for red often the orange-yellow a clipped red
    channel gives (the commonest real red -> yellow confusion; only the red fringe tells them apart)."""
    if cls == 0 and rng.random() < 0.6:
        return np.array([rng.uniform(40, 190), rng.uniform(150, 240), 255.0], np.float32)
    return np.full(3, 245.0, np.float32)


def render_light_crop(rng: np.random.Generator, cls: int, size_hw: tuple[int, int] = (64, 32)
                      ) -> np.ndarray:
    """One synthetic vertical traffic-light crop of class `cls` (index into CLASS_NAMES), BGR uint8."""
    h, w = size_hw
    night = rng.random() < 0.35
    image = _background(rng, h, w, night)
    mx, my = rng.uniform(0.0, 0.18) * w, rng.uniform(0.0, 0.12) * h
    x0, x1, y0, y1 = int(mx), int(round(w - mx * rng.uniform(0.6, 1.4))), int(my), int(round(h - my))
    housing = rng.uniform(5, 60, 3) if rng.random() < 0.9 else np.array([30, 140, 170]) * rng.uniform(0.3, 0.8)
    cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), housing.tolist(), -1)
    lit = np.zeros((h, w, 3), np.float32)
    radius = max(2, int(round(min(x1 - x0, (y1 - y0) / 3) * rng.uniform(0.3, 0.48))))
    cx = (x0 + x1) // 2
    for lamp in range(3):  # top red, middle yellow, bottom green
        cy = int(y0 + (y1 - y0) * (lamp + 0.5) / 3)
        if lamp == cls:
            colour = _lamp_colour(rng, cls) * rng.uniform(0.7, 1.0)
            cv2.circle(lit, (cx, cy), radius, colour.tolist(), -1, cv2.LINE_AA)
            if rng.random() < 0.5:  # over-exposed core, as cameras often see it
                core = max(1, int(round(radius * rng.uniform(0.4, 0.8))))
                cv2.circle(lit, (cx, cy), core, _clipped_core(rng, cls).tolist(), -1, cv2.LINE_AA)
        else:
            dim = _lamp_colour(rng, lamp) * rng.uniform(0.05, 0.25) + rng.uniform(10, 40)
            cv2.circle(image, (cx, cy), radius, dim.tolist(), -1, cv2.LINE_AA)
    if cls < 3:  # glow: a blurred copy of the lit lamp, stronger at night
        glow = cv2.GaussianBlur(lit, (0, 0), radius * rng.uniform(0.6, 1.6))
        mask = lit.max(axis=2, keepdims=True) > 0
        image = np.where(mask, lit, image) + glow * rng.uniform(0.8, 2.0 if night else 1.0)
    image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.4, 2.2))  # real crops are soft
    image += rng.normal(0, rng.uniform(0, 8), image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def synthetic_set(n_per_class: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A fixed set of rendered synthetic crops (64x32, predict resizes them) and their indices."""
    rng = np.random.default_rng(seed)
    targets = np.repeat(np.arange(NUM_CLASSES), n_per_class)
    images = np.stack([render_light_crop(rng, int(c)) for c in targets])
    return images, targets


SCENE_CROP_HW = (64, 32)


def scene_light_crops(seeds: Sequence[int], min_height: float = 10.0, max_occlusion: float = 0.3,
                      pad: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Lights cropped from perception_nodes.synth scenes (1280x720) the way the classifier crops a
    detector box, stored at 64x32. Empty arrays when the synthetic world is not in this checkout."""
    try:
        from perception_nodes.synth import render_scene
    except ImportError:
        return np.zeros((0, *SCENE_CROP_HW, 3), np.uint8), np.zeros(0, np.int64)
    states = {state: i for i, state in enumerate(classes.CLASSIFIER_LIGHT_STATES)}
    images, targets = [], []
    for seed in seeds:
        frame = render_scene(int(seed))
        for obj in frame.objects:
            if (obj.label != "traffic_light" or obj.light_state not in states
                    or obj.box[3] - obj.box[1] < min_height or obj.occlusion > max_occlusion):
                continue
            crop = crop_box(frame.image, obj.box, pad)
            if crop is not None:
                images.append(resize_crop(crop, SCENE_CROP_HW))
                targets.append(states[obj.light_state])
    if not images:
        return np.zeros((0, *SCENE_CROP_HW, 3), np.uint8), np.zeros(0, np.int64)
    return np.stack(images), np.array(targets, np.int64)


def cached_scene_crops(cache: Path, first_seed: int, n_scenes: int) -> tuple[np.ndarray, np.ndarray]:
    """scene_light_crops for seeds first_seed .. first_seed + n_scenes - 1, cached in an .npz."""
    if cache.is_file():
        with np.load(cache) as data:
            if int(data["first_seed"]) == first_seed and int(data["n_scenes"]) == n_scenes:
                return data["images_bgr"], data["targets"]
    images, targets = scene_light_crops(range(first_seed, first_seed + n_scenes))
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(cache, images_bgr=images, targets=targets, first_seed=first_seed, n_scenes=n_scenes)
    return images, targets


# ------------------------------------------------------------------------------- augmentation
DISTANT_MAX_HEIGHT = 56  # px: the "distant light" augmentation keeps at most this much detail


def augment(image_bgr: np.ndarray, rng: np.random.Generator, out_hw: tuple[int, int] = INPUT_HW) -> np.ndarray:
    """A random, hue-preserving view of a crop at the classifier's input size out_hw (uint8 BGR)."""
    out_h, out_w = out_hw
    h, w = image_bgr.shape[:2]
    # Scale / aspect / shift jitter in one affine warp from the source crop to out_hw.
    sx, sy = out_w / w * rng.uniform(0.85, 1.15), out_h / h * rng.uniform(0.85, 1.15)
    tx = out_w / 2 - sx * w / 2 + rng.uniform(-0.08, 0.08) * out_w
    ty = out_h / 2 - sy * h / 2 + rng.uniform(-0.08, 0.08) * out_h
    matrix = np.array([[sx, 0, tx], [0, sy, ty]], np.float32)
    image = cv2.warpAffine(image_bgr, matrix, (out_w, out_h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)
    if rng.random() < 0.5:
        image = image[:, ::-1]
    if rng.random() < 0.3:  # a distant light: lose resolution, then back up
        small_h = int(rng.integers(10, min(out_h, DISTANT_MAX_HEIGHT)))
        small = cv2.resize(image, (max(4, small_h // 2), small_h), interpolation=cv2.INTER_AREA)
        image = cv2.resize(small, (out_w, out_h), interpolation=cv2.INTER_LINEAR)
    return _colour_jitter(np.ascontiguousarray(image), rng)


def _colour_jitter(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Saturation, brightness and gamma jitter on S and V only: the hue of every pixel is kept
    exactly (RGB-space gains with clipping would turn a bright red orange)."""
    hsv = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_BGR2HSV)
    hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(0.7, 1.3), 0, 1)
    hsv[..., 2] = np.clip(hsv[..., 2] * rng.uniform(0.6, 1.3), 0, 1) ** rng.uniform(0.75, 1.33)
    x = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    if rng.random() < 0.2:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.0))
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape)  # sensor noise (zero-mean)
    return (np.clip(x, 0, 1) * 255).astype(np.uint8)


# --------------------------------------------------------------------------------- evaluation
@torch.inference_mode()
def predict(model: torch.nn.Module, images_bgr: np.ndarray, batch: int = 256) -> np.ndarray:
    """Softmax probabilities for crops of any size (each resized to the model's input_hw, else INPUT_HW)."""
    model.eval()
    input_hw = getattr(model, "input_hw", INPUT_HW)
    resized = np.stack([resize_crop(im, input_hw) for im in images_bgr])
    device = next(model.parameters()).device
    dtype = next(model.parameters()).dtype
    out = [flip_averaged_softmax(model, crops_to_tensor(resized[i:i + batch]).to(device, dtype)).cpu()
           for i in range(0, len(resized), batch)]
    return torch.cat(out).numpy()


def confusion_matrix(targets: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """4 x 4 counts, rows = true class, columns = predicted (order CLASS_NAMES)."""
    matrix = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    np.add.at(matrix, (targets, predicted), 1)
    return matrix


def accuracy(targets: np.ndarray, predicted: np.ndarray) -> float:
    return float((targets == predicted).mean()) if len(targets) else float("nan")


# ----------------------------------------------------------------------------------- training
def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    parser = parser or argparse.ArgumentParser(prog="perception train lights", description=__doc__,
                                               formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--npz", type=Path, default=None, help="real crops (default: the shared file)")
    add_run_arguments(parser, out=REPO_DIR / "runs" / "lights", batch=64, lr=2e-3, steps=2500, max_minutes=15.0,
                      helps={"batch": "crops per step (real and synthetic, --synth-fraction)",
                             "export": "when finished, write the fp16 state-dict here "
                                       f"(e.g. {bundled_weights('lights')})"})
    parser.add_argument("--weight-decay", type=float, default=0.05)
    parser.add_argument("--synth-fraction", type=float, default=0.3, help="share of synthetic crops per batch")
    parser.add_argument("--scenes", type=int, default=300,
                        help="synthetic-world train scenes to crop lights from (0: rendered crops only)")
    parser.add_argument("--test-scenes", type=int, default=100, help="synthetic-world test scenes for eval")
    parser.add_argument("--balance", type=float, default=1.0,
                        help="class share in batches ~ count ** balance (1: as in the data, 0: balanced)")
    parser.add_argument("--label-smoothing", type=float, default=0.05,
                        help="cross-entropy label smoothing, 0 .. 1 (default 0.05)")
    parser.add_argument("--ema-decay", type=float, default=0.998,
                        help="decay of the weights' moving average that is evaluated and exported (default 0.998)")
    parser.add_argument("--eval-every", type=int, default=250,
                        help="steps between evaluations of the held-out sets (default 250)")
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint in --out")
    parser.add_argument("--folds", type=int, default=0,
                        help="cross-validation on the training split: hold out fold --fold of this many "
                             "(evaluated as real_fold) and leave the validation split out of every figure")
    parser.add_argument("--fold", type=int, default=0, help="the held-out fold (0 .. --folds - 1)")
    parser.add_argument("--input-hw", type=int, nargs=2, default=list(INPUT_HW), metavar=("H", "W"),
                        help="classifier input size; crops are resized to it (stored in the exported file)")
    parser.add_argument("--drop-suspects", type=Path, nargs="+", default=None, metavar="RUN_DIR",
                        help="the run directories of one finished, exported --folds K cross-validation "
                             "(folds 0 .. K-1): leave out the training crops that the run holding them out "
                             "calls another colour with probability >= --suspect-confidence (likely "
                             "mislabelled). With --folds the held-out fold keeps all its crops")
    parser.add_argument("--suspect-confidence", type=float, default=0.8,
                        help="with --drop-suspects: the out-of-fold probability of the other colour, "
                             "0 .. 1 (default 0.8)")
    parser.add_argument("--extra-crops", default=None, metavar="DIR[,DIR...]",
                        help="more real crops for the training part only, one folder per class inside each DIR "
                             "(red/ yellow/ green/ off/; PNG / JPEG, any size: resized to the npz crops' size)")
    parser.add_argument("--extra-weight", type=float, default=1.0,
                        help="with --extra-crops: how often an extra crop is drawn relative to an npz training "
                             "crop of its class (the class shares of a batch stay the npz's; default 1)")
    return parser


def extra_data_record(args: argparse.Namespace | None) -> dict:
    """What a checkpoint records of --extra-crops / --extra-weight (None: a run without them)."""
    spec = getattr(args, "extra_crops", None)
    if not spec:
        return {"extra_crops": [], "extra_weight": None}
    return {"extra_crops": [str(Path(item.strip()).expanduser().resolve()) for item in spec.split(",")],
            "extra_weight": float(args.extra_weight)}


class Trainer:
    """State of one run: model, optimiser, step, RNGs; saves and restores all of it."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        torch.manual_seed(args.seed)
        self.model = RegNetY(num_classes=NUM_CLASSES)
        self.model.input_hw = tuple(args.input_hw)
        # An exponential moving average of the weights generalises better from 659 real crops
        # than the last iterate; it is what gets evaluated and exported.
        self.ema = copy.deepcopy(self.model).eval()
        self.optimiser = torch.optim.AdamW(self.model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
        self.step = 0
        self.rng = np.random.default_rng(args.seed)
        self.history: list[dict] = []
        self.train_seconds = 0.0
        self.last_loss = float("nan")
        self.prior = np.full(NUM_CLASSES, 1.0 / NUM_CLASSES)  # class shares in a batch; set by train()
        self.data = extra_data_record(args)  # resuming with other extra crops is refused

    @property
    def checkpoint_path(self) -> Path:
        return Path(self.args.out) / "last.pt"

    def save(self) -> None:
        Path(self.args.out).mkdir(parents=True, exist_ok=True)
        state = {"model": self.model.state_dict(), "ema": self.ema.state_dict(),
                 "optimiser": self.optimiser.state_dict(),
                 "step": self.step, "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                 "history": self.history, "train_seconds": self.train_seconds, "data": self.data}
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(self.checkpoint_path)  # atomic: a kill mid-save never corrupts the checkpoint

    def load(self) -> None:
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=False)
        recorded = state.get("data", extra_data_record(None))  # a checkpoint from before --extra-crops
        if recorded != self.data:
            raise ValueError(f"{self.checkpoint_path} was trained with {recorded}, not {self.data}: resume with the "
                             "run's own --extra-crops / --extra-weight, or start a new run in another --out")
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.step, self.history = state["step"], state["history"]
        self.train_seconds = state["train_seconds"]
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])

    @torch.no_grad()
    def update_ema(self) -> None:
        decay = min(self.args.ema_decay, (1 + self.step) / (10 + self.step))
        for ema_value, value in zip(self.ema.state_dict().values(), self.model.state_dict().values()):
            if ema_value.is_floating_point():
                ema_value.mul_(decay).add_(value, alpha=1 - decay)
            else:
                ema_value.copy_(value)

    def learning_rate(self) -> float:
        warmup = 100
        if self.step < warmup:
            return self.args.lr * (self.step + 1) / warmup
        progress = (self.step - warmup) / max(1, self.args.steps - warmup)
        return self.args.lr * 0.5 * (1 + np.cos(np.pi * min(progress, 1.0)))


def class_prior(targets: np.ndarray, power: float) -> np.ndarray:
    """Share of each class in training: proportional to count ** power (1 = as in the data,
    0 = balanced). Fully balanced sampling shows a rare yellow ~7x as often as a red and biases
    the classifier towards yellow (red crops then come out yellow)."""
    share = np.bincount(targets, minlength=NUM_CLASSES).astype(np.float64) ** power
    return share / share.sum()


Pool = tuple[np.ndarray, np.ndarray, np.ndarray]  # images, targets, sampling probabilities


def make_pool(images: np.ndarray, targets: np.ndarray, prior: np.ndarray,
              weights: np.ndarray | None = None) -> Pool:
    """A pool sampled so that its classes follow `prior` (every class of the prior must occur); within a
    class, crop i is drawn in proportion to weights[i] (default: all alike)."""
    weights = np.ones(len(targets)) if weights is None else np.asarray(weights, np.float64)
    totals = np.bincount(targets, weights=weights, minlength=NUM_CLASSES)
    probs = prior[targets] * weights / totals[targets]
    return images, targets, probs / probs.sum()


def make_batch(trainer: Trainer, real: Pool, scenes: Pool | None) -> tuple[torch.Tensor, torch.Tensor]:
    """One batch: real crops, synthetic-world scene crops (if any) and rendered crops, all augmented.
    The synthetic share (--synth-fraction) is split evenly between scene and rendered crops."""
    rng, args = trainer.rng, trainer.args
    n_synth = int(round(args.batch * args.synth_fraction))
    n_scene = n_synth // 2 if scenes is not None else 0
    crops, labels = [], []
    for pool, count in ((real, args.batch - n_synth), (scenes, n_scene)):
        if pool is not None and count:
            images, targets, probs = pool
            picks = rng.choice(len(images), size=count, p=probs)
            crops += [augment(images[i], rng, trainer.model.input_hw) for i in picks]
            labels += targets[picks].tolist()
    for _ in range(n_synth - n_scene):
        cls = int(rng.choice(NUM_CLASSES, p=trainer.prior))
        crops.append(augment(render_light_crop(rng, cls), rng, trainer.model.input_hw))
        labels.append(cls)
    return crops_to_tensor(np.stack(crops)), torch.tensor(labels, dtype=torch.long)


def evaluate_sets(model: torch.nn.Module, sets: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict:
    figures = {}
    for name, (images, targets) in sets.items():
        predicted = predict(model, images).argmax(1)
        figures[name] = {"accuracy": accuracy(targets, predicted),
                         "confusion": confusion_matrix(targets, predicted).tolist(), "n": int(len(targets))}
    return figures


def run_record(args: argparse.Namespace) -> dict:
    """The run's arguments as JSON-able values (paths as text)."""
    def plain(value):
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return str(value) if isinstance(value, Path) else value
    return {key: plain(value) for key, value in sorted(vars(args).items())}


def export_fp16(model: RegNetY, path: Path, sets: dict[str, tuple[np.ndarray, np.ndarray]],
                meta: dict | None = None) -> dict:
    """Write the fp16 state-dict (with input_hw, and `meta`: what it was trained on); returns fp32 and fp16
    figures so the cost of fp16 is visible."""
    fp32 = evaluate_sets(model, sets)
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    saved = {"state_dict": state, "input_hw": list(model.input_hw)}
    if meta is not None:
        saved["meta"] = meta
    torch.save(saved, path)
    reloaded = load_classifier(path)  # the file as the node reads it: fp16 cast back, input_hw from the file
    return {"fp32": fp32, "fp16": evaluate_sets(reloaded, sets), "path": str(path)}


def out_of_fold_probabilities(run_dirs: Sequence[Path], images: np.ndarray, targets: np.ndarray,
                              split_idx: np.ndarray) -> np.ndarray:
    """Softmax of each training-split crop (rows in split_idx order) from the exported model of the
    cross-validation run that held it out. run_dirs: folds 0 .. K-1 of one --folds K, each once."""
    probs = np.zeros((len(targets), NUM_CLASSES))
    folds_of = {}
    for run_dir in map(Path, run_dirs):
        summary_path = run_dir / "summary.json"
        if not summary_path.is_file():
            raise ValueError(f"--drop-suspects {run_dir}: no summary.json (not a finished training run)")
        summary = json.loads(summary_path.read_text())
        if not summary.get("folds") or not summary.get("finished") or "export" not in summary:
            raise ValueError(f"--drop-suspects {run_dir}: expected a finished --folds K run with --export "
                             f"(folds {summary.get('folds')}, finished {summary.get('finished')}, "
                             f"exported {'export' in summary})")
        if summary.get("dropped_real"):
            raise ValueError(f"--drop-suspects {run_dir}: it was itself trained with --drop-suspects; "
                             "the suspects must come from runs on every crop of their folds")
        folds, fold = int(summary["folds"]), int(summary["fold"])
        rest, held = fold_indices(split_idx, targets, folds, fold)
        if summary.get("n_train_real") != len(rest):
            raise ValueError(f"--drop-suspects {run_dir}: it trained on {summary.get('n_train_real')} real crops, "
                             f"fold {fold} of {folds} of this file's training split has {len(rest)} (another file?)")
        if fold in folds_of:
            raise ValueError(f"--drop-suspects: fold {fold} is given twice ({run_dir})")
        folds_of[fold] = folds
        weights = Path(summary["export"]["path"])
        if not weights.is_file():
            raise ValueError(f"--drop-suspects {run_dir}: its exported weights {weights} are missing")
        probs[held] = predict(load_classifier(weights), images[held])
    fold_counts = set(folds_of.values())
    if len(fold_counts) != 1 or sorted(folds_of) != list(range(fold_counts.pop())):
        raise ValueError("--drop-suspects: need folds 0 .. K-1 of one --folds K cross-validation, got "
                         + ", ".join(f"fold {f} of {k}" for f, k in sorted(folds_of.items())))
    return probs[split_idx]


def confident_mislabels(probs: np.ndarray, targets: np.ndarray, confidence: float) -> np.ndarray:
    """Mask of crops whose predicted class is not their label and has probability >= confidence."""
    return (probs.argmax(1) != targets) & (probs.max(1) >= confidence)


def suspect_crops(run_dirs: Sequence[Path], images: np.ndarray, targets: np.ndarray, split_idx: np.ndarray,
                  confidence: float) -> list[dict]:
    """The training-split crops that their out-of-fold model confidently calls another class: a
    label-noise filter (a crop of 32x32 px that the held-out model is sure is another colour is
    more often mislabelled than hard). Returns index, label, predicted class and probability."""
    probs = out_of_fold_probabilities(run_dirs, images, targets, split_idx)
    labels = targets[split_idx]
    mask = confident_mislabels(probs, labels, confidence)
    dropped = [{"index": int(split_idx[j]), "label": CLASS_NAMES[labels[j]],
                "predicted": CLASS_NAMES[int(probs[j].argmax())], "p": round(float(probs[j].max()), 3)}
               for j in np.flatnonzero(mask)]
    by_label = ", ".join(f"{name} {sum(d['label'] == name for d in dropped)}" for name in CLASS_NAMES)
    print(f"left out {len(dropped)} of {len(split_idx)} training crops called another colour out of fold "
          f"with p >= {confidence} ({by_label})", flush=True)
    return dropped


def synthetic_world_data(args: argparse.Namespace, prior: np.ndarray,
                         sets: dict[str, tuple[np.ndarray, np.ndarray]]) -> Pool | None:
    """The training pool of synthetic-world light crops (None without one of every class); adds
    the test-seed crops to `sets` as "scene_test"."""
    if args.scenes <= 0:
        return None
    images, targets = cached_scene_crops(Path(args.out) / "scene_crops_train.npz", SYNTH_TRAIN_SEED, args.scenes)
    test = cached_scene_crops(Path(args.out) / "scene_crops_test.npz", SYNTH_TEST_SEED, args.test_scenes)
    if len(test[1]):
        sets["scene_test"] = test
    print(f"synthetic-world light crops: {len(targets)} train, {len(test[1])} test", flush=True)
    if len(np.unique(targets)) < NUM_CLASSES:
        return None
    return make_pool(images, targets, prior)


def train(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    images, targets = load_crops(args.npz or default_real_npz())
    split_idx, val_idx = split_indices(targets)
    train_idx = split_idx
    if args.folds:
        train_idx, held_idx = fold_indices(split_idx, targets, args.folds, args.fold)
        sets = {"real_fold": (images[held_idx], targets[held_idx])}
    else:
        sets = {"real_val": (images[val_idx], targets[val_idx])}
    dropped = []
    if args.drop_suspects:
        dropped = suspect_crops(args.drop_suspects, images, targets, split_idx, args.suspect_confidence)
        train_idx = np.setdiff1d(train_idx, [d["index"] for d in dropped])
    sets["synth_test"] = synthetic_set(100, SYNTH_TEST_SEED)
    prior = class_prior(targets[train_idx], args.balance)
    extra_record = []
    if args.extra_crops:  # the training part only: sets (val / fold) are built above from the npz alone
        extra_images, extra_targets, extra_record = load_extra_crops(args.extra_crops, images.shape[1:3])
        weights = np.concatenate([np.ones(len(train_idx)), np.full(len(extra_targets), args.extra_weight)])
        real = make_pool(np.concatenate([images[train_idx], extra_images]),
                         np.concatenate([targets[train_idx], extra_targets]), prior, weights)
        print(f"extra crops: {len(extra_targets)} from {len(extra_record)} folder(s), each drawn "
              f"{args.extra_weight:g}x as often as an npz training crop of its class", flush=True)
    else:
        real = make_pool(images[train_idx], targets[train_idx], prior)
    scenes = synthetic_world_data(args, prior, sets)
    trainer = Trainer(args)
    trainer.prior = prior
    if trainer.checkpoint_path.exists() and not args.fresh:
        trainer.load()
        print(f"resumed from {trainer.checkpoint_path} at step {trainer.step}", flush=True)
    start, last_save = time.monotonic(), time.monotonic()
    while trainer.step < args.steps and time.monotonic() - start < args.max_minutes * 60:
        t0 = time.monotonic()
        run_step(trainer, *make_batch(trainer, real, scenes))
        trainer.train_seconds += time.monotonic() - t0
        if trainer.step % args.eval_every == 0 or trainer.step == args.steps:
            log_eval(trainer, sets)
        if time.monotonic() - last_save > 60:
            trainer.save()
            last_save = time.monotonic()
    trainer.save()
    summary = {"step": trainer.step, "steps": args.steps, "finished": trainer.step >= args.steps,
               "train_minutes": trainer.train_seconds / 60, "seed": args.seed,
               "n_train_real": int(len(train_idx)), "n_val_real": int(len(val_idx)),
               "folds": args.folds, "fold": args.fold,
               "n_scene_train": 0 if scenes is None else int(len(scenes[1])), "dropped_real": dropped,
               "extra_crops": extra_record, "n_train_extra": sum(r["n"] for r in extra_record),
               "args": run_record(args), "history": trainer.history}
    if summary["finished"] and args.export is not None:
        meta = {key: summary[key] for key in ("seed", "steps", "n_train_real", "n_train_extra", "extra_crops",
                                              "args")}
        summary["export"] = export_fp16(trainer.ema, Path(args.export), sets, meta)
    (Path(args.out) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def run_step(trainer: Trainer, x: torch.Tensor, y: torch.Tensor) -> float:
    trainer.model.train()
    for group in trainer.optimiser.param_groups:
        group["lr"] = trainer.learning_rate()
    loss = F.cross_entropy(trainer.model(x), y, label_smoothing=trainer.args.label_smoothing)
    trainer.optimiser.zero_grad(set_to_none=True)
    loss.backward()
    trainer.optimiser.step()
    trainer.step += 1
    trainer.update_ema()
    trainer.last_loss = loss.item()
    return trainer.last_loss


def log_eval(trainer: Trainer, sets: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    figures = evaluate_sets(trainer.ema, sets)
    trainer.history.append({"step": trainer.step, "loss": trainer.last_loss,
                            **{k: v["accuracy"] for k, v in figures.items()}})
    accuracies = " ".join(f"{name} {figs['accuracy']:.4f}" for name, figs in figures.items())
    print(f"step {trainer.step}/{trainer.args.steps} loss {trainer.last_loss:.4f} {accuracies} "
          f"({trainer.train_seconds / 60:.1f} min)", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if min(args.input_hw) < MIN_INPUT_SIDE:
        height, width = args.input_hw
        parser.error(f"--input-hw {height} {width}: each side must be at least {MIN_INPUT_SIDE} px")
    if not 0.0 <= args.suspect_confidence <= 1.0:
        parser.error(f"--suspect-confidence {args.suspect_confidence}: expected a probability in [0, 1]")
    if not args.extra_weight > 0:
        parser.error(f"--extra-weight {args.extra_weight}: expected a positive number")
    summary = train(args)
    state = "finished" if summary["finished"] else "stopped (time box); run again to resume"
    print(f"{state} at step {summary['step']} after {summary['train_minutes']:.1f} min of training", flush=True)
    if "export" in summary:
        for precision in ("fp32", "fp16"):
            figs = summary["export"][precision]
            print(precision + ": " + " ".join(f"{name} {f['accuracy']:.4f}" for name, f in figs.items()),
                  flush=True)
        print(f"wrote {summary['export']['path']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
