"""What the 3D fit fits: the detected free-flight observations of a flight, and the fit's error.

``free_flight`` picks the detected (not predicted) centres from the release's first free-flight sample
on; ``FitError`` is what every fit raises when a flight cannot be fitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from worker.pipeline.errors import PipelineError
from worker.pipeline.types import Flight, Release

MIN_POINTS = 5


class FitError(PipelineError, ValueError):
    """A flight cannot be fitted (too few free-flight observations, ball behind the camera...).

    A PipelineError (code ``fit_failed``) so the analysis skips the flight with a warning.
    """

    code = "fit_failed"


@dataclass(frozen=True)
class Observations:
    """Free-flight observations of one flight, in the order of the track."""

    frames: np.ndarray    # int (N,)
    times: np.ndarray     # (N,) s
    uv: np.ndarray        # (N, 2) px, distorted
    r: np.ndarray         # (N,) px, NaN when unknown
    index: np.ndarray     # int (N,) indices into flight.observations


def free_flight(flight: Flight, release: Release) -> Observations:
    """The detected (not predicted) observations from the release's first free-flight sample on."""
    rows = []
    for i, o in enumerate(flight.observations):
        if i < release.first_flight_index or o.source != "detected":
            continue
        if not (math.isfinite(o.u) and math.isfinite(o.v)):
            continue
        rows.append((i, o))
    if len(rows) < MIN_POINTS:
        raise FitError(f"only {len(rows)} detected free-flight observations; at least {MIN_POINTS} "
                       "are needed to fit a flight")
    return Observations(frames=np.array([o.frame for _, o in rows], dtype=np.int64),
                        times=np.array([o.time_s for _, o in rows], dtype=np.float64),
                        uv=np.array([[o.u, o.v] for _, o in rows], dtype=np.float64),
                        r=np.array([o.radius_px if o.radius_px is not None else np.nan for _, o in rows],
                                   dtype=np.float64),
                        index=np.array([i for i, _ in rows], dtype=np.int64))
