"""Train SGDepth on the synthetic world: supervised depth + segmentation, CPU-sized, seeded, resumable.

Departure from the original (self-supervised on video, with a supervised Cityscapes seg head):
here depth is supervised directly with the renderer's metric z-depth (log-L1 on all four disparity
scales, upsampled to full resolution as monodepth2 does) and segmentation with cross-entropy on the
renderer's train ids. Optionally (--photometric-weight > 0) the original's self-supervised loss is
added on Drive frame triplets: a pose network, view synthesis, min over sources of
0.85 SSIM + 0.15 L1, auto-masking, and edge-aware smoothness.

Frames are rendered on the fly at the training resolution into a disk-backed cache that grows a few
frames per step (so training starts at once and later epochs reuse frames); the cache, the model,
the optimiser and the RNG states are checkpointed every --checkpoint-minutes, and a rerun with the
same --out resumes. The run stops at --steps or --max-minutes, whichever first.

Real segmentation labels: --data FORMAT:PATH[,...] (e.g. camvid:../shared/realdata/training/camvid_segnet/CamVid,
cityscapes:...) makes each batch sample a real frame with probability --real-share (default 0.5): the
image and its train ids resized to the input size (the image as inference resizes it, the ids nearest),
flipped and jittered as the rendered ones. Real frames have no depth ground truth: on them only the
segmentation loss applies (the depth loss is masked out; the photometric loss runs on its own Drive
triplets, never on them). The datasets (format, path, frames) and the share are recorded in the
checkpoint (a resume with other --data is refused) and in the export's meta under 'real_data'.
Without --data the batches are exactly those of earlier versions, so existing runs resume unchanged.

Scenes (synth.variety, all off by default): --wide-world, --parked-cars, --random-camera (each frame through its
own random camera, at least the input's height, resized whole to the input as inference resizes a camera's frame),
--sensor-effects STRENGTH; the frame cache is keyed by them.

    python -m perception_nodes.training.train_sgdepth --out runs/sgdepth --max-minutes 60
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from perception_nodes.classes import SIDEWALK, UNLABELLED, VEHICLE_TRAIN_IDS
from perception_nodes.depth.scale import MAX_DEPTH, MIN_DEPTH, disp_to_depth
from perception_nodes.training import real_data
from perception_nodes.training.run_args import PeriodicExport, add_run_arguments

if TYPE_CHECKING:  # annotations only: the imports below stay inside the functions
    import torch

    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig
    from perception_nodes.synth.variety import SceneVariety

# torch is imported inside the functions so that `perception --help` (which registers
# this script's arguments) stays instant.

TRAIN_SEED_BASE = 0          # synth SPLITS["train"] starts here
VAL_SEED_BASE = 1_000_000    # synth SPLITS["val"]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    return p.parse_args(argv)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p, out="runs/sgdepth", batch=8, lr=1e-3, steps=3000, max_minutes=60.0, periodic_export=True,
                      helps={"seed": "seeds the model init, sampling and the train-scene offset"})
    p.add_argument("--width", type=int, default=32, help="encoder base width (64 = published)")
    p.add_argument("--input-size", default="288x160", help="WxH of the network input (multiples of 32)")
    p.add_argument("--checkpoint-minutes", type=float, default=3.0)
    p.add_argument("--cache-frames", type=int, default=1500, help="distinct training frames (rendered once)")
    p.add_argument("--render-per-step", type=int, default=2, help="new frames rendered each step until the cache is full")
    p.add_argument("--wide-world", action="store_true",
                   help="render the wide world's roads and sidewalks (light concrete, grey paving, yellow edges, "
                        "double centre lines, worn paint: synth.world.widen_config) over the base world's scenes")
    from perception_nodes.synth.variety import add_arguments as add_scene_arguments
    add_scene_arguments(p, wide_world=False)  # a random camera's frame (of any aspect) is resized to the input
    p.add_argument("--seg-weight", type=float, default=1.0)
    p.add_argument("--vehicle-depth-weight", type=float, default=3.0, help="depth-loss weight of vehicle pixels")
    p.add_argument("--sidewalk-weight", type=float, default=2.0, help="cross-entropy weight of the sidewalk class")
    p.add_argument("--photometric-weight", type=float, default=0.0,
                   help="> 0 adds the original's self-supervised loss on Drive triplets")
    p.add_argument("--val-frames", type=int, default=12)
    p.add_argument("--export-only", action="store_true", help="only export --out's last.pt to --export")
    p.add_argument("--init", default="", help="start a new run from these weights (a run's last.pt or a "
                                               "bundle), e.g. to fine-tune at another --input-size")
    p.add_argument("--calibrate-frames", type=int, default=20, help="val scenes for the fixed depth factor")
    real_data.add_data_arguments(p, "segmentation", "a real sample is resized to the input and trains the "
                                 "segmentation loss only (no depth ground truth: its depth loss is masked out)")


# ---------------------------------------------------------------- data

class FrameCache:
    """Disk-backed arrays of rendered frames (image BGR uint8, depth fp16 with inf sky, ids uint8)."""

    def __init__(self, folder: Path, capacity: int, size: tuple[int, int], seed_base: int,
                 wide: bool = False, variety: SceneVariety | None = None) -> None:
        """variety: the scenes' other opt-in options (synth.variety; wide is this argument)."""
        from perception_nodes.synth.variety import SceneVariety as Variety

        folder.mkdir(parents=True, exist_ok=True)
        w, h = size
        self.capacity, self.size, self.seed_base, self.wide = capacity, size, seed_base, wide
        self.variety = replace(variety or Variety(), wide=wide)
        self.meta_path = folder / "cache.json"
        meta = json.loads(self.meta_path.read_text()) if self.meta_path.exists() else {}
        others = replace(self.variety, wide=False).tag
        # what the rendered frames are
        frames_key = [w, h, seed_base] + (["wide"] if wide else []) + ([others] if others else [])
        if self._grows(meta.get("key"), capacity, frames_key):
            self._enlarge(folder, capacity, meta)
            meta["key"] = [capacity, *frames_key]
        fresh = meta.get("key") != [capacity, *frames_key]
        self.key = [capacity, *frames_key]
        mode = "w+" if fresh else "r+"
        self.images = np.lib.format.open_memmap(folder / "images.npy", mode, np.uint8, (capacity, h, w, 3))
        self.depth = np.lib.format.open_memmap(folder / "depth.npy", mode, np.float16, (capacity, h, w))
        self.ids = np.lib.format.open_memmap(folder / "ids.npy", mode, np.uint8, (capacity, h, w))
        self.filled = 0 if fresh else int(meta.get("filled", 0))
        self._camera = None

    @staticmethod
    def _grows(key: list | None, capacity: int, frames_key: list) -> bool:
        """A resumed run asking for more frames of the same size, seeds and world keeps those it rendered."""
        return key is not None and key[1:] == frames_key and key[0] < capacity

    @staticmethod
    def _enlarge(folder: Path, capacity: int, meta: dict) -> None:
        filled = int(meta.get("filled", 0))
        for name in ("images.npy", "depth.npy", "ids.npy"):
            old = np.load(folder / name, mmap_mode="r")
            tmp = folder / f"grow_{name}"
            new = np.lib.format.open_memmap(tmp, "w+", old.dtype, (capacity,) + old.shape[1:])
            new[:filled] = old[:filled]
            new.flush()
            del new, old
            tmp.replace(folder / name)

    def camera(self):
        if self._camera is None:
            from perception_nodes.synth import CameraModel
            self._camera = CameraModel().scaled(*self.size)
        return self._camera

    def render_more(self, count: int) -> None:
        from perception_nodes.synth.variety import fit_frame
        for _ in range(min(count, self.capacity - self.filled)):
            # no options: render_scene(seed) at the input size; a random camera's frame is resized whole
            frame = self.variety.render(self.seed_base + self.filled, self.camera(), min_height=self.size[1])
            image, depth, ids, _ = fit_frame(frame, self.size)
            self.images[self.filled] = image
            self.depth[self.filled] = np.minimum(depth, 60000.0).astype(np.float16)
            self.ids[self.filled] = ids
            self.filled += 1

    def save(self) -> None:
        for array in (self.images, self.depth, self.ids):
            array.flush()
        self.meta_path.write_text(json.dumps({"key": self.key, "filled": self.filled}))


class RealSegFrames:
    """Real segmentation frames at the training input size (image BGR, train ids), kept in a bounded cache."""

    def __init__(self, real: real_data.RealData, size: tuple[int, int], max_bytes: int = 64 << 20) -> None:
        self.real, self.size = real, size
        self.cache = real_data.ArrayCache(max_bytes)

    def __len__(self) -> int:
        return len(self.real.frames)

    def item(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame `index` resized (cached: do not write into it)."""
        def make() -> tuple[np.ndarray, np.ndarray]:
            import cv2

            from perception_nodes.depth.preprocess import resize_bgr
            image, ids = real_data.segmentation_sample(self.real.frames[index])
            return resize_bgr(image, self.size), cv2.resize(ids, self.size, interpolation=cv2.INTER_NEAREST)

        return self.cache.get(index, make)


def mixed_batch(cache: FrameCache, real: RealSegFrames, batch: int, share: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(images, depth, ids, has_depth (N,) bool): each sample real with probability share, else a cached render.

    Real samples get a placeholder depth of 1 m (any finite value: has_depth masks them out of the loss)."""
    is_real = rng.random(batch) < share
    n_synth = int((~is_real).sum())
    idx = np.sort(rng.choice(cache.filled, size=n_synth, replace=cache.filled < n_synth))
    picks = rng.integers(0, len(real), int(is_real.sum()))
    w, h = cache.size
    images = np.empty((batch, h, w, 3), np.uint8)
    depth = np.ones((batch, h, w), np.float32)
    ids = np.empty((batch, h, w), np.uint8)
    images[~is_real], depth[~is_real], ids[~is_real] = cache.images[idx], cache.depth[idx], cache.ids[idx]
    for slot, index in zip(np.flatnonzero(is_real), picks):
        images[slot], ids[slot] = real.item(int(index))
    return images, depth, ids, ~is_real


def to_batch(images: np.ndarray, depth: np.ndarray, ids: np.ndarray,
             rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Augment (h-flip, brightness / contrast) and convert: (N,3,H,W) input, (N,H,W) depth, (N,H,W) ids."""
    import torch

    from perception_nodes.depth.preprocess import IMAGENET_MEAN, IMAGENET_STD
    images, depth, ids = images.astype(np.float32) / 255.0, depth.copy(), ids.copy()
    flip = rng.random(len(images)) < 0.5  # a mirrored road scene is still a valid scene
    images[flip] = images[flip][:, :, ::-1]
    depth[flip] = depth[flip][:, :, ::-1]
    ids[flip] = ids[flip][:, :, ::-1]
    gain = rng.uniform(0.75, 1.25, (len(images), 1, 1, 1)).astype(np.float32)
    bias = rng.uniform(-0.08, 0.08, (len(images), 1, 1, 1)).astype(np.float32)
    images = np.clip(images * gain + bias, 0.0, 1.0)[..., ::-1]  # BGR -> RGB
    x = (images - IMAGENET_MEAN) / IMAGENET_STD
    return (torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2))),
            torch.from_numpy(depth.astype(np.float32)), torch.from_numpy(ids.astype(np.int64)))


# ---------------------------------------------------------------- losses

def depth_loss(outputs: dict[str, torch.Tensor], gt: torch.Tensor, ids: torch.Tensor | None = None,
               vehicle_weight: float = 1.0, has_depth: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over scales of log-L1 to the metric depth; sky (inf) is pulled to max depth.

    Vehicle pixels can be weighted up: the distance to vehicles is read from this depth downstream.
    has_depth (N,) bool: only those samples count (real frames have no depth ground truth); the
    loss is then the mean over their pixels, 0 when there are none.
    """
    import torch
    import torch.nn.functional as F

    target = gt.clamp(MIN_DEPTH, MAX_DEPTH)
    log_target = target.log()
    weight = torch.ones_like(gt)
    if ids is not None and vehicle_weight != 1.0:
        weight = weight + (vehicle_weight - 1.0) * torch.isin(ids, torch.tensor(VEHICLE_TRAIN_IDS)).float()
    if has_depth is not None:
        if not bool(has_depth.any()):
            return torch.zeros(())
        weight = weight * has_depth.to(weight.dtype)[:, None, None]
    weight = weight / weight.mean()
    total = 0.0
    for r in range(4):
        disp = F.interpolate(outputs[f"disp_{r}"], size=gt.shape[-2:], mode="bilinear", align_corners=False)
        _, pred = disp_to_depth(disp[:, 0])
        total = total + ((pred.log() - log_target).abs() * weight).mean()
    return total / 4


def seg_loss(outputs: dict[str, torch.Tensor], ids: torch.Tensor, sidewalk_weight: float = 1.0) -> torch.Tensor:
    """Cross-entropy on train ids; sidewalks (thin, ~4 % of pixels, the paper's target) weighted up."""
    import torch
    import torch.nn.functional as F

    weight = torch.ones(outputs["segmentation_logits_0"].shape[1])
    weight[SIDEWALK] = sidewalk_weight
    return F.cross_entropy(outputs["segmentation_logits_0"], ids, weight=weight, ignore_index=UNLABELLED)


# ---------------------------------------------------------------- self-supervised option

def rotation_from_axisangle(axisangle: torch.Tensor) -> torch.Tensor:
    """(N,3) axis-angle -> (N,3,3) rotation (Rodrigues)."""
    import torch

    angle = axisangle.norm(dim=1, keepdim=True).clamp_min(1e-7)
    x, y, z = (axisangle / angle).unbind(1)
    c, s = torch.cos(angle[:, 0]), torch.sin(angle[:, 0])
    C = 1 - c
    return torch.stack([
        torch.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], 1),
        torch.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], 1),
        torch.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], 1)], 1)


def pose_matrix(axisangle: torch.Tensor, translation: torch.Tensor, invert: bool) -> torch.Tensor:
    """monodepth2's transformation_from_parameters: (N,4,4), rotation then translation (inverted if asked)."""
    import torch

    R = rotation_from_axisangle(axisangle)
    t = translation[:, :, None]
    if invert:
        R = R.transpose(1, 2)
        t = -R @ t
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(len(R), 1, 4)
    return torch.cat([torch.cat([R, t], 2), bottom], 1)


def warp(source: torch.Tensor, depth: torch.Tensor, T: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Sample `source` where the target pixels (with depth) land after the camera motion T."""
    import torch
    import torch.nn.functional as F

    n, _, h, w = source.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)]).reshape(3, -1)
    cam = (torch.linalg.inv(K) @ pix)[None] * depth.reshape(n, 1, -1)
    cam = T[:, :3, :3] @ cam + T[:, :3, 3:]
    proj = K[None] @ cam
    uv = proj[:, :2] / proj[:, 2:].clamp_min(1e-3)
    grid = torch.stack([uv[:, 0] / (w - 1) * 2 - 1, uv[:, 1] / (h - 1) * 2 - 1], -1).reshape(n, h, w, 2)
    return F.grid_sample(source, grid, padding_mode="border", align_corners=True)


def photometric_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """0.85 (1 - SSIM) / 2 + 0.15 L1, per pixel (N,1,H,W), 3x3 reflection-padded windows as monodepth2."""
    import torch.nn.functional as F

    pa, pb = F.pad(a, (1, 1, 1, 1), mode="reflect"), F.pad(b, (1, 1, 1, 1), mode="reflect")
    mu_a, mu_b = F.avg_pool2d(pa, 3, 1), F.avg_pool2d(pb, 3, 1)
    var_a = F.avg_pool2d(pa * pa, 3, 1) - mu_a ** 2
    var_b = F.avg_pool2d(pb * pb, 3, 1) - mu_b ** 2
    cov = F.avg_pool2d(pa * pb, 3, 1) - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    dssim = ((1 - ssim) / 2).clamp(0, 1).mean(1, keepdim=True)
    return 0.85 * dssim + 0.15 * (a - b).abs().mean(1, keepdim=True)


def smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of mean-normalised disparity."""
    disp = disp / disp.mean((2, 3), keepdim=True).clamp_min(1e-7)
    dx, dy = (disp[..., :, :-1] - disp[..., :, 1:]).abs(), (disp[..., :-1, :] - disp[..., 1:, :]).abs()
    ix = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(1, keepdim=True)
    return (dx * (-ix).exp()).mean() + (dy * (-iy).exp()).mean()


class PhotometricLoss:
    """The original's self-supervised loss on consecutive Drive frames (t-1, t, t+1), batch of one triplet."""

    def __init__(self, size: tuple[int, int], seed: int, drive_frames: int = 150) -> None:
        import torch

        from perception_nodes.synth import CameraModel
        self.camera = CameraModel().scaled(*size)
        self.K = torch.tensor(self.camera.K, dtype=torch.float32)
        self.seed, self.drive_frames = seed, drive_frames
        self.drive, self.index, self.drives = None, 0, 0

    def _triplet(self) -> list[np.ndarray]:
        from perception_nodes.synth import Drive
        if self.drive is None or self.index + 3 > self.drive_frames:
            self.drive = Drive(TRAIN_SEED_BASE + 500_000 + self.seed * 10_000 + self.drives, camera=self.camera)
            self.drives, self.index = self.drives + 1, 0
        frames = [self.drive.frame(self.index + k).image for k in range(3)]
        self.index += 1
        return frames

    def __call__(self, model: SGDepth, rng: np.random.Generator) -> torch.Tensor:
        import torch
        import torch.nn.functional as F

        from perception_nodes.depth.preprocess import IMAGENET_MEAN, IMAGENET_STD
        raw = [torch.from_numpy(np.ascontiguousarray(f[:, :, ::-1].transpose(2, 0, 1)))[None].float() / 255
               for f in self._triplet()]
        mean, std = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
        norm = [(r - mean) / std for r in raw]
        prev, cur, nxt = raw
        out = model(norm[1])
        poses = [pose_matrix(*model.pose(torch.cat([norm[0], norm[1]], 1)), invert=True),
                 pose_matrix(*model.pose(torch.cat([norm[1], norm[2]], 1)), invert=False)]
        identity = torch.cat([photometric_error(s, cur) for s in (prev, nxt)], 1)
        identity = identity + 1e-5 * torch.randn_like(identity)  # break ties as monodepth2
        total = 0.0
        for r in range(4):
            disp = F.interpolate(out[f"disp_{r}"], size=cur.shape[-2:], mode="bilinear", align_corners=False)
            _, depth = disp_to_depth(disp)
            reproj = torch.cat([photometric_error(warp(src, depth, T, self.K), cur)
                                for src, T in zip((prev, nxt), poses)], 1)
            total = total + torch.cat([reproj, identity], 1).min(1)[0].mean()
            small = F.interpolate(cur, size=out[f"disp_{r}"].shape[-2:], mode="area")
            total = total + 1e-3 * smoothness(out[f"disp_{r}"], small) / 2 ** r
        return total / 4


# ---------------------------------------------------------------- validation

def quick_val(model: SGDepth, frames: list, size: tuple[int, int]) -> dict[str, float]:
    """AbsRel (metric, no scaling) and sidewalk IoU on a few validation frames at training size."""
    import torch

    from perception_nodes.depth.preprocess import to_tensor
    model.eval()
    absrel, inter, union = [], 0, 0
    for frame in frames:
        with torch.inference_mode():
            out = model(to_tensor(frame.image))
        _, pred = disp_to_depth(out["disp_0"][0, 0].numpy())
        valid = np.isfinite(frame.depth) & (frame.depth > 1e-3) & (frame.depth < 80)
        absrel.append(float(np.mean(np.abs(pred[valid] - frame.depth[valid]) / frame.depth[valid])))
        ids = out["segmentation_logits_0"][0].argmax(0).numpy()
        inter += int(((ids == SIDEWALK) & (frame.class_ids == SIDEWALK)).sum())
        union += int(((ids == SIDEWALK) | (frame.class_ids == SIDEWALK)).sum())
    model.train()
    return {"absrel": float(np.mean(absrel)), "sidewalk_iou": inter / max(union, 1)}


# ---------------------------------------------------------------- loop

def lr_at(progress: float, base: float, warmup: float = 0.03) -> float:
    """Linear warm-up then cosine to 5 % of base; progress in [0, 1] of the run's budget."""
    if progress < warmup:
        return base * max(progress, 1e-3) / warmup
    t = min(1.0, (progress - warmup) / (1 - warmup))
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


def progress_of(step: int, elapsed_s: float, args: argparse.Namespace) -> float:
    """Share of the budget used: steps or minutes, whichever runs out first, so the LR always anneals."""
    return max(step / args.steps, elapsed_s / (args.max_minutes * 60))


def save_state(path: Path, model: SGDepth, opt: torch.optim.Optimizer, step: int, elapsed: float,
               rng: np.random.Generator, args: argparse.Namespace, history: list,
               real_record: dict | None = None) -> None:
    """real_record: RealData.record() of a run with --data, saved as 'real_data' (absent otherwise, as before)."""
    import torch

    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "config": model.config.to_dict(), "opt": opt.state_dict(),
                "step": step, "elapsed_s": elapsed, "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "args": vars(args), "history": history,
                **({"real_data": real_record} if real_record else {})}, tmp)
    tmp.replace(path)  # atomic: a kill mid-write never leaves a broken checkpoint


def train(args: argparse.Namespace) -> int:
    if args.export_only:
        if not args.export:
            raise ValueError("--export-only needs --export PATH")
        export(Path(args.out), Path(args.export), args.calibrate_frames)
        return 0
    import torch

    from perception_nodes.depth.preprocess import check_input_size
    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig

    torch.set_num_threads(args.threads)
    size = check_input_size(tuple(int(v) for v in args.input_size.lower().split("x")))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    real = real_data.real_data_from_args(args, "segmentation")
    record = real.record() if real is not None else None
    torch.manual_seed(args.seed)
    cfg = SGDepthConfig.slim(args.width)
    if args.photometric_weight > 0:
        cfg = SGDepthConfig(cfg.base_width, cfg.decoder_channels, with_pose=True)
    model = SGDepth(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    rng = np.random.default_rng(args.seed)
    step, elapsed, history = 0, 0.0, []
    ckpt_path = out / "last.pt"
    if ckpt_path.exists():
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        real_data.check_resume(state.get("real_data"), real, ckpt_path)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, elapsed, history = state["step"], state["elapsed_s"], state.get("history", [])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        log(out, f"resumed at step {step} ({elapsed / 60:.1f} min done)")
    elif args.init:
        model.load_state_dict(initial_weights(Path(args.init), cfg))
        log(out, f"initialised from {args.init}")
    from perception_nodes.synth.variety import SceneVariety
    cache = FrameCache(out / "cache", args.cache_frames, size, TRAIN_SEED_BASE + args.seed * 100_000,
                       wide=args.wide_world, variety=SceneVariety.from_args(args))
    real_frames = RealSegFrames(real, size) if real is not None else None
    if real is not None:
        log(out, f"real frames: {real.sources}, share {real.share}")
    from perception_nodes.synth import CameraModel, render_scene
    val_cam = CameraModel().scaled(*size)
    val_frames = [render_scene(VAL_SEED_BASE + i, camera=val_cam) for i in range(args.val_frames)]
    photometric = None
    if args.photometric_weight > 0:
        photometric = PhotometricLoss(size, seed=args.seed)
    n_params = sum(p.numel() for p in model.parameters())
    log(out, f"SGDepth width {args.width} ({n_params / 1e6:.2f} M params), input {size[0]}x{size[1]}, "
             f"batch {args.batch}, steps {args.steps}, max {args.max_minutes} min, threads {args.threads}")
    start = time.monotonic() - elapsed
    last_ckpt = time.monotonic()
    # from the last checkpoint, which the caller has just written
    periodic = PeriodicExport(args.export_minutes, (lambda: export(out, Path(args.export), args.calibrate_frames))
                              if args.export else None)
    cache.render_more(max(args.batch - cache.filled, 0))
    while step < args.steps and (time.monotonic() - start) < args.max_minutes * 60:
        cache.render_more(args.render_per_step)
        has_depth = None
        if real_frames is None:  # the synthetic-only draws, unchanged: existing runs replay their batches
            idx = np.sort(rng.choice(cache.filled, size=args.batch, replace=cache.filled < args.batch))
            x, gt, ids = to_batch(cache.images[idx], cache.depth[idx].astype(np.float32), cache.ids[idx], rng)
        else:
            images, depth, seg_ids, synthetic = mixed_batch(cache, real_frames, args.batch, real.share, rng)
            x, gt, ids = to_batch(images, depth, seg_ids, rng)
            has_depth = torch.from_numpy(synthetic)
        lr = lr_at(progress_of(step, time.monotonic() - start, args), args.lr)
        for group in opt.param_groups:
            group["lr"] = lr
        outputs = model(x)
        l_depth = depth_loss(outputs, gt, ids, args.vehicle_depth_weight, has_depth)
        l_seg = seg_loss(outputs, ids, args.sidewalk_weight)
        loss = l_depth + args.seg_weight * l_seg
        if photometric is not None:
            loss = loss + args.photometric_weight * photometric(model, rng)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        if step % 25 == 0:
            now = time.monotonic() - start
            log(out, f"step {step} depth {l_depth.item():.4f} seg {l_seg.item():.4f} lr {lr:.2e} "
                     f"cache {cache.filled} {now / step:.2f} s/step {now / 60:.1f} min")
        if time.monotonic() - last_ckpt > args.checkpoint_minutes * 60:
            history.append({"step": step, **quick_val(model, val_frames, size)})
            log(out, f"val {history[-1]}")
            cache.save()
            save_state(ckpt_path, model, opt, step, time.monotonic() - start, rng, args, history, record)
            periodic.due()
            last_ckpt = time.monotonic()
    elapsed = time.monotonic() - start
    history.append({"step": step, **quick_val(model, val_frames, size)})
    cache.save()
    save_state(ckpt_path, model, opt, step, elapsed, rng, args, history, record)
    log(out, f"stopped at step {step} after {elapsed / 60:.1f} min; val {history[-1]}")
    if args.export:
        export(out, Path(args.export), args.calibrate_frames)
    return 0


def initial_weights(path: Path, cfg: SGDepthConfig) -> dict:
    """Weights of a run's last.pt or of a bundle, checked against the width this run trains."""
    import torch

    from perception_nodes.models.sgdepth import SGDepthConfig

    if not path.is_file():
        raise SystemExit(f"--init {path}: no such file")
    state = torch.load(path, map_location="cpu", weights_only=False)
    weights = state.get("model", state.get("state_dict"))
    if weights is None:
        raise SystemExit(f"--init {path}: neither a run checkpoint ('model') nor a bundle ('state_dict')")
    found = SGDepthConfig.from_dict({**state["config"], "with_pose": cfg.with_pose})
    if found != cfg:
        raise SystemExit(f"--init {path}: network {found} differs from this run's {cfg} (check --width)")
    return {k: v.float() if v.is_floating_point() else v for k, v in weights.items()}


def export(run_dir: Path, path: Path, calibrate_frames: int = 20) -> None:
    """Run folder's last.pt -> bundled fp16 weights, with the fixed depth factor calibrated on val scenes."""
    import torch

    from perception_nodes.depth.evaluate import calibrate_fixed_factor
    from perception_nodes.depth.pipeline import DepthSegPipeline, PipelineConfig
    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig, TRAINING_ONLY_PREFIX, save_checkpoint

    state = torch.load(run_dir / "last.pt", map_location="cpu", weights_only=False)
    model = SGDepth(SGDepthConfig.from_dict({**state["config"], "with_pose": False}))
    model.load_state_dict({k: v for k, v in state["model"].items() if not k.startswith(TRAINING_ONLY_PREFIX)})
    a = state["args"]
    size = [int(v) for v in a["input_size"].lower().split("x")]
    factor = 1.0
    if calibrate_frames > 0:
        pipeline = DepthSegPipeline(model, PipelineConfig(input_size=tuple(size), scale_method="relative"))
        factor = calibrate_fixed_factor(pipeline, VAL_SEED_BASE + 1000, calibrate_frames)
    meta = {"steps": state["step"], "minutes": round(state["elapsed_s"] / 60, 1), "seed": a["seed"],
            "input_size": size, "train_frames": min(a["cache_frames"], state["step"] * a["render_per_step"] + a["batch"]),
            "fixed_scale_factor": factor, "calibration": f"median of per-frame median(gt/pred), val scenes "
                                                        f"{VAL_SEED_BASE + 1000}..+{calibrate_frames}",
            "args": a, "val_history": state.get("history", []),
            **({"real_data": state["real_data"]} if "real_data" in state else {})}
    save_checkpoint(model.eval(), path, half=True, meta=meta)
    log(run_dir, f"exported {path} (fixed factor {factor:.4f})")


def log(out: Path, line: str) -> None:
    stamped = f"{time.strftime('%H:%M:%S')} {line}"
    print(stamped, flush=True)
    with open(out / "train.log", "a") as handle:
        handle.write(stamped + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    return train(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
