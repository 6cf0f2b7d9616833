"""The shot decision: which fitted flights are reported as shots (docs/engine.md, shot decision).

A flight is a shot only when its reprojection fit is ballistic, its speed is plausible, it leaves
upward, it rises to the rim's height when the calibration names the rim, its start is not a bounce
(:func:`bounce_reason`) and it does not overlap another shot's track (:func:`drop_overlapping`); every
dropped flight gives a warning.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from worker.pipeline.types import Flight, Observation, Release

# A fitted flight is kept as a shot only when it is physically plausible: basketball shots leave the
# hand at 2 to 15 m/s; a fit whose residual is far above the detector's noise is not a free flight.
_MIN_SPEED_MPS = 1.5
_MAX_SPEED_MPS = 16.0
#: the largest RMS reprojection residual of a free flight (px); also what a join may leave
MAX_RMSE_PX = 6.0
# A shot leaves the hand upward (set shots 45-58 deg, line drives above 25): a fitted "release" pointing
# at the floor is a ball falling off the rim or the board.
_MIN_ELEVATION_DEG = 10.0
#: A shot is aimed at a ring 3.05 m up and enters it from above: a ball whose fitted flight peaks
#: this far below the rim's height is a dribble, a toss, a pass or a ball bounced up from the floor.
#: The margin covers a weak calibration's height error (the apex of a shot that just reaches the
#: ring; on the real clips, shots peak 0.6-2 m above the rim, tosses and bounces 0.8-1.6 m below).
APEX_BELOW_RIM_M = 0.5


def plausible(shot: dict[str, Any], rim_height_m: float | None = None) -> str | None:
    """None when the fitted flight looks like a shot, else the reason it was dropped.

    Args:
        shot: the shot's document (speed, elevation, fit residual, apex height).
        rim_height_m: the rim centre's height in the calibration's frame (None: no rim named, the
            apex is not judged).
    """
    speed = shot.get("speed_mps")
    rmse = shot.get("fit", {}).get("rmse_px")
    if speed is None or not math.isfinite(speed):
        return "the fit did not converge"
    if not _MIN_SPEED_MPS <= speed <= _MAX_SPEED_MPS:
        return f"implausible release speed {speed:.1f} m/s"
    elevation = shot.get("elevation_deg")
    if elevation is not None and elevation < _MIN_ELEVATION_DEG:
        return f"it leaves at {elevation:.0f} deg (falling, not shot upward)"
    if rmse is not None and rmse > MAX_RMSE_PX:
        return f"the flight is not ballistic (fit residual {rmse:.1f} px)"
    apex = shot.get("apex_height_m")
    if rim_height_m is not None and apex is not None and math.isfinite(apex) \
            and apex < rim_height_m - APEX_BELOW_RIM_M:
        return (f"it peaks at {apex:.2f} m, {rim_height_m - apex:.2f} m below the rim (a dribble, a toss or a "
                "bounce, not a shot)")
    return None


def _image_velocity(obs: Sequence[Observation]) -> np.ndarray | None:
    """Mean image velocity (px/frame, (2,)) over a few detected observations, None when too few."""
    det = [o for o in obs if o.source == "detected"]
    if len(det) < 2 or det[-1].frame == det[0].frame:
        return None
    return np.array([det[-1].u - det[0].u, det[-1].v - det[0].v]) / float(det[-1].frame - det[0].frame)


def bounce_reason(flight: Flight, rel: Release) -> str | None:
    """Why the change point looks like a bounce (rim, board, floor) rather than a hand's release.

    A hand lets go of the ball with the velocity it gave it: position AND velocity are continuous at a
    release, and just before it the ball already moves the way it flies (docs/physics.md, P13: the hand's push).
    A bounce reverses the velocity in one frame. So the image velocity over the last frames before the
    change point must point within 60 deg of the velocity just after it; a track that starts at the
    release (the clip begins at the set point) has nothing to compare and passes.
    """
    i = rel.first_flight_index
    # the first free-flight observation (the release frame itself may be one nobody measured)
    f0 = flight.observations[min(i, len(flight.observations) - 1)].frame
    before = [o for o in flight.observations[max(0, i - 4):i] if f0 - o.frame <= 5]
    after = list(flight.observations[i:i + 4])
    v_pre, v_post = _image_velocity(before), _image_velocity(after)
    if v_pre is None or v_post is None:
        return None
    n_pre, n_post = float(np.linalg.norm(v_pre)), float(np.linalg.norm(v_post))
    if n_pre < 0.25 * n_post:   # the ball was nearly still in the hands: a release from rest
        return None
    cos = float(v_pre @ v_post) / (n_pre * n_post)
    if cos < 0.5:
        return f"the ball's direction changes by {np.degrees(np.arccos(np.clip(cos, -1, 1))):.0f} deg " \
               "at its start (a bounce, not a release)"
    return None


def drop_overlapping(shots: list[dict[str, Any]], warnings: list[str]) -> list[dict[str, Any]]:
    """One ball is not carried and flown twice at once: of shots whose tracks (hand phase and flight)
    overlap in time keep the one fitted on more points (a track split by one bad detection, or tracked
    twice, otherwise counts twice). A shot's joined later part is not its track: the next shot's hand
    phase may overlap its descent."""
    def span(s: dict[str, Any]) -> tuple[int, int]:
        frames = [o["frame"] for o in s["observations"] if not o.get("joined")] or [s["release"]["frame"]]
        return min(frames), max(frames)

    kept: list[dict[str, Any]] = []
    for shot in sorted(shots, key=lambda s: -s["fit"].get("n_points", 0)):
        a0, a1 = span(shot)
        clash = next((k for k in kept if a0 <= span(k)[1] and span(k)[0] <= a1), None)
        if clash is None:
            kept.append(shot)
        else:
            warnings.append(f"flight released at frame {shot['release']['frame']} overlaps the shot released "
                            f"at frame {clash['release']['frame']}: kept once")
    return sorted(kept, key=lambda s: s["release"]["frame"])
