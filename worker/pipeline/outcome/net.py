"""The net: how much of it moves from one frame to the next.

A ball that goes through the ring drags the net with it and leaves it swinging; one that drops
beside, in front of or behind the net leaves it nearly still (docs/outcome.md, "The net"). The net's
region is below the ring inside its width (ring units: |x| < ``NET_HALF_WIDTH``, from just below the
ring's lower edge down ``NET_LENGTH`` ring half-widths); the ball itself (its sightings, 1.5 radii)
and the replicated border of a stabilised frame are left out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from worker.pipeline.outcome.model import BallTrack, RimEllipse

NET_HALF_WIDTH = 0.85
NET_TOP = 0.1
NET_LENGTH = 1.3
#: a pixel of the net moves when a channel changes by more than this between frames (0..255)
CHANGE_THRESHOLD = 20


def net_region(rim: RimEllipse, width: int, height: int) -> np.ndarray:
    """bool (H, W): the net's part of the image (work pixels of ``rim``)."""
    yy, xx = np.mgrid[0:height, 0:width]
    x, y = rim.normalised(xx.ravel().astype(np.float64), yy.ravel().astype(np.float64))
    k = rim.aspect
    m = (np.abs(x) < NET_HALF_WIDTH) & (y > k + NET_TOP) & (y < k + NET_TOP + NET_LENGTH)
    return np.asarray(m.reshape(height, width))


def net_motion(frames: Sequence[np.ndarray], rim: RimEllipse, track: BallTrack, frame_indices: Sequence[int],
               boxes: Sequence[tuple[int, int, int, int]] | None = None) -> np.ndarray:
    """float64 (N,): per frame, the share of the net's pixels that changed since the previous
    frame (0 for the first frame; NaN where less than 15 % of the net is in view, the rest hidden by
    the ball or outside a stabilised frame)."""
    n = len(frames)
    out = np.zeros(n)
    if n < 2:
        return out
    h, w = frames[0].shape[:2]
    region = net_region(rim, w, h).astype(np.uint8)
    if not region.any():
        return out
    ball_at: dict[int, tuple[float, float, float]] = {
        int(f): (float(uv[0]), float(uv[1]), float(r)) for f, uv, r in zip(track.frames, track.uv, track.radius_px,
                                                                            strict=True)}
    ys, xs = np.nonzero(region)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    reg = region[y0:y1, x0:x1]
    prev = cv2.GaussianBlur(frames[0][y0:y1, x0:x1], (3, 3), 0)
    for t in range(1, n):
        cur = cv2.GaussianBlur(frames[t][y0:y1, x0:x1], (3, 3), 0)
        moved = (cv2.absdiff(cur, prev).max(axis=2) > CHANGE_THRESHOLD).astype(np.uint8)
        use = reg.copy()
        for fi in (int(frame_indices[t]), int(frame_indices[t - 1])):
            b = ball_at.get(fi)
            if b is not None:
                cv2.circle(use, (int(round(b[0] - x0)), int(round(b[1] - y0))), int(np.ceil(1.5 * b[2])), 0, -1)
        if boxes is not None:
            for bx in (boxes[t], boxes[t - 1]):
                keep = np.zeros_like(use)
                keep[max(0, bx[1] - y0):max(0, bx[3] - y0), max(0, bx[0] - x0):max(0, bx[2] - x0)] = 1
                use &= keep
        area = int(use.sum())
        out[t] = float((moved & use).sum()) / area if area >= 0.15 * reg.sum() else math.nan
        prev = cur
    return out
