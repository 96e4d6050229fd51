"""CLI: `perception eval detection`, `train detector|refiner`, `bench detection`, `weights check yolov5`."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from perception_nodes import classes
from perception_nodes.commands.datasets import add_dataset_argument
from perception_nodes.commands.weights_check import add_check
from perception_nodes.inference.compare import add_backends_flag
from perception_nodes.params.flags import add_param_flags

DEFAULT_FRAMES = 200


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    ev = groups["eval"].add_parser(
        "detection", help="paper's detection table on synthetic test scenes (P/R/F1/accuracy @IoU .5, mAP50)",
        description="Per class: precision, recall, F1 and accuracy = TP/(TP+FP+FN) at IoU 0.5; a light "
                    "counts only with the right colour (from the classifier), a sign only with the right "
                    "type; plus mAP50 of the detector classes. Scenes seed .. seed+frames-1 at 1280x720.")
    ev.add_argument("--seed", type=int, default=None, help="first scene seed (default: the test split's)")
    ev.add_argument("--frames", type=int, default=None,
                    help=f"scenes to score (default {DEFAULT_FRAMES}; with --dataset: every labelled frame)")
    add_dataset_argument(ev, "score the pipeline")
    ev.add_argument("--json", default=None, help="also write the figures here")
    ev.add_argument("--min-height", type=float, default=None,
                    help="GT boxes shorter than this [px] are ignored (don't care); default 12 (synthetic) / 25 "
                         "(--dataset: KITTI moderate), 0 = score all")
    ev.add_argument("--max-occlusion", type=float, default=None,
                    help="GT boxes more hidden than this are ignored; default 0.5, 1 = score all")
    ev.add_argument("--max-truncation", type=float, default=None,
                    help="GT objects more than this share outside the image are ignored (KITTI 'hard'); "
                         "default 0.5, 1 = score all")
    ev.add_argument("--errors", default=None, metavar="FILE",
                    help="write every miss and false positive (scene, row, box, size, occlusion, truncation, best "
                         "IoU, score, what went wrong) to this JSON file and print their counts by cause")
    ev.add_argument("--sweep", default="", metavar="T1,T2,...",
                    help="also score each row at these score thresholds (run on val seeds, e.g. --seed 1000000, "
                         "to choose conf_objects and the refiners' *_refiner_conf, or with a refiner off its conf_*)")
    ev.add_argument("--drives", type=int, default=0, help="instead of independent scenes: --frames consecutive "
                    "frames (10 fps) of each of this many drives from --seed on that show a traffic light, with the "
                    "node's light-colour hysteresis")
    _add_pipeline_args(ev)
    ev.set_defaults(func=cmd_eval)

    tr = groups["train"].add_parser(
        "detector", help="train YOLOv5 on the synthetic world (args: see --help of the script)",
        description="Runs perception_nodes.training.train_detector; all further arguments go to it.",
        add_help=False, prefix_chars="+")  # "+": argparse here leaves --help / --steps to the script
    tr.add_argument("script_args", nargs=argparse.REMAINDER)
    tr.set_defaults(func=cmd_train)
    tp = groups["train"].add_parser(
        "refiner", help="train a box refiner (pedestrians or signs) on the detector's candidates (args: see "
        "--help of the script)", description="Runs perception_nodes.training.train_refiner; all further arguments "
        "go to it.", add_help=False, prefix_chars="+")
    tp.add_argument("script_args", nargs=argparse.REMAINDER)
    tp.set_defaults(func=cmd_train_refiner)

    be = groups["bench"].add_parser(
        "detection", help="module FPS at 1280x720 (pre-processing + YOLOv5 + NMS + light classifier)")
    be.add_argument("--frames", type=int, default=30)
    be.add_argument("--seed", type=int, default=None)
    be.add_argument("--json", default=None)
    add_backends_flag(be)
    _add_pipeline_args(be)
    be.set_defaults(func=cmd_bench)
    bt = groups["bench"].add_parser(
        "detector-training", help="detector training speed: ms per step with each loader worker count, "
        "alternated in one run (the bundle's crop size, model width and sampling)")
    bt.add_argument("--loader-workers", type=_counts, default=[0, 1], help="comma-separated counts to compare")
    bt.add_argument("--steps", type=int, default=40, help="timed steps per count and round")
    bt.add_argument("--rounds", type=int, default=2, help="times each count is measured, alternating")
    bt.add_argument("--scenes", type=int, default=32, help="train scenes to sample from (rendered once)")
    bt.add_argument("--frames-dir", default="runs/bench_training/frames", help="cache of the rendered scenes")
    bt.add_argument("--batch", type=int, default=8)
    bt.add_argument("--width", type=float, default=0.1875, help="YOLOv5 width multiple")
    bt.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    bt.add_argument("--amp", action="store_true", help="bfloat16 forward pass, as train detector --amp")
    bt.add_argument("--threads", type=int, default=1, help="torch threads of the training process")
    bt.add_argument("--json", default=None)
    bt.set_defaults(func=cmd_bench_training)

    _register_check(groups["weights check"])


def _counts(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"'{text}': expected comma-separated counts >= 0, e.g. 0,1,4")
    return values


def _add_pipeline_args(p: argparse.ArgumentParser) -> None:
    """detection_node's parameters as flags (ego_mask_frames: 'auto' is refused here, build_from_args)."""
    add_param_flags(p, "detection_node", exclude=("ego_mask_frames",), rename={"light_classifier": "lights"},
                    notes={"ego_mask": "none = off too; the YAML's auto needs a sequence: off on independent "
                                       "scenes, refused as a flag",
                           "hysteresis_frames": "eval: with --drives"})


def _register_check(sub: argparse._SubParsersAction) -> None:
    add_check(sub, "yolov5", _yolov5_target, help="YOLOv5 state dict, our bundle, or an official ultralytics .pt",
              description="Loads strictly into our YOLOv5 (architecture inferred from the shapes); an official .pt "
                          "goes through the restricted converter (no code from the file runs). With --input, runs "
                          "the network in eval mode and saves {'pred': [1, N, 5+nc]} (before NMS) to --save-outputs.",
              checkpoint_help="our bundle, a YOLOv5 state dict or an official ultralytics .pt",
              input_help="saved input tensor [1,3,H,W] RGB in [0,1] (letterboxed)",
              saves_help="where to save {'pred': tensor}")


def _yolov5_target(args: argparse.Namespace):
    from perception_nodes.commands.weights_check import Target
    from perception_nodes.detection.detector import yolov5_checkpoint

    checkpoint = yolov5_checkpoint(args.checkpoint)
    info = checkpoint.info
    about = (f"{info['meta'].get('source', 'state dict')}, {len(info['state_dict'])} tensors; YOLOv5 with "
             f"{info['nc']} classes, depth x{info['depth']:.2f}, width x{info['width']:.3f}")
    return Target(checkpoint, about, lambda model, x: {"pred": model(x)[0]})


def build_from_args(args: argparse.Namespace):
    import torch

    from perception_nodes.core.ego_mask import is_auto
    from perception_nodes.detection.detector import pipeline_from_params
    from perception_nodes.params.flags import defaults_with_flags

    p = defaults_with_flags("detection_node", args)
    torch.set_num_threads(int(p["threads"]))
    if is_auto(p["ego_mask"]):
        if args.ego_mask is not None:
            raise ValueError("--ego-mask auto is estimated from a video; here give band:F or polygon:... (the "
                             "spec an auto estimate logs)")
        p["ego_mask"] = ""  # the node's default estimates from a sequence; independent frames are scored without
    pipeline, warnings = pipeline_from_params(p)
    for warning in warnings:
        print(f"warning: {warning}", flush=True)
    return pipeline, p


def cmd_eval(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.detection.evaluate import (
        DEFAULT_MAX_OCCLUSION,
        DEFAULT_MAX_TRUNCATION,
        DEFAULT_MIN_HEIGHT,
        evaluate_detection,
        table_rows,
    )

    sweep = sorted(float(v) for v in args.sweep.split(",") if v.strip())
    if sweep:  # detect at the lowest threshold once, rescore at each
        for name in ("conf_objects", "conf_pedestrians", "conf_lights", "conf_signs",
                     *(f"{c}_refiner_conf" for c in classes.REFINER_CATEGORIES)):
            setattr(args, name, sweep[0])
    if args.dataset is not None:
        return _eval_dataset(args)
    args.frames = DEFAULT_FRAMES if args.frames is None else args.frames
    pipeline, p = build_from_args(args)
    min_h = DEFAULT_MIN_HEIGHT if args.min_height is None else args.min_height
    max_occ = DEFAULT_MAX_OCCLUSION if args.max_occlusion is None else args.max_occlusion
    max_trunc = DEFAULT_MAX_TRUNCATION if args.max_truncation is None else args.max_truncation
    hysteresis = int(p["hysteresis_frames"]) if args.drives and p["light_classifier"] else 1
    figures = evaluate_detection(pipeline, args.seed, args.frames, progress=True, min_height=min_h,
                                 max_occlusion=max_occ, max_truncation=max_trunc, sweep=sweep, drives=args.drives,
                                 hysteresis_frames=hysteresis, errors=args.errors is not None)
    figures["config"] = {k: v for k, v in p.items() if k != "threads"}   # the node parameters that gave the figures
    figures["config"]["network_input"] = _sizes(pipeline)
    columns, rows = table_rows(figures)
    scenes = (f"{args.frames} frames of each of {args.drives} drives from seed {figures['seed']} on, light "
              f"hysteresis {hysteresis} frames" if args.drives else
              f"synthetic scenes {figures['seed']}..{figures['seed'] + args.frames - 1}")
    report.print_table(f"detection on {scenes} "
                       f"(IoU 0.5; lights colour-correct, signs type-correct; GT under {min_h:g} px tall or "
                       f"over {max_occ:g} occluded or {max_trunc:g} truncated ignored)", columns, rows)
    print(f"mAP50 = {figures['map50']:.3f}", flush=True)
    if sweep:
        _print_sweep(figures["sweep"])
    if args.errors is not None:
        _write_errors(args.errors, figures.pop("errors"), figures)
    report.write_json(args.json, figures)
    return 0


def _eval_dataset(args: argparse.Namespace) -> int:
    """`eval detection --dataset FORMAT PATH`: the paper's table on real frames (+ KITTI AP on KITTI)."""
    from perception_nodes import report
    from perception_nodes.commands.datasets import load_dataset
    from perception_nodes.detection.evaluate import (
        DATASET_MIN_HEIGHT,
        DEFAULT_MAX_OCCLUSION,
        DEFAULT_MAX_TRUNCATION,
        evaluate_detection_dataset,
        table_rows,
    )

    if args.sweep or args.drives:
        raise ValueError("--sweep and --drives score synthetic scenes; they do not apply with --dataset")
    dataset = load_dataset(args, "detection")
    pipeline, p = build_from_args(args)
    min_h = DATASET_MIN_HEIGHT if args.min_height is None else args.min_height
    max_occ = DEFAULT_MAX_OCCLUSION if args.max_occlusion is None else args.max_occlusion
    max_trunc = DEFAULT_MAX_TRUNCATION if args.max_truncation is None else args.max_truncation
    figures = evaluate_detection_dataset(pipeline, dataset, args.frames, progress=True, min_height=min_h,
                                         max_occlusion=max_occ, max_truncation=max_trunc,
                                         errors=args.errors is not None)
    raw = figures.pop("raw")
    figures["config"] = {k: v for k, v in p.items() if k != "threads"}
    columns, rows = table_rows(figures)
    report.print_table(f"detection on {figures['frames']} {dataset.format} frames of {dataset.root} (IoU 0.5; "
                       f"GT under {min_h:g} px tall or over {max_occ:g} occluded or {max_trunc:g} truncated, and "
                       "don't-care regions, ignored)", columns, rows)
    print(f"mAP50 = {figures['map50']:.3f} (of the boxes the pipeline reports at its thresholds)", flush=True)
    if figures["rows_not_labelled"]:
        print(f"not scored: {', '.join(figures['rows_not_labelled'])} ({dataset.format} does not label them; "
              f"{figures['predictions_not_scored']} such predictions)", flush=True)
    if dataset.format == "kitti":
        figures["kitti_ap"] = _kitti_ap(raw)
        report.print_table("KITTI 2D AP (R40; the benchmark's IoU: 0.7 cars, 0.5 pedestrians; its difficulties)",
                           ["class", "easy", "moderate", "hard"],
                           [[name, ap["easy"], ap["moderate"], ap["hard"]] for name, ap in figures["kitti_ap"].items()])
    if args.errors is not None:
        _write_errors(args.errors, figures.pop("errors"), figures)
    report.write_json(args.json, figures)
    return 0


def _kitti_ap(raw: list) -> dict[str, dict[str, float]]:
    from perception_nodes.detection.kitti_ap import kitti_ap

    return {name: kitti_ap(raw, category) for name, category in
            (("vehicles (Car)", classes.CATEGORY_VEHICLE), ("pedestrians (Pedestrian)", classes.CATEGORY_PEDESTRIAN))}


def _write_errors(path: str, errors: list[dict], figures: dict) -> None:
    """The misses and false positives to a JSON file, and their counts by cause on stdout."""
    from perception_nodes import report
    from perception_nodes.detection.evaluate import error_counts

    counts = error_counts(errors)
    report.print_table("errors by cause (at the pipeline's thresholds)", ["row", "cause", "count"],
                       [[row, cause, n] for row, by_cause in counts.items() for cause, n in sorted(by_cause.items())])
    run = {k: figures[k] for k in ("seed", "dataset", "root", "frames", "drives", "min_height", "max_occlusion",
                                   "max_truncation") if k in figures}
    report.write_json(path, {"run": run, "counts": counts, "errors": errors})


def _print_sweep(sweep: dict) -> None:
    import math

    from perception_nodes import report

    rows, best = [], []
    for name, points in sweep.items():
        rows += [[name, pt["threshold"], pt["precision"], pt["recall"], pt["f1"]] for pt in points]
        scored = [pt for pt in points if not math.isnan(pt["f1"])]
        if scored:
            top = max(scored, key=lambda pt: pt["f1"])
            best.append(f"{name} {top['threshold']:g} (F1 {top['f1']:.3f})")
    report.print_table("score-threshold sweep", ["row", "threshold", "precision", "recall", "F1"], rows)
    print("best F1 at: " + ", ".join(best), flush=True)


def _sizes(pipeline) -> str:
    return ", ".join(f"{d.input_hw[1]}x{d.input_hw[0]}" for d in pipeline.detectors)


def cmd_train(args: argparse.Namespace) -> int:
    from perception_nodes.training.train_detector import main

    return main(args.script_args)


def cmd_train_refiner(args: argparse.Namespace) -> int:
    from perception_nodes.training.train_refiner import main

    return main(args.script_args)


def cmd_bench(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.detection.detector import load_yolov5, model_specs
    from perception_nodes.inference.names import installed_backends
    from perception_nodes.inference.compare import alternated, medians, side_by_side
    from perception_nodes.models.fold_bn import describe_gain, inference_gain
    from perception_nodes.synth import DEFAULT_TEST_SEED, CameraModel, render_scene

    seed = DEFAULT_TEST_SEED if args.seed is None else args.seed
    images = [render_scene(seed + k, camera=CameraModel()).image for k in range(min(args.frames, 10))]
    pipelines = {}
    for backend in args.backends or installed_backends():
        args.backend = backend
        pipelines[backend], p = build_from_args(args)

    def run(pipeline):  # noqa: ANN001, ANN202
        def one(i: int) -> dict[str, float]:
            t0 = time.perf_counter()
            dets = pipeline(images[i % len(images)])
            return {**dets.timings_ms, "total": (time.perf_counter() - t0) * 1e3}
        return one

    timings = alternated({b: run(pl) for b, pl in pipelines.items()}, args.frames)
    passes = [k for k in next(iter(timings.values())) if k.startswith("net_")]
    stages = ("pre", "net", *passes, "post", "refiners", "signs", "lights", "total")
    columns, rows = side_by_side(timings, stages, "total")
    first = next(iter(pipelines.values()))
    figures = {"frames": args.frames, "input": f"{images[0].shape[1]}x{images[0].shape[0]}",
               "network_input": _sizes(first), "threads": p["threads"], "backends": medians(timings),
               "runner": {b: pl.detectors[0].runner.backend for b, pl in pipelines.items()},
               # the first back-end's figures at the top level, as before there were several
               **{f"{k}_ms": v for k, v in medians(timings)[next(iter(pipelines))].items()},
               "fps": 1000.0 / medians(timings)[next(iter(pipelines))]["total"],
               "light_classifier": first.light_classifier is not None,
               "sign_classifier": first.sign_classifier is not None, "refiners": sorted(first.refiners)}
    report.print_table(f"detection module at {figures['input']} ({figures['network_input']} network input, "
                       f"{p['threads']} threads, median of {args.frames} frames, back-ends alternated frame by "
                       "frame)", columns, rows)
    unfolded, _ = load_yolov5(model_specs(p)[0].weights)
    figures["inference_gain"] = inference_gain(unfolded, first.detectors[0].preprocess(images[0])[0])
    print(f"full-resolution pass on torch: {describe_gain(figures['inference_gain'])}")
    report.write_json(args.json, figures)
    return 0


def cmd_bench_training(args: argparse.Namespace) -> int:
    import torch

    from perception_nodes import report
    from perception_nodes.training.train_detector import FrameStore, bench_training

    torch.set_num_threads(args.threads)
    store = FrameStore(Path(args.frames_dir), classes.CLASS_SETS["all"])
    records = bench_training(store, range(args.scenes), args.loader_workers, args.steps, rounds=args.rounds,
                             device=args.device, amp=args.amp, batch=args.batch, width=args.width)
    base = {r["round"]: r["ms_per_step"] for r in records if r["loader_workers"] == args.loader_workers[0]}
    rows = [[r["round"] + 1, r["loader_workers"], r["ms_per_step"], r["data_wait_ms_per_step"], r["crops_per_s"],
             base[r["round"]] / r["ms_per_step"]] for r in records]
    report.print_table(f"detector training on {args.device}{' (bf16 forward)' if args.amp else ''}, batch "
                       f"{args.batch} of 448x256 crops, width {args.width}, {args.threads} torch thread(s), "
                       f"{args.steps} steps each",
                       ["round", "loader workers", "ms / step", "waiting for data ms / step", "crops / s",
                        f"speed vs {args.loader_workers[0]} workers"], rows)
    report.write_json(args.json, {"device": args.device, "amp": args.amp, "threads": args.threads, "records": records})
    return 0
