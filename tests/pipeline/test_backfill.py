"""The search back from a new track (worker/pipeline/track/backfill.py) on drawn frames: a dull ball
the colour gate never passes, against a sky, measured back from its first three detections."""

from __future__ import annotations

import cv2
import numpy as np

from worker.pipeline.detect.classic import ClassicBallDetector
from worker.pipeline.track.backfill import search_back
from worker.pipeline.types import Observation

W, H, FPS, R = 640, 360, 30.0, 10.0
SKY = (235, 200, 160)        # BGR, light blue
BALL = (95, 70, 110)         # BGR, dull brown-purple (hue ~150, S ~90: outside the orange gate)


def _truth(k: int) -> tuple[float, float]:
    return 100.0 + 14.0 * k, 300.0 - 22.0 * k + 0.9 * k * k


def _frame(k: int | None) -> np.ndarray:
    img = np.empty((H, W, 3), np.uint8)
    img[:] = SKY
    img[300:, :] = (60, 90, 70)  # a dark strip of ground
    if k is not None:
        u, v = _truth(k)
        cv2.circle(img, (int(round(u * 16)), int(round(v * 16))), int(round(R * 16)), BALL, -1, cv2.LINE_AA, shift=4)
    return img


def test_the_ball_is_found_back_to_where_it_first_moved() -> None:
    frames = [(k, k / FPS, _frame(k)) for k in range(13)]
    det = ClassicBallDetector((W, H))
    det.radius_hint_px = R
    det.detect(_frame(None))
    track = [Observation(k, k / FPS, *_truth(k), R, "detected", 0.8, 7) for k in (10, 11, 12)]
    found = search_back(track, frames[:10], det, hints=True)
    frames_found = [o.frame for o in found]
    assert frames_found == sorted(frames_found) and frames_found[-1] == 9
    assert len([o for o in found if o.source == "detected"]) >= 7, frames_found
    for o in found:
        assert o.track_id == 7
        if o.source == "detected":
            u, v = _truth(o.frame)
            assert np.hypot(o.u - u, o.v - v) < 1.0 and abs(o.radius_px - R) < 1.0


def test_nothing_is_found_where_the_ball_was_not() -> None:
    # the ball appears at frame 10 (thrown in from outside the view): the earlier frames are empty
    frames = [(k, k / FPS, _frame(None)) for k in range(10)]
    det = ClassicBallDetector((W, H))
    det.radius_hint_px = R
    det.detect(_frame(None))
    track = [Observation(k, k / FPS, *_truth(k), R, "detected", 0.8, 7) for k in (10, 11, 12)]
    assert search_back(track, frames, det, hints=True) == []
