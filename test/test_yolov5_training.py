"""YOLOv5 training loss: anchor matching (ratio 4.0, neighbour cells), CIoU, a learning step."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from perception_nodes.models.yolov5 import YOLOv5
from perception_nodes.training.train_detector import YoloLoss, bbox_ciou, frame_targets

torch.set_num_threads(1)


def _preds(model: YOLOv5, hw: tuple[int, int]) -> list[torch.Tensor]:
    model.train()
    return model(torch.zeros(1, 3, *hw))


def test_build_targets_anchor_ratio_and_neighbours() -> None:
    model = YOLOv5(nc=2, width_multiple=0.125)
    hw = (128, 128)
    loss = YoloLoss(model, hw)
    preds = _preds(model, hw)
    # one box 16x16 px centred at (36, 44) px: P3 grid (16x16 cells) centre (4.5, 5.5) -> frac 0.5,0.5
    # shift to (4.25, 5.25) so both fractions < 0.5: own cell + left + up neighbours
    t = torch.tensor([[0, 1, 4.25 * 8 / 128, 5.25 * 8 / 128, 16 / 128, 16 / 128]])
    tcls, tbox, indices, anchors = loss.build_targets(preds, t)
    b, a, gj, gi = indices[0]
    # P3 anchors (grid units) 1.25x1.625, 2x3.75, 4.125x2.875 vs target 2x2: ratios all < 4
    assert sorted(set(a.tolist())) == [0, 1, 2]
    cells = sorted(set(zip(gi.tolist(), gj.tolist())))
    assert cells == [(3, 5), (4, 4), (4, 5)]
    assert len(b) == 9 and set(tcls[0].tolist()) == {1}
    # the regression target is the offset from the assigned cell: in (-0.5, 1.5)
    assert (tbox[0][:, :2] > -0.5).all() and (tbox[0][:, :2] < 1.5).all()
    # P5 (stride 32): target 0.5x0.5 grid vs anchors >= 3.6 -> ratio > 4 everywhere: no match
    assert len(indices[2][0]) == 0


def test_ciou_identity_and_disjoint() -> None:
    box = torch.tensor([[5.0, 5.0, 2.0, 4.0]])
    assert bbox_ciou(box, box).item() == pytest.approx(1.0, abs=1e-5)
    far = torch.tensor([[50.0, 50.0, 2.0, 4.0]])
    assert bbox_ciou(box, far).item() < 0


def test_loss_decreases_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    model = YOLOv5(nc=3, width_multiple=0.125)
    hw = (96, 96)
    loss_fn = YoloLoss(model, hw)
    x = torch.rand(2, 3, *hw)
    t = torch.tensor([[0, 0, 0.3, 0.4, 0.2, 0.3], [1, 2, 0.6, 0.6, 0.1, 0.1]])
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    model.train()
    losses = []
    for _ in range(8):
        loss, parts = loss_fn(model(x), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        assert parts.shape == (3,) and math.isfinite(loss.item())
    assert losses[-1] < losses[0]


def test_frame_targets_filters_class_set_and_tiny_boxes() -> None:
    class Obj:
        def __init__(self, label: str, box: tuple) -> None:
            self.label, self.box = label, box

    objs = [Obj("vehicle", (0, 0, 10, 10)), Obj("stop", (5, 5, 20, 25)), Obj("pedestrian", (1, 1, 2, 2))]
    boxes, labels = frame_targets(objs, ("vehicle", "pedestrian", "traffic_light"))
    assert labels.tolist() == [0] and np.allclose(boxes, [[0, 0, 10, 10]])


def test_zoomed_samples_enlarge_a_small_object_and_keep_its_box_on_it() -> None:
    from perception_nodes.training.train_detector import ZOOM_SCALES, make_sample

    image = np.full((720, 1280, 3), 60, np.uint8)
    image[300:320, 700:708] = 250  # a small "pedestrian", 8x20 px
    boxes, labels = np.array([[700, 300, 708, 320]], np.float32), np.array([1])
    for seed in range(20):
        out, t = make_sample(image, boxes, labels, (256, 448), ("vehicle", "pedestrian"),
                             np.random.default_rng(seed), paste=False, zoom_share=1.0)
        assert out.shape == (256, 448, 3) and len(t) == 1 and t[0, 0] == 1
        cx, cy, w, h = t[0, 1:] * [448, 256, 448, 256]
        assert ZOOM_SCALES[0] - 0.05 <= h / 20 <= ZOOM_SCALES[1] + 0.05 and abs(w / 8 - h / 20) < 0.1
        ys, xs = np.nonzero(out[..., 0] > 155)  # the enlarged object's pixels (past the half-way grey)
        assert abs(xs.mean() + 0.5 - cx) < 1.0 and abs(ys.mean() + 0.5 - cy) < 1.0


def test_pasted_objects_drop_the_targets_they_hide() -> None:
    from perception_nodes.training.train_detector import _uncovered

    boxes = np.array([[10, 10, 20, 30], [100, 100, 140, 180], [50, 50, 60, 60]], np.float32)
    kept, labels = _uncovered(boxes, np.array([0, 1, 2]), np.array([5, 5, 25, 25], np.float32))
    assert labels.tolist() == [1, 2]      # 75 % of the first box is under the pasted sign
    kept, labels = _uncovered(boxes, np.array([0, 1, 2]), np.array([56, 50, 70, 70], np.float32))
    assert labels.tolist() == [0, 1, 2]   # 40 % hidden stays


# ----------------------------------------------------------------------------- runs: batches, devices, resume
TINY_RUN = ["--class-set", "objects", "--width", "0.125", "--input-w", "128", "--input-h", "96", "--batch", "2",
            "--train-scenes", "2", "--render-workers", "0", "--threads", "1", "--save-every-min", "100"]


@pytest.fixture(scope="module")
def frame_store(tmp_path_factory: pytest.TempPathFactory):
    from perception_nodes import classes
    from perception_nodes.training.train_detector import FrameStore

    store = FrameStore(tmp_path_factory.mktemp("frames"), classes.CLASS_SETS["objects"])
    for seed in (0, 1):
        store.render(seed)
    return store


def test_loader_workers_make_the_trainers_own_batches(frame_store) -> None:
    from perception_nodes.training.train_detector import batches

    args = (frame_store, [0, 1], 3, 5, (96, 128), 7)
    own = [next(it) for it in [batches(*args)] for _ in range(3)]
    loaded = batches(*args, workers=2)
    for images, targets in own:
        images_w, targets_w = next(loaded)
        assert images.shape == (3, 3, 96, 128) and torch.equal(images, images_w) and torch.equal(targets, targets_w)
    later = next(batches(frame_store, [0, 1], 3, 6, (96, 128), 7))  # batch of step 6 = the second one above
    assert torch.equal(later[0], own[1][0])


def test_the_training_bench_times_each_worker_count_in_turn(frame_store) -> None:
    from perception_nodes.training.train_detector import bench_training

    records = bench_training(frame_store, [0, 1], [0, 1], steps=2, rounds=2, warmup=1, batch=2, width=0.125,
                             input_hw=(96, 128))
    assert [(r["round"], r["loader_workers"]) for r in records] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    for r in records:
        assert 0 <= r["data_wait_ms_per_step"] <= r["ms_per_step"]
        assert r["crops_per_s"] == pytest.approx(2 * 1e3 / r["ms_per_step"])


def test_the_training_bench_refuses_bad_worker_counts(capsys) -> None:
    from perception_nodes.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "detector-training", "--loader-workers", "0,-1"])
    assert "expected comma-separated counts >= 0" in capsys.readouterr().err


def test_a_short_run_renders_its_frames_resumes_and_exports(tmp_path) -> None:
    from perception_nodes.detection.detector import load_yolov5
    from perception_nodes.training.train_detector import main

    out = tmp_path / "run"
    assert main(TINY_RUN + ["--out", str(out), "--steps", "2", "--amp"]) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["0.npz", "1.npz"]  # no render workers
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 2
    assert main(TINY_RUN + ["--out", str(out), "--steps", "3", "--loader-workers", "1",
                            "--export", str(tmp_path / "w.pt")]) == 0
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r.get("resumed")] == [2]
    model, weights = load_yolov5(tmp_path / "w.pt")
    assert weights["meta"]["train"]["steps"] == 3 and model.width_multiple == 0.125


def test_a_long_run_exports_a_usable_bundle_as_it_goes(tmp_path, monkeypatch) -> None:
    from perception_nodes.detection.detector import load_yolov5
    from perception_nodes.training import run_args
    from perception_nodes.training.train_detector import main

    out = tmp_path / "run"
    assert main(TINY_RUN + ["--out", str(out), "--steps", "3", "--save-every-min", "0", "--export-minutes", "1e-9",
                            "--export", str(tmp_path / "w.pt")]) == 0
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if "exported" in r][:2] == [1, 2]  # at the checkpoints, before the end
    assert load_yolov5(tmp_path / "w.pt")[1]["meta"]["train"]["steps"] == 3

    now = [0.0]
    monkeypatch.setattr(run_args.time, "monotonic", lambda: now[0])
    calls = []
    periodic = run_args.PeriodicExport(30.0, lambda: calls.append(now[0]))
    now[0] = 29 * 60.0
    assert not periodic.due()
    now[0] = 31 * 60.0
    assert periodic.due() and calls == [31 * 60.0]
    now[0] = 50 * 60.0
    assert not periodic.due()                          # 19 min since the last one
    assert not run_args.PeriodicExport(0.0, lambda: calls.append(-1)).due() and calls == [31 * 60.0]


def test_device_names() -> None:
    from perception_nodes.training.run_args import resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="only cpu and cuda"):
        resolve_device("meta")
    with pytest.raises(ValueError, match="not a device name"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            resolve_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU here (the loss on a GPU is checked where one is)")
def test_the_loss_on_the_gpu_equals_the_loss_on_the_cpu() -> None:
    torch.manual_seed(0)
    model = YOLOv5(nc=3, width_multiple=0.125).train()
    hw = (96, 96)
    x = torch.rand(2, 3, *hw)
    t = torch.tensor([[0, 0, 0.3, 0.4, 0.2, 0.3], [1, 2, 0.6, 0.6, 0.1, 0.1]])
    cpu_loss, cpu_parts = YoloLoss(model, hw)(model(x), t)
    gpu_model = model.cuda()
    gpu_loss, gpu_parts = YoloLoss(gpu_model, hw)(gpu_model(x.cuda()), t.cuda())
    assert gpu_loss.item() == pytest.approx(cpu_loss.item(), rel=1e-3)
    assert torch.allclose(gpu_parts.cpu(), cpu_parts, rtol=1e-3, atol=1e-5)
