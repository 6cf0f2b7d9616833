"""ReleaseRelationNet in PyTorch: shapes, ONNX export agreeing with onnxruntime, end-to-end training."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from worker.pipeline.release import net as rn
from worker.train import dataset
from worker.train.release_net_torch import Branch, ReleaseRelationNet, export_onnx
from worker.train.train import TrainConfig, shots_of, step_rule_errors, train


def test_branch_and_network_shapes() -> None:
    torch.manual_seed(0)
    x = torch.randn(3, 12, 96, 96)
    b = Branch().eval()
    assert b(x[:, :6]).shape == (3, 128)
    net = ReleaseRelationNet().eval()
    with torch.no_grad():
        s = net(x)
    assert s.shape == (3, 1)
    assert torch.all((s >= 0) & (s <= 1))
    # the hand and ball branches see different halves: swapping them changes the score
    with torch.no_grad():
        swapped = net(torch.cat([x[:, 6:], x[:, :6]], dim=1))
    assert not torch.allclose(s, swapped)
    # layer recipe of the study: conv, ReLU, max-pool, batch norm; global average pooling
    kinds = [type(m).__name__ for m in b.body]
    assert kinds[:4] == ["Conv2d", "ReLU", "MaxPool2d", "BatchNorm2d"] and "AdaptiveAvgPool2d" in kinds


def test_shared_weights_option() -> None:
    shared = ReleaseRelationNet(shared=True)
    separate = ReleaseRelationNet(shared=False)
    assert shared.hand is shared.ball
    n_shared = sum(p.numel() for p in shared.parameters())
    n_sep = sum(p.numel() for p in separate.parameters())
    assert n_shared < n_sep


def test_onnx_export_agrees_with_torch_on_any_batch(tmp_path: Path) -> None:
    torch.manual_seed(1)
    net = ReleaseRelationNet()
    # make batch norm's running statistics non-trivial, as after training
    net.train()
    with torch.no_grad():
        for _ in range(3):
            net(torch.randn(8, 12, 96, 96) * 2 + 0.5)
    net.eval()
    path = export_onnx(net, tmp_path / "m.onnx")
    model = onnx.load(str(path))
    assert model.opset_import[0].version == 17
    ort_net = rn.ReleaseNet(path)
    rng = np.random.default_rng(2)
    for n in (1, 7):
        x = rn.to_input(rng.integers(0, 255, (n, 4, 96, 96, 3), dtype=np.uint8))
        with torch.no_grad():
            ref = net(torch.from_numpy(x)).numpy().reshape(-1)
        got = ort_net.scores(x)
        assert got.shape == (n,)
        assert np.max(np.abs(got - ref)) < 1e-4


def test_split_is_by_clip_and_shots_are_found() -> None:
    def clip(name: str) -> dataset.ClipSamples:
        offs = np.array(list(range(-3, 3)) * 2)
        return dataset.ClipSamples(name, np.zeros((12, 4, 96, 96, 3), np.uint8), (offs >= 0).astype(np.float32),
                                   offs, np.array(["fade"] * 12))
    clips = [clip(f"c{i}") for i in range(5)] + [clip("coach_v1#s0"), clip("coach_v1#s1")]
    tr, va = dataset.split_by_clip(clips, 0.4, np.random.default_rng(0))
    assert {c.clip for c in tr}.isdisjoint({c.clip for c in va})
    # two shots of one coach video stay on one side
    sides = {("v" if c in va else "t") for c in clips if c.clip.startswith("coach_v1")}
    assert len(sides) == 1
    assert [len(s) for s in shots_of(clips[0])] == [6, 6]
    # perfect scores: the step rule finds offset 0 exactly for every candidate shift it can see
    perfect = [(c.offsets >= 0).astype(np.float64) for c in clips[:2]]
    res = step_rule_errors(clips[:2], perfect, candidate_offsets=(0,))
    assert res["all"]["mean_abs_frames"] == 0.0 and res["sure_rate"] == 1.0


@pytest.mark.slow
def test_training_end_to_end_on_a_tiny_synthetic_set_under_a_minute(tmp_path: Path) -> None:
    t0 = time.perf_counter()
    files = dataset.build_synthetic_set(tmp_path / "data", 3, seed=5, size=(640, 360))
    assert len(files) >= 2, "the recipe must render most of its scenes"
    clips = dataset.load_clips(tmp_path / "data")
    c = clips[0]
    assert c.patches.shape[1:] == (4, 96, 96, 3) and c.patches.dtype == np.uint8
    # labels: 0 before the true release frame, 1 from it
    assert np.array_equal(c.labels, (c.offsets >= 0).astype(np.float32))
    report = train(tmp_path / "data", tmp_path / "m.onnx", TrainConfig(epochs=2, batch=32, val_fraction=0.34))
    elapsed = time.perf_counter() - t0
    assert (tmp_path / "m.onnx").is_file() and (tmp_path / "m.onnx.json").is_file()
    assert report["clips"]["validation"] >= 1 and report["clips"]["train"] >= 1
    assert len(report["history"]) == 2
    assert report["history"][-1]["train_loss"] < report["history"][0]["train_loss"] + 0.2
    assert "validation" in report and report["validation"]["all"]["n"] > 0
    net = rn.ReleaseNet(tmp_path / "m.onnx")
    s = net.scores(rn.to_input(c.patches[:4]))
    assert s.shape == (4,)
    assert elapsed < 60.0, f"tiny end-to-end training took {elapsed:.1f} s"
