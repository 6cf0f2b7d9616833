"""The image decider on a clip: downscale, stabilise, background, ring, ball, decision.

``analyse_frames`` works on frames already decoded (the engine's shot window, or a test's frames);
``decide_clip`` decodes a file with the engine's reader (``video.iter_frames``, which honours the
rotation metadata) keeping only the downscaled frames, so memory stays at a few MB per second.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from worker.pipeline.outcome.ball import (
    background_without_ball,
    expected_radius,
    find_ball,
    track_from_observations,
)
from worker.pipeline.outcome.image import ImageParams, decide_image
from worker.pipeline.outcome.model import BallTrack, Outcome, RimEllipse, unknown
from worker.pipeline.outcome.net import net_motion
from worker.pipeline.outcome.rim import find_rim
from worker.pipeline.outcome.stabilise import frame_shifts, stabilise, valid_box
from worker.pipeline.types import Observation
from worker.pipeline.video.decode import iter_frames
from worker.pipeline.video.decode import probe as probe_video

#: the longer side of the images the decider works on, pixels (the rim clips' ring spans 80-300 px
#: of it; the ball 15-60)
WORK_SIDE_PX = 320
#: a clip whose frames move more than this against frame 0 (work pixels) is stabilised
_DRIFT_PX = 1.5


@dataclass(frozen=True)
class ClipOutcome:
    """The outcome and what it was decided from (full-frame pixels, frame 0's frame of reference).

    Attributes:
        outcome: the decision.
        rim: the ring used (found or given), or None.
        track: the ball's sightings used.
        shifts_px: float64 (N, 2) each analysed frame's translation against frame 0, pixels.
        stabilised: whether the frames were moved back onto frame 0.
        timings_ms: wall time per step (``decode``, ``stabilise``, ``rim``, ``ball``, ``decide``).
        net_motion: float64 (N,) per analysed frame, the share of the net that moved since the
            previous frame (``net.net_motion``).
    """

    outcome: Outcome
    rim: RimEllipse | None
    track: BallTrack
    shifts_px: np.ndarray
    stabilised: bool
    timings_ms: dict[str, float] = field(default_factory=dict)
    net_motion: np.ndarray = field(default_factory=lambda: np.zeros(0))


def work_scale(width: int, height: int, work_side_px: int = WORK_SIDE_PX) -> float:
    """The factor from full-frame to work pixels (at most 1)."""
    return min(1.0, work_side_px / float(max(width, height)))


def downscale(frame: np.ndarray, scale: float) -> np.ndarray:
    """A frame at the work scale (area interpolation)."""
    if scale >= 1.0:
        return frame
    h, w = frame.shape[:2]
    return cv2.resize(frame, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def analyse_frames(frames: Sequence[np.ndarray], frame_indices: Sequence[int], times_s: Sequence[float], *,
                   full_size: tuple[int, int] | None = None, rim: RimEllipse | None = None,
                   observations: Sequence[Observation] | None = None, stabilise_frames: bool | None = None,
                   params: ImageParams | None = None, last_frame: int | None = None,
                   origin: tuple[int, int] = (0, 0)) -> ClipOutcome:
    """Decide make or miss from decoded frames of one shot at the ring.

    Args:
        frames: BGR images in order, at full or work scale (see ``full_size``).
        frame_indices, times_s: each image's frame number and time in the video.
        full_size: (width, height) of the images before they were downscaled (``downscale``);
            None: the frames are at that size and are downscaled here.
        origin: the images' top-left corner in the video's frame, pixels, when they are a crop of
            it (``rim_crop``); inputs and outputs are in the video's full-frame pixels.
        rim: the ring in full-frame pixels (``rim_from_pose`` with a calibration), or None to find it
            in the image.
        observations: the engine's tracked ball (full-frame pixels) to use instead of this stage's
            own ball finder.
        stabilise_frames: True / False, or None: when the frames drift by more than 1.5 work pixels.
        params: the image decider's thresholds.
        last_frame: the clip's last frame (default: the last of ``frame_indices``).

    Returns:
        a :class:`ClipOutcome` in full-frame pixels.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if not frames:
        return ClipOutcome(unknown("no frames"), rim, BallTrack.empty(), np.zeros((0, 2)), False, timings)
    h, w = frames[0].shape[:2]
    fw, fh = full_size if full_size is not None else (w, h)
    scale = work_scale(fw, fh)
    work = [downscale(f, scale) for f in frames] if full_size is None else list(frames)
    # the factor from the images given to full-frame pixels
    to_full = fw / float(work[0].shape[1])
    shifts = frame_shifts(work)
    do_stab = bool(np.max(np.abs(shifts)) > _DRIFT_PX) if stabilise_frames is None else stabilise_frames
    steady = stabilise(work, shifts) if do_stab else work
    t1 = time.perf_counter()
    timings["stabilise"] = (t1 - t0) * 1e3
    wh, ww = steady[0].shape[:2]
    boxes = [valid_box(sh, ww, wh) for sh in shifts] if do_stab else None
    background = np.median(np.stack(steady), axis=0).astype(np.uint8)
    idx = list(frame_indices)
    ox, oy = float(origin[0]), float(origin[1])
    if rim is not None:
        rim_work: RimEllipse | None = rim.shifted(-ox, -oy).scaled(1.0 / to_full)
    else:
        # the ball's size first (a generic guess of it is enough to find a moving ball), so that the
        # ring searched for has a size the ball can go through
        first = find_ball(steady, background, expected_radius(None, wh), idx, list(times_s), boxes=boxes)
        r_ball = _typical_radius(first)
        rim_work = find_rim(background, ball_radius_px=r_ball)
        if rim_work is None and r_ball is not None:
            rim_work = find_rim(background)
    t2 = time.perf_counter()
    timings["rim"] = (t2 - t1) * 1e3
    if rim_work is None:
        track = BallTrack.empty()
    elif observations is not None:
        seen = track_from_observations(observations)
        seen = replace(seen, uv=seen.uv - np.array([[ox, oy]])) if seen.size else seen
        track = _observations_in_work(seen, frame_indices, shifts if do_stab else np.zeros_like(shifts),
                                      1.0 / to_full)
    else:
        r_exp = expected_radius(rim_work, wh)
        track = find_ball(steady, background, r_exp, idx, list(times_s), boxes=boxes)
        # a ball resting in one place for long is part of the first background: look again without it
        cleaner = background_without_ball(steady, background, track, idx)
        if cleaner is not None:
            background = cleaner
            track = find_ball(steady, background, r_exp, idx, list(times_s), boxes=boxes)
    t3 = time.perf_counter()
    timings["ball"] = (t3 - t2) * 1e3
    motion = net_motion(steady, rim_work, track, idx, boxes) if rim_work is not None else np.zeros(len(idx))
    last = int(frame_indices[-1]) if last_frame is None else int(last_frame)
    outcome = decide_image(track, rim_work, last_frame=last, net_motion=(np.asarray(idx), motion), params=params)
    timings["decide"] = (time.perf_counter() - t3) * 1e3
    rim_full = rim_work.scaled(to_full).shifted(ox, oy) if rim_work is not None else None
    if rim_full is not None and rim is not None:
        rim_full = replace(rim_full, source=rim.source, score=rim.score)
    track_full = replace(track, uv=track.uv * to_full + np.array([[ox, oy]]), radius_px=track.radius_px * to_full)
    return ClipOutcome(outcome, rim_full, track_full, shifts * to_full, do_stab, timings, motion)


def _typical_radius(track: BallTrack) -> float | None:
    """The ball's typical apparent radius on its good sightings (score >= 0.5), or None."""
    good = track.radius_px[track.score >= 0.5] if track.size else track.radius_px
    return float(np.median(good)) if good.size >= 3 else None


def _observations_in_work(track: BallTrack, frame_indices: Sequence[int], shifts_work: np.ndarray,
                          factor: float) -> BallTrack:
    """Full-frame observations in the (stabilised) work images' pixels."""
    pos = {int(fi): k for k, fi in enumerate(frame_indices)}
    keep = np.array([int(fi) in pos for fi in track.frames], dtype=bool)
    if not keep.any():
        return BallTrack.empty(track.source)
    fr = track.frames[keep]
    sh = np.array([shifts_work[pos[int(fi)]] for fi in fr]).reshape(-1, 2)
    return replace(track, frames=fr, times_s=track.times_s[keep], uv=track.uv[keep] * factor - sh,
                   radius_px=track.radius_px[keep] * factor, score=track.score[keep])


def rim_crop(rim: RimEllipse, width: int, height: int) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1): the part of a frame the decider needs around a known ring (4 ring
    half-widths to either side, 5 above it, 4 below it), or None when that is most of the frame
    anyway (a rim clip). A full-court view's ring is a few dozen pixels wide: cropped, it keeps its
    resolution in the work image."""
    a = rim.half_width_px
    x0, x1 = max(0, int(rim.cx - 4 * a)), min(width, int(np.ceil(rim.cx + 4 * a)))
    y0, y1 = max(0, int(rim.cy - 5 * a)), min(height, int(np.ceil(rim.cy + 4 * a)))
    if x1 - x0 < 8 or y1 - y0 < 8 or (x1 - x0) * (y1 - y0) >= 0.8 * width * height:
        return None
    return x0, y0, x1, y1


def read_work_frames(path: str | Path, start: int = 0, stop: int | None = None,
                     work_side_px: int = WORK_SIDE_PX, crop: tuple[int, int, int, int] | None = None
                     ) -> tuple[list[np.ndarray], list[int], list[float], tuple[int, int]]:
    """(work-scale frames, frame indices, times_s, (width, height) before downscaling) of a clip,
    decoded with the engine's reader (rotation honoured), cropped to ``crop`` (x0, y0, x1, y1) when
    given, and downscaled one frame at a time."""
    frames: list[np.ndarray] = []
    idx: list[int] = []
    times: list[float] = []
    size = (0, 0)
    scale = 1.0
    stream: Iterable[tuple[int, float, np.ndarray]] = iter_frames(path, start=start, stop=stop)
    for i, t, img in stream:
        if crop is not None:
            img = img[crop[1]:crop[3], crop[0]:crop[2]]
        if not frames:
            size = (img.shape[1], img.shape[0])
            scale = work_scale(size[0], size[1], work_side_px)
        frames.append(downscale(img, scale))
        idx.append(i)
        times.append(t)
    return frames, idx, times, size


def decide_clip(path: str | Path, *, rim: RimEllipse | None = None, observations: Sequence[Observation] | None = None,
                start: int = 0, stop: int | None = None, stabilise_frames: bool | None = None,
                params: ImageParams | None = None) -> ClipOutcome:
    """Make or miss of the one shot a clip (or its frames ``start`` to ``stop``) shows at the ring,
    from the image alone: no calibration needed (the ring is found in the frames when ``rim`` is
    None; a given ``rim``, full-frame pixels, has the frames cropped around it, ``rim_crop``). See
    ``analyse_frames``."""
    t0 = time.perf_counter()
    crop = None
    if rim is not None:
        info = probe_video(path)
        crop = rim_crop(rim, info.width, info.height)
    frames, idx, times, size = read_work_frames(path, start, stop, crop=crop)
    t1 = time.perf_counter()
    res = analyse_frames(frames, idx, times, full_size=size, rim=rim, observations=observations,
                         stabilise_frames=stabilise_frames, params=params,
                         origin=(crop[0], crop[1]) if crop is not None else (0, 0))
    return replace(res, timings_ms={"decode": (t1 - t0) * 1e3, **res.timings_ms})
