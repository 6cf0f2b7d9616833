"""The search back from a new track: the frames before a ball's first detection searched again where
its motion carried back puts it.

A ball is often found only once it flies clear: a colourless one against the sky, a motion-blurred
one, one in the hands. The frames before its first detection hold the start of its flight and its
hand phase, which the release finder needs. The tracker keeps its last frames and, when a track is
confirmed, hands them here with the track's first observations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from worker.pipeline.detect.detectors import BallDetector
from worker.pipeline.types import Observation

Frame = tuple[int, float, np.ndarray]

#: observations of the track (its first) the motion is carried back from
_FIT_POINTS = 6


def search_back(track_obs: Sequence[Observation], frames: Iterable[Frame], detector: BallDetector,
                hints: bool, *, roi_radii: float = 2.0, max_misses: int = 2,
                taken: Callable[[int, float, float, float], bool] | None = None) -> list[Observation]:
    """Observations of the ball in the frames before ``track_obs`` begins, oldest first.

    The track's first detections, fitted by a quadratic in time per axis (a ball in free flight or
    carried smoothly; a line while fewer than 4), say where the ball was a frame earlier; the
    detector searches a window there with that prediction as its hint (the classic detector's
    relaxed colour and colourless paths measure a ball there that no full-frame scan would take),
    and a candidate of the track's size (within 30 %) near the prediction is taken. The fit is
    refreshed with each one, so the search follows the ball as far as it moves smoothly; it stops
    after ``max_misses`` frames in a row without it, at the first kept frame, or where another track
    already has a ball there (``taken``: the same ball followed before an impact or a loss is that
    track's, not a new one's). A missed frame
    between two found ones is bridged by the fit (``source="predicted"``, radius NaN), as in the
    forward pass.

    Args:
        track_obs: the track's observations so far, in frame order (at least 3 detected).
        frames: the kept (frame index, time s, BGR image), any order; those before the track are used.
        detector: the tracker's detector (a window call with a hint when ``hints``).
        hints: whether ``detector.detect`` takes ``hint=(u, v, r)``.
        roi_radii: half-size of the search window in ball radii, plus the prediction's reach.
        max_misses: consecutive frames without the ball that end the search.
        taken: (frame, u, v, r) -> whether another track has a ball there then.

    Returns:
        New observations (track id of ``track_obs``), oldest first; empty when nothing was found.
    """
    det = [o for o in track_obs if o.source == "detected"]
    if len(det) < 3:
        return []
    first_frame = track_obs[0].frame
    tid = track_obs[0].track_id
    earlier = sorted((f for f in frames if f[0] < first_frame), key=lambda f: -f[0])
    found: list[Observation] = []  # newest first
    misses: list[tuple[int, float]] = []
    r = float(np.median([o.radius_px for o in det]))
    for frame_idx, time_s, image in earlier:
        if len(misses) >= max_misses:
            break
        pts = (found[::-1] + det)[:_FIT_POINTS]
        pts = [o for o in pts if o.source == "detected"]
        t0 = pts[0].time_s
        t = np.array([o.time_s for o in pts]) - t0
        deg = 2 if len(pts) >= 4 else 1
        cu = np.polyfit(t, [o.u for o in pts], deg)
        cv = np.polyfit(t, [o.v for o in pts], deg)
        u, v = float(np.polyval(cu, time_s - t0)), float(np.polyval(cv, time_s - t0))
        # the prediction's reach grows with every frame it is carried over without a measurement
        reach = (len(misses) + 1) * 0.5 * r + 2.0
        half = roi_radii * r + reach + 4.0
        roi = (int(u - half), int(v - half), int(u + half) + 1, int(v + half) + 1)
        cands = detector.detect(image, roi, hint=(u, v, r)) if hints else detector.detect(image, roi)  # type: ignore[call-arg]
        near = [d for d in cands if 0.7 * r <= d.radius_px <= 1.4 * r and math.hypot(d.u - u, d.v - v) <= 0.6 * r + reach]
        if not near:
            misses.append((frame_idx, time_s))
            continue
        best = min(near, key=lambda d: math.hypot(d.u - u, d.v - v) - d.score)
        if taken is not None and taken(frame_idx, best.u, best.v, r):
            break
        for mf, mt in misses:  # a gap between found frames: bridged by the fit
            found.append(Observation(mf, mt, float(np.polyval(cu, mt - t0)), float(np.polyval(cv, mt - t0)),
                                     math.nan, "predicted", 0.0, tid))
        misses = []
        found.append(Observation(frame_idx, time_s, best.u, best.v, best.radius_px, "detected", best.score, tid))
    return found[::-1]
