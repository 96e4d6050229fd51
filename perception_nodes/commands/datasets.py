"""CLI: `perception datasets check FORMAT PATH`, and the `--dataset FORMAT PATH` argument of the evals."""
from __future__ import annotations

import argparse
from collections import Counter
from typing import Any


def register(groups: dict[str, argparse._SubParsersAction]) -> None:
    from perception_nodes.datasets import FORMATS

    check = groups["datasets"].add_parser(
        "check", help="read a dataset in its own format: counts, classes, sizes, problems found",
        description="Reads every label file (a malformed one fails with its file and line), maps the classes "
                    "onto ours and opens every image (or the first --images N) and mask. Formats: "
                    + "; ".join(f"{name}: {what}" for name, (_, _, what) in FORMATS.items()))
    check.add_argument("format", choices=sorted(FORMATS), help="the dataset's format")
    check.add_argument("path", help="the dataset's root folder (or label file, where the format has one)")
    check.add_argument("--images", type=int, default=None, help="open only the first N images and masks")
    check.add_argument("--json", default=None, help="also write the figures here")
    check.set_defaults(func=cmd_check)


def add_dataset_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--dataset", nargs=2, metavar=("FORMAT", "PATH"), default=None,
                        help=f"{what} on a real dataset in its own format instead of the synthetic world "
                             "(formats: `perception datasets check --help`)")


def load_dataset(args: argparse.Namespace, *tasks: str) -> Any:
    """The dataset of --dataset, refusing one that labels none of `tasks` (datasets.TASKS)."""
    from perception_nodes.datasets import read_dataset

    format_name, path = args.dataset
    dataset = read_dataset(format_name, path)
    if not set(tasks) & set(dataset.tasks):
        raise ValueError(f"{path}: a {format_name} dataset labels {', '.join(dataset.tasks) or 'nothing'}, "
                         f"not {' or '.join(tasks)}")
    if not dataset.frames:
        raise ValueError(f"{path}: no labelled frames found in this {format_name} dataset")
    for note in dataset.notes:
        print(f"note: {note}", flush=True)
    return dataset


def describe_dataset(dataset: Any, images: int | None = None) -> dict:
    """Counts, classes and sizes of a dataset; opens images and masks (the first `images` of them)."""
    classes_seen: Counter = Counter()
    ours: Counter = Counter()
    sizes: Counter = Counter()
    heights, problems, lanes = [], [], 0
    for k, frame in enumerate(dataset.frames):
        for obj in frame.objects or ():
            classes_seen[obj.source_class] += 1
            ours[obj.label or "(not used)"] += 1
            heights.append(obj.height)
        lanes += len(frame.lanes or ())
        if images is not None and k >= images:
            continue
        try:
            shape = frame.image().shape
            sizes[f"{shape[1]}x{shape[0]}"] += 1
            for what, label in (("mask", frame.class_ids()), ("depth", frame.depth())):
                if label is not None and label.shape != shape[:2]:
                    problems.append(f"{frame.name}: {what} {label.shape[1]}x{label.shape[0]} vs image "
                                    f"{shape[1]}x{shape[0]}")
        except ValueError as error:  # DatasetError: an unreadable image or mask, named
            problems.append(str(error))
    return {"format": dataset.format, "root": str(dataset.root), "frames": len(dataset.frames),
            "tasks": list(dataset.tasks), "objects": sum(classes_seen.values()), "lanes": lanes,
            "source_classes": dict(classes_seen.most_common()), "our_classes": dict(ours.most_common()),
            "class_map": dataset.class_map, "image_sizes": dict(sizes.most_common()),
            "box_height_px": _quantiles(heights), "notes": list(dataset.notes), "problems": problems}


def _quantiles(values: list[float]) -> dict[str, float]:
    import numpy as np

    if not values:
        return {}
    q = np.percentile(np.asarray(values, np.float64), [0, 50, 100])
    return {"min": float(q[0]), "median": float(q[1]), "max": float(q[2])}


def cmd_check(args: argparse.Namespace) -> int:
    from perception_nodes import report
    from perception_nodes.datasets import read_dataset

    dataset = read_dataset(args.format, args.path)
    figures = describe_dataset(dataset, args.images)
    report.print_table(f"{args.format} dataset {args.path}", ["figure", "value"], [
        ["frames", figures["frames"]], ["tasks", ", ".join(figures["tasks"])], ["objects", figures["objects"]],
        ["lanes", figures["lanes"]],
        ["image sizes", ", ".join(f"{k} ({n})" for k, n in figures["image_sizes"].items())],
        ["box height px min / median / max",
         " / ".join(f"{v:.0f}" for v in figures["box_height_px"].values()) or "-"]])
    if figures["source_classes"]:
        mapped = Counter()
        for obj in (o for f in dataset.frames for o in f.objects or ()):
            mapped[(obj.source_class, obj.label or "(not used)")] += 1
        report.print_table("classes (the dataset's -> ours)", ["dataset class", "ours", "count"],
                           [[src, dst, n] for (src, dst), n in mapped.most_common()])
    for line in figures["notes"]:
        print(f"note: {line}")
    for line in figures["problems"]:
        print(f"problem: {line}")
    print(f"{len(figures['problems'])} problem(s) found", flush=True)
    report.write_json(args.json, figures)
    return 1 if figures["problems"] else 0
