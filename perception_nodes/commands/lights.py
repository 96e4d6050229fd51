"""CLI for the traffic-light colour classifier.

perception eval lights [--npz FILE] [--split val|all] [--weights PT] [--json FILE]
perception train lights [training options; see --help]
perception weights check regnety CHECKPOINT [--input T.pt --save-outputs O.pt]
perception bench lights [--max-crops 8] [--repeats 30] [--threads 1] [--json FILE]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from perception_nodes.commands.weights_check import add_check


def register(groups: dict) -> None:
    _register_eval(groups["eval"])
    # The training script owns its options; pass everything after `lights` through to it.
    # prefix_chars="+" keeps argparse from claiming "--steps" / "--help" here.
    train = groups["train"].add_parser("lights", add_help=False, prefix_chars="+",
                                       help="train the RegNetY traffic-light colour classifier")
    train.add_argument("train_args", nargs=argparse.REMAINDER)
    train.set_defaults(func=_train)
    _register_check(groups["weights check"])
    bench = groups["bench"].add_parser("lights", help="latency of classify() for 1..N light boxes")
    bench.add_argument("--max-crops", type=int, default=8)
    bench.add_argument("--repeats", type=int, default=30)
    bench.add_argument("--threads", type=int, default=1, help="torch threads")
    bench.add_argument("--weights", type=Path, default=None)
    bench.add_argument("--json", type=Path, default=None)
    bench.set_defaults(func=_bench)


def _register_eval(group: argparse._SubParsersAction) -> None:
    parser = group.add_parser(
        "lights", help="colour accuracy + confusion matrix of the light classifier on a crops file",
        description="Evaluate on an .npz of crops in the real-crops format (images_bgr N x H x W x 3 uint8 "
                    "BGR; labels as names red/yellow/green/off or LIGHT_* integers 1-4).")
    parser.add_argument("--npz", type=Path, default=None,
                        help="crops file (default: ../shared/realdata/traffic_light_crops_train.npz)")
    parser.add_argument("--split", choices=("val", "all"), default=None,
                        help="val: the held-out stratified 20%% split used in training (seed 0); "
                             "all: every crop (default: val for the default file, all otherwise)")
    parser.add_argument("--weights", type=Path, default=None, help="state-dict (default: the bundled one)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    parser.set_defaults(func=_eval)


def _register_check(sub: argparse._SubParsersAction) -> None:
    parser = add_check(sub, "regnety", _regnety_target, help="RegNetY-200MF (timm regnety_002 layout, 4 classes)",
                       checkpoint_help="a state-dict .pt (plain or under 'state_dict'/'model')",
                       input_help="a saved input tensor N x 3 x H x W (.pt)",
                       saves_help="save the raw network's output as {'logits': tensor} here")
    parser.add_argument("--num-classes", type=int, default=4)


def _regnety_target(args: argparse.Namespace):
    from perception_nodes.commands.weights_check import Target
    from perception_nodes.detection.lights import classifier_checkpoint, classifier_input_hw

    checkpoint = classifier_checkpoint(args.checkpoint, args.num_classes)
    height, width = classifier_input_hw(checkpoint.info["file"])
    return Target(checkpoint, f"{len(checkpoint.state)} tensors; RegNetY-200MF expects "
                              f"{len(checkpoint.model.state_dict())}; the light classifier resizes crops to "
                              f"{height}x{width} (H x W) for it", lambda model, x: {"logits": model(x)})


def _eval(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.detection.lights import DEFAULT_WEIGHTS, load_classifier
    from perception_nodes.training import train_lights as tl

    npz = args.npz or tl.default_real_npz()
    split = args.split or ("val" if args.npz is None else "all")
    images, targets = tl.load_crops(npz)
    if split == "val":
        val = tl.split_indices(targets)[1]
        images, targets = images[val], targets[val]
    predicted = tl.predict(load_classifier(args.weights), images).argmax(1)
    matrix = tl.confusion_matrix(targets, predicted)
    acc = tl.accuracy(targets, predicted)
    title = f"traffic-light colour: {npz} ({split}, {len(targets)} crops)"
    report.print_table(title, ["metric", "value"], [["colour accuracy", acc], ["crops", len(targets)]])
    rows = [[f"true {name}"] + row.tolist() + [_recall(row, i)] for i, (name, row) in
            enumerate(zip(tl.CLASS_NAMES, matrix))]
    report.print_table("confusion matrix (rows true, columns predicted)",
                       ["", *(f"pred {n}" for n in tl.CLASS_NAMES), "recall"], rows)
    report.write_json(args.json, {
        "npz": str(npz), "split": split, "n": len(targets), "accuracy": acc,
        "classes": list(tl.CLASS_NAMES), "confusion": matrix.tolist(),
        "weights": str(args.weights or DEFAULT_WEIGHTS),
        "per_class_recall": {n: _recall(r, i) for i, (n, r) in enumerate(zip(tl.CLASS_NAMES, matrix))}})
    return 0


def _recall(row, index: int) -> float:
    total = int(row.sum())
    return float(row[index]) / total if total else float("nan")


def _train(args: argparse.Namespace) -> int:
    from perception_nodes.training import train_lights

    return train_lights.main(args.train_args)


def _bench(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    import torch

    from perception_nodes import report
    from perception_nodes.detection.lights import TrafficLightClassifier

    torch.set_num_threads(args.threads)
    classifier = TrafficLightClassifier(args.weights)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)  # a 1280x720 camera frame
    rows, figures = [], {}
    for n in range(1, args.max_crops + 1):
        x0 = rng.uniform(0, 1200, n)
        y0 = rng.uniform(0, 600, n)
        boxes = np.stack([x0, y0, x0 + rng.uniform(8, 40, n), y0 + rng.uniform(20, 100, n)], 1)
        classifier.classify(image, boxes)  # warm-up
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            classifier.classify(image, boxes)
            times.append((time.perf_counter() - start) * 1000)
        median, p90 = float(np.median(times)), float(np.percentile(times, 90))
        rows.append([n, median, p90, median / n])
        figures[str(n)] = {"median_ms": median, "p90_ms": p90}
    report.print_table(f"classify() latency, crop + resize + RegNetY 56x28 + softmax "
                       f"({args.threads} thread(s), {args.repeats} runs)",
                       ["crops", "median ms", "p90 ms", "ms / crop"], rows)
    report.write_json(args.json, {"threads": args.threads, "repeats": args.repeats, "latency": figures})
    return 0
