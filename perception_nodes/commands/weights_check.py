"""`perception weights check NET CKPT`, one handler for every network: the checkpoint matched with the network
its layout describes (models/weights_file.Checkpoint), its report, the strict load, then the raw network run on
--input, its outputs saved (--save-outputs) and compared with the original code's (--reference, see
models/reference.py). Each network's command module adds its network with add_check and a small adapter: what
to build from the file, how to describe it, which outputs to name. Torch is imported only when a check runs, so
`perception --help` stays light.
"""
from __future__ import annotations

import argparse
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    import torch

    from perception_nodes.models.weights_file import Checkpoint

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


@dataclass
class Target:
    """What an adapter builds from the file: the Checkpoint (network built, not loaded), a description of
    the file and network (printed after the file's name) and the raw network's named outputs for an input."""

    checkpoint: Checkpoint
    about: str
    outputs: Callable[[Any, torch.Tensor], dict[str, torch.Tensor]]


def add_check(sub: argparse._SubParsersAction, network: str, build: Callable[[argparse.Namespace], Target], *,
              help: str, checkpoint_help: str, input_help: str, saves_help: str,
              description: str | None = None) -> argparse.ArgumentParser:
    """`weights check NETWORK CHECKPOINT [--input --save-outputs --reference]`; returns the parser for the
    network's own flags (read by `build`)."""
    parser = sub.add_parser(network, help=help, description=description)
    parser.add_argument("checkpoint", type=Path, help=checkpoint_help)
    add_reference_arguments(parser, input_help=input_help, saves_help=saves_help)
    parser.set_defaults(func=functools.partial(check_weights, build=build))
    return parser


def check_weights(args: argparse.Namespace, build: Callable[[argparse.Namespace], Target]) -> int:
    """Print what the file holds and whether it loads strictly (every key, none unexpected, every shape);
    if it does, load it and run the --input checks. Exit 1 when it does not load strictly."""
    target = build(args)
    checkpoint, report = target.checkpoint, target.checkpoint.report
    print(f"{args.checkpoint}: {target.about}")
    print(report.describe(limit=None))
    if not report.ok:
        print(f"strict load: FAILED, does NOT load strictly into {checkpoint.network} ({report.counts()})")
        return 1
    checkpoint.load()
    model = checkpoint.model.eval()
    n_params = sum(t.numel() for t in model.parameters())
    print(f"strict load: OK, loads strictly into {checkpoint.network}: every key present with its shape, nothing "
          f"unexpected ({report.loaded} entries, {n_params:,} parameters)")
    return run_input_checks(args, lambda x: target.outputs(model, x))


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
