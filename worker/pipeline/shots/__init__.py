"""From a fitted flight to a reported shot: the join of its later part and the shot decision.

Entry points: ``join_later_observations`` and ``JoinParams`` (``join``: a later run of another track
that the fitted flight predicts is added and the flight refitted); ``plausible``, ``bounce_reason`` and
``drop_overlapping`` (``decide``: which flights are shots); ``fit_flight`` (``flight_fit``: the 3D fit
of one flight, as both use it). See docs/engine.md.
"""

from worker.pipeline.shots.decide import bounce_reason, drop_overlapping, plausible
from worker.pipeline.shots.flight_fit import fit_flight
from worker.pipeline.shots.join import JoinParams, join_later_observations, position_only

__all__ = ["JoinParams", "bounce_reason", "drop_overlapping", "fit_flight", "join_later_observations",
           "plausible", "position_only"]
