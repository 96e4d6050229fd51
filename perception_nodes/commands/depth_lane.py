"""CLI: `perception eval segmentation`, `train sgdepth`, `bench sgdepth`, `weights check sgdepth`.

(The lane network's train / bench / weights commands live in commands/lanes.py.)
"""
from __future__ import annotations

import argparse
import time
from typing import Any

from perception_nodes.commands.datasets import add_dataset_argument
from perception_nodes.commands.weights_check import add_check
from perception_nodes.inference.compare import add_backends_flag
from perception_nodes.params.flags import add_param_flags

DEFAULT_TEST_SEED = 2_000_000


def register(groups: dict[str, Any]) -> None:
    ev = groups["eval"].add_parser("segmentation",
                                   help="lane / sidewalk IoU and depth AbsRel on the synthetic test split")
    ev.add_argument("--seed", type=int, default=DEFAULT_TEST_SEED, help="first scene seed (test split by default)")
    ev.add_argument("--frames", type=int, default=None,
                    help="scenes to score (default 50; with --dataset: every labelled frame)")
    add_dataset_argument(ev, "road / sidewalk IoU and Cityscapes' per-class IoU (segmentation labels), metric depth "
                             "AbsRel (depth labels: kitti-raw)")
    add_param_flags(ev, "sgdepth_node", ("scale_method", "camera_height_m", "mask_width", "sidewalk_bias",
                                         "sidewalk_min_area", "sidewalk_min_solidity", "backend", "device"), notes={
        "scale_method": "with --dataset; the synthetic eval reports fixed and ground_plane",
        "camera_height_m": "with --dataset; KITTI's camera: 1.65",
        "sidewalk_bias": "choose it on val seeds: --seed 1000000"})
    ev.add_argument("--weights", default="", help="SGDepth weights (default: the bundled file)")
    ev.add_argument("--lane-weights", default="", help="PINet weights for the lane part (default: bundled)")
    ev.add_argument("--no-lanes", action="store_true", help="skip the lane part")
    ev.add_argument("--threads", type=int, default=2)
    ev.add_argument("--json", default=None, metavar="FILE")
    ev.set_defaults(func=cmd_eval)

    # the training script owns its options (and imports torch only when run): everything after `sgdepth`
    # goes to it; prefix "+" so argparse here does not claim "--help"
    tr = groups["train"].add_parser("sgdepth", help="train SGDepth on the synthetic world (seeded, resumable)",
                                    description="Runs perception_nodes.training.train_sgdepth; all further "
                                                "arguments go to it.", add_help=False, prefix_chars="+")
    tr.add_argument("script_args", nargs=argparse.REMAINDER)
    tr.set_defaults(func=cmd_train)

    be = groups["bench"].add_parser("sgdepth", help="SGDepth module FPS at 1280x720 (pre + model + post)")
    be.add_argument("--weights", default="")
    be.add_argument("--frames", type=int, default=30)
    be.add_argument("--threads", type=int, default=2)
    be.add_argument("--input-size", default="", help="WxH network input (default: the size stored with the weights)")
    be.add_argument("--json", default=None, metavar="FILE")
    add_backends_flag(be)
    be.set_defaults(func=cmd_bench)

    _register_check(groups["weights check"])


def _register_check(sub: argparse._SubParsersAction) -> None:
    add_check(sub, "sgdepth", _sgdepth_target, help="SGDepth model.pth (published layout) or ours",
              checkpoint_help="model.pth or our .pt",
              input_help="a saved input tensor (N,3,H,W normalised RGB, as the original feeds it)",
              saves_help="save disp_0..disp_3, segmentation_logits_0 here")


def _sgdepth_target(args: argparse.Namespace):
    from perception_nodes.commands.weights_check import Target
    from perception_nodes.models.sgdepth import OUTPUT_KEYS, sgdepth_checkpoint

    checkpoint = sgdepth_checkpoint(args.checkpoint)
    config = checkpoint.model.config
    return Target(checkpoint, f"{len(checkpoint.state)} entries; SGDepth(base_width={config.base_width}, decoder "
                              f"{list(config.decoder_channels)})",
                  lambda model, x: {k: v for k, v in model(x).items() if k in OUTPUT_KEYS})


def cmd_eval(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.depth.evaluate import evaluate_depth_seg
    from perception_nodes.depth.pipeline import pipeline_config
    from perception_nodes.params.flags import defaults_with_flags

    start = time.monotonic()
    if args.dataset is not None:
        return _eval_dataset(args, pipeline_config(defaults_with_flags("sgdepth_node", args)))
    cfg = pipeline_config(defaults_with_flags("sgdepth_node", args), scale_method="fixed")
    args.frames = 50 if args.frames is None else args.frames
    figures = evaluate_depth_seg(args.seed, args.frames, args.weights or None, threads=args.threads, progress=True,
                                 cfg=cfg)
    figures.update(_lane_figures(args, cfg))
    figures["eval_minutes"] = (time.monotonic() - start) / 60
    nan = float("nan")
    rows = [
        ["lane (PINet, ROI from SGDepth)", figures.get("lane_iou", nan), figures.get("lane_share_iou_gt_0_5", nan)],
        ["sidewalk (paper: closed, hulls)", figures["sidewalk_iou"], figures["sidewalk_iou_share_gt_0_5"]],
        [f"  of which {figures['sidewalk_large_frames']} frames with >= 0.5 % of the image sidewalk",
         figures["sidewalk_iou_large"], ""],
        [f"  and {figures['sidewalk_small_frames']} frames with less", figures["sidewalk_iou_small"], ""],
        ["sidewalk (raw network mask)", figures["sidewalk_mask_iou"], figures["sidewalk_mask_iou_share_gt_0_5"]],
        ["road (clean mask)", figures["road_iou"], figures["road_iou_share_gt_0_5"]],
    ]
    report.print_table(f"Segmentation, synthetic scenes {args.seed}..{args.seed + args.frames - 1} "
                       f"(sidewalk: the {figures['sidewalk_frames']} frames with one; "
                       f"{figures['no_sidewalk_correct_share']:.2f} of the {figures['no_sidewalk_frames']} "
                       f"others predicted without)", ["mask", "mean IoU", "share IoU>0.5"], rows)
    depth_rows = [[f"{name} ({'factor %.3f' % figures['fixed_factor'] if name == 'fixed' else 'per frame'})",
                   figures[f"depth_{name}_absrel"], figures[f"depth_{name}_delta"],
                   figures[f"depth_{name}_vehicle_absrel"], figures[f"depth_{name}_vehicle_median_err"],
                   figures[f"depth_{name}_vehicles_within_10pct"]] for name in ("fixed", "ground_plane")]
    report.print_table(f"Depth (metric, no median scaling, gt < 80 m; {figures['vehicles_scored']} vehicles)",
                       ["scale method", "AbsRel", "delta<1.25", "AbsRel vehicle px", "vehicle median err",
                        "vehicles within 10%"], depth_rows)
    report.write_json(args.json, figures)
    return 0


def _eval_dataset(args: argparse.Namespace, cfg) -> int:
    """`eval segmentation --dataset FORMAT PATH`: the paper's road / sidewalk IoU and per-class IoU."""
    import torch

    from perception_nodes import report
    from perception_nodes.commands.datasets import load_dataset
    from perception_nodes.depth.evaluate import evaluate_segmentation_dataset
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline

    dataset = load_dataset(args, "segmentation", "depth")
    torch.set_num_threads(args.threads)
    pipeline = DepthSegPipeline.from_weights(args.weights or DEFAULT_WEIGHTS, cfg)
    if "segmentation" not in dataset.tasks:
        return _eval_depth_dataset(args, pipeline, dataset)
    figures = evaluate_segmentation_dataset(pipeline, dataset, args.frames, progress=True)
    report.print_table(f"Segmentation on {figures['frames']} {dataset.format} frames of {dataset.root} (labelled "
                       f"pixels only; sidewalk: the {figures['sidewalk_frames']} frames with one, "
                       f"{figures['no_sidewalk_correct_share']:.2f} of the {figures['no_sidewalk_frames']} others "
                       "predicted without)", ["mask", "mean IoU", "share IoU>0.5"], [
        ["sidewalk (paper: closed, hulls)", figures["sidewalk_iou"], figures["sidewalk_iou_share_gt_0_5"]],
        ["sidewalk (raw network mask)", figures["sidewalk_mask_iou"], figures["sidewalk_mask_iou_share_gt_0_5"]],
        ["road (clean mask)", figures["road_iou"], figures["road_iou_share_gt_0_5"]]])
    report.print_table(f"Per-class IoU over the dataset (Cityscapes' metric; mean over the "
                       f"{len(figures['classes_present'])} classes the labels have: "
                       f"{figures['mean_iou_present_classes']:.3f})", ["class", "IoU"],
                       [[name, figures["class_iou"][name]] for name in figures["classes_present"]])
    report.write_json(args.json, figures)
    return 0


def _eval_depth_dataset(args: argparse.Namespace, pipeline, dataset) -> int:
    from perception_nodes import report
    from perception_nodes.depth.evaluate import evaluate_depth_dataset

    figures = evaluate_depth_dataset(pipeline, dataset, args.frames, progress=True)
    report.print_table(f"Depth on {figures['frames']} {dataset.format} frames of {dataset.root} (LiDAR pixels "
                       f"<= 80 m in the Garg crop; scale {figures['scale_method']}, camera height "
                       f"{figures['camera_height_m']:g} m)", ["", "AbsRel", "delta<1.25"], [
        ["metric (as the node publishes it)", figures["depth_absrel"], figures["depth_delta"]],
        [f"median-scaled per frame (true / predicted x{figures['median_gt_over_pred']:.2f})",
         figures["median_scaled_absrel"], figures["median_scaled_delta"]]])
    report.write_json(args.json, figures)
    return 0


def _lane_figures(args: argparse.Namespace, cfg) -> dict:
    """The PINet engineer's lane IoU with our road mask as the ROI, when that module and weights exist."""
    if args.no_lanes:
        return {}
    try:
        from perception_nodes.lanes.evaluate import evaluate_lanes
    except ImportError as error:
        print(f"lane part n/a: {error}")
        return {}
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline
    from perception_nodes.params import load_defaults

    pipeline = DepthSegPipeline.from_weights(args.weights or DEFAULT_WEIGHTS, cfg)
    try:
        lane_p = {**load_defaults("lane_node"), "weights": args.lane_weights, "threads": args.threads}
        lanes = evaluate_lanes(args.seed, args.frames, lane_p, segmenter=lambda bgr: pipeline(bgr).class_ids)
    except (FileNotFoundError, ValueError) as error:
        print(f"lane part n/a: {error}")
        return {}
    return {k: v for k, v in lanes.items() if k != "lane_ious"}


def cmd_train(args: argparse.Namespace) -> int:
    from perception_nodes.training.train_sgdepth import main

    return main(args.script_args)


def cmd_bench(args: argparse.Namespace) -> int:
    import torch

    from perception_nodes import report
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline, pipeline_config
    from perception_nodes.depth.preprocess import preprocess
    from perception_nodes.inference.compare import alternated, medians, side_by_side
    from perception_nodes.inference.names import installed_backends
    from perception_nodes.models.fold_bn import describe_gain, inference_gain
    from perception_nodes.models.sgdepth import load_sgdepth
    from perception_nodes.params import load_defaults
    from perception_nodes.synth import CameraModel, render_scene

    torch.set_num_threads(args.threads)
    size = tuple(int(v) for v in args.input_size.lower().split("x")) if args.input_size else (0, 0)
    defaults = {**load_defaults("sgdepth_node"), "threads": args.threads}
    images = [render_scene(DEFAULT_TEST_SEED + i, camera=CameraModel()).image for i in range(4)]
    runs, pipeline = {}, None
    for backend in args.backends or installed_backends():
        for method in ("fixed", "ground_plane"):
            pipeline = DepthSegPipeline.from_weights(args.weights or DEFAULT_WEIGHTS, pipeline_config(
                {**defaults, "backend": backend}, input_size=size, scale_method=method))

            def one(i: int, pipeline: DepthSegPipeline = pipeline) -> dict[str, float]:
                result = pipeline(images[i % len(images)])
                return {"network": result.timings_ms["network_ms"], "post": result.timings_ms["post_ms"],
                        "total": result.processing_ms}
            runs[f"{backend} {method}"] = one
    timings = alternated(runs, args.frames)
    size = pipeline.input_size
    figures = {"threads": args.threads, "input": "1280x720", "network_input": f"{size[0]}x{size[1]}",
               "frames": args.frames, "backends": medians(timings)}
    first = (args.backends or installed_backends())[0]
    for method in ("fixed", "ground_plane"):  # the first back-end's at the top level
        ms = figures["backends"][f"{first} {method}"]
        figures[method] = {"total_ms": ms["total"], "fps": 1000 / ms["total"], "network_ms": ms["network"],
                           "post_ms": ms["post"]}
    columns, rows = side_by_side(timings, ("network", "post", "total"), "total")
    report.print_table(f"SGDepth module, 1280x720 input, network {figures['network_input']}, {args.threads} thread(s), "
                       f"median of {args.frames} frames, back-ends (and scale methods) alternated frame by frame",
                       columns, rows)
    unfolded, _ = load_sgdepth(args.weights or DEFAULT_WEIGHTS)
    figures["inference_gain"] = inference_gain(unfolded, preprocess(images[0], size))
    print(f"on torch: {describe_gain(figures['inference_gain'])}")
    report.write_json(args.json, figures)
    return 0
