"""CLI for the lane module (PINet).

perception train lane [training options; see `perception train lane --help`]
perception eval lane [--seed S --frames N | --dataset FORMAT PATH] [--weights PT] [--roi gt|static|sgdepth]
                    [--json FILE]
perception bench lane [--weights PT] [--frames N] [--threads T] [--n-blocks N] [--json FILE]
perception weights check pinet CHECKPOINT [--n-blocks N] [--input T.pt --save-outputs O.pt]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from perception_nodes.commands.datasets import add_dataset_argument
from perception_nodes.commands.weights_check import add_check
from perception_nodes.inference.compare import add_backends_flag
from perception_nodes.params.flags import add_param_flags


def register(groups: dict) -> None:
    # the training script owns its options: pass everything after `lane` through (prefix "+" so
    # argparse here does not claim "--help" / "--max-minutes")
    train = groups["train"].add_parser("lane", add_help=False, prefix_chars="+",
                                       help="train PINet on the synthetic world (published losses)")
    train.add_argument("train_args", nargs=argparse.REMAINDER)
    train.set_defaults(func=_train)
    bench = groups["bench"].add_parser(
        "lane", help="lane module FPS at 1280x720: pre-processing + PINet + post-processing (ROI, ego lane)")
    bench.add_argument("--frames", type=int, default=30)
    bench.add_argument("--warmup", type=int, default=3)
    add_backends_flag(bench)
    add_param_flags(bench, "lane_node", ("weights", "n_blocks", "threads"), notes={
        "threads": "this machine has 2 shared cores; with 2 threads on a busy machine set OMP_WAIT_POLICY=PASSIVE, "
                   "or OpenMP spin-waiting costs ~7x"})
    bench.add_argument("--seed", type=int, default=2_000_000, help="first synthetic test scene")
    bench.add_argument("--json", type=Path, default=None)
    bench.set_defaults(func=_bench)
    ev = groups["eval"].add_parser(
        "lane", help="lane IoU (ego-lane area inside the ROI vs the true ego lane) on synthetic test scenes")
    ev.add_argument("--seed", type=int, default=2_000_000, help="first scene (default: the test split's first)")
    ev.add_argument("--frames", type=int, default=None,
                    help="scenes to score (default 200; with --dataset: every labelled frame)")
    add_dataset_argument(ev, "lane IoU, TuSimple accuracy / FP / FN and CULane F1")
    ev.add_argument("--roi", choices=("gt", "static", "sgdepth"), default=None,
                    help="ROI from the scene's true road mask (gt, the default on synthetic scenes), the static "
                         "trapezoid, or the bundled SGDepth's road mask as in the graph (sgdepth, the default "
                         "with --dataset)")
    # lane_node's parameters, but those of the graph around it (ROI pairing, following, the ego-mask estimate)
    add_param_flags(ev, "lane_node", exclude=("dynamic_roi", "roi_timeout_s", "max_pending", "follow_frames",
                                              "ego_mask_frames"),
                    rename={"threshold_point": "threshold"},
                    notes={"ego_mask": "auto, which needs a drive, is none on these independent scenes"})
    ev.add_argument("--json", type=Path, default=None)
    ev.set_defaults(func=_eval)
    _register_check(groups["weights check"])


def _eval(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.lanes.evaluate import evaluate_lanes
    from perception_nodes.params.flags import defaults_with_flags

    if args.dataset is not None:
        return _eval_dataset(args)
    args.frames = 200 if args.frames is None else args.frames
    args.roi = args.roi or "gt"
    p = defaults_with_flags("lane_node", args)
    segmenter = _sgdepth_segmenter(p["threads"]) if args.roi == "sgdepth" else None
    figures = evaluate_lanes(args.seed, args.frames, p, roi="gt" if segmenter else args.roi, segmenter=segmenter,
                             progress=True)
    title = (f"lanes: synthetic scenes {args.seed}..{args.seed + args.frames - 1} at 1280x720, ROI {args.roi} "
             f"({figures['lane_unmarked_frames']} unmarked)")
    report.print_table(title, ["metric", "value"], [
        ["lane IoU (mean)", figures["lane_iou"]], ["share of frames IoU > 0.5", figures["lane_share_iou_gt_0_5"]],
        ["frames", figures["lane_frames"]], ["key-point threshold", figures["lane_threshold_point"]],
        ["min points per lane", figures["lane_min_points"]],
        ["lone line min confidence", figures["lane_lone_line_min_confidence"]],
        ["module ms (mean)", figures["lane_ms_mean"]]])
    report.write_json(args.json, figures)  # with the per-frame IoUs ("lane_ious")
    return 0


def _sgdepth_segmenter(threads: int):
    """bgr -> class ids of the bundled SGDepth with sgdepth_node's configuration (the graph's ROI source)."""
    import torch

    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline, pipeline_config
    from perception_nodes.params import load_defaults

    torch.set_num_threads(threads)
    pipeline = DepthSegPipeline.from_weights(DEFAULT_WEIGHTS, pipeline_config(load_defaults("sgdepth_node")))
    return lambda bgr: pipeline(bgr).class_ids


def _eval_dataset(args: argparse.Namespace) -> int:
    """`eval lane --dataset FORMAT PATH`: lane IoU and the benchmark's own metrics on real frames."""
    import torch

    from perception_nodes import report
    from perception_nodes.commands.datasets import load_dataset
    from perception_nodes.lanes.evaluate import evaluate_lanes_dataset
    from perception_nodes.lanes.pipeline import lane_detector
    from perception_nodes.params.flags import defaults_with_flags

    if args.roi == "gt":
        raise ValueError("--roi gt needs the synthetic world's road mask; with --dataset use sgdepth or static")
    dataset = load_dataset(args, "lanes")
    p = defaults_with_flags("lane_node", args)
    torch.set_num_threads(p["threads"])
    detector = lane_detector(p)
    segmenter = None if args.roi == "static" else _sgdepth_segmenter(p["threads"])
    figures = evaluate_lanes_dataset(detector, dataset, args.frames, segmenter, progress=True)
    rows = [["lane IoU (mean)", figures["lane_iou"]], ["share of frames IoU > 0.5", figures["lane_share_iou_gt_0_5"]]]
    rows += [[f"CULane {k} (30 px lanes, IoU 0.5)", figures["culane"][k]] for k in ("precision", "recall", "f1")]
    if figures["tusimple"]:
        rows += [[f"TuSimple {k}", figures["tusimple"][k]] for k in ("accuracy", "fp", "fn")]
    rows += [["frames", figures["frames"]], ["module ms (mean)", figures["lane_ms_mean"]]]
    report.print_table(f"lanes on {figures['frames']} {dataset.format} frames of {dataset.root}, ROI {figures['roi']}",
                       ["metric", "value"], rows)
    report.write_json(args.json, figures)
    return 0


def _register_check(sub: argparse._SubParsersAction) -> None:
    parser = add_check(sub, "pinet", _pinet_target, help="PINet, CULane .pkl layout (or our .pt)",
                       checkpoint_help="<epoch>_<loss>_lane_detection_network.pkl or ours",
                       input_help="saved input tensor N x 3 x 256 x 512 (BGR / 255, as the original feeds it)",
                       saves_help="save every block's outputs under the reference's key names "
                                  "(block{i}.confidence / .offset / .instance / .feature, resizing) and "
                                  "the last block's confidence / offset / instance")
    parser.add_argument("--n-blocks", type=int, default=None, help="cut to N blocks (default: all)")


def _pinet_target(args: argparse.Namespace):
    from perception_nodes.commands.weights_check import Target
    from perception_nodes.models.pinet import named_outputs, pinet_checkpoint

    checkpoint = pinet_checkpoint(args.checkpoint, args.n_blocks or None)
    info = checkpoint.info
    return Target(checkpoint, f"{info['entries']} entries; PINet with {info['blocks']} hourglass block(s), width "
                              f"{checkpoint.model.width}", named_outputs)


def _train(args: argparse.Namespace) -> int:
    from perception_nodes.training import train_pinet

    return train_pinet.main(args.train_args)


def _bench_frames(seed: int, n: int) -> list:
    """n synthetic 1280x720 test frames (image, class ids)."""
    from perception_nodes.synth import CameraModel, render_scene

    camera = CameraModel()
    return [(f.image, f.class_ids) for f in (render_scene(seed + i, camera=camera) for i in range(n))]


def _bench(args: argparse.Namespace) -> int:
    import torch

    from perception_nodes import report
    from perception_nodes.inference.compare import alternated, medians, side_by_side
    from perception_nodes.inference.names import installed_backends
    from perception_nodes.lanes.pipeline import lane_detector
    from perception_nodes.params.flags import defaults_with_flags

    p = defaults_with_flags("lane_node", args)
    torch.set_num_threads(p["threads"])
    frames = _bench_frames(args.seed, min(args.frames, 10))
    detectors = {b: lane_detector({**p, "backend": b}) for b in args.backends or installed_backends()}
    runs = {b: (lambda i, d=d: d.detect(*frames[i % len(frames)]).timings_ms) for b, d in detectors.items()}
    timings = alternated(runs, args.frames, args.warmup)
    stages = ("pre_ms", "model_ms", "post_ms", "total_ms")
    detector = next(iter(detectors.values()))
    h, w = detector.input_hw
    title = (f"lane module (PINet {detector.model.n_blocks} block(s), width {detector.model.width}, input {w}x{h}) "
             f"at 1280x720, {p['threads']} thread(s), median of {args.frames} frames, back-ends alternated")
    columns, rows = side_by_side(timings, stages, "total_ms")
    names = {"pre_ms": "pre-processing", "model_ms": "model", "post_ms": "post-processing (ROI, ego lane)",
             "total_ms": "module"}
    report.print_table(title, columns, [[names.get(r[0], r[0])] + r[1:] for r in rows])
    report.write_json(args.json, {"backends": medians(timings), "threads": p["threads"], "frames": args.frames,
                                  "n_blocks": detector.model.n_blocks, "input_hw": [h, w]})
    return 0