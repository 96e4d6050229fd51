"""The part of `perception weights check NET CKPT` that is the same for every network: run the raw network
on --input, save its outputs (--save-outputs), compare them with the original code's (--reference, see
models/reference.py). Torch is imported only when a check runs, so `perception --help` stays light.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    import torch

DEFAULT_TOLERANCE = 1e-4  # atol = rtol, the tolerance ../shared/compat/reference states


def add_reference_arguments(parser: argparse.ArgumentParser, input_help: str, saves_help: str) -> None:
    """--input, --save-outputs, --reference, --atol, --rtol: the same for every network."""
    parser.add_argument("--input", type=Path, default=None, help=input_help)
    parser.add_argument("--save-outputs", type=Path, default=None, help=saves_help)
    parser.add_argument("--reference", type=Path, default=None,
                        help="the original code's outputs for --input (a dict of key -> tensor): compare each "
                             "key with ours, print the max abs difference, exit 1 if one is over tolerance "
                             "or missing")
    parser.add_argument("--atol", type=float, default=DEFAULT_TOLERANCE, help="absolute tolerance (--reference)")
    parser.add_argument("--rtol", type=float, default=DEFAULT_TOLERANCE, help="relative tolerance (--reference)")


def run_input_checks(args: argparse.Namespace, run: Callable[[torch.Tensor], dict[str, torch.Tensor]]) -> int:
    """After a strict load: run the raw network on --input, save and / or compare its outputs; exit code."""
    if args.input is None:
        if args.reference is not None or args.save_outputs is not None:
            raise ValueError("--reference and --save-outputs need --input (the tensor the outputs are for)")
        return 0
    if args.atol < 0 or args.rtol < 0:
        raise ValueError(f"--atol and --rtol must be >= 0, got {args.atol:g} / {args.rtol:g}")
    import torch

    from perception_nodes.models.reference import compare_outputs, describe_comparison, load_input, load_reference

    reference = load_reference(args.reference) if args.reference is not None else None
    x = load_input(args.input)
    with torch.inference_mode():
        outputs = {k: v.clone() for k, v in run(x).items()}
    print(f"ran on input {list(x.shape)}: " + ", ".join(f"{k} {list(v.shape)}" for k, v in outputs.items()
                                                        if "." not in k))
    if args.save_outputs is not None:
        args.save_outputs.parent.mkdir(parents=True, exist_ok=True)
        torch.save(outputs, args.save_outputs)
        print(f"saved {len(outputs)} output tensor(s) to {args.save_outputs}")
    if reference is None:
        return 0
    rows = compare_outputs(outputs, reference, args.atol, args.rtol)
    print(f"compared with {args.reference}:")
    print(describe_comparison(rows, args.atol, args.rtol, unchecked=len(set(outputs) - set(reference))))
    return 0 if all(r.ok for r in rows) else 1
