"""Train PINet on the synthetic world with its published losses; seeded, resumable, time-boxed.

    python -m perception_nodes.training.train_pinet --out runs/pinet_synth --max-minutes 40
    (= `perception train lane ...`)

Data: render_scene(seed) scenes of the train split, rendered on the fly into a bounded pool
(JPEG in memory) that is refreshed as training goes, resized to the network input; targets
are the scene's lane polylines rasterised to the grid (lanes.groundtruth). Random horizontal
flips and brightness jitter.
Losses, on every block's output (intermediate supervision, as the original):
  exist      mean (1 - conf)^2 over lane cells           x w_exist
  nonexist   mean conf^2 over the other cells             x w_nonexist
  offset     mean squared x / y offset error on lane cells x w_offset
  pull       mean squared embedding distance, same lane    x w_alpha
  push       mean max(0, K1 - distance), different lanes  x w_beta
(the embedding distance map detaches one side, as the original). Checkpoint out/last.pt holds
model, optimiser, step, trained seconds, the next scene seed and RNG states; rerunning the same
command resumes. The learning rate drops x0.1 for the last 15 % of the time budget.
--init-weights starts a new run (own budget, fresh optimiser) from exported weights, e.g. the bundled ones;
the export's meta then keeps the earlier run's steps and minutes under 'init'.

Real lanes: --data FORMAT:PATH[,...] (e.g. culane:/data/CULane, tusimple:/data/TuSimple/train_set) makes
each batch sample a real frame with probability --real-share (default 0.5): the image resized to the
input (INTER_AREA, as inference) with its lane polylines scaled alike, then the same flip / brightness
augmentation and lane_targets rasterisation. The datasets (format, path, frames) and the share are
recorded in the checkpoint's meta (a resume with other --data is refused) and in the export's meta
under 'real_data'. Without --data the batches are exactly those of earlier versions (resumes replay).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch

from perception_nodes.lanes.groundtruth import lane_targets
from perception_nodes.models.pinet import PINet, load_pinet_state_dict, read_checkpoint
from perception_nodes.synth.variety import SceneVariety
from perception_nodes.synth.variety import add_arguments as add_scene_arguments
from perception_nodes.training import real_data
from perception_nodes.training.run_args import PeriodicExport, add_run_arguments


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(p, out="runs/pinet_synth", batch=8, lr=1e-3, max_minutes=30.0, periodic_export=True,
                      helps={"seed": "torch / numpy seed and first train-split scene seed",
                             "max-minutes": "training time budget (total, over resumes)"})
    p.add_argument("--n-blocks", type=int, default=2)
    p.add_argument("--width", type=int, default=64, help="channel width (published: 128)")
    p.add_argument("--input-h", type=int, default=256)
    p.add_argument("--input-w", type=int, default=512)
    p.add_argument("--render-w", type=int, default=640, help="scene render size (camera.scaled)")
    p.add_argument("--render-h", type=int, default=360)
    p.add_argument("--wide-world", action="store_true",
                   help="render the wide world's roads (light concrete, yellow edges, double centre lines, worn "
                        "paint: synth.world.widen_config) over the base world's scenes")
    add_scene_arguments(p, wide_world=False)  # a random camera renders --render-w wide (at least --render-h tall)
    p.add_argument("--pool", type=int, default=1500, help="frames kept in the in-memory pool")
    p.add_argument("--pool-init", type=int, default=48, help="frames rendered before the first step")
    p.add_argument("--render-per-step", type=float, default=0.5, help="new scenes rendered per step")
    p.add_argument("--w-exist", type=float, default=1.0)
    p.add_argument("--w-nonexist", type=float, default=1.0)
    p.add_argument("--w-offset", type=float, default=1.0)
    p.add_argument("--w-alpha", type=float, default=1.0)
    p.add_argument("--w-beta", type=float, default=1.0)
    p.add_argument("--k1", type=float, default=1.0, help="push margin on squared embedding distance")
    p.add_argument("--max-steps", type=int, default=10**9)
    p.add_argument("--ckpt-every", type=int, default=100)
    p.add_argument("--export-only", action="store_true", help="no training: export out/last.pt to --export")
    p.add_argument("--export-threshold", type=float, default=0.96,
                   help="key-point threshold stored with the exported weights (calibrated on the val split)")
    p.add_argument("--export-min-points", type=int, default=6,
                   help="minimum key points per lane stored with the exported weights (calibrated on val)")
    p.add_argument("--export-lone-confidence", type=float, default=0.0,
                   help="mean confidence a line found alone needs, stored with the exported weights "
                        "(calibrated on val; 0 = off)")
    p.add_argument("--export-fp32", action="store_true", help="export float32 instead of float16")
    p.add_argument("--init-weights", default=None,
                   help="start a new run from these bundled weights (same config; fresh optimiser); "
                        "ignored when out/last.pt exists")
    real_data.add_data_arguments(p, "lanes", "a real sample is resized to the input with its lanes, then flipped / "
                                 "brightened as a synthetic one")
    return p


# ---------------------------------------------------------------- losses

def pinet_losses(results: list[list[torch.Tensor]], conf_gt: torch.Tensor, off_gt: torch.Tensor,
                 ids: torch.Tensor, w: dict[str, float]) -> dict[str, torch.Tensor]:
    """Published PINet losses summed over blocks. conf_gt Bxhxw, off_gt Bx2xhxw, ids Bxhxw (0 = none)."""
    exist = conf_gt > 0.5
    n_exist = exist.sum().clamp(min=1)
    n_non = (~exist).sum().clamp(min=1)
    parts = {k: torch.zeros(()) for k in ("exist", "nonexist", "offset", "pull", "push")}
    for confidence, offset, instance in results:
        conf = confidence[:, 0]
        parts["exist"] = parts["exist"] + ((1 - conf[exist]) ** 2).sum() / n_exist
        parts["nonexist"] = parts["nonexist"] + (conf[~exist] ** 2).sum() / n_non
        err = (offset - off_gt) ** 2
        parts["offset"] = parts["offset"] + (err[:, 0][exist].sum() + err[:, 1][exist].sum()) / n_exist
        pull, push = embedding_losses(instance, ids, w["k1"])
        parts["pull"] = parts["pull"] + pull
        parts["push"] = parts["push"] + push
    total = (w["exist"] * parts["exist"] + w["nonexist"] * parts["nonexist"] + w["offset"] * parts["offset"]
             + w["alpha"] * parts["pull"] + w["beta"] * parts["push"])
    return {"total": total, **parts}


def embedding_losses(instance: torch.Tensor, ids: torch.Tensor, k1: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Pull / push over the lane cells only (pairs with a background cell carry no loss upstream either)."""
    same_sum, same_n = torch.zeros(()), 0
    diff_sum, diff_n = torch.zeros(()), 0
    for b in range(instance.shape[0]):
        cells = ids[b] > 0
        if int(cells.sum()) < 2:
            continue
        f = instance[b][:, cells].T                         # P x K
        lab = ids[b][cells]
        dist = ((f.detach()[None, :, :] - f[:, None, :]) ** 2).sum(-1)  # P x P, one side detached
        same = lab[:, None] == lab[None, :]
        same_sum, same_n = same_sum + dist[same].sum(), same_n + int(same.sum())
        if (~same).any():
            diff_sum = diff_sum + torch.relu(k1 - dist[~same]).sum()
            diff_n += int((~same).sum())
    return same_sum / max(same_n, 1), diff_sum / max(diff_n, 1)


# ---------------------------------------------------------------- data

class ScenePool:
    """Rendered train scenes kept as JPEG + lane polylines in input pixels; refreshed round-robin.

    With `real`, each batch sample is one of its frames with probability real.share (resized to the
    input, kept in a bounded cache); without, the batches draw exactly as they always did."""

    def __init__(self, args: argparse.Namespace, next_seed: int, real: real_data.RealData | None = None) -> None:
        from perception_nodes.synth import CameraModel, SPLITS

        self.args = args
        self.camera = CameraModel().scaled(args.render_w, args.render_h)
        self.variety = SceneVariety.from_args(args)
        self.split = SPLITS["train"]
        self.next_seed = next_seed
        self.items: list[tuple[bytes, list[np.ndarray]]] = []
        self._write = 0
        self.render_s = 0.0
        self.real = real
        self.real_items = real_data.ArrayCache(128 << 20)  # (image, lanes) at input size, by frame index

    def render_one(self) -> None:
        t0 = time.perf_counter()
        seed = self.split.start + (self.next_seed % len(self.split))
        a = self.args
        frame = self.variety.render(seed, self.camera, min_height=a.render_h)   # no options: render_scene(seed)
        self.next_seed += 1
        # INTER_AREA (anti-aliased): the same input whatever the source resolution (inference does the same);
        # a random camera's frame of any aspect is resized whole, as inference resizes a camera's frame
        image = cv2.resize(frame.image, (a.input_w, a.input_h), interpolation=cv2.INTER_AREA)
        scale = np.array([a.input_w / frame.image.shape[1], a.input_h / frame.image.shape[0]])
        lanes = [np.asarray(l.points_px, np.float64) * scale for l in frame.lanes if len(l.points_px) >= 2]
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
        item = (jpg.tobytes(), lanes)
        if len(self.items) < a.pool:
            self.items.append(item)
        else:
            self.items[self._write % a.pool] = item
            self._write += 1
        self.render_s += time.perf_counter() - t0

    def _synthetic(self, index: int) -> tuple[np.ndarray, list[np.ndarray]]:
        jpg, lanes = self.items[index]
        return cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR), lanes

    def _real(self, index: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """Real frame `index` at the input size, its lanes scaled alike (cached: do not write into them)."""
        a = self.args

        def make() -> tuple[np.ndarray, list[np.ndarray]]:
            image, lanes = real_data.lane_sample(self.real.frames[index])
            scale = np.array([a.input_w / image.shape[1], a.input_h / image.shape[0]])
            # INTER_AREA whatever the source size, as render_one and inference resize
            return (cv2.resize(image, (a.input_w, a.input_h), interpolation=cv2.INTER_AREA),
                    [lane * scale for lane in lanes])

        return self.real_items.get(index, make)

    def _picks(self, rng: np.random.Generator, size: int) -> list[tuple[np.ndarray, list[np.ndarray]]]:
        """The batch's (image, lanes at input size); without real frames the draws of earlier versions."""
        if self.real is None:
            return [self._synthetic(index) for index in rng.integers(0, len(self.items), size)]
        picks = []
        for _ in range(size):
            if rng.random() < self.real.share:
                picks.append(self._real(int(rng.integers(len(self.real.frames)))))
            else:
                picks.append(self._synthetic(int(rng.integers(len(self.items)))))
        return picks

    def batch(self, rng: np.random.Generator, size: int) -> tuple[torch.Tensor, ...]:
        a = self.args
        images, confs, offs, idss = [], [], [], []
        for image, lanes in self._picks(rng, size):
            if rng.random() < 0.5:  # horizontal flip: mirror the image and the polylines
                image = image[:, ::-1]
                lanes = [np.stack([a.input_w - 1 - l[:, 0], l[:, 1]], 1) for l in lanes]
            gain = rng.uniform(0.7, 1.3)
            images.append(np.clip(image.astype(np.float32) * gain, 0, 255).transpose(2, 0, 1) / 255.0)
            conf, off, ids = lane_targets(lanes, (a.input_h, a.input_w))
            confs.append(conf)
            offs.append(off)
            idss.append(ids)
        return (torch.from_numpy(np.stack(images)).float(), torch.from_numpy(np.stack(confs)),
                torch.from_numpy(np.stack(offs)), torch.from_numpy(np.stack(idss)))


# ---------------------------------------------------------------- loop

def model_config(args: argparse.Namespace) -> dict:
    return {"n_blocks": args.n_blocks, "width": args.width, "input_hw": [args.input_h, args.input_w], "resize": "area"}


def save_checkpoint(path: Path, model: PINet, opt: torch.optim.Optimizer, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"state_dict": model.state_dict(), "optimizer": opt.state_dict(), **state}, tmp)
    tmp.replace(path)  # atomic: a kill mid-save never corrupts last.pt


def export_weights(run_ckpt: Path, out: Path, fp16: bool = True, threshold_point: float = 0.96,
                   min_points: int = 6, lone_line_min_confidence: float = 0.0) -> None:
    """Bundled weights: {'state_dict' (fp16 floats), 'config' (+ post-processing), 'meta'}; BN counters int64.

    Only plain tensors / numbers / strings are written, so it loads with weights_only=True.
    """
    ckpt = torch.load(run_ckpt, map_location="cpu", weights_only=False)
    state = {k: (v.half() if fp16 and v.is_floating_point() else v) for k, v in ckpt["state_dict"].items()}
    meta = {"step": int(ckpt["step"]), "trained_minutes": round(float(ckpt["trained_s"]) / 60, 1),
            "scenes_rendered": int(ckpt["meta"]["scenes_rendered"]), "seed": int(ckpt["meta"]["seed"]),
            "fp16": fp16}
    if "init" in ckpt["meta"]:  # this run continued an earlier export: keep its history
        meta["init"] = ckpt["meta"]["init"]
    if "real_data" in ckpt["meta"]:  # trained with --data: the datasets and the share
        meta["real_data"] = ckpt["meta"]["real_data"]
    out.parent.mkdir(parents=True, exist_ok=True)
    post = {"threshold_point": float(threshold_point), "min_points": int(min_points),
            "lone_line_min_confidence": float(lone_line_min_confidence)}
    torch.save({"state_dict": state, "config": {**ckpt["config"], **post}, "meta": meta}, out)


def load_init_weights(path: Path, model: PINet, config: dict) -> dict:
    """Load bundled (export_weights) weights into model as float32; returns their provenance for the meta."""
    state, stored, meta = read_checkpoint(str(path))
    trained = {k: stored.get(k) for k in config}
    if trained != config:
        raise ValueError(f"{path} was trained with {trained}, not {config}")
    load_pinet_state_dict(model, {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()})
    return {"from": path.name, "step": int(meta.get("step", 0)), "trained_minutes": float(meta.get("trained_minutes", 0.0)),
            **({"init": meta["init"]} if "init" in meta else {})}


def train(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    if args.export_only:
        if not args.export:
            raise ValueError("--export-only needs --export PATH")
        export_weights(out / "last.pt", Path(args.export), not args.export_fp32, args.export_threshold,
                       args.export_min_points, args.export_lone_confidence)
        print(f"exported {out / 'last.pt'} to {args.export}", flush=True)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    real = real_data.real_data_from_args(args, "lanes")
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model = PINet(n_blocks=args.n_blocks, width=args.width)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    step, trained_s, next_seed, init = 0, 0.0, args.seed * 1000, None
    last = out / "last.pt"
    if last.exists():
        ckpt = torch.load(last, map_location="cpu", weights_only=False)
        if ckpt["config"] != model_config(args):
            raise ValueError(f"{last} was trained with {ckpt['config']}, not {model_config(args)}")
        real_data.check_resume(ckpt["meta"].get("real_data"), real, last)
        trained_wide = bool(ckpt["meta"]["args"].get("wide_world", False))
        if trained_wide != args.wide_world:
            raise ValueError(f"{last} was trained {'with' if trained_wide else 'without'} --wide-world: resume it "
                             "the same way, or start a new run in another --out from its exported weights")
        trained = SceneVariety.from_args(argparse.Namespace(**ckpt["meta"]["args"]))
        if trained != SceneVariety.from_args(args):
            raise ValueError(f"{last} was trained with scenes '{trained.tag or 'default'}', not "
                             f"'{SceneVariety.from_args(args).tag or 'default'}' (--parked-cars / --random-camera / "
                             "--sensor-effects): resume it the same way, or start a new run in another --out")
        model.load_state_dict(ckpt["state_dict"])
        opt.load_state_dict(ckpt["optimizer"])
        step, trained_s, next_seed = ckpt["step"], ckpt["trained_s"], ckpt["next_seed"]
        torch.set_rng_state(ckpt["torch_rng"])
        rng.bit_generator.state = ckpt["numpy_rng"]
        init = ckpt["meta"].get("init")
        print(f"resumed {last} at step {step} ({trained_s / 60:.1f} min trained)", flush=True)
    elif args.init_weights:
        init = load_init_weights(Path(args.init_weights), model, model_config(args))
        print(f"started from {args.init_weights} ({init})", flush=True)
    if real is not None:
        print(f"real frames: {real.sources}, share {real.share}", flush=True)
    pool = ScenePool(args, next_seed, real)
    for _ in range(args.pool_init):
        pool.render_one()
    weights = {"exist": args.w_exist, "nonexist": args.w_nonexist, "offset": args.w_offset,
               "alpha": args.w_alpha, "beta": args.w_beta, "k1": args.k1}
    budget_s, render_debt = args.max_minutes * 60.0, 0.0
    log = (out / "log.jsonl").open("a")
    model.train()

    def state() -> dict:
        return {"step": step, "trained_s": trained_s, "next_seed": pool.next_seed, "config": model_config(args),
                "torch_rng": torch.get_rng_state(), "numpy_rng": rng.bit_generator.state,
                "meta": {"seed": args.seed, "args": vars(args), "scenes_rendered": pool.next_seed - args.seed * 1000,
                         **({"init": init} if init else {}),
                         **({"real_data": real.record()} if real is not None else {})}}

    def export_now() -> None:  # from the last checkpoint, which the caller has just written
        export_weights(last, Path(args.export), not args.export_fp32, args.export_threshold, args.export_min_points,
                       args.export_lone_confidence)
        print(f"exported {args.export} (step {step})", flush=True)

    periodic = PeriodicExport(args.export_minutes, export_now if args.export else None)
    while trained_s < budget_s and step < args.max_steps:
        t0 = time.perf_counter()
        render_debt += args.render_per_step
        while render_debt >= 1.0:
            pool.render_one()
            render_debt -= 1.0
        for group in opt.param_groups:  # time-based schedule: resumes keep it
            group["lr"] = args.lr * (0.1 if trained_s > 0.85 * budget_s else 1.0)
        images, conf, off, ids = pool.batch(rng, args.batch)
        results, _ = model(images)
        losses = pinet_losses(results, conf, off, ids, weights)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        step += 1
        trained_s += time.perf_counter() - t0
        if step % 10 == 0 or step == 1:
            row = {"step": step, "min": round(trained_s / 60, 2), "pool": len(pool.items),
                   **{k: round(float(v), 5) for k, v in losses.items()}}
            log.write(json.dumps(row) + "\n")
            log.flush()
            print(row, flush=True)
        if step % args.ckpt_every == 0:
            save_checkpoint(last, model, opt, state())
            periodic.due()
        if not math.isfinite(float(losses["total"])):
            raise RuntimeError(f"loss is not finite at step {step}: {losses}")
    save_checkpoint(last, model, opt, state())
    print(f"done: step {step}, {trained_s / 60:.1f} min, {pool.next_seed - args.seed * 1000} scenes rendered "
          f"(render {pool.render_s:.0f} s this run); checkpoint {last}", flush=True)
    if args.export:
        export_now()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return train(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
