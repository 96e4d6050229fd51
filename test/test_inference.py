"""Inference back-ends: each network's outputs on ONNX Runtime / OpenVINO equal torch's; the export cache
is reused, rebuilt when damaged or stale, and `auto` measures once."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from perception_nodes.inference import backends, cache
from perception_nodes.inference.backends import Backend, BackendError, network_runner
from perception_nodes.inference.names import installed_backends
from perception_nodes.models.pinet import PINet
from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig
from perception_nodes.models.yolov5 import YOLOv5

EXPORTED = ["onnxruntime", "openvino"]


@pytest.fixture(autouse=True)
def own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("ROADSENSE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def needs(backend: str) -> None:
    if backend not in installed_backends():
        pytest.skip(f"{backend} is not installed (onnxruntime: requirements/pins.txt; openvino: optional, "
                    "requirements/openvino.txt)")


def seeded(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Random but non-trivial weights (BatchNorm statistics included), in eval mode."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if t.is_floating_point():
                if name.endswith("running_var"):
                    t.copy_(torch.rand(t.shape, generator=g) + 0.5)
                else:
                    t.copy_(torch.randn(t.shape, generator=g) * 0.1)
    return model.eval()


def assert_same(got: tuple[torch.Tensor, ...], want: tuple[torch.Tensor, ...], rel: float) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.shape == w.shape
        span = float(w.max() - w.min()) or 1.0
        assert float((g - w).abs().max()) <= rel * span, f"max diff {(g - w).abs().max()} over a range of {span}"


NETWORKS = {
    # name: (model, select, example input, dynamic_hw, other input)
    "yolov5": (lambda: YOLOv5(nc=4, size="n"), lambda out: (out[0],), (1, 3, 128, 192), True, (1, 3, 96, 256)),
    "sgdepth": (lambda: SGDepth(SGDepthConfig.slim(8)), lambda out: (out["disp_0"], out["segmentation_logits_0"]),
                (1, 3, 64, 96), False, (2, 3, 64, 96)),
    "pinet": (lambda: PINet(n_blocks=2, width=16), lambda out: out[0][-1], (1, 3, 128, 256), False, (1, 3, 128, 256)),
}


@pytest.mark.parametrize("backend", EXPORTED)
@pytest.mark.parametrize("name", NETWORKS)
def test_exported_outputs_equal_torch(name: str, backend: str) -> None:
    needs(backend)
    make, select, shape, dynamic, other = NETWORKS[name]
    model = seeded(make())
    reference = network_runner(model, name, select, torch.zeros(shape), Backend("torch"))
    runner = network_runner(model, name, select, torch.zeros(shape), Backend(backend), dynamic_hw=dynamic)
    assert runner.backend == backend
    for x_shape in (shape, other):  # the export's size, and another batch / size where it is free
        x = torch.rand(x_shape, generator=torch.Generator().manual_seed(1))
        assert_same(runner(x), reference(x), rel=1e-4)


def small_yolo() -> tuple[torch.nn.Module, object]:
    return seeded(YOLOv5(nc=2, size="n")), lambda out: (out[0],)


def counting_exports(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    made: list[Path] = []
    real = backends.export_onnx

    def export(net, example, dynamic_hw, path):  # noqa: ANN001
        made.append(Path(path))
        real(net, example, dynamic_hw, path)

    monkeypatch.setattr(backends, "export_onnx", export)
    return made


def entries(cache_root: Path) -> list[Path]:
    return sorted((cache_root / "onnx").glob("*.onnx"))


def test_cache_is_reused_and_keyed_by_weights_and_size(own_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    needs("onnxruntime")
    made = counting_exports(monkeypatch)
    model, select = small_yolo()
    example = torch.zeros(1, 3, 64, 64)
    network_runner(model, "yolov5", select, example, Backend("onnxruntime"))
    network_runner(model, "yolov5", select, example, Backend("onnxruntime"))
    assert len(made) == 1 and len(entries(own_cache)) == 1
    meta = json.loads(entries(own_cache)[0].with_suffix(".json").read_text())
    assert meta["sha256"] == cache.file_sha256(entries(own_cache)[0])
    assert meta["key"]["input"] == [3, 64, 64] and meta["key"]["backend"] == "onnxruntime"
    network_runner(model, "yolov5", select, torch.zeros(1, 3, 64, 96), Backend("onnxruntime"))  # another size
    with torch.no_grad():
        next(model.parameters()).add_(1.0)  # other weights: a new entry, whose outputs follow the new weights
    runner = network_runner(model, "yolov5", select, example, Backend("onnxruntime"))
    assert len(made) == 3 and len(entries(own_cache)) == 3
    x = torch.rand(1, 3, 64, 64)
    assert_same(runner(x), network_runner(model, "yolov5", select, example, Backend("torch"))(x), rel=1e-4)


@pytest.mark.parametrize("damage", ["truncated", "no sidecar", "garbage with a matching sidecar"])
def test_damaged_entry_is_rebuilt_with_a_log_line(own_cache: Path, monkeypatch: pytest.MonkeyPatch,
                                                  caplog: pytest.LogCaptureFixture, damage: str) -> None:
    needs("onnxruntime")
    model, select = small_yolo()
    example = torch.rand(1, 3, 64, 64)
    want = network_runner(model, "yolov5", select, example, Backend("onnxruntime"))(example)
    (entry,) = entries(own_cache)
    if damage == "truncated":
        entry.write_bytes(entry.read_bytes()[:1000])
    elif damage == "no sidecar":
        entry.with_suffix(".json").unlink()
    else:
        entry.write_bytes(b"not an onnx file")
        meta = json.loads(entry.with_suffix(".json").read_text())
        entry.with_suffix(".json").write_text(json.dumps({**meta, "sha256": cache.file_sha256(entry)}))
    made = counting_exports(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="roadsense.inference"):
        runner = network_runner(model, "yolov5", select, example, Backend("onnxruntime"))
    assert len(made) == 1
    assert any(str(entry) in r.getMessage() and "again" in r.getMessage() for r in caplog.records), caplog.text
    assert_same(runner(example), want, rel=1e-6)
    assert cache.entry_problem(entry) is None


def test_auto_measures_once_and_records_the_figures(own_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    needs("onnxruntime")
    model, select = small_yolo()
    example = torch.zeros(1, 3, 64, 64)
    runner = network_runner(model, "yolov5", select, example, Backend("auto"))
    (record,) = (own_cache / "auto").glob("yolov5-*.json")
    figures = json.loads(record.read_text())
    assert set(figures["ms"]) == set(installed_backends())
    assert figures["chosen"] == min(figures["ms"], key=figures["ms"].get) == runner.backend

    def no_measuring(*args, **kwargs):  # noqa: ANN002, ANN003
        raise AssertionError("auto measured again although a measurement is recorded")

    monkeypatch.setattr(backends, "measure", no_measuring)
    assert network_runner(model, "yolov5", select, example, Backend("auto")).backend == runner.backend
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    with pytest.raises(AssertionError, match="measured again"):  # other weights: measured anew
        network_runner(model, "yolov5", select, example, Backend("auto"))


def test_measure_alternates_backends() -> None:
    calls: list[str] = []

    class Fake:
        def __init__(self, name: str) -> None:
            self.backend = name

        def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
            calls.append(self.backend)
            return (x,)

    ms = backends.measure({"a": Fake("a"), "b": Fake("b")}, torch.zeros(1), rounds=3)
    assert calls == ["a", "b"] + ["a", "b"] * 3 and set(ms) == {"a", "b"}


def test_clear_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    model, select = small_yolo()
    example = torch.zeros(1, 3, 64, 64)
    with pytest.raises(BackendError, match="backend 'tensorrt': expected one of torch, onnxruntime, openvino"):
        network_runner(model, "yolov5", select, example, Backend("tensorrt"))
    with pytest.raises(BackendError, match="device 'tpu'"):
        network_runner(model, "yolov5", select, example, Backend("torch", "tpu"))
    monkeypatch.setattr(backends, "installed_backends", lambda: ["torch"])
    with pytest.raises(BackendError, match="backend openvino is not installed"):
        network_runner(model, "yolov5", select, example, Backend("openvino"))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(BackendError, match="device cuda: torch sees no CUDA GPU"):
        network_runner(model, "yolov5", select, example, Backend("torch", "cuda"))
    assert backends.resolve_device("auto") == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")
def test_cuda_outputs_equal_cpu() -> None:
    model, select = small_yolo()
    x = torch.rand(1, 3, 64, 64)
    want = network_runner(model, "yolov5", select, x, Backend("torch"))(x)
    assert_same(network_runner(model, "yolov5", select, x, Backend("torch", "cuda"))(x), want, rel=1e-3)


def test_backend_from_node_parameters() -> None:
    from perception_nodes.params.schema import load_defaults

    for node in ("detection_node", "sgdepth_node", "lane_node"):
        p = load_defaults(node)
        assert Backend.from_params(p) == Backend(p["backend"], p["device"], p["threads"])
    assert Backend.from_params({}) == Backend()


# -- the bundled networks through their pipelines ------------------------------------------------------
@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    from perception_nodes.synth.drive import render_scene

    return render_scene(2_500_003).image


@pytest.mark.parametrize("backend", EXPORTED)
def test_bundled_detector_same_boxes(frame: np.ndarray, backend: str) -> None:
    needs(backend)
    from perception_nodes.detection.detector import pipeline_from_params
    from perception_nodes.params.schema import load_defaults

    p = {**load_defaults("detection_node"), "input_width": 640, "input_height": 384}
    want = pipeline_from_params(p)[0](frame)
    got = pipeline_from_params({**p, "backend": backend})[0](frame)
    assert len(want) > 3 and got.labels == want.labels
    np.testing.assert_allclose(got.boxes, want.boxes, atol=0.05)
    np.testing.assert_allclose(got.scores, want.scores, atol=1e-4)
    np.testing.assert_array_equal(got.light_states, want.light_states)


@pytest.mark.parametrize("backend", EXPORTED)
def test_bundled_depth_and_lanes_same(frame: np.ndarray, backend: str) -> None:
    needs(backend)
    from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline, pipeline_config
    from perception_nodes.lanes.pipeline import lane_detector
    from perception_nodes.params.schema import load_defaults

    depth_p, lane_p = load_defaults("sgdepth_node"), load_defaults("lane_node")
    want = DepthSegPipeline.from_weights(DEFAULT_WEIGHTS, pipeline_config(depth_p))(frame)
    got = DepthSegPipeline.from_weights(DEFAULT_WEIGHTS, pipeline_config({**depth_p, "backend": backend}))(frame)
    np.testing.assert_allclose(got.rel_depth, want.rel_depth, rtol=2e-3)
    assert (got.class_ids != want.class_ids).mean() < 1e-3
    assert got.scale_factor == pytest.approx(want.scale_factor, rel=1e-3)
    lanes_want = lane_detector(lane_p).detect(frame, want.class_ids)
    lanes_got = lane_detector({**lane_p, "backend": backend}).detect(frame, want.class_ids)
    assert len(lanes_want.lines) >= 2 and len(lanes_got.lines) == len(lanes_want.lines)
    for g, w in zip(lanes_got.lines, lanes_want.lines):
        assert g.points.shape == w.points.shape and np.abs(g.points - w.points).max() < 0.5
