"""Inference preparation: BatchNorm folding (same outputs, BNs gone, shared or untraceable parts handled)
and channels-last weights (same outputs)."""
from __future__ import annotations

import copy

import torch
from torch import nn

from perception_nodes.models.fold_bn import fold_batchnorm, prepare_for_inference


def _trained_like(model: nn.Module) -> nn.Module:
    """Random running statistics and affine parameters, as a trained network has."""
    g = torch.Generator().manual_seed(0)
    for module in model.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.running_mean.copy_(torch.randn(module.num_features, generator=g))
            module.running_var.copy_(torch.rand(module.num_features, generator=g) + 0.5)
            module.weight.data.copy_(torch.randn(module.num_features, generator=g))
            module.bias.data.copy_(torch.randn(module.num_features, generator=g))
    return model.eval()


def _count_bn(model: nn.Module) -> int:
    return sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())


def _assert_same_outputs(a, b, atol: float) -> None:
    if isinstance(a, dict):
        for key in a:
            _assert_same_outputs(a[key], b[key], atol)
    elif isinstance(a, (list, tuple)):
        for x, y in zip(a, b):
            _assert_same_outputs(x, y, atol)
    elif isinstance(a, torch.Tensor):
        torch.testing.assert_close(a, b, atol=atol, rtol=1e-4)


def test_yolov5_and_sgdepth_fold_to_the_same_outputs() -> None:
    from perception_nodes.models.sgdepth import SGDepth, SGDepthConfig
    from perception_nodes.models.yolov5 import YOLOv5

    torch.manual_seed(0)
    for model, x in ((YOLOv5(nc=3, size="n", width_multiple=0.125), torch.rand(1, 3, 64, 96)),
                     (SGDepth(SGDepthConfig.slim(16)), torch.rand(1, 3, 64, 96))):
        model = _trained_like(model)
        folded = copy.deepcopy(model)
        count = fold_batchnorm(folded)
        assert count > 0 and _count_bn(folded) == _count_bn(model) - count
        with torch.inference_mode():
            _assert_same_outputs(model(x), folded(x), atol=1e-4)


def test_every_bundled_network_prepared_for_inference_is_channels_last_with_the_same_outputs() -> None:
    """The pipelines' networks as they run them: each conv weight NHWC, outputs as the plain network's."""
    from perception_nodes.detection.lights import load_classifier
    from perception_nodes.detection.detector import load_yolov5
    from perception_nodes.models.pinet import build_from_checkpoint
    from perception_nodes.models.sgdepth import load_sgdepth
    from perception_nodes.paths import WEIGHTS_DIR

    x = torch.rand(2, 3, 128, 256, generator=torch.Generator().manual_seed(0))
    networks = {"yolov5": load_yolov5(WEIGHTS_DIR / "yolov5_synth.pt")[0],
                "sgdepth": load_sgdepth(WEIGHTS_DIR / "sgdepth_synth.pt")[0],
                "pinet": build_from_checkpoint(str(WEIGHTS_DIR / "pinet_synth.pt"), None)[0],
                "regnety": load_classifier()}
    for name, model in networks.items():
        model = model.float().eval()
        prepared = copy.deepcopy(model)
        assert prepare_for_inference(prepared) > 0, name
        convs = [m.weight for m in prepared.modules() if isinstance(m, nn.Conv2d) and m.weight.shape[2:] != (1, 1)]
        assert convs and all(w.is_contiguous(memory_format=torch.channels_last) for w in convs), name
        with torch.inference_mode():
            _assert_same_outputs(model(x), prepared(x), atol=2e-3)


def test_untraceable_model_is_folded_child_by_child_and_shared_conv_is_left() -> None:
    class Branchy(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.block = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU())
            self.shared = nn.Conv2d(4, 4, 1)
            self.bn_a, self.bn_b = nn.BatchNorm2d(4), nn.BatchNorm2d(4)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            y = self.block(x)
            if y.mean() > 0:  # data-dependent: the whole model cannot be traced
                y = y + 1
            return self.bn_a(self.shared(y)) + self.bn_b(self.shared(y))

    model = _trained_like(Branchy())
    folded = copy.deepcopy(model)
    assert fold_batchnorm(folded) == 1  # block's BN only; the shared conv feeds two BNs
    assert isinstance(folded.block[1], nn.Identity) and isinstance(folded.bn_a, nn.BatchNorm2d)
    x = torch.rand(2, 3, 8, 8)
    with torch.inference_mode():
        torch.testing.assert_close(model(x), folded(x), atol=1e-5, rtol=1e-4)


def test_inference_gain_times_three_networks_and_leaves_the_model_as_it_was() -> None:
    from perception_nodes.models.fold_bn import describe_gain, inference_gain

    model = _trained_like(nn.Sequential(nn.Conv2d(3, 8, 3), nn.BatchNorm2d(8), nn.ReLU()))
    gain = inference_gain(model, torch.rand(1, 3, 16, 16), runs=3)
    assert gain["layers_folded"] == 1 and min(gain["deployed_ms"], gain["folded_ms"], gain["unfolded_ms"]) > 0
    assert isinstance(model[1], nn.BatchNorm2d)  # the caller's model is timed as it is
    assert model[0].weight.is_contiguous()
    assert "folded / deployed" in describe_gain(gain) and "unfolded / deployed" in describe_gain(gain)
