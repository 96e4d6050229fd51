"""ONNX export of our YOLOv5 (fixed input shape, output = the decoded [1, N, 5+nc] tensor)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
from torch import nn

from perception_nodes.models.yolov5 import YOLOv5


class OnnxUnavailable(RuntimeError):
    """torch.onnx.export needs the `onnx` package, which is not installed."""


def onnx_available() -> bool:
    return importlib.util.find_spec("onnx") is not None


class _PredOnly(nn.Module):
    """Eval-mode wrapper returning only element 0 (pred) so the graph has one output."""

    def __init__(self, model: YOLOv5) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)[0]


def export_onnx(model: YOLOv5, path: str | Path, input_hw: tuple[int, int] = (384, 640),
                opset: int = 17) -> Path:
    """Write an ONNX file with input 'images' [1,3,H,W] and output 'pred' [1,N,5+nc]."""
    if not onnx_available():
        raise OnnxUnavailable("ONNX export needs the 'onnx' package (pip install onnx); it is not installed")
    path = Path(path)
    wrapper = _PredOnly(model.eval()).eval()
    dummy = torch.zeros(1, 3, *input_hw)
    torch.onnx.export(wrapper, (dummy,), str(path), input_names=["images"], output_names=["pred"],
                      opset_version=opset, dynamo=False)
    return path
