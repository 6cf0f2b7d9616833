"""Ball detection in one frame: the classic detector (no model) or an ONNX YOLO export.

Entry point: ``make_detector(config, size).detect(frame, roi=None) -> [Detection]`` (``detectors``).
"""

from worker.pipeline.detect.detectors import (
    BallDetector,
    ClassicBallDetector,
    OnnxBallDetector,
    make_detector,
)

__all__ = ["BallDetector", "ClassicBallDetector", "OnnxBallDetector", "make_detector"]
