"""The shot decision: which fitted flights are reported as shots (docs/engine.md, shot decision).

A flight is a shot only when its reprojection fit is ballistic, its speed is plausible, it leaves
upward from above the knees and rises to the rim's height when the calibration names the rim, it does not start at
the ring moving away from it (:func:`starts_at_ring`), its start is not a bounce (:func:`bounce_reason`) and it does not overlap another shot's track (:func:`drop_overlapping`); every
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
#: A hand lets a shot go above the knees (an underhand free throw leaves at hip height, about
#: 0.9 m; a jump shot at 2-3 m): a flight whose fitted start is lower than this left the floor (a
#: bounce up from the ground, often after a rebound), whatever its speed. The margin covers a weak
#: calibration's height error (0.2-0.3 m on the real clips). Judged only where the calibration names
#: the rim, so that the floor is the plane y = 0 of a court.
MIN_RELEASE_HEIGHT_M = 0.6
#: A ball whose flight starts this close to the ring (horizontally, metres from the rim centre, and
#: no lower than ``AT_RING_BELOW_M`` under it) came off the ring or the board, unless it leaves
#: toward the ring from below ``AT_RING_ABOVE_M`` over it: a layup is let go 0.5-1 m from the rim
#: centre, below the ring, moving at it at 2-3 m/s; a ball off the ring leaves from above it (the
#: two real rebounds fitted 0.2 and 0.7 m from the rim centre, 0.17 and 0.37 m above it, one of
#: them moving across the ring). A tip-in above the ring is lost to this rule.
AT_RING_M = 1.0
AT_RING_BELOW_M = 0.5
AT_RING_ABOVE_M = 0.1
#: horizontal speed (m/s) toward the ring below which a flight starting at it is not let go toward it
_TOWARD_RING_MPS = 1.0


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
    height = (shot.get("release") or {}).get("height_m")
    if rim_height_m is not None and height is not None and math.isfinite(height) \
            and height < MIN_RELEASE_HEIGHT_M:
        return (f"it starts {height:.2f} m above the floor (a ball bounced up from the ground, not released "
                "by a hand)")
    apex = shot.get("apex_height_m")
    if rim_height_m is not None and apex is not None and math.isfinite(apex) \
            and apex < rim_height_m - APEX_BELOW_RIM_M:
        return (f"it peaks at {apex:.2f} m, {rim_height_m - apex:.2f} m below the rim (a dribble, a toss or a "
                "bounce, not a shot)")
    return None


def starts_at_ring(shot: dict[str, Any], rim: Sequence[float] | np.ndarray | None) -> str | None:
    """Why a fitted flight is a ball coming off the ring or the board (None: it is not).

    Args:
        shot: the shot's document (``release.position_m`` and ``velocity_mps``, court metres, y up).
        rim: the rim centre (x, y, z) in the calibration's frame, or None (not judged).
    """
    rel = shot.get("release") or {}
    p, vel = rel.get("position_m"), rel.get("velocity_mps")
    if rim is None or p is None or vel is None or any(c is None for c in (*p, *vel)):
        return None
    p0, v0, c = np.asarray(p, float), np.asarray(vel, float), np.asarray(rim, float)
    to_rim = np.array([c[0] - p0[0], c[2] - p0[2]])
    dist = float(np.linalg.norm(to_rim))
    if dist > AT_RING_M or p0[1] < c[1] - AT_RING_BELOW_M:
        return None
    v_h = np.array([v0[0], v0[2]])
    toward = float(v_h @ to_rim) / dist if dist > 1e-6 else 0.0
    above = p0[1] - c[1]
    if toward >= _TOWARD_RING_MPS and above <= AT_RING_ABOVE_M:
        return None  # a layup: let go next to the ring, below it, moving at it
    how = "above it" if above > AT_RING_ABOVE_M else ("moving away from it" if toward < 0 else "not moving at it")
    return (f"it starts {dist:.2f} m from the rim centre, {above:+.2f} m from its height, {how} (a ball off "
            "the ring or the board, not a shot)")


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
