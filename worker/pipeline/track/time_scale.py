"""The clip's playback speed, measured from the ball itself: a free ball falls at g.

An edited clip may play faster or slower than life (a highlight sped up 2x, a phone's slow motion
written at 30 fps). Nothing in the container says so, but every free flight does: in the image a
ball of apparent radius ``r`` px falls with ``g * r / R`` px/s^2 (``R`` the ball's radius), so a clip
played ``s`` times faster than life shows ``s^2`` times that (2x: 4 g). The splitter accepts only
gravity-like falls (0.5-1.8 g), so such a clip finds no shot at all until its time is corrected.

``estimate_time_scale`` fits short gravity-free parabolas along every track, keeps the clean ones
(a ball moving freely: small residual, falling, fast enough to be thrown), and takes the median of
``observed / expected`` acceleration over them. The perspective of a ball moving in depth and the
radius measurement spread that ratio by tens of percent per window; the median over many windows
is stable (measured on real clips: 0.92-1.07 on clips played at their real speed, 3.8-4.1 on two
sped-up clips: docs/real-footage.md). Only a clear departure from 1, backed by enough windows from
more than one track, is reported: a scale between 0.8 and 1.25 is taken as real time.

Shapes: observations as ``worker.pipeline.types.Observation`` (image pixels, seconds).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from worker.pipeline.types import Observation, PipelineConfig, VideoInfo

#: Playback speeds a user may have applied; a measured scale within 15 % of one snaps to it.
COMMON_SCALES = (0.125, 0.25, 0.5, 2.0, 4.0, 8.0)
#: Speeds this close to real time are real time (the ratio's own spread on real-time clips).
REAL_TIME_BAND = (0.8, 1.25)


@dataclass(frozen=True)
class TimeScaleParams:
    """Tuning of the estimate.

    Attributes:
        window_s: length of one parabola window, seconds (at least ``min_points`` detections).
        min_points: detections in a window.
        max_rms_px, max_rms_radii: residual RMS of a clean window (px + radii * r).
        min_speed_radii: image speed of a thrown ball, radii per second of clip time (a held,
            rolling or dribbled ball is slower or not parabolic).
        min_fall_g: smallest downward acceleration that counts as a fall, in g (0.02: a clip slowed
            down 7x still shows one); a window must also fall by 3 standard errors of its fit, so a
            ball rolling or carried at constant speed is no evidence of any g.
        min_windows, min_tracks: evidence needed before a scale other than 1 is reported.
        max_spread: largest interquartile range of the ratios, relative to their median.
    """

    window_s: float = 0.2
    min_points: int = 6
    max_rms_px: float = 0.8
    max_rms_radii: float = 0.03
    min_speed_radii: float = 15.0
    min_fall_g: float = 0.02
    min_windows: int = 6
    min_tracks: int = 1
    max_spread: float = 0.5


@dataclass(frozen=True)
class TimeScale:
    """How much faster than life a clip plays.

    Attributes:
        factor: real seconds per second of clip time (2.0: the clip plays twice as fast as life;
            1.0: real time, or not enough evidence to say otherwise).
        measured: the unsnapped estimate, sqrt(median acceleration ratio); NaN without evidence.
        ratio: median observed / expected image acceleration over the clean windows (NaN: none).
        n_windows, n_tracks: the evidence.
    """

    factor: float
    measured: float
    ratio: float
    n_windows: int
    n_tracks: int

    @property
    def corrected(self) -> bool:
        return self.factor != 1.0


def acceleration_ratios(observations: Iterable[Observation], config: PipelineConfig, fps: float,
                        params: TimeScaleParams | None = None) -> list[tuple[int, float]]:
    """``(track_id, observed / expected downward acceleration)`` of every clean parabola window."""
    p = params or TimeScaleParams()
    by_track: dict[int, list[Observation]] = {}
    for o in observations:
        if o.source == "detected" and math.isfinite(o.radius_px) and o.radius_px > 0:
            by_track.setdefault(o.track_id, []).append(o)
    n = max(p.min_points, int(round(p.window_s * fps)))
    ball_r_m = 0.5 * config.ball_diameter_m
    out: list[tuple[int, float]] = []
    for tid, obs in by_track.items():
        obs.sort(key=lambda o: o.frame)
        for k in range(0, len(obs) - n + 1, max(1, n // 2)):
            w = obs[k:k + n]
            if w[-1].frame - w[0].frame > int(1.5 * n):  # gaps: not one motion
                continue
            t = np.array([o.time_s for o in w])
            t = t - t[0]
            uv = np.array([(o.u, o.v) for o in w])
            r = float(np.median([o.radius_px for o in w]))
            cu = np.polyfit(t, uv[:, 0], 2)
            cv, cov = np.polyfit(t, uv[:, 1], 2, cov="unscaled")
            res = np.hypot(np.polyval(cu, t) - uv[:, 0], np.polyval(cv, t) - uv[:, 1])
            if float(np.sqrt(np.mean(res**2))) > p.max_rms_px + p.max_rms_radii * r:
                continue
            a_v = 2.0 * float(cv[0])
            g_px = config.physics.g_eff * r / ball_r_m
            # the fall's standard error from this window's own residuals (dof n - 3)
            res_v = np.polyval(cv, t) - uv[:, 1]
            sigma = 2.0 * math.sqrt(max(float(cov[0, 0]), 0.0) * float(np.sum(res_v**2)) / max(1, n - 3))
            speed = math.hypot(float(cu[1]), float(cv[1]))
            if (a_v < max(p.min_fall_g * g_px, 3.0 * sigma) or abs(2.0 * float(cu[0])) > a_v
                    or speed < p.min_speed_radii * r):
                continue
            out.append((tid, a_v / g_px))
    return out


def estimate_time_scale(observations: Sequence[Observation], config: PipelineConfig, fps: float,
                        params: TimeScaleParams | None = None) -> TimeScale:
    """The clip's playback speed from its free flights (see the module docstring)."""
    p = params or TimeScaleParams()
    pairs = acceleration_ratios(observations, config, fps, p)
    tracks = {tid for tid, _ in pairs}
    if not pairs:
        return TimeScale(1.0, math.nan, math.nan, 0, 0)
    ratios = np.array([q for _, q in pairs])
    ratio = float(np.median(ratios))
    measured = math.sqrt(ratio) if ratio > 0 else math.nan
    q1, q3 = np.percentile(ratios, [25, 75])
    enough = len(pairs) >= p.min_windows and len(tracks) >= p.min_tracks and (q3 - q1) <= p.max_spread * ratio
    factor = 1.0
    if enough and math.isfinite(measured) and not REAL_TIME_BAND[0] <= measured <= REAL_TIME_BAND[1]:
        snapped = min(COMMON_SCALES, key=lambda s: abs(math.log(measured / s)))
        factor = snapped if abs(measured / snapped - 1.0) <= 0.15 else round(measured, 3)
    return TimeScale(factor, measured, ratio, len(pairs), len(tracks))


def rescaled(info: VideoInfo, observations: Sequence[Observation], factor: float
             ) -> tuple[VideoInfo, list[Observation]]:
    """The clip in real time: every time multiplied by ``factor``, the frame rate divided by it.

    Frame numbers stay what the file holds (the review page and the frame server use them).
    """
    scale = Fraction(factor).limit_denominator(1000)
    info2 = replace(info, fps=info.fps / scale, duration_s=info.duration_s * factor,
                    time_scale=info.time_scale * factor)
    return info2, [replace(o, time_s=o.time_s * factor) for o in observations]


def file_rate(info: VideoInfo) -> Fraction:
    """The file's own frame rate (``info.fps`` is in real time when ``info.time_scale`` is not 1)."""
    return info.fps * Fraction(info.time_scale).limit_denominator(1000)


def warning(factor: float, measured: bool) -> str:
    """What a user reads when the clip's time was corrected (``factor``: real seconds per clip second)."""
    why = ("measured from the ball: a free ball falls at g, and in this clip's time it falls at about "
           f"{factor * factor:.2g} g" if measured else "as the option time_scale says")
    pace = (f"{factor:g}x faster than real time" if factor > 1.0
            else f"{1.0 / factor:g}x slower than real time (slow motion)")
    return (f"the clip plays {pace} ({why}); times and speeds are given in real time, frame numbers are "
            "the file's. Set the option time_scale to 1 to turn this off, or to the clip's known speed-up")
