"""Ball detection in one frame: the classic detector (no model) or an ONNX YOLO export.

Entry point: ``make_detector(config, size).detect(frame, roi=None) -> [Detection]`` (``detectors``, with
the ``BallDetector`` protocol); the backends ``ClassicBallDetector`` / ``ClassicParams`` (``classic``) and
``OnnxBallDetector`` / ``letterbox`` (``onnx_detector``); the circle fits in ``circle``.
"""

from worker.pipeline.detect.classic import ClassicBallDetector, ClassicParams
from worker.pipeline.detect.detectors import BallDetector, make_detector
from worker.pipeline.detect.onnx_detector import OnnxBallDetector, letterbox

__all__ = ["BallDetector", "ClassicBallDetector", "ClassicParams", "OnnxBallDetector", "letterbox",
           "make_detector"]
