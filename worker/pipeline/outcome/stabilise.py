"""A hand-held phone drifts: the frames are put back onto frame 0 by a translation measured with
phase correlation (the measure labels.tsv's ``cam_drift_max_px`` uses, docs/outcome.md).

Translation only: the clips drift and pan by tens of pixels over a second or two, rotation and zoom
stay small at the ring's size. A frame whose correlation with frame 0 is weak (a pan that left little
overlap) is measured against the previous frame instead and the steps are chained.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

#: below this phase-correlation response a frame is chained from its predecessor instead
_WEAK_RESPONSE = 0.08
#: shifts below this (pixels of the work image) are noise: the frames are left as they are
_STILL_PX = 0.75


def _gray(frame: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    return np.asarray(g, dtype=np.float32)


def frame_shifts(frames: Sequence[np.ndarray]) -> np.ndarray:
    """float64 (N, 2) translation (du, dv) of each frame against frame 0, pixels: the content at
    (u, v) in frame 0 is at (u + du, v + dv) in frame i. Frame 0's is (0, 0)."""
    n = len(frames)
    out = np.zeros((n, 2))
    if n < 2:
        return out
    ref = _gray(frames[0])
    win = cv2.createHanningWindow((ref.shape[1], ref.shape[0]), cv2.CV_32F)
    prev = ref
    for i in range(1, n):
        cur = _gray(frames[i])
        (du, dv), resp = cv2.phaseCorrelate(ref, cur, win)
        if resp < _WEAK_RESPONSE:
            (su, sv), _ = cv2.phaseCorrelate(prev, cur, win)
            du, dv = out[i - 1, 0] + su, out[i - 1, 1] + sv
        out[i] = (du, dv)
        prev = cur
    return out


def stabilise(frames: Sequence[np.ndarray], shifts: np.ndarray) -> list[np.ndarray]:
    """The frames moved back onto frame 0 (``shifts`` from :func:`frame_shifts`); borders replicated.
    Returns the input frames themselves when every shift is below a pixel."""
    shifts = np.asarray(shifts, dtype=np.float64).reshape(-1, 2)
    if shifts.size == 0 or float(np.max(np.abs(shifts))) < _STILL_PX:
        return list(frames)
    out: list[np.ndarray] = []
    for frame, (du, dv) in zip(frames, shifts, strict=True):
        if abs(du) < _STILL_PX and abs(dv) < _STILL_PX:
            out.append(frame)
            continue
        m = np.array([[1.0, 0.0, -du], [0.0, 1.0, -dv]])
        out.append(cv2.warpAffine(frame, m, (frame.shape[1], frame.shape[0]), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE))
    return out


def valid_box(shift: np.ndarray, width: int, height: int, margin_px: int = 2) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of a stabilised frame that holds real pixels (not the replicated border a
    shift of ``shift`` (du, dv) leaves), shrunk by ``margin_px``."""
    du, dv = float(shift[0]), float(shift[1])
    x0 = int(np.ceil(max(0.0, -du))) + margin_px
    y0 = int(np.ceil(max(0.0, -dv))) + margin_px
    x1 = int(np.floor(min(float(width), width - du))) - margin_px
    y1 = int(np.floor(min(float(height), height - dv))) - margin_px
    return x0, y0, max(x0, x1), max(y0, y1)
