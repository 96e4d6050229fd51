"""Official YOLOv5 `.pt` -> our state dict, without the yolov5 package and without running its code.

An official checkpoint is a torch zip archive whose data.pkl pickles a dict holding a whole
`models.yolo.DetectionModel` (FP16). Unpickling it normally would import and run whatever
the file names. Here the archive is read with zipfile and data.pkl with a restricted
Unpickler: yolov5 / torch.nn classes become inert stand-ins that only keep their state,
tensors are rebuilt by our own function from the raw storages, and any other global
(os.system, builtins.eval, ...) is refused before it can be called.
"""
from __future__ import annotations

import io
import pickle
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch


class UnsafeCheckpointError(pickle.UnpicklingError):
    """The file references a global we do not allow (it may try to run code)."""


class StandIn:
    """Inert replacement of a pickled class: keeps the state, runs nothing."""

    _qualified = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"<stand-in for {self._qualified}>"


# Classes a YOLOv5 checkpoint may pickle: mapped to stand-ins (never imported).
MODULE_CLASSES = {
    "models.yolo": ("DetectionModel", "Model", "Detect", "Segment", "ClassificationModel"),
    "models.common": ("Conv", "C3", "Bottleneck", "SPPF", "SPP", "Concat", "Focus", "DWConv",
                      "C3SPP", "C3Ghost", "GhostConv", "GhostBottleneck", "BottleneckCSP",
                      "C3TR", "C3x", "Contract", "Expand", "DetectMultiBackend"),
}
TORCH_NN_PREFIX = "torch.nn.modules."
# Harmless constructors pickle may call (REDUCE) with data arguments.
SAFE_CALLABLES = {
    ("collections", "OrderedDict"): OrderedDict,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "slice"): slice,
}
PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}
STORAGE_DTYPES = {
    "HalfStorage": torch.float16, "FloatStorage": torch.float32, "DoubleStorage": torch.float64,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8,
    "BoolStorage": torch.bool,
}


class _StorageType:
    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = dtype


def _rebuild_tensor(storage: torch.Tensor, offset: int, size: tuple, stride: tuple,
                    requires_grad: bool = False, hooks: Any = None, metadata: Any = None) -> torch.Tensor:
    return torch.as_strided(storage, tuple(size), tuple(stride), int(offset)).clone()


def _rebuild_parameter(data: torch.Tensor, requires_grad: bool = False, hooks: Any = None,
                       state: Any = None) -> torch.Tensor:
    return data


TORCH_FUNCTIONS = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
}
_STANDINS: dict[str, type] = {}


def _stand_in(module: str, name: str) -> type:
    key = f"{module}.{name}"
    if key not in _STANDINS:
        _STANDINS[key] = type(name, (StandIn,), {"_qualified": key})
    return _STANDINS[key]


class RestrictedUnpickler(pickle.Unpickler):
    """Allow-list unpickler for YOLOv5 checkpoints; storages come from `storages`."""

    def __init__(self, file: io.BufferedIOBase, storages: dict[str, bytes] | None = None) -> None:
        super().__init__(file)
        self._storages = storages or {}

    def find_class(self, module: str, name: str) -> Any:
        module = PY2_MODULES.get(module, module)  # protocol-2 pickles name builtins '__builtin__'
        if (module, name) in SAFE_CALLABLES:
            return SAFE_CALLABLES[(module, name)]
        if (module, name) in TORCH_FUNCTIONS:
            return TORCH_FUNCTIONS[(module, name)]
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(STORAGE_DTYPES[name])
        if name in MODULE_CLASSES.get(module, ()):
            return _stand_in(module, name)
        if module.startswith(TORCH_NN_PREFIX) and name[:1].isupper():
            return _stand_in(module, name)  # Conv2d, BatchNorm2d, SiLU, Sequential, ...
        raise UnsafeCheckpointError(
            f"refused to load: the checkpoint references '{module}.{name}', which is not a YOLOv5 "
            f"model class, a torch.nn module or a tensor; it may try to run code, so nothing "
            f"from it was executed")

    def persistent_load(self, pid: Any) -> torch.Tensor:
        if not (isinstance(pid, tuple) and pid and pid[0] == "storage"):
            raise UnsafeCheckpointError(f"refused to load: unknown persistent id {pid!r}")
        storage_type, key = pid[1], str(pid[2])
        if not isinstance(storage_type, _StorageType):
            raise UnsafeCheckpointError(f"refused to load: bad storage type {storage_type!r}")
        if key not in self._storages:
            raise pickle.UnpicklingError(f"storage {key} is missing from the archive")
        raw = np.frombuffer(self._storages[key], dtype=np.uint8).copy()
        return torch.from_numpy(raw).view(storage_type.dtype)


def _is_zip(path: Path) -> bool:
    return zipfile.is_zipfile(path)


def load_checkpoint_restricted(path: str | Path) -> Any:
    """Unpickle a torch zip checkpoint with the restricted unpickler (no code from the file runs)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    if not _is_zip(path):
        raise ValueError(f"{path} is not a torch zip checkpoint (legacy torch<1.6 files are not supported)")
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        pkl = [n for n in names if n.endswith("/data.pkl") or n == "data.pkl"]
        if not pkl:
            raise ValueError(f"{path}: no data.pkl inside the archive")
        prefix = pkl[0][: -len("data.pkl")]
        byteorder = prefix + "byteorder"
        if byteorder in names and archive.read(byteorder).strip() not in (b"little", b""):
            raise ValueError(f"{path}: big-endian checkpoints are not supported")
        storages = {n[len(prefix) + 5:]: archive.read(n) for n in names
                    if n.startswith(prefix + "data/")}
        return RestrictedUnpickler(io.BytesIO(archive.read(pkl[0])), storages).load()


def standin_state_dict(module: StandIn, prefix: str = "") -> "OrderedDict[str, torch.Tensor]":
    """nn.Module state_dict order from a stand-in: own params, persistent buffers, then children."""
    state = getattr(module, "state", None)
    if not isinstance(state, dict):
        raise ValueError(f"{module!r} carries no module state")
    out: OrderedDict[str, torch.Tensor] = OrderedDict()
    for name, tensor in state.get("_parameters", {}).items():
        if tensor is not None:
            out[prefix + name] = tensor
    skip = state.get("_non_persistent_buffers_set", set())
    for name, tensor in state.get("_buffers", {}).items():
        if tensor is not None and name not in skip:
            out[prefix + name] = tensor
    for name, child in state.get("_modules", {}).items():
        if child is not None:
            out.update(standin_state_dict(child, f"{prefix}{name}."))
    return out


def convert_official(path: str | Path) -> dict[str, Any]:
    """Official YOLOv5 .pt -> {'state_dict' (fp32), 'nc', 'names', 'class_name'}."""
    ckpt = load_checkpoint_restricted(path)
    if isinstance(ckpt, dict):
        model = ckpt.get("ema") or ckpt.get("model")
    else:
        model = ckpt
    if not isinstance(model, StandIn):
        raise ValueError(f"{path}: expected a pickled YOLOv5 model under 'ema' or 'model', "
                         f"found {type(model).__name__}")
    sd = standin_state_dict(model)
    sd = OrderedDict((k, v.float() if v.is_floating_point() else v) for k, v in sd.items())
    attrs = model.state
    names = attrs.get("names")
    if isinstance(names, dict):
        names = [names[k] for k in sorted(names)]
    nc = attrs.get("nc") or (len(names) if names else None)
    return {"state_dict": sd, "nc": nc, "names": list(names) if names else None,
            "class_name": model._qualified}


def is_official_checkpoint(path: str | Path) -> bool:
    """True when the archive pickles yolov5 model classes (needs the converter)."""
    path = Path(path)
    if not _is_zip(path):
        return False
    with zipfile.ZipFile(path) as archive:
        pkl = [n for n in archive.namelist() if n.endswith("data.pkl")]
        return bool(pkl) and b"models.yolo" in archive.read(pkl[0])
