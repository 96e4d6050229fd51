"""Command-line arguments every training script shares: run folder, optimiser, time box, seed, export."""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Callable

import torch

HELP = {
    "out": "run folder (checkpoint, log, caches); an existing run in it is resumed",
    "batch": "samples per step",
    "lr": "peak learning rate (AdamW)",
    "steps": "planned steps (the learning-rate schedule spans them)",
    "max-minutes": "stop (and save: the run resumes) after this much training",
    "threads": "torch CPU threads",
    "seed": "seeds the model's initialisation and the sampling",
    "export": "when the run ends, write the bundled (fp16) weights here",
    "export-minutes": "with --export: also write it every this many minutes, so that a run cut off (the "
                      "session ends) still leaves a usable bundle; 0 = only at the end",
    "device": "cpu, cuda, cuda:N, or auto (cuda when torch sees a GPU, else cpu)",
}


def add_run_arguments(p: argparse.ArgumentParser, *, out: str | Path, batch: int, lr: float, max_minutes: float,
                      steps: int | None = None, helps: dict[str, str] | None = None, device: bool = False,
                      periodic_export: bool = False) -> None:
    """--out, --batch, --lr, [--steps,] --max-minutes, --threads, --seed, --export [, --export-minutes,
    --device], with this script's defaults; helps replaces the shared help text of some of them. --out and
    --export stay strings (run arguments are stored in checkpoints that load with weights_only)."""
    text = {**HELP, **(helps or {})}
    p.add_argument("--out", default=str(out), help=text["out"])
    p.add_argument("--batch", type=int, default=batch, help=text["batch"])
    p.add_argument("--lr", type=float, default=lr, help=text["lr"])
    if steps is not None:
        p.add_argument("--steps", type=int, default=steps, help=text["steps"])
    p.add_argument("--max-minutes", type=float, default=max_minutes, help=text["max-minutes"])
    p.add_argument("--threads", type=int, default=1, help=text["threads"])
    p.add_argument("--seed", type=int, default=0, help=text["seed"])
    p.add_argument("--export", default=None, help=text["export"])
    if periodic_export:  # the long runs (PeriodicExport)
        p.add_argument("--export-minutes", type=float, default=30.0, help=text["export-minutes"])
    if device:
        p.add_argument("--device", default="cpu", help=text["device"])


def resolve_device(name: str) -> torch.device:
    """The torch device for a --device value; a clear error where the GPU asked for is not there."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as error:
        raise ValueError(f"--device {name!r}: not a device name (cpu, cuda, cuda:N or auto): {error}") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device {name!r}: only cpu and cuda are supported")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"--device {name!r}: this torch sees no CUDA GPU (torch.cuda.is_available() is False; "
                             f"torch {torch.__version__}, built for CUDA {torch.version.cuda})")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"--device {name!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    return device


class PeriodicExport:
    """Runs `export` once `minutes` of wall time have passed since the last time (never with minutes 0 or
    no export): the trainers call due() after each checkpoint, so a run cut off leaves a recent bundle."""

    def __init__(self, minutes: float, export: Callable[[], None] | None) -> None:
        self.minutes, self.export = float(minutes), export
        self.last = time.monotonic()

    def due(self) -> bool:
        """Export now if it is time; whether it did."""
        if self.export is None or self.minutes <= 0 or time.monotonic() - self.last < self.minutes * 60:
            return False
        self.export()
        self.last = time.monotonic()
        return True
