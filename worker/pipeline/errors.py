"""Typed errors of the pure engine.

Every error a user can cause is a ``PipelineError`` with a stable ``code`` (the service maps codes to
job failure reasons and HTTP statuses in one table) and a one-line message that says what is wrong
and how to fix it. ``permanent`` errors must not be retried by the queue.
"""

from __future__ import annotations


class PipelineError(Exception):
    """Base class: a problem with the user's input or environment, not a bug."""

    code = "pipeline_error"
    permanent = True

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        return str(self)


class VideoError(PipelineError):
    """The video cannot be opened or decoded (``video_unreadable``)."""

    code = "video_unreadable"


class VideoTruncated(VideoError):
    """Fewer frames decoded than the container announced (``video_truncated``)."""

    code = "video_truncated"


class VideoLimitsExceeded(VideoError):
    """Declared size, duration or rate outside what the engine accepts (``video_limits``)."""

    code = "video_limits"


class CalibrationError(PipelineError):
    """The calibration file is malformed or cannot be solved (``calibration_invalid``)."""

    code = "calibration_invalid"


class HandednessError(CalibrationError):
    """The point set is left-handed (``calibration_left_handed``)."""

    code = "calibration_left_handed"


class ModelError(PipelineError):
    """A model file is missing or has the wrong layout (``model_invalid``)."""

    code = "model_invalid"


class SceneError(PipelineError):
    """A synthetic scene file is malformed (``scene_invalid``)."""

    code = "scene_invalid"


class TruthError(PipelineError):
    """A ground-truth or result file for validation is malformed (``truth_invalid``)."""

    code = "truth_invalid"


class ResultError(PipelineError):
    """A document is not a well-formed ``monoshot.result/1`` document (``result_invalid``)."""

    code = "result_invalid"
