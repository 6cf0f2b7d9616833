"""Train ReleaseRelationNet on clip files (see ``dataset``) and export it to ONNX.

Split by clip (``val_fraction`` of the clips, never frames of one clip on both sides), binary
cross-entropy on the per-pair label (0 before the true release frame, 1 from it), Adam, random
horizontal flips (all four patches together: a left-handed or mirrored view). Validation figures:
per-pair loss and accuracy, and the score-step rule's release frame error per shot with the inference
window placed around a candidate that is off by -3..+3 frames (the kinematic candidate's spread).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from worker.pipeline.release import net as rn

from .dataset import ClipSamples, load_clips, split_by_clip
from .release_net_torch import ReleaseRelationNet, export_onnx

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 6
    seed: int = 0
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.2
    width: int = 16
    threads: int = 2
    max_seconds: float | None = None   # stop after the epoch that crosses this wall time


def _stack(clips: list[ClipSamples]) -> tuple[np.ndarray, np.ndarray]:
    if not clips:
        return np.zeros((0, 4, rn.PATCH_PX, rn.PATCH_PX, 3), np.uint8), np.zeros(0, np.float32)
    return np.concatenate([c.patches for c in clips]), np.concatenate([c.labels for c in clips])


def _predict(model: ReleaseRelationNet, patches: np.ndarray, batch: int = 256) -> np.ndarray:
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(patches), batch):
            out.append(model(torch.from_numpy(rn.to_input(patches[i:i + batch]))).numpy().reshape(-1))
    return np.concatenate(out) if out else np.zeros(0)


def shots_of(clip: ClipSamples) -> list[np.ndarray]:
    """Sample indices of each shot in a clip (a shot's offsets increase; a new shot starts lower)."""
    starts = [0] + [i for i in range(1, len(clip.offsets)) if clip.offsets[i] <= clip.offsets[i - 1]]
    ends = starts[1:] + [len(clip.offsets)]
    return [np.arange(a, b) for a, b in zip(starts, ends, strict=True)]


def step_rule_errors(clips: list[ClipSamples], scores_by_clip: list[np.ndarray],
                     candidate_offsets: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)) -> dict:
    """The score-step rule on validation shots: frame error for windows around shifted candidates."""
    errs, sure, push = [], [], []
    for clip, s in zip(clips, scores_by_clip, strict=True):
        for idx in shots_of(clip):
            offs = clip.offsets[idx]
            for c in candidate_offsets:
                sel = (offs >= c - rn.WINDOW_BEFORE) & (offs <= c + rn.WINDOW_AFTER)
                res = rn.score_step(offs[sel], s[idx][sel])
                if res.frame is None:
                    continue
                errs.append(res.frame)  # offsets are relative to the true release frame
                sure.append(res.sure)
                push.append(str(clip.push[idx[0]]))
    e = np.abs(np.asarray(errs, dtype=np.float64))
    sure_a, push_a = np.asarray(sure, dtype=bool), np.asarray(push)

    def summary(mask: np.ndarray) -> dict:
        if not np.any(mask):
            return {"n": 0}
        m = e[mask]
        return {"n": int(m.size), "mean_abs_frames": round(float(m.mean()), 3),
                "median_abs_frames": float(np.median(m)), "worst_frames": float(m.max()),
                "exact": round(float(np.mean(m == 0)), 3), "within_1": round(float(np.mean(m <= 1)), 3)}

    all_mask = np.ones(e.size, dtype=bool)
    return {"all": summary(all_mask), "sure": summary(sure_a), "sure_rate": round(float(np.mean(sure_a)), 3)
            if sure_a.size else 0.0, "fade_sure": summary(sure_a & (push_a == "fade")),
            "abrupt_sure": summary(sure_a & (push_a == "abrupt"))}


def train(data_dir: str | Path, out_path: str | Path, config: TrainConfig = TrainConfig(),
          progress: Callable[[float, str], None] | None = None) -> dict:
    """Train on every clip file under ``data_dir``, export the model to ``out_path`` (ONNX).

    Returns:
        The training report (also written next to the model as ``<out>.json``): config, clip and
        sample counts, per-epoch losses, validation figures.

    Raises:
        ValueError: no clip files under ``data_dir``.
    """
    t_start = time.perf_counter()
    torch.manual_seed(config.seed)
    torch.set_num_threads(max(1, config.threads))
    rng = np.random.default_rng(config.seed)
    clips = load_clips(data_dir)
    if not clips:
        raise ValueError(f"no training clips (*.npz) under {data_dir}")
    train_clips, val_clips = split_by_clip(clips, config.val_fraction, rng)
    x_tr, y_tr = _stack(train_clips)
    x_va, y_va = _stack(val_clips)
    log.info("%d train clips (%d pairs), %d validation clips (%d pairs)", len(train_clips), len(x_tr),
             len(val_clips), len(x_va))
    model = ReleaseRelationNet(width=config.width)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = max(1, math.ceil(len(x_tr) / config.batch))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=config.epochs * steps_per_epoch)
    lossf = nn.BCEWithLogitsLoss()
    history = []
    for epoch in range(config.epochs):
        model.train()
        order = rng.permutation(len(x_tr))
        total, n = 0.0, 0
        for b in range(steps_per_epoch):
            idx = order[b * config.batch:(b + 1) * config.batch]
            if idx.size < 2:  # batch norm needs two samples
                continue
            p = x_tr[idx]
            flip = rng.random(idx.size) < 0.5
            p = np.where(flip[:, None, None, None, None], p[:, :, :, ::-1, :], p)
            xb = torch.from_numpy(rn.to_input(p))
            yb = torch.from_numpy(y_tr[idx].reshape(-1, 1))
            opt.zero_grad()
            loss = lossf(model.logits(xb), yb)
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * idx.size
            n += idx.size
            if progress:
                progress((epoch + (b + 1) / steps_per_epoch) / config.epochs, f"epoch {epoch + 1}")
        entry = {"epoch": epoch + 1, "train_loss": round(total / max(n, 1), 4)}
        if len(x_va):
            s = _predict(model, x_va)
            eps = 1e-6
            entry["val_loss"] = round(float(-np.mean(y_va * np.log(s + eps) + (1 - y_va) * np.log(1 - s + eps))), 4)
            entry["val_accuracy"] = round(float(np.mean((s >= 0.5) == (y_va >= 0.5))), 4)
        entry["elapsed_s"] = round(time.perf_counter() - t_start, 1)
        history.append(entry)
        log.info("epoch %s", entry)
        if config.max_seconds is not None and time.perf_counter() - t_start > config.max_seconds:
            break
    model.eval()
    out = export_onnx(model, out_path)
    report: dict = {"schema": "monoshot.release-net-train/1", "config": config.__dict__,
                    "clips": {"train": len(train_clips), "validation": len(val_clips)},
                    "pairs": {"train": int(len(x_tr)), "validation": int(len(x_va))},
                    "validation_clips": [c.clip for c in val_clips], "history": history,
                    "parameters": int(sum(p.numel() for p in model.parameters())),
                    "model_bytes": out.stat().st_size, "train_seconds": round(time.perf_counter() - t_start, 1)}
    if val_clips:
        # The exported ONNX model is what the engine runs: measure that one.
        net = rn.ReleaseNet(out)
        scores = [net.scores(rn.to_input(c.patches)) for c in val_clips]
        report["validation"] = step_rule_errors(val_clips, scores)
        s_all = np.concatenate(scores)
        report["validation"]["pair_accuracy"] = round(float(np.mean((s_all >= 0.5) == (y_va >= 0.5))), 4)
    Path(str(out) + ".json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report
