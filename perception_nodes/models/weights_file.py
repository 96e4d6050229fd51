"""Weights files that fail to load say which file, which parameter and what was expected.

    bundle = load_torch_file(path, "a box refiner bundle")    # WeightsFileError naming both
    with for_parameter("sign_weights", path):                  # "parameter 'sign_weights': ..."
        classifier = SignTypeClassifier(path)
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Iterator, Mapping

# What a loader raises on a file it cannot use: every one is reworded by for_parameter.
LOAD_ERRORS = (OSError, ValueError, KeyError, TypeError, RuntimeError, EOFError)


class WeightsFileError(ValueError):
    """A weights file that cannot be read or is not of the kind expected; the message names it."""


def load_torch_file(path: str | Path, expected: str) -> Any:
    """torch.load (weights only, on the CPU) of `path`; missing or unreadable: an error naming the file and
    `expected` (e.g. a text file: torch's own error is an IndexError or UnpicklingError naming neither)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} does not exist (expected {expected})")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # not a torch file, truncated, pickled classes: torch raises all sorts
        raise WeightsFileError(f"{path} is not a readable torch weights file ({type(error).__name__}: "
                               f"{_short(error)}); expected {expected}") from None


def require_keys(obj: Any, path: str | Path, keys: tuple[str, ...], expected: str) -> Mapping[str, Any]:
    """`obj` as a mapping with `keys`, else an error naming the file and `expected`."""
    if not isinstance(obj, Mapping):
        raise WeightsFileError(f"{path} holds a {type(obj).__name__}; expected {expected}")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise WeightsFileError(f"{path} has no {', '.join(missing)}; expected {expected}")
    return obj


def load_state_strict(model: Any, state: Mapping[str, Any], path: str | Path, expected: str) -> None:
    """model.load_state_dict(strict=True) with fp32 floats; a mismatch names the file and `expected`."""
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()}, strict=True)
    except (RuntimeError, AttributeError) as error:
        raise WeightsFileError(f"{path} does not fit the network ({_short(error)}); expected {expected}") from None


@contextlib.contextmanager
def for_parameter(name: str, value: Any, expected: str = "") -> Iterator[None]:
    """Loading errors in the block also name parameter `name`, its `value` (the file) where the loader's
    message does not, and `expected` (for loaders that do not say it); a no-op for name ''."""
    try:
        yield
    except LOAD_ERRORS as error:
        if not name:
            raise
        text = str(error.args[0] if isinstance(error, KeyError) and error.args else error)
        said = f"parameter '{name}'" + ("" if str(value) in text else f" = {value}")
        suffix = f" (expected {expected})" if expected else ""
        raise WeightsFileError(f"{said}: {text}{suffix}") from error


def _short(error: BaseException, limit: int = 300) -> str:
    text = " ".join(str(error).split())
    return text if len(text) <= limit else text[:limit] + " ..."
