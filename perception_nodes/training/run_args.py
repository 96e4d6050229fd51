"""Command-line arguments every training script shares: run folder, optimiser, time box, seed, export."""
from __future__ import annotations

import argparse
from pathlib import Path

HELP = {
    "out": "run folder (checkpoint, log, caches); an existing run in it is resumed",
    "batch": "samples per step",
    "lr": "peak learning rate (AdamW)",
    "steps": "planned steps (the learning-rate schedule spans them)",
    "max-minutes": "stop (and save: the run resumes) after this much training",
    "threads": "torch CPU threads",
    "seed": "seeds the model's initialisation and the sampling",
    "export": "when the run ends, write the bundled (fp16) weights here",
}


def add_run_arguments(p: argparse.ArgumentParser, *, out: str | Path, batch: int, lr: float, max_minutes: float,
                      steps: int | None = None, helps: dict[str, str] | None = None) -> None:
    """--out, --batch, --lr, [--steps,] --max-minutes, --threads, --seed and --export, with this script's
    defaults; helps replaces the shared help text of some of them. --out and --export stay strings
    (run arguments are stored in checkpoints that load with weights_only)."""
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
