"""CLI of the fusion / HUD feature: `perception eval distance` and `perception hud-demo`."""
from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from perception_nodes.commands.datasets import add_dataset_argument
from perception_nodes.params.flags import add_param_flags


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    p = groups["eval"].add_parser(
        "distance", help="the paper's distance table (mean RA, share RA > 0.8) on the synthetic test split",
        description="Hierarchical distance vs the median baseline, mask on / off, from the ground-truth depth "
                    "and from the bundled SGDepth, for vehicles whose box is >= --min-area px^2 at 1280x720.")
    p.add_argument("--seed", type=int, default=None, help="first scene seed (default: the test split's first)")
    p.add_argument("--frames", type=int, default=None, help="scenes to render (seed .. seed + frames - 1; default "
                   "100; with --dataset: every labelled frame)")
    p.add_argument("--depth", choices=("gt", "sgdepth", "both"), default="both", help="depth source(s)")
    p.add_argument("--weights", default="", help="SGDepth weights (default: the bundled sgdepth_synth.pt)")
    p.add_argument("--min-area", type=float, default=6000.0, help="box area threshold at 1280x720 [px^2]")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    add_dataset_argument(p, "score SGDepth's distances to the labelled vehicles (KITTI 3D boxes; the frame's "
                            "calibration as intrinsics)")
    add_param_flags(p, "sgdepth_node", ("scale_method", "camera_height_m", "backend", "device"),
                    rename={"camera_height_m": "camera_height"},
                    notes={"camera_height_m": "the synthetic camera's; KITTI's: 1.65"})
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.set_defaults(func=eval_distance)

    h = groups[""].add_parser("hud-demo", help="render one HUD frame from the synthetic world to a PNG",
                              description="Fuses the world's ground truth (boxes, depth, lanes, segmentation) "
                                          "over a few frames of a drive and renders the last one with the HUD.")
    h.add_argument("--out", required=True, help="PNG to write")
    h.add_argument("--seed", type=int, default=2_000_112, help="drive seed")
    h.add_argument("--frame", type=int, default=5, help="index of the frame to render (earlier ones feed the tracker)")
    h.set_defaults(func=hud_demo)


def _sgdepth_config(args: argparse.Namespace):
    """sgdepth_node's configuration (config/sgdepth_node.yaml) with --scale-method / --camera-height."""
    from perception_nodes.depth.pipeline import pipeline_config
    from perception_nodes.params.flags import defaults_with_flags

    return pipeline_config(defaults_with_flags("sgdepth_node", args))


def _sgdepth_source(args: argparse.Namespace):
    """(depth source, description) or (None, reason) when the bundled SGDepth is not available."""
    try:
        import torch

        from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline
    except ImportError as error:
        return None, f"perception_nodes.depth is not available ({error})"
    path = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    if not path.is_file():
        return None, f"no SGDepth weights at {path}"
    torch.set_num_threads(args.threads)
    cfg = _sgdepth_config(args)
    pipeline = DepthSegPipeline.from_weights(path, cfg)

    def source(frame):
        out = pipeline(frame.image)
        return out.depth, out.class_ids

    return source, f"{path} (scale {cfg.scale_method}, camera height {cfg.camera_height_m} m)"


def eval_distance(args: argparse.Namespace) -> int:
    from perception_nodes.fusion.engine import fusion_config
    from perception_nodes.fusion.evaluate import evaluate_distance, ground_truth_source, variant_name, variants
    from perception_nodes.params import load_defaults
    from perception_nodes.report import print_table, write_json
    from perception_nodes.synth import DEFAULT_TEST_SEED, render_scene

    if args.dataset is not None:
        return _eval_distance_dataset(args)
    args.frames = 100 if args.frames is None else args.frames
    seed = DEFAULT_TEST_SEED if args.seed is None else args.seed
    if args.frames < 1:
        raise ValueError("--frames must be at least 1")
    sources, notes = {}, {}
    if args.depth in ("gt", "both"):
        sources["gt"] = ground_truth_source
    if args.depth in ("sgdepth", "both"):
        source, note = _sgdepth_source(args)
        notes["sgdepth"] = note
        if source is not None:
            sources["sgdepth"] = source
        else:
            print(f"sgdepth: n/a ({note})", flush=True)
    frames = (render_scene(seed + i) for i in range(args.frames))
    node_p = load_defaults("distance_node")  # every parameter but method / mask / exclusion, which rows vary
    base = fusion_config(node_p).distance
    default_row = variant_name(node_p["method"], bool(node_p["use_mask"]), bool(node_p["exclude_occluders"]))
    results = evaluate_distance(frames, sources, min_area=args.min_area, base=base)
    wanted = [s for s in ("gt", "sgdepth") if args.depth in (s, "both")]
    rows = []
    for src in wanted:
        for name, method, mask, ex in variants():
            fig = results.get(src, {}).get(name, {"mean_ra": math.nan, "share_correct": math.nan, "count": 0,
                                                  "invalid": 0})
            rows.append([src, method, "on" if mask else "off", "yes" if ex else "no", fig["mean_ra"],
                         fig["share_correct"], fig["count"], fig["invalid"]])
    print_table(f"distance, seeds {seed}..{seed + args.frames - 1}, vehicles with box >= {args.min_area:.0f} px^2 "
                f"at 1280x720", ["depth", "method", "mask", "excl. occluders", "mean RA", "share RA>0.8", "count",
                                 "invalid"], rows)
    print(f"the node's default (config/distance_node.yaml): {default_row}", flush=True)
    write_json(args.json, {"seed": seed, "frames": args.frames, "min_area": args.min_area, "sources": notes,
                           "config": dataclasses.asdict(base), "node_default": default_row, "results": results})
    return 0


def _eval_distance_dataset(args: argparse.Namespace) -> int:
    """`eval distance --dataset FORMAT PATH`: SGDepth's distances against a real dataset's 3D boxes."""
    import torch

    from perception_nodes.commands.datasets import load_dataset
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline
    from perception_nodes.fusion.engine import fusion_config
    from perception_nodes.fusion.evaluate import evaluate_distance_dataset, variant_name, variants
    from perception_nodes.params import load_defaults
    from perception_nodes.report import print_table, write_json

    dataset = load_dataset(args, "distance")
    torch.set_num_threads(args.threads)
    cfg = _sgdepth_config(args)
    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    pipeline = DepthSegPipeline.from_weights(weights, cfg)

    def source(image, frame):
        own = frame.intrinsics.for_image(image.shape[1], image.shape[0]) if frame.intrinsics else None
        out = pipeline(image, intrinsics=own)
        return out.depth, out.class_ids

    node_p = load_defaults("distance_node")
    results = evaluate_distance_dataset(dataset, source, args.frames, args.min_area, fusion_config(node_p).distance)
    rows = [[method, "on" if mask else "off", "yes" if ex else "no", results[name]["mean_ra"],
             results[name]["share_correct"], results[name]["count"], results[name]["invalid"]]
            for name, method, mask, ex in variants()]
    print_table(f"distance on {dataset.format} {dataset.root}: SGDepth ({weights.name}, scale {cfg.scale_method}, "
                f"camera height {cfg.camera_height_m:g} m), vehicles with box >= {args.min_area:.0f} px^2 at "
                "1280x720 (scaled to the image)", ["method", "mask", "excl. occluders", "mean RA", "share RA>0.8",
                                                   "count", "invalid"], rows)
    default_row = variant_name(node_p["method"], bool(node_p["use_mask"]), bool(node_p["exclude_occluders"]))
    print(f"the node's default (config/distance_node.yaml): {default_row}", flush=True)
    write_json(args.json, {"dataset": dataset.format, "root": str(dataset.root), "weights": str(weights),
                           "depth_config": dataclasses.asdict(cfg), "min_area": args.min_area,
                           "node_default": default_row, "results": results})
    return 0


def hud_demo(args: argparse.Namespace) -> int:
    import cv2

    from perception_nodes.hud.demo import demo_frame

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), demo_frame(args.seed, args.frame)):
        raise ValueError(f"could not write {out}")
    print(f"wrote {out}", flush=True)
    return 0
