"""The outcome stage's value types (frozen dataclasses; units in names, pixels unless stated).

Image coordinates follow worker/pipeline/types.py (u right, v down, pixels of the frame the caller
passed in). A "work" image is the same frame downscaled by ``scale`` (``u_work = u * scale``); every
value type here is in FULL-frame pixels unless its docstring says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

OutcomeResult = Literal["make", "miss", "unknown"]
OutcomeKind = Literal["swish", "rim-in", "rim-out", "board-in", "board-out", "airball"]

#: inner radius of a regulation ring (18 in diameter), metres
RIM_INNER_RADIUS_M = 0.4572 / 2
#: the ring's tube radius (a 5/8 in rod), metres
RIM_TUBE_RADIUS_M = 0.008
#: the ball's radius over the ring's inner radius: the size a ball at the ring's depth has in the
#: image, in ring half-widths (a size-7 ball, docs/physics.md)
BALL_TO_RING = 0.12 / RIM_INNER_RADIUS_M


@dataclass(frozen=True)
class RimEllipse:
    """The ring as the image shows it: an ellipse, major axis roughly horizontal.

    Attributes:
        cx, cy: centre, pixels.
        half_width_px: semi-axis along the image's horizontal (the ring's diameter seen across), pixels.
        half_height_px: semi-axis along the vertical (the ring's depth foreshortened), pixels.
        angle_deg: tilt of the major axis from the image's horizontal, degrees (positive: clockwise
            on screen, as OpenCV draws).
        score: how ring-like the found ellipse is, 0..1 (1 for a ring projected from a calibration).
        source: ``image`` (found in the frames), ``calibration`` (the projected rim) or ``given``.
    """

    cx: float
    cy: float
    half_width_px: float
    half_height_px: float
    angle_deg: float = 0.0
    score: float = 1.0
    source: str = "given"

    def scaled(self, factor: float) -> RimEllipse:
        """The same ellipse in an image scaled by ``factor`` (work <-> full frame)."""
        return replace(self, cx=self.cx * factor, cy=self.cy * factor, half_width_px=self.half_width_px * factor,
                       half_height_px=self.half_height_px * factor)

    def shifted(self, du: float, dv: float) -> RimEllipse:
        return replace(self, cx=self.cx + du, cy=self.cy + dv)

    def normalised(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points in ring units: x across the ring (-1..1 at its ends), y down from its centre in
        ring half-widths (both axes in half-widths, so the image's aspect is kept). The tilt is
        removed first."""
        a = math.radians(self.angle_deg)
        du, dv = np.asarray(u, dtype=np.float64) - self.cx, np.asarray(v, dtype=np.float64) - self.cy
        x = math.cos(a) * du + math.sin(a) * dv
        y = -math.sin(a) * du + math.cos(a) * dv
        return x / self.half_width_px, y / self.half_width_px

    @property
    def aspect(self) -> float:
        """half-height / half-width (0: the camera at the ring's height, 1: right below it)."""
        return self.half_height_px / self.half_width_px

    def as_dict(self) -> dict[str, float | str]:
        return {"cx": self.cx, "cy": self.cy, "half_width_px": self.half_width_px,
                "half_height_px": self.half_height_px, "angle_deg": self.angle_deg, "score": self.score,
                "source": self.source}


@dataclass(frozen=True)
class BallTrack:
    """The ball near the ring, one row per frame where it was seen (full-frame pixels).

    ``frames`` int64 (N,), ``times_s`` (N,), ``uv`` (N, 2), ``radius_px`` (N,), ``score`` (N,) in 0..1;
    frames increase. ``source``: ``motion`` (this stage's own finder) or ``observations``.
    """

    frames: np.ndarray
    times_s: np.ndarray
    uv: np.ndarray
    radius_px: np.ndarray
    score: np.ndarray
    source: str = "motion"

    @property
    def size(self) -> int:
        return int(self.frames.size)

    @staticmethod
    def empty(source: str = "motion") -> BallTrack:
        z = np.zeros(0)
        return BallTrack(np.zeros(0, dtype=np.int64), z, np.zeros((0, 2)), z, z, source)


@dataclass(frozen=True)
class Outcome:
    """Make or miss, and how it was decided.

    Attributes:
        result: ``make``, ``miss`` or ``unknown`` (the camera cannot tell: never a guess).
        kind: ``swish``, ``rim-in``, ``rim-out``, ``board-in``, ``board-out``, ``airball``, or None when
            the result is unknown or the kind cannot be told.
        confidence: 0..1, how sure the evidence makes it (0 for unknown).
        frames: the frames that decided it (entry above the ring, contact, the first sighting
            below it, or the frames a flight crosses the rim plane), increasing.
        method: ``image``, ``flight`` or ``flight+image``.
        reason: one line a coach can read (why this result, or why unknown).
        evidence: the measured figures behind it (names in docs/outcome.md), for reports and tests.
    """

    result: OutcomeResult
    kind: OutcomeKind | None
    confidence: float
    frames: tuple[int, ...]
    method: str
    reason: str
    evidence: dict[str, float] | None = None

    def as_dict(self) -> dict[str, object]:
        """The result document's ``shots[].outcome``: {result, kind, confidence, frames, method, reason}."""
        return {"result": self.result, "kind": self.kind, "confidence": round(float(self.confidence), 3),
                "frames": [int(f) for f in self.frames], "method": self.method, "reason": self.reason}


def unknown(reason: str, method: str = "image", frames: tuple[int, ...] = (),
            evidence: dict[str, float] | None = None) -> Outcome:
    """An undecided outcome (confidence 0)."""
    return Outcome("unknown", None, 0.0, frames, method, reason, evidence)
