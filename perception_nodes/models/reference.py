"""Proving a port: a network's raw outputs compared, key by key, with the original code's outputs.

`perception weights check NET CKPT --input X.pt --reference REF.pt` runs our network on X and compares
every tensor REF holds with our output of the same key (`torch.allclose` with atol / rtol, float32 on the
CPU, as ../shared/compat/reference/ was made). A key of REF that we do not produce, a shape that differs,
or a difference over tolerance fails the check. The same path compares a published checkpoint's outputs,
saved by the original code, with ours.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import torch


@dataclass(frozen=True)
class KeyComparison:
    key: str
    shape: tuple[int, ...] | None  # the reference's shape
    max_abs_diff: float | None  # None when the key is missing or mis-shaped
    reference_max_abs: float
    ok: bool
    problem: str = ""


def load_input(path: Path) -> torch.Tensor:
    """A saved N x 3 x H x W tensor, bare or as the only / 'input' value of a dict."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"input tensor file {path} does not exist")
    try:
        x = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - not a torch file, truncated: name the file
        raise ValueError(f"{path} is not a readable torch tensor file ({type(error).__name__}: {error})") from None
    if isinstance(x, Mapping):
        x = x.get("input", next(iter(x.values()), None))
    if not torch.is_tensor(x) or x.ndim != 4 or x.shape[1] != 3:
        shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
        raise ValueError(f"{path}: expected an N x 3 x H x W tensor, got {shape}")
    return x.float()


def load_reference(path: Path) -> dict[str, torch.Tensor]:
    """The reference outputs: a dict of key -> tensor."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"reference outputs file {path} does not exist")
    ref = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ref, Mapping) or not ref or not all(torch.is_tensor(v) for v in ref.values()):
        raise ValueError(f"{path}: expected a non-empty dict of key -> tensor (the original code's outputs)")
    return dict(ref)


def compare_outputs(outputs: Mapping[str, torch.Tensor], reference: Mapping[str, torch.Tensor],
                    atol: float, rtol: float) -> list[KeyComparison]:
    """One comparison per key of `reference`, in its order (`torch.allclose(ours, ref, atol, rtol)`)."""
    rows = []
    for key, ref in reference.items():
        ref = ref.detach().float()
        shape, ref_max = tuple(ref.shape), float(ref.abs().max()) if ref.numel() else 0.0
        ours = outputs.get(key)
        if ours is None:
            rows.append(KeyComparison(key, shape, None, ref_max, False, "missing from our outputs"))
        elif tuple(ours.shape) != shape:
            rows.append(KeyComparison(key, shape, None, ref_max, False, f"our shape {tuple(ours.shape)}"))
        else:
            ours = ours.detach().float()
            diff = float((ours - ref).abs().max()) if ref.numel() else 0.0
            ok = bool(torch.allclose(ours, ref, atol=atol, rtol=rtol))
            rows.append(KeyComparison(key, shape, diff, ref_max, ok, "" if ok else "over tolerance"))
    return rows


def describe_comparison(rows: list[KeyComparison], atol: float, rtol: float, unchecked: int = 0) -> str:
    width = max(len(r.key) for r in rows)
    lines = [f"  {'key':<{width}}  {'shape':<18} {'max |ours - ref|':>16} {'max |ref|':>10}  result"]
    for r in rows:
        diff = "-" if r.max_abs_diff is None else f"{r.max_abs_diff:.3g}"
        lines.append(f"  {r.key:<{width}}  {str(list(r.shape)):<18} {diff:>16} {r.reference_max_abs:>10.3g}  "
                     + ("ok" if r.ok else f"FAIL ({r.problem})"))
    failed = sum(not r.ok for r in rows)
    verdict = (f"reference check: {len(rows) - failed} of {len(rows)} key(s) within atol={atol:g}, rtol={rtol:g}"
               + (f"; {failed} FAILED" if failed else "; the port computes the original's outputs"))
    if unchecked:
        verdict += f" ({unchecked} output key(s) of ours not in the reference, not compared)"
    return "\n".join(lines + [verdict])
