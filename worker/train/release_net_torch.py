"""ReleaseRelationNet in PyTorch (training only; the engine runs the ONNX export on onnxruntime).

Architecture (the study's Section 4.4.2):

- two convolutional branches, hand and ball (separate weights by default; ``shared=True`` ties them),
  each over a frame pair stacked as channels, (x_t, x_t-1): 6 x 96 x 96;
- per branch four blocks of conv, ReLU, max-pool (not after the last), batch norm, then global average
  pooling to a 128-d feature;
- concatenation (256), a relation MLP (256 -> 128 -> 1) and a sigmoid: the release score of the pair,
  the probability that the ball has left the hand by frame t.

Input: float32 (N, 12, 96, 96) from ``worker.pipeline.release_net.to_input``; output (N, 1) in [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from worker.pipeline.release.net import IN_CHANNELS, INPUT_NAME, OUTPUT_NAME, PATCH_PX

FEATURE_DIM = 128


def _block(cin: int, cout: int, kernel: int, stride: int, pool: bool) -> list[nn.Module]:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2), nn.ReLU(inplace=True)]
    if pool:
        layers.append(nn.MaxPool2d(2))
    layers.append(nn.BatchNorm2d(cout))
    return layers


class Branch(nn.Module):
    """conv/ReLU/max-pool/batch-norm blocks and global average pooling: (N, 6, 96, 96) -> (N, 128)."""

    def __init__(self, in_channels: int = 6, width: int = 16, feature_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        w = width
        self.body = nn.Sequential(
            *_block(in_channels, w, 5, 2, True),      # 96 -> 48 -> 24
            *_block(w, 2 * w, 3, 1, True),            # 24 -> 12
            *_block(2 * w, 4 * w, 3, 1, True),        # 12 -> 6
            *_block(4 * w, feature_dim, 3, 1, False),  # 6
            nn.AdaptiveAvgPool2d(1), nn.Flatten())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class ReleaseRelationNet(nn.Module):
    """Hand and ball branches, concatenation, relation MLP, sigmoid score per frame pair."""

    def __init__(self, width: int = 16, shared: bool = False, dropout: float = 0.2) -> None:
        super().__init__()
        self.hand = Branch(6, width)
        self.ball = self.hand if shared else Branch(6, width)
        self.relation = nn.Sequential(nn.Linear(2 * FEATURE_DIM, 128), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                      nn.Linear(128, 1))

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 12, 96, 96) -> (N, 1) pre-sigmoid scores (training uses these with BCE-with-logits)."""
        return self.relation(torch.cat([self.hand(x[:, :6]), self.ball(x[:, 6:])], dim=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(x))


def export_onnx(model: ReleaseRelationNet, path: str | Path, opset: int = 17) -> Path:
    """Write ``model`` (eval mode) as ONNX: input ``pairs`` [N, 12, 96, 96], output ``score`` [N, 1].

    The TorchScript-based exporter is used (``dynamo=False``): it needs no extra package and gives a
    plain opset-17 graph with a dynamic batch axis.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval()
    dummy = torch.zeros(2, IN_CHANNELS, PATCH_PX, PATCH_PX)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with torch.no_grad():
        torch.onnx.export(model, (dummy,), str(tmp), input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                          dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                          opset_version=opset, dynamo=False)
    tmp.replace(path)
    return path
