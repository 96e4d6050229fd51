"""PINet training pieces: grid targets from polylines, the published losses, resumable checkpoints."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from perception_nodes.lanes.groundtruth import densify, lane_targets
from perception_nodes.training.train_pinet import embedding_losses, pinet_losses

torch.set_num_threads(1)
W = {"exist": 1.0, "nonexist": 1.0, "offset": 1.0, "alpha": 1.0, "beta": 1.0, "k1": 1.0}


def test_densify_spacing():
    pts = densify(np.array([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0]]), 2.0)
    assert len(pts) == 11 and np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 2.0)


def test_lane_targets_mark_cells_offsets_and_ids():
    vertical = np.array([[20.0, 63.0], [20.0, 0.0]])         # x = 20 -> column 2, offset 0.5
    slanted = np.array([[40.0, 63.0], [63.0, 40.0]])         # 45 degrees: every crossed cell
    conf, off, ids = lane_targets([vertical, slanted], (64, 64))
    assert conf.shape == (8, 8) and off.shape == (2, 8, 8)
    assert conf[:, 2].tolist() == [1.0] * 8 and np.allclose(off[0, :, 2], 0.5)
    assert set(ids[:, 2].tolist()) == {1}
    assert set(np.unique(ids[conf > 0])) == {1, 2}
    rows, cols = np.nonzero(ids == 2)
    assert cols.min() == 5 and cols.max() == 7 and rows.min() == 5
    assert np.all((off >= 0) & (off < 1))
    off_image = np.array([[-5.0, 10.0], [-1.0, 10.0]])     # outside the input: nothing marked
    assert lane_targets([off_image], (64, 64))[0].sum() == 0


def test_losses_vanish_for_a_perfect_prediction():
    conf, off, ids = lane_targets([np.array([[10.0, 63.0], [10.0, 0.0]]), np.array([[50.0, 63.0], [50.0, 0.0]])],
                                  (64, 64))
    conf_t, off_t, ids_t = (torch.from_numpy(a)[None] for a in (conf, off, ids))
    inst = torch.zeros(1, 4, 8, 8)
    inst[0, 0][ids_t[0] == 2] = 2.0                          # lanes 2 apart: push loss 0 with K1 = 1
    perfect = [[conf_t[:, None].clone(), off_t.clone(), inst]]
    losses = pinet_losses(perfect, conf_t, off_t, ids_t, W)
    assert float(losses["total"]) == pytest.approx(0.0, abs=1e-6)
    wrong = [[torch.zeros(1, 1, 8, 8), torch.zeros(1, 2, 8, 8), torch.zeros(1, 4, 8, 8)]]
    bad = pinet_losses(wrong, conf_t, off_t, ids_t, W)
    assert float(bad["exist"]) == pytest.approx(1.0) and float(bad["nonexist"]) == 0.0
    assert float(bad["push"]) == pytest.approx(1.0) and float(bad["pull"]) == 0.0
    assert float(bad["offset"]) == pytest.approx(float((off_t[:, 0][conf_t > 0] ** 2).mean()
                                                       + (off_t[:, 1][conf_t > 0] ** 2).mean()))


def test_pull_loss_pulls_one_lane_together_with_gradient():
    ids = torch.tensor([[[1, 1, 0, 2]]])
    inst = torch.tensor([[[[0.0, 1.0, 5.0, 0.0]]]], requires_grad=True)  # 1 x 1 x 1 x 4
    pull, push = embedding_losses(inst, ids, k1=1.0)
    # same-lane pairs (incl. self): (0,0),(0,1),(1,0),(1,1),(3,3): distances 0,1,1,0,0 -> 2/5
    assert float(pull.detach()) == pytest.approx(2 / 5)
    # different lanes: (0,3),(3,0) d=0 -> 1 each; (1,3),(3,1) d=1 -> 0 -> mean 0.5
    assert float(push.detach()) == pytest.approx(0.5)
    (pull + push).backward()
    assert inst.grad is not None and float(inst.grad[0, 0, 0, 2]) == 0.0  # background cell: no loss


def test_training_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    pytest.importorskip("perception_nodes.synth")
    from perception_nodes.training import train_pinet

    args = ["--out", str(tmp_path), "--n-blocks", "1", "--width", "16", "--input-h", "128", "--input-w", "128",
            "--render-w", "160", "--render-h", "90", "--render-per-step", "1", "--batch", "2", "--pool-init", "2", "--ckpt-every", "2"]
    assert train_pinet.main(args + ["--max-steps", "2"]) == 0
    first = torch.load(tmp_path / "last.pt", weights_only=False)
    assert first["step"] == 2 and first["next_seed"] == 4
    assert train_pinet.main(args + ["--max-steps", "3"]) == 0
    second = torch.load(tmp_path / "last.pt", weights_only=False)
    assert second["step"] == 3 and second["next_seed"] == 7  # resumed: pool refilled, then one more scene
    with pytest.raises(ValueError, match="was trained with"):
        train_pinet.main([a if a != "16" else "24" for a in args] + ["--max-steps", "4"])
    with pytest.raises(ValueError, match="was trained without --wide-world"):
        train_pinet.main(args + ["--max-steps", "4", "--wide-world"])


def test_a_new_run_starts_from_exported_weights_and_keeps_their_history(tmp_path):
    pytest.importorskip("perception_nodes.synth")
    from perception_nodes.training import train_pinet

    args = ["--n-blocks", "1", "--width", "16", "--input-h", "128", "--input-w", "128", "--render-w", "160",
            "--render-h", "90", "--render-per-step", "1", "--batch", "2", "--pool-init", "2", "--lr", "0"]
    first, second = tmp_path / "first", tmp_path / "second"
    assert train_pinet.main(args + ["--out", str(first), "--max-steps", "2", "--export", str(tmp_path / "w.pt")]) == 0
    exported = torch.load(tmp_path / "w.pt", weights_only=True)
    assert train_pinet.main(args + ["--out", str(second), "--max-steps", "1", "--init-weights", str(tmp_path / "w.pt"),
                                    "--export", str(tmp_path / "w2.pt")]) == 0
    continued = torch.load(second / "last.pt", weights_only=False)
    assert continued["meta"]["init"]["step"] == 2 and continued["meta"]["init"]["from"] == "w.pt"
    # lr 0: the weights are the exported ones, only BatchNorm running statistics moved
    key = next(k for k in exported["state_dict"] if k.endswith(".weight"))
    assert torch.equal(continued["state_dict"][key].half(), exported["state_dict"][key])
    assert torch.load(tmp_path / "w2.pt", weights_only=True)["meta"]["init"]["step"] == 2
    with pytest.raises(ValueError, match="was trained with"):
        train_pinet.main([a if a != "16" else "24" for a in args]
                         + ["--out", str(tmp_path / "third"), "--max-steps", "1", "--init-weights", str(tmp_path / "w.pt")])
