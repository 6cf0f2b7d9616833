"""Synchronisation (the study's Section 5.2.1): a dropped ball's first floor impact in the video and in
the mocap gives ``offset_s`` (``t_truth = t_video + offset_s``). Entry point: :func:`sync_offset`.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from worker.pipeline import video
from worker.pipeline.detect import make_detector
from worker.pipeline.errors import TruthError
from worker.pipeline.types import PipelineConfig
from worker.validation.jsonable import json_ready
from worker.validation.truth_io import Truth

logger = logging.getLogger(__name__)

@dataclass(frozen=True)
class SyncResult:
    """The offset between a ball-drop clip and the truth: ``t_truth = t_video + offset_s``.

    Attributes:
        offset_s: truth impact time - video impact time (refined), seconds.
        video_impact_s: refined video time of the first floor impact (seconds).
        video_impact_frame: the frame where the ball is lowest in the image at that impact.
        truth_impact_s: refined truth time of the impact (the lowest Y, refined).
        truth_lowest_s: the sample with the lowest Y (the study's choice).
        offset_frame_s: the study's figure: truth_lowest_s - video_impact_frame / fps.
        fps: the clip's frame rate.
        detector: which ball detector found the video track.
        n_detections: frames in which the ball was found.
    """

    offset_s: float
    video_impact_s: float
    video_impact_frame: int
    truth_impact_s: float
    truth_lowest_s: float
    offset_frame_s: float
    fps: float
    detector: str
    n_detections: int

    def to_dict(self) -> dict[str, Any]:
        return json_ready(asdict(self))


def _cusp_time(t: np.ndarray, y: np.ndarray, k: int, half: int) -> float:
    """Sub-sample time of a bounce: where quadratics fitted before and after the extreme k meet.

    A bounce is a cusp (a V in the height, not a smooth minimum), so the two flanks are fitted
    separately with ``half`` samples each and intersected near t[k]; falls back to t[k].
    """
    lo, hi = max(0, k - half), min(t.size, k + half + 1)
    before = np.arange(lo, k + 1)
    after = np.arange(k, hi)
    fin_b = before[np.isfinite(y[before])]
    fin_a = after[np.isfinite(y[after])]
    if fin_b.size < 3 or fin_a.size < 3:
        return float(t[k])
    # The extreme sample may be mid-contact: fit each flank without it, then intersect the two; the
    # impact lies within about one sample of t[k].
    cb = np.polyfit(t[fin_b[:-1]] - t[k], y[fin_b[:-1]], 2 if fin_b.size > 3 else 1)
    ca = np.polyfit(t[fin_a[1:]] - t[k], y[fin_a[1:]], 2 if fin_a.size > 3 else 1)
    diff: np.ndarray = np.polysub(cb, ca)
    roots = np.roots(diff) if np.any(diff) else np.array([])
    dt = float(np.median(np.diff(t)))
    real = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-9 and abs(r.real) <= 1.5 * dt]
    if not real:
        return float(t[k])
    return float(t[k] + min(real, key=abs))


def _first_bounce(t: np.ndarray, depth: np.ndarray, min_fall: float, min_rise: float,
                  rate_hz: float) -> int | None:
    """Index of the first 'deepest point' of a bounce: depth (larger = lower) peaks after a fall.

    ``depth`` is -Y for the mocap and the image row v for the video; NaN where unknown.
    """
    n = depth.size
    w = max(2, int(round(0.1 * rate_hz)))
    back = max(1, int(round(1.0 * rate_hz)))
    for k in range(1, n - 1):
        d = depth[k]
        if not np.isfinite(d):
            continue
        prev = depth[max(0, k - 1)]
        nxt = depth[k + 1]
        if not (np.isfinite(prev) and np.isfinite(nxt)) or d < prev or d <= nxt:
            continue
        before = depth[max(0, k - back):k]
        after = depth[k + 1:min(n, k + 1 + w)]
        if not (np.any(np.isfinite(before)) and np.any(np.isfinite(after))):
            continue
        if d - np.nanmin(before) >= min_fall and d - np.nanmin(after) >= min_rise \
                and d >= np.nanmax(depth[max(0, k - w):min(n, k + w + 1)]):
            return k
    return None


def truth_impact(truth: Truth, t_from_s: float | None = None, t_to_s: float | None = None,
                 min_drop_m: float = 0.2) -> tuple[float, float]:
    """First floor impact of a dropped ball in the truth: (refined time, time of the lowest sample).

    Args:
        truth: the mocap trajectory.
        t_from_s, t_to_s: optional window (truth time) that holds the drop.
        min_drop_m: the ball must have fallen at least this far before the impact.

    Raises:
        TruthError: no bounce in the window.
    """
    t, y = truth.times_s, truth.xyz[:, 1]
    sel = np.ones(t.size, dtype=bool)
    if t_from_s is not None:
        sel &= t >= t_from_s
    if t_to_s is not None:
        sel &= t <= t_to_s
    idx = np.flatnonzero(sel)
    if idx.size < 5:
        raise TruthError(f"{truth.source}: no samples in the sync window")
    tt, yy = t[idx], y[idx]
    k = _first_bounce(tt, -yy, min_drop_m, 0.01, truth.rate_hz)
    if k is None:
        raise TruthError(f"{truth.source}: no ball drop found (a fall of at least {min_drop_m} m followed "
                         "by a bounce); give the drop's time window")
    half = max(3, int(round(0.02 * truth.rate_hz)))
    return _cusp_time(tt, -yy, k, half), float(tt[k])


def _orange_track(clip: str | Path, max_frames: int | None, detector: str = "auto"
                  ) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Ball image rows per frame: (times_s (N,), v_px (N,) NaN where not found, fps, detector name).

    ``engine`` is the engine's classic detector (``make_detector`` with the default options) on
    every frame; ``simple`` is :func:`_simple_rows`; ``auto`` is the engine's when it finds the ball
    in 10 frames or more, else the simple one.
    """
    if detector not in ("auto", "engine", "simple"):
        raise ValueError(f"detector must be auto, engine or simple, not {detector!r}")
    frames, fps = _read_clip(clip, max_frames)
    if not frames:
        raise TruthError(f"{clip}: no frames could be read")
    times = np.arange(len(frames)) / fps
    if detector != "simple":
        h, w = frames[0].shape[:2]
        det = make_detector(PipelineConfig(), (w, h))
        vs = np.full(len(frames), np.nan)
        for i, f in enumerate(frames):
            found = det.detect(f, None)
            if found:
                vs[i] = found[0].v
        if int(np.isfinite(vs).sum()) >= 10 or detector == "engine":
            return times, vs, fps, "engine-classic"
        logger.info("sync: the engine's detector found the ball in %d frames; using the simple one",
                    int(np.isfinite(vs).sum()))
    return times, _simple_rows(frames), fps, "simple"


def _simple_rows(frames: list[np.ndarray]) -> np.ndarray:
    """The simple detector's ball rows (N,), NaN where not found: the largest blob of orange pixels
    that differ from the clip's median frame (what does not move), over the whole clip."""
    h, w = frames[0].shape[:2]
    vs = np.full(len(frames), np.nan)
    step = max(1, len(frames) // 30)
    bg = np.median(np.stack(frames[::step]), axis=0).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    min_area = max(6.0, 2e-5 * w * h)
    for i, f in enumerate(frames):
        hsv = cv2.cvtColor(f, cv2.COLOR_BGR2HSV)
        orange = cv2.inRange(hsv, (3, 90, 60), (25, 255, 255))
        moving = (np.max(cv2.absdiff(f, bg), axis=2) > 25).astype(np.uint8) * 255
        mask = cv2.morphologyEx(cv2.bitwise_and(orange, moving), cv2.MORPH_OPEN, kernel)
        n, _, stats, cents = cv2.connectedComponentsWithStats(mask)
        if n <= 1:
            continue
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[best, cv2.CC_STAT_AREA] >= min_area:
            vs[i] = float(cents[best][1])
    return vs


def _read_clip(clip: str | Path, max_frames: int | None) -> tuple[list[np.ndarray], float]:
    """All frames (BGR) of a short clip and its frame rate, by the engine's reader."""
    path = Path(clip)
    if not path.is_file():
        raise TruthError(f"sync clip not found: {path}")
    info = video.probe(path)
    frames = [f for _, _, f in video.iter_frames(path, 0, max_frames)]
    return frames, float(info.fps)

def sync_offset(clip: str | Path, truth: Truth, truth_window_s: tuple[float, float] | None = None,
                max_frames: int | None = 2400, min_drop_m: float = 0.2, detector: str = "auto") -> SyncResult:
    """The study's synchronisation: first floor impact of a dropped ball in a clip and in the mocap.

    The video side tracks the ball (the engine's classic detector when it finds the ball, else a
    simple orange + moving-pixels detector) and takes the first bounce of its image row; the mocap
    side takes the first bounce of Y (lowest sample, as the study). Both are refined to sub-sample
    time where the fall and rise flanks meet.

    Args:
        clip: a short video of the drop.
        truth: the mocap trajectory that contains the drop.
        truth_window_s: (from, to) truth time holding the drop when the truth has more events.
        max_frames: read at most this many frames.
        min_drop_m: the mocap fall before the impact.
        detector: ``auto`` (the engine's when it finds the ball, else the simple one), ``engine`` or
            ``simple`` (orange pixels that differ from the clip's median frame).

    Returns:
        The :class:`SyncResult`; pass ``offset_s`` to ``validate``.

    Raises:
        TruthError: no drop found in the clip or the truth.
    """
    lo, hi = (truth_window_s if truth_window_s is not None else (None, None))
    t_truth, t_lowest = truth_impact(truth, lo, hi, min_drop_m)  # cheap: fail before decoding
    times, v, fps, name = _orange_track(clip, max_frames, detector)
    ok = np.isfinite(v)
    if int(ok.sum()) < 10:
        raise TruthError(f"{clip}: the ball was found in only {int(ok.sum())} frames; is it an orange "
                         "ball dropped in view of a fixed camera?")
    span = float(np.nanmax(v) - np.nanmin(v))
    k = _first_bounce(times, v, max(10.0, 0.25 * span), max(2.0, 0.03 * span), fps)
    if k is None:
        raise TruthError(f"{clip}: no bounce of the ball found in the video")
    t_video = _cusp_time(times, v, k, max(3, int(round(0.02 * fps))))
    return SyncResult(offset_s=t_truth - t_video, video_impact_s=t_video, video_impact_frame=k,
                      truth_impact_s=t_truth, truth_lowest_s=t_lowest, offset_frame_s=t_lowest - k / fps,
                      fps=fps, detector=name, n_detections=int(ok.sum()))
