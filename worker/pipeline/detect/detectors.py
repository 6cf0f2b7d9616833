"""Ball detection behind one interface: ``make_detector(config, image_size) -> BallDetector``.

Backends (each in its own module):
- ``classic`` (``classic.py``; the default, needs no model): for a FIXED camera. A background model
  on a downscaled frame finds what moves; an orange colour gate, a size range and the largest
  inscribed disk of each blob give candidates; each candidate is refined at full resolution in a
  small window to a sub-pixel centre and radius by locating the ball's edge along rays and fitting a
  circle robustly (a hand that touches the ball or motion blur only removes or bends a few rays).
  Static orange objects never move, so the background model hides them; a global lighting change is
  absorbed by a per-channel gain.
- ``onnx`` (``onnx_detector.py``): Ultralytics YOLOv8/YOLO11 detection exports on onnxruntime (CPU):
  input ``images`` [1, 3, H, W] float32 RGB 0..1 letterboxed with grey 114, output [1, 4 + nc, N]
  (cx, cy, w, h, class scores) -> confidence threshold -> NMS -> class filter (``config.ball_class``).

Both accept ``roi=(x0, y0, x1, y1)`` (pixels, x1/y1 exclusive) to search only a window, which is how
the tracker keeps the cost per frame small (see track.py). Every detection is in full-frame pixels.
The circle fits the classic detector refines with are in ``circle.py``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from worker.pipeline.detect.classic import ClassicBallDetector
from worker.pipeline.detect.onnx_detector import OnnxBallDetector
from worker.pipeline.detect.roi import Roi
from worker.pipeline.errors import ModelError
from worker.pipeline.types import Detection, PipelineConfig


class BallDetector(Protocol):
    """What the tracker needs from a detector."""

    #: True when ``detect`` with ``roi=None`` must run regularly (it updates a background model).
    needs_full_frames: bool

    def detect(self, frame_bgr: np.ndarray, roi: Roi | None = None) -> list[Detection]:
        """Ball candidates, best first. ``frame_bgr``: uint8 (H, W, 3); ``roi``: x0, y0, x1, y1 pixels."""
        ...


def make_detector(config: PipelineConfig, image_size: tuple[int, int]) -> BallDetector:
    """The detector the config asks for.

    Args:
        config: ``detector`` (``classic`` | ``onnx``), ``ball_model``, ``ball_class``,
            ``conf_threshold``, ``nms_iou``.
        image_size: (width, height) of the frames, pixels.

    Raises:
        ModelError: the onnx backend without a model, a missing file or a wrong layout.
    """
    if config.detector == "onnx":
        if not config.ball_model:
            raise ModelError("the onnx detector needs a model: pass --ball-model PATH.onnx")
        return OnnxBallDetector(config.ball_model, ball_class=config.ball_class,
                                conf_threshold=config.conf_threshold, nms_iou=config.nms_iou)
    if config.detector != "classic":
        raise ModelError(f"unknown detector '{config.detector}': use 'classic' or 'onnx'")
    return ClassicBallDetector(image_size)
