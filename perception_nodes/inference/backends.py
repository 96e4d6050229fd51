"""Runners: one network on one back-end, torch tensors in and out.

torch runs the module itself; onnxruntime and openvino run its ONNX export (inference/cache.py), which
holds only the outputs the pipeline uses (`select`), so the heads nobody reads are not computed. `auto`
times every installed back-end on the network's own input, alternating, once per network, input size and
versions, records the figures beside the cache and takes the fastest.
"""
from __future__ import annotations

import importlib.metadata
import json
import logging
import statistics
import time
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence

import torch
from torch import nn

from perception_nodes.inference import cache
from perception_nodes.inference.names import BACKENDS, DEVICES, installed_backends

OPSET = 17
AUTO_ROUNDS = 3
OPENVINO_SHAPES = 8  # compiled input shapes an OpenVINO runner keeps (a static shape compiles faster code)
log = logging.getLogger("roadsense.inference")


class BackendError(RuntimeError):
    """A back-end or device that cannot run here, said with what to install or change."""


@dataclass(frozen=True)
class Backend:
    """What a network node's `backend`, `device` and `threads` parameters ask for."""

    name: str = "torch"   # torch | onnxruntime | openvino | auto
    device: str = "cpu"   # cpu | cuda | auto
    threads: int = 1

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "Backend":
        return cls(str(p.get("backend", "torch")), str(p.get("device", "cpu")), int(p.get("threads", 1)))


class Runner(Protocol):
    backend: str
    device: str

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]: ...


def backend_version(name: str) -> str:
    return torch.__version__ if name == "torch" else importlib.metadata.version(name)


def resolve_device(device: str) -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device not in DEVICES:
        raise BackendError(f"device '{device}': expected one of cpu, cuda, auto")
    if device == "cuda" and not torch.cuda.is_available():
        raise BackendError("device cuda: torch sees no CUDA GPU here (torch.cuda.is_available() is False); "
                           "use device cpu or auto")
    return device


class Selected(nn.Module):
    """The outputs a pipeline reads, as a tuple: what the export's graph computes."""

    def __init__(self, model: nn.Module, select: Callable[[Any], Sequence[torch.Tensor]]) -> None:
        super().__init__()
        self.model, self.select = model, select

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.select(self.model(x)))


class Described:
    backend: str
    device: str

    def __str__(self) -> str:
        return f"{self.backend} on {self.device}"


class TorchRunner(Described):
    backend = "torch"

    def __init__(self, net: Selected, device: str) -> None:
        self.net, self.device = net.to(device).eval(), device

    @torch.inference_mode()
    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outputs = self.net(x.to(self.device))
        return tuple(o.cpu() for o in outputs) if self.device != "cpu" else outputs


class OnnxRuntimeRunner(Described):
    backend = "onnxruntime"

    def __init__(self, path: Any, threads: int, device: str) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        providers = ["CPUExecutionProvider"]
        if device == "cuda":
            available = ort.get_available_providers()
            gpu = [p for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider") if p in available]
            if not gpu:
                raise BackendError(f"backend onnxruntime on cuda: this onnxruntime has no CUDA provider "
                                   f"(has {', '.join(available)}); install onnxruntime-gpu or use backend torch")
            providers = gpu + providers
        self.session = ort.InferenceSession(str(path), options, providers=providers)
        self.input = self.session.get_inputs()[0].name
        self.device = device

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        outputs = self.session.run(None, {self.input: x.detach().cpu().numpy()})
        return tuple(torch.from_numpy(o) for o in outputs)


class OpenVinoRunner(Described):
    backend = "openvino"

    def __init__(self, path: Any, threads: int, device: str) -> None:
        import openvino

        if device != "cpu":
            raise BackendError("backend openvino runs on the CPU here (its GPU plug-in is for Intel GPUs); "
                               "use backend torch or onnxruntime on cuda")
        self.core, self.path, self.device = openvino.Core(), str(path), device
        self.config = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY"}
        self.core.read_model(self.path)  # a file OpenVINO cannot read fails here, not at the first frame
        self.compiled: dict[tuple[int, ...], Any] = {}

    def _compiled(self, shape: tuple[int, ...]) -> Any:
        if shape not in self.compiled:
            if len(self.compiled) >= OPENVINO_SHAPES:
                self.compiled.pop(next(iter(self.compiled)))
            model = self.core.read_model(self.path)
            model.reshape(list(shape))
            self.compiled[shape] = self.core.compile_model(model, "CPU", self.config)
        return self.compiled[shape]

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        compiled = self._compiled(tuple(x.shape))
        result = compiled(x.detach().cpu().numpy())
        return tuple(torch.from_numpy(result[out].copy()) for out in compiled.outputs)


def export_onnx(net: Selected, example: torch.Tensor, dynamic_hw: bool, path: Any) -> None:
    net, example = net.cpu(), example.cpu()
    names = [f"out{i}" for i in range(len(net(example)))]
    axes = {"input": {0: "batch", **({2: "height", 3: "width"} if dynamic_hw else {})}}
    axes.update({n: {0: "batch"} for n in names})
    with warnings.catch_warnings():  # the tracer's notes on shape checks in forward(): not for a node's log
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (example,), str(path), input_names=["input"], output_names=names,
                          opset_version=OPSET, dynamic_axes=axes, dynamo=False)


def _key_parts(name: str, weights: str, example: torch.Tensor, dynamic_hw: bool, backend: str) -> dict[str, Any]:
    shape = list(example.shape[1:]) if not dynamic_hw else [int(example.shape[1]), "H", "W"]
    return {"network": name, "weights": weights, "input": shape, "opset": OPSET, "torch": torch.__version__,
            "backend": backend, "backend_version": backend_version(backend) if backend in BACKENDS else None}


RUNNERS = {"onnxruntime": OnnxRuntimeRunner, "openvino": OpenVinoRunner}


def exported_runner(net: Selected, name: str, weights: str, example: torch.Tensor, backend: str, device: str,
                    threads: int, dynamic_hw: bool) -> Runner:
    """A runner of the cached export; an entry its runtime refuses is exported once more, with a log line."""
    parts = _key_parts(name, weights, example, dynamic_hw, backend)
    for attempt in (1, 2):
        path = cache.exported(name, parts, lambda p: export_onnx(net, example, dynamic_hw, p))
        try:
            runner = RUNNERS[backend](path, threads, device)
            runner(example)  # compiled / warmed here: the first frame does not pay for it
            return runner
        except BackendError:
            raise
        except Exception as e:  # noqa: BLE001 - any refusal of the file means: make it again
            if attempt == 2:
                raise BackendError(f"{backend} cannot load the export of {name} ({path}): {e}") from e
            log.warning("inference cache: %s refused %s (%s): exporting it again", backend, path, e)
            cache.remove_entry(path)
    raise AssertionError("unreachable")


def _runner(net: Selected, name: str, weights: str, example: torch.Tensor, backend: str, device: str,
            threads: int, dynamic_hw: bool) -> Runner:
    if backend == "torch":
        return TorchRunner(net, device)
    if backend not in BACKENDS:
        raise BackendError(f"backend '{backend}': expected one of {', '.join(BACKENDS)}, auto")
    if backend not in installed_backends():
        raise BackendError(f"backend {backend} is not installed (pip install {backend}); installed: "
                           f"{', '.join(installed_backends())}")
    return exported_runner(net, name, weights, example, backend, device, threads, dynamic_hw)


def time_runner(runner: Runner, example: torch.Tensor) -> float:
    start = time.perf_counter()
    runner(example)
    return (time.perf_counter() - start) * 1e3


def measure(runners: dict[str, Runner], example: torch.Tensor, rounds: int = AUTO_ROUNDS) -> dict[str, float]:
    """Median ms per back-end, the back-ends alternated within each round after one warm-up each."""
    for runner in runners.values():
        runner(example)
    times: dict[str, list[float]] = {b: [] for b in runners}
    for _ in range(rounds):
        for backend, runner in runners.items():
            times[backend].append(time_runner(runner, example))
    return {b: round(statistics.median(t), 2) for b, t in times.items()}


def candidates(device: str) -> list[str]:
    found = installed_backends()
    return [b for b in found if b != "openvino"] if device == "cuda" else found


def auto_runner(net: Selected, name: str, weights: str, example: torch.Tensor, device: str, threads: int,
                dynamic_hw: bool) -> Runner:
    """The fastest installed back-end, by a measurement made once and kept beside the cache."""
    backends = candidates(device)
    parts = {**_key_parts(name, weights, example, dynamic_hw, "auto"),
             "versions": {b: backend_version(b) for b in backends}, "device": device, "threads": threads,
             "example": list(example.shape)}
    path = cache.measurement_path(name, parts)
    with cache.locked(path.with_suffix(".lock")):
        try:
            chosen = json.loads(path.read_text())["chosen"]
            if chosen in backends:
                return _runner(net, name, weights, example, chosen, device, threads, dynamic_hw)
        except (OSError, ValueError, KeyError, TypeError):
            pass
        runners: dict[str, Runner] = {}
        for backend in sorted(backends, key=lambda b: b == "torch"):  # export first: torch may move it to cuda
            try:
                runners[backend] = _runner(net, name, weights, example, backend, device, threads, dynamic_hw)
            except BackendError as e:
                log.warning("backend auto: %s left out for %s: %s", backend, name, e)
        ms = measure(runners, example)
        chosen = min(ms, key=ms.get)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"chosen": chosen, "ms": ms, "key": parts,
                                    "date": time.strftime("%Y-%m-%dT%H:%M:%S")}, indent=1))
        log.info("backend auto for %s at %s: %s (ms: %s)", name, list(example.shape), chosen, ms)
        return runners[chosen]


def network_runner(model: nn.Module, name: str, select: Callable[[Any], Sequence[torch.Tensor]],
                   example: torch.Tensor, backend: Backend = Backend(), dynamic_hw: bool = False) -> Runner:
    """A runner of `model`'s selected outputs on `backend`. example: an input of the size the network will
    see (the export's shape unless dynamic_hw, which leaves height and width free: the detector's passes);
    the batch size is always free."""
    device = resolve_device(backend.device)
    net = Selected(model.float().eval(), select).eval()
    weights = cache.state_hash(model) if backend.name != "torch" else ""
    if backend.name == "auto":
        return auto_runner(net, name, weights, example, device, backend.threads, dynamic_hw)
    return _runner(net, name, weights, example, backend.name, device, backend.threads, dynamic_hw)
