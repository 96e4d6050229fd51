"""Preparing a network for inference: BatchNorm folded into the convolution before it (upstream
YOLOv5's `fuse()`), and the weights in channels-last (NHWC) memory format.

In eval mode a BatchNorm2d is a per-channel affine map, so conv -> BN equals one conv with scaled
weights and a bias: the same outputs (to float rounding) for one op less per layer. The pairs are
found on a torch.fx trace of the model; the model itself is changed in place (its class, attributes
and forward stay), each folded BN becoming an Identity.

Channels-last weights make torch's CPU (oneDNN) convolutions run in NHWC, which for these small-channel
networks is markedly faster than NCHW (the benches print the ratio); inputs may stay NCHW, the first
convolution converts them. Outputs are the same to float rounding.
"""
from __future__ import annotations

import copy
import time
from collections import Counter
from statistics import median
from typing import Any

import torch
from torch import nn


def fold_batchnorm(model: nn.Module) -> int:
    """Fold every BatchNorm2d whose input is a Conv2d used only there; returns how many were folded.

    A module that cannot be traced as a whole (data-dependent control flow) is folded child by child.
    Only for inference: the running statistics are baked into the weights, so the model is put in
    eval mode.
    """
    model.eval()
    try:
        graph = torch.fx.symbolic_trace(model).graph
    except Exception:  # noqa: BLE001 - untraceable here; its children may trace
        return sum(fold_batchnorm(child) for child in model.children())
    modules = dict(model.named_modules())
    calls = Counter(node.target for node in graph.nodes if node.op == "call_module")
    folded = 0
    for node in graph.nodes:
        bn = modules.get(node.target) if node.op == "call_module" else None
        if not isinstance(bn, nn.BatchNorm2d) or calls[node.target] != 1 or not bn.track_running_stats:
            continue
        source = node.args[0]
        conv = modules.get(source.target) if isinstance(source, torch.fx.Node) and source.op == "call_module" else None
        if not isinstance(conv, nn.Conv2d) or calls[source.target] != 1 or len(source.users) != 1:
            continue
        _fold_into(conv, bn)
        _replace_module(model, node.target, nn.Identity())
        folded += 1
    return folded


def prepare_for_inference(model: nn.Module) -> int:
    """Fold the BatchNorms (eval mode, `fold_batchnorm`) and put the weights in channels-last format;
    returns how many BatchNorms were folded. Only for inference."""
    folded = fold_batchnorm(model)
    model.to(memory_format=torch.channels_last)
    return folded


@torch.no_grad()
def _fold_into(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> None:
    scale = torch.rsqrt(bn.running_var + bn.eps)
    if bn.affine:
        scale = scale * bn.weight
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    shift = bn.bias if bn.affine else torch.zeros_like(bn.running_mean)
    conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
    conv.bias = nn.Parameter((bias - bn.running_mean) * scale + shift)


def _replace_module(model: nn.Module, dotted: str, new: nn.Module) -> None:
    parent_name, _, child = dotted.rpartition(".")
    setattr(model.get_submodule(parent_name) if parent_name else model, child, new)


def inference_gain(model: nn.Module, example: Any, runs: int = 7) -> dict[str, float]:
    """Median forward time [ms] of `model` as given (unfolded, NCHW), of a folded copy, and of a copy
    prepared as the pipelines run it (folded, channels-last), timed alternately on the same input
    after one warm-up round, side by side in one run."""
    folded, deployed = copy.deepcopy(model), copy.deepcopy(model)
    fold_batchnorm(folded)
    layers = prepare_for_inference(deployed)
    times: dict[str, list[float]] = {"deployed": [], "folded": [], "unfolded": []}
    with torch.inference_mode():
        for k in range(runs + 1):
            for name, net in (("deployed", deployed), ("folded", folded), ("unfolded", model.eval())):
                start = time.perf_counter()
                net(example)
                if k:
                    times[name].append((time.perf_counter() - start) * 1e3)
    return {"runs": runs, "layers_folded": layers, **{f"{name}_ms": median(v) for name, v in times.items()}}


def describe_gain(gain: dict[str, float]) -> str:
    return (f"network as the pipeline runs it (BatchNorm folded in {gain['layers_folded']} layers, channels-last) "
            f"{gain['deployed_ms']:.1f} ms; folded only {gain['folded_ms']:.1f} ms; "
            f"unfolded {gain['unfolded_ms']:.1f} ms: folded / deployed {gain['folded_ms'] / gain['deployed_ms']:.2f}, unfolded / deployed "
            f"{gain['unfolded_ms'] / gain['deployed_ms']:.2f} (median of {gain['runs']} alternating runs)")
