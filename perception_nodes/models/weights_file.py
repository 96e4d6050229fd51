"""The checkpoint helper every network loads through: read a weights file, match it with the network its
layout describes, load it strictly; one result type (LoadReport) and one error type (WeightsError, naming
the file, the problem and the keys).

    obj = load_torch_file(path, EXPECTED)                          # torch.load, weights only, on the CPU
    state = state_dict_of(obj, path, "an SGDepth state dict", EXPECTED)
    checkpoint = Checkpoint(path, "SGDepth(base_width=64)", SGDepth(config), state, EXPECTED)
    checkpoint.report                                              # LoadReport: missing / unexpected / mis-shaped
    checkpoint.load()                                              # strict; WeightsError naming file and keys
    with for_parameter("weights", path):                           # "parameter 'weights': ..."
        model = load_sgdepth(path)

A network's module keeps only its layout knowledge (the network built from the file's shapes or config,
the entries it deliberately leaves out: training-only heads, cut-off blocks); `perception weights check NET`
prints the same Checkpoint's report (commands/weights_check.py).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Collection, Iterator, Mapping

# What a loader raises on a file it cannot use: every one is reworded by for_parameter.
LOAD_ERRORS = (OSError, ValueError, KeyError, TypeError, RuntimeError, EOFError)
SHOWN_KEYS = 8  # keys named per kind of problem in an error message (weights check names them all)


class WeightsError(ValueError):
    """A weights file that cannot be used: `file`, the `problem` in plain words, the `keys` it concerns,
    what was `expected`, and the `parameter` that named the file (if one did). The message names them."""

    def __init__(self, file: str | Path, problem: str, keys: Collection[str] = (), expected: str = "",
                 parameter: str = "") -> None:
        self.file, self.problem, self.keys = str(file), problem, tuple(keys)
        self.expected, self.parameter = expected, parameter
        if parameter:  # a loader's error reworded: "parameter 'weights' = FILE: ... (expected ...)"
            said = f"parameter '{parameter}'" + ("" if self.file in problem else f" = {self.file}")
            message = f"{said}: {problem}" + (f" (expected {expected})" if expected else "")
        else:
            message = f"{self.file} {problem}" + (f"; expected {expected}" if expected else "")
        super().__init__(message)

    def __reduce__(self):  # picklable (batch worker processes hand errors back)
        return type(self), (self.file, self.problem, self.keys, self.expected, self.parameter)


class MissingWeightsFile(WeightsError, FileNotFoundError):
    """A weights file that does not exist (also a FileNotFoundError)."""


WeightsFileError = WeightsError  # the name the second stages' loaders used


@dataclass
class LoadReport:
    """What loading a state dict into a network strictly does (or would do), key by key."""

    missing: list[str] = field(default_factory=list)       # the network has them, the file does not
    unexpected: list[str] = field(default_factory=list)    # in the file, not in the network
    mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = field(default_factory=list)  # key, file, net
    skipped: list[str] = field(default_factory=list)       # left out on purpose (training-only, cut-off blocks)
    loaded: int = 0                                        # entries that match
    meta: dict = field(default_factory=dict)               # the file's own meta (our bundles); {} otherwise
    shapes: dict[str, tuple[int, ...]] = field(default_factory=dict, repr=False)  # of the missing / unexpected
    skip_note: str = "{n} entries skipped"

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    @property
    def problem_keys(self) -> list[str]:
        return self.missing + self.unexpected + [k for k, _, _ in self.mismatched]

    def counts(self) -> str:
        return f"{len(self.missing)} missing, {len(self.unexpected)} unexpected, {len(self.mismatched)} mis-shaped"

    def problems(self, limit: int | None = SHOWN_KEYS) -> list[str]:
        """Plain-words problems, one line per kind (per key for the shapes); [] when it loads strictly.
        `limit`: keys named per kind (None: all)."""
        lines = []
        for title, keys in (("key(s) missing from the checkpoint", self.missing),
                            ("unexpected key(s), in the checkpoint but not in the network", self.unexpected)):
            if keys:
                shown = keys if limit is None else keys[:limit]
                more = f", ... ({len(keys) - len(shown)} more)" if len(shown) < len(keys) else ""
                lines.append(f"{len(keys)} {title}: " + ", ".join(f"{k} {list(self.shapes[k])}" if k in self.shapes
                                                                  else k for k in shown) + more)
        shown = self.mismatched if limit is None else self.mismatched[:limit]
        lines += [f"wrong shape for {key}: checkpoint has {list(got)}, network needs {list(want)}"
                  for key, got, want in shown]
        if len(shown) < len(self.mismatched):
            lines.append(f"... and {len(self.mismatched) - len(shown)} more key(s) with a wrong shape")
        return lines

    def lines(self, limit: int | None = SHOWN_KEYS) -> list[str]:
        head = [f"{self.loaded} entries match the network"]
        if self.skipped:
            head.append(self.skip_note.format(n=len(self.skipped)))
        return head + self.problems(limit)

    def describe(self, limit: int | None = SHOWN_KEYS) -> str:
        """Plain-words summary, one fact a line (`perception weights check`)."""
        return "\n".join(self.lines(limit))


def compare_state(model: Any, state: Mapping[str, Any], skip: Collection[str] = (),
                  skip_note: str = "{n} entries skipped") -> LoadReport:
    """What loading `state` (tensors) into `model` strictly would do, without loading it; the entries in
    `skip` are left out on purpose (said with `skip_note`, {n} = how many)."""
    want = model.state_dict()
    report = LoadReport(skip_note=skip_note)
    for key, value in state.items():
        if key in skip:
            report.skipped.append(key)
        elif key not in want:
            report.unexpected.append(key)
            report.shapes[key] = tuple(value.shape)
        elif tuple(value.shape) != tuple(want[key].shape):
            report.mismatched.append((key, tuple(value.shape), tuple(want[key].shape)))
        else:
            report.loaded += 1
    report.missing = [k for k in want if k not in state]
    report.shapes.update({k: tuple(want[k].shape) for k in report.missing})
    return report


@dataclass
class Checkpoint:
    """A weights file read and matched with the network its layout describes (`model`, built, not loaded).

    `network` names that network in the words (e.g. "PINet(n_blocks=4, width=128)"); `info` holds what the
    network's module read from the file besides the tensors (config, class names, meta)."""

    file: str | Path
    network: str
    model: Any
    state: dict[str, Any]
    expected: str = ""
    skip: Collection[str] = ()
    skip_note: str = "{n} entries skipped"
    info: dict = field(default_factory=dict)
    report: LoadReport = field(init=False)

    def __post_init__(self) -> None:
        self.file, self.skip = str(self.file), frozenset(self.skip)
        self.report = compare_state(self.model, self.state, self.skip, self.skip_note)

    def load(self) -> LoadReport:
        """Load every entry but the skipped ones strictly (floats cast to the network's dtypes); a mismatch
        is a WeightsError naming the file, the network and the keys."""
        report = self.report
        if not report.ok:
            raise WeightsError(self.file, f"does not fit {self.network} ({report.counts()}): "
                               + "; ".join(report.lines()), report.problem_keys, self.expected)
        own = self.model.state_dict()
        self.model.load_state_dict({k: v.to(own[k].dtype) if v.is_floating_point() else v
                                    for k, v in self.state.items() if k not in self.skip}, strict=True)
        return report


def load_strict(model: Any, state: Mapping[str, Any], file: str | Path, network: str, expected: str = "",
                skip: Collection[str] = (), skip_note: str = "{n} entries skipped") -> LoadReport:
    """Checkpoint(...).load(): `state` into `model` strictly, or a WeightsError naming the file and keys."""
    return Checkpoint(file, network, model, dict(state), expected, skip, skip_note).load()


def require_file(path: str | Path, expected: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise MissingWeightsFile(path, "does not exist", expected=expected)
    return path


def load_torch_file(path: str | Path, expected: str) -> Any:
    """torch.load (weights only, on the CPU) of `path`; missing or unreadable: an error naming the file and
    `expected` (e.g. a text file: torch's own error is an IndexError or UnpicklingError naming neither)."""
    import torch

    path = require_file(path, expected)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # not a torch file, truncated, pickled classes: torch raises all sorts
        raise WeightsError(path, f"is not a readable torch weights file ({type(error).__name__}: "
                                 f"{_short(error)})", expected=expected) from None


def require_keys(obj: Any, path: str | Path, keys: tuple[str, ...], expected: str) -> Mapping[str, Any]:
    """`obj` as a mapping with `keys`, else an error naming the file and `expected`."""
    if not isinstance(obj, Mapping):
        raise WeightsError(path, f"holds a {type(obj).__name__}", expected=expected)
    missing = [k for k in keys if k not in obj]
    if missing:
        raise WeightsError(path, f"has no {', '.join(missing)}", missing, expected)
    return obj


def state_dict_of(obj: Any, path: str | Path, what: str, expected: str = "") -> dict[str, Any]:
    """`obj` as a state dict (every value a tensor), else an error naming the file and the other entries;
    `what` is what it should be, e.g. "an SGDepth state dict"."""
    import torch

    if not isinstance(obj, Mapping):
        raise WeightsError(path, f"holds a {type(obj).__name__}, not {what}", expected=expected)
    other = sorted(str(k) for k, v in obj.items() if not torch.is_tensor(v))
    if other:  # e.g. another network's bundle: its format / names entries
        raise WeightsError(path, f"is not {what}: {', '.join(other[:5])} {'is' if len(other) == 1 else 'are'} "
                                 "not tensors", other, expected)
    return dict(obj)


@contextlib.contextmanager
def for_parameter(name: str, value: Any, expected: str = "") -> Iterator[None]:
    """Loading errors in the block also name parameter `name`, its `value` (the file) where the loader's
    message does not, and `expected` where the loader did not say it; a no-op for name ''."""
    try:
        yield
    except LOAD_ERRORS as error:
        if not name:
            raise
        text = str(error.args[0] if isinstance(error, KeyError) and error.args else error)
        said_by_loader = isinstance(error, WeightsError) and bool(error.expected)
        raise WeightsError(value, text, getattr(error, "keys", ()), "" if said_by_loader else expected,
                           parameter=name) from error


def _short(error: BaseException, limit: int = 300) -> str:
    text = " ".join(str(error).split())
    return text if len(text) <= limit else text[:limit] + " ..."
