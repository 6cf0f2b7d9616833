"""``monoshot train-release --data DIR --out model.onnx [--epochs N --seed S]``: train ReleaseRelationNet.

DIR holds clip files (``*.npz``, see ``worker/train/dataset.py``) and/or a ``labels.json`` written by
``monoshot export-release-labels`` (its patches are cut into ``DIR/coach/`` first). ``--synthetic N``
renders N random synthetic scenes into ``DIR/synthetic/`` first (the default model's data recipe:
``--synthetic 160 --seed 0``). Needs the ``train`` extra (PyTorch CPU): ``pip install .[train]``.
The validation figures are printed and written next to the model (``model.onnx.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="training data folder (clip .npz files, labels.json)")
    parser.add_argument("--out", required=True, help="the ONNX model to write")
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--val-fraction", type=float, default=0.2)
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for PyTorch")
    parser.add_argument("--max-seconds", type=float, default=None, help="stop after the epoch crossing this time")
    parser.add_argument("--synthetic", type=int, default=0, metavar="N",
                        help="first render N synthetic scenes (2 shots each) into DATA/synthetic")
    parser.add_argument("--size", default=None, help="fixed size WxH of the synthetic scenes (default: a mix)")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from worker.commands import UsageError
    from worker.commands._progress import ProgressBar

    try:
        import torch  # noqa: F401
    except ModuleNotFoundError as exc:
        raise UsageError("training needs PyTorch: pip install '.[train]' (torch==2.13.0, CPU)") from exc
    from worker.train import dataset
    from worker.train.train import TrainConfig, train

    if args.epochs < 1:
        raise UsageError("--epochs must be at least 1")
    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    size = None
    if args.size:
        try:
            w, h = (int(x) for x in args.size.lower().split("x"))
        except ValueError as exc:
            raise UsageError(f"--size must be WxH, got {args.size!r}") from exc
        size = (w, h)
    if args.synthetic > 0:
        with ProgressBar("render", disable=True if args.no_progress else None) as bar:
            dataset.build_synthetic_set(data / "synthetic", args.synthetic, seed=args.seed, size=size,
                                        progress=lambda d, t: bar(d / t, f"scene {d}/{t}"))
    if (data / "labels.json").is_file():
        import numpy as np

        dataset.build_label_set(data, data / "coach", np.random.default_rng(args.seed))
    cfg = TrainConfig(epochs=args.epochs, seed=args.seed, batch=args.batch, lr=args.lr,
                      val_fraction=args.val_fraction, threads=args.threads, max_seconds=args.max_seconds)
    try:
        with ProgressBar("train", disable=True if args.no_progress else None) as bar:
            report = train(data, args.out, cfg, progress=bar)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    print(json.dumps({"model": str(args.out), "model_bytes": report["model_bytes"], "clips": report["clips"],
                      "last_epoch": report["history"][-1], "validation": report.get("validation")}, indent=1))
    return 0
