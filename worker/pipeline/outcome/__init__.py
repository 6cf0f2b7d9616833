"""Make or miss: from the 3D flight and from what the video shows at the ring (docs/outcome.md).

Entry points:

- ``decide_clip(path, rim=None, observations=None, start=0, stop=None) -> ClipOutcome``
  (``clip``): the image decider on a video file (decoded by the engine's reader), no calibration
  needed; ``analyse_frames(frames, frame_indices, times_s, ...)`` the same on decoded frames.
- ``decide_image(track, rim, ...) -> Outcome`` (``image``): the decision from the ball's sightings
  and the ring's ellipse; ``find_rim`` / ``rim_from_pose`` (``rim``), ``find_ball`` /
  ``track_from_observations`` (``ball``) make them.
- ``decide_flight(times_s, positions_m, RimGeometry(...)) -> Outcome`` (``flight``): the decision
  from a fitted 3D flight (``sample_state`` samples a ``ShotFit``'s state).
- ``combine(image, flight) -> Outcome`` (``combine``): one outcome from both.

``Outcome.as_dict()`` is the result document's ``shots[].outcome``.
"""

from worker.pipeline.outcome.ball import find_ball, track_from_observations
from worker.pipeline.outcome.clip import ClipOutcome, analyse_frames, decide_clip
from worker.pipeline.outcome.combine import combine
from worker.pipeline.outcome.flight import (
    Board,
    FlightCrossing,
    RimGeometry,
    decide_flight,
    flight_crossing,
    sample_callable,
    sample_state,
)
from worker.pipeline.outcome.image import ImageParams, decide_image
from worker.pipeline.outcome.model import (
    RIM_INNER_RADIUS_M,
    BallTrack,
    Outcome,
    OutcomeKind,
    OutcomeResult,
    RimEllipse,
)
from worker.pipeline.outcome.rim import find_rim, rim_from_pose

__all__ = [
    "RIM_INNER_RADIUS_M", "BallTrack", "Board", "ClipOutcome", "FlightCrossing", "ImageParams", "Outcome",
    "OutcomeKind", "OutcomeResult", "RimEllipse", "RimGeometry", "analyse_frames", "combine", "decide_clip",
    "decide_flight", "decide_image", "find_ball", "find_rim", "flight_crossing", "rim_from_pose",
    "sample_callable", "sample_state", "track_from_observations",
]
