"""The inference back-ends and devices by name, and which back-ends are installed (imports no torch)."""
from __future__ import annotations

import importlib.util

BACKENDS = ("torch", "onnxruntime", "openvino")
DEVICES = ("cpu", "cuda")


def installed_backends() -> list[str]:
    return ["torch"] + [b for b in BACKENDS[1:] if importlib.util.find_spec(b) is not None]
