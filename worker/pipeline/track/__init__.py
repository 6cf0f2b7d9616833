"""Tracking: detections -> observations (Kalman filter per ball) -> candidate flights.

Entry points: ``track_video`` and ``split_flights`` (``tracker``).
"""

from worker.pipeline.track.tracker import split_flights, track_video

__all__ = ["split_flights", "track_video"]
