"""Release detection: the onset of free flight in a tracked 2D flight, as a change point.

Model (per image coordinate, u and v fitted jointly with one shared release time t_r) inside an
analysis window of fixed samples around the release::

    x(t) = c0 + c1 t + c2 t^2 + c3 t^3                          for t >= t_r   (free flight)
    x(t) = same + a2 (t_r - t)^2 + a3 (t_r - t)^3 + a4 (t_r - t)^4   for t < t_r  (ball in the hand)

The cubic is the projectile's image track over a few hundred ms (gravity, drag, lift and the
perspective of the camera are all smooth); the hinge terms are the hand's EXTRA acceleration, which
switches off at t_r (position and velocity stay continuous: the ball leaves the fingers with the
hand's velocity). For a fixed t_r the model is linear, so the profile SSE(t_r) is a handful of small
least-squares solves; t_r is scanned on a 0.1-frame grid and the minimum taken.

Why sub-frame: the hinge columns at the last in-hand samples, (t_r - t_i)^2..., change continuously
with t_r, so the profile is continuous between frames and its minimum carries information below one
frame interval; its precision is what the data say it is: the 1-sigma is the spread of t_r under the
profile read as a likelihood, exp(-chi^2 / 2) (reported as ``time_sigma_s``; docs/physics.md, P13: about 6 ms
at 1 px noise for an abrupt release).

Why not a threshold on residuals: a ball just before release deviates from free flight only as
(t_r - t)^2, so the first sample "consistent with free flight" comes 20 to 70 ms early (docs/physics.md, P13).
That test is used here only for the coarse window. When the fingers' push fades out smoothly, the
acceleration jump at t_r is not significant and the ball alone cannot time the release (15 to 45 ms):
the result then carries a low confidence and, when a wrist track exists, the wrist is used.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.pipeline.types import Flight, Observation, Release, WristTrack

logger = logging.getLogger(__name__)

MISFIT_TOLERANCE = 5.0    # a window is free flight within this factor of the clean windows' misfit
MIN_FLIGHT_RUN_S = 0.1    # consistent windows must start over at least this long to be the flight
MAX_GAP_IN_FLIGHT_S = 0.06  # ...and a shorter run of inconsistent ones does not split it
POST_WINDOW_S = 0.35      # free flight used after the release (cubic model window)
PRE_WINDOW_S = 0.15       # hand phase used before the coarse release
SCAN_BEFORE_S = 0.05      # the change point is searched from this before the coarse estimate...
SCAN_AFTER_S = 0.10       # ...to this after it (the coarse threshold test fires early)
GRID_FRAMES = 0.1         # scan step, frames
MIN_TIME_SIGMA_FRAMES = 0.25  # least 1-sigma of a release time, frames (model fidelity, not noise)
WRIST_MARGIN = 1.0        # the wrist is "off the ball" beyond (1 + margin) ball radii from its centre
JUMP_Z_ABRUPT = 3.0       # significance of the acceleration jump that marks an abrupt release
FADING_TIME_SIGMA_S = 0.03  # 1-sigma of a fading release timed from the ball (docs/physics.md, P13: 15-45 ms)
JUMP_MIN_G = 1.0          # ...and its least size, in units of the free flight's image acceleration
PUSH_OFF_RADII = 2.0      # a rough hand phase: its samples this many radii off the flight carried back...
PUSH_MIN_SAMPLES = 3      # ...at least this many of them (see _pushed_off_the_flight)
HAND_MIN_G = 2.0          # least mean extra acceleration of a hand phase along the ball's path, same units
                          # (synthetic and rendered pushes: 2.6-7; the real indoor free flight's hinge: 1.5)


@dataclass(frozen=True)
class KinematicRelease(Release):
    """A Release that also carries the 1-sigma of its time (s; NaN when unknown).

    fit.fit_reprojection adds this timing uncertainty to the covariance of the release state.
    """

    time_sigma_s: float = float("nan")


@dataclass(frozen=True)
class ReleaseDetail:
    """Diagnostics of the change-point fit (returned by :func:`release_profile`)."""

    t_release_s: float
    time_sigma_s: float
    jump_z: float
    delta_chi2: float
    sigma_px: float
    grid_s: np.ndarray
    chi2: np.ndarray
    n_hand: int
    chi2_scale: float = 1.0   # reduced chi^2 of the best fit when above 1 (model misfit)
    jump_ratio: float = 0.0   # image acceleration jump at t_r / the free flight's image acceleration
    hand_ratio: float = 0.0   # mean extra acceleration along the image velocity over the hand samples, same units


def noise_from_differences(frames: np.ndarray, values: np.ndarray, order: int, floor: float,
                           default: float) -> float:
    """Robust white-noise sigma of a smooth track from its finite differences over consecutive frames.

    Args:
        frames: int (N,) frame indices (only runs of consecutive frames are used).
        values: (N, C) samples of C channels (NaN allowed).
        order: difference order (3 for positions: the third differences of a flight are far below a
            pixel; 2 for the slowly changing radius). The variance of an order-k difference of white
            noise is C(2k, k) sigma^2.
        floor: lower bound of the result.
        default: the value when fewer than 5 differences exist.

    Returns:
        sigma in the units of ``values``.
    """
    v = np.asarray(values, dtype=np.float64).reshape(len(frames), -1)
    f = np.asarray(frames, dtype=np.int64)
    if f.size <= order:
        return default
    consecutive = (f[order:] - f[:-order]) == order
    d = np.diff(v, n=order, axis=0)[consecutive]
    d = d[np.all(np.isfinite(d), axis=1)].ravel()
    if d.size < 5:
        return default
    scale = math.sqrt(math.comb(2 * order, order))
    return max(floor, 1.4826 * float(np.median(np.abs(d))) / scale)


def _poly_design(t: np.ndarray, tc: float, deg: int) -> np.ndarray:
    s = (t - tc) / 0.1  # scaled for conditioning
    return np.stack([s**k for k in range(deg + 1)], axis=1)


def _sse(A: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    coef, _res, _rank, _sv = np.linalg.lstsq(A, Y, rcond=None)
    r = Y - A @ coef
    return float(np.sum(r * r)), coef, r


def _coarse_start(t: np.ndarray, uv: np.ndarray, sigma: float) -> int:
    """Index of the first sample from which a cubic explains the next POST_WINDOW_S within noise.

    A threshold test: it fires early (docs/physics.md, P13), which is what a coarse window start needs. The
    noise level is the larger of the measured pixel noise and the cubic's own misfit on clean windows
    (the lower quartile over the flight): a very clean track would otherwise fail the test everywhere the
    perspective, drag or rolling shutter bend the image track beyond a cubic by a tenth of a pixel.
    """
    n = t.size
    chi2, dofs = [], []
    for k in range(n):
        sel = (t >= t[k]) & (t <= t[k] + POST_WINDOW_S)
        m = int(np.sum(sel))
        if m < 6:
            break
        deg = 3 if m >= 8 else 2
        A = _poly_design(t[sel], t[k], deg)
        sse, _, _ = _sse(A, uv[sel])
        chi2.append(sse)
        dofs.append(2 * m - 2 * (deg + 1))
    if not chi2:
        return 0
    sse_arr, dof_arr = np.array(chi2), np.maximum(np.array(dofs), 1)
    # The lower quartile over all windows: windows that hold the hand phase or the flight's end
    # (an impact, a bounce) misfit wildly and must not set the level.
    s2 = max(sigma**2, float(np.percentile(sse_arr / dof_arr, 25)))
    # Consistent: within noise (4 sigma of chi^2), or within a few times the clean level: on a clean
    # track the cubic's own misfit varies along the flight by that much, while a hand's push raises it
    # a hundredfold.
    ok = sse_arr / s2 <= np.maximum(dof_arr + 4.0 * np.sqrt(2.0 * dof_arr), MISFIT_TOLERANCE * dof_arr)
    # The free flight is the LAST run of consistent windows that lasts: a ball held still at the set
    # point is also "a cubic within noise", earlier in the track, and must not be taken for it.
    runs: list[tuple[int, int]] = []
    k = 0
    while k < ok.size:
        if ok[k]:
            j = k
            while j + 1 < ok.size and ok[j + 1]:
                j += 1
            runs.append((k, j))
            k = j + 1
        else:
            k += 1
    if not runs:
        return 0
    # A few inconsistent windows inside the flight (a detection glitch, a phase where the cubic fits
    # a little worse) do not split it; the hand's push is a much longer gap.
    merged = [runs[0]]
    for a, b in runs[1:]:
        if t[a] - t[merged[-1][1]] <= MAX_GAP_IN_FLIGHT_S:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    runs = merged
    long_runs = [r for r in runs if t[r[1]] - t[r[0]] >= MIN_FLIGHT_RUN_S]
    return (long_runs or runs)[-1][0]


def _profile_window(t: np.ndarray, uv: np.ndarray, fps: float, sigma: float, lo: float, hi: float,
                    tc: float, min_hinge: int = 2) -> ReleaseDetail | None:
    """Profile chi^2(t_r) for t_r on a grid over [lo, hi] with a fixed window of samples."""
    win = (t >= lo - PRE_WINDOW_S) & (t <= hi + POST_WINDOW_S)
    tw, yw = t[win], uv[win]
    if tw.size < 8:
        return None
    lo = max(lo, float(tw[0]))
    hi = max(lo, min(hi, float(tw[-1]) - 5.0 / fps))
    poly = _poly_design(tw, tc, 3)
    sse0, _, _ = _sse(poly, yw)
    grid = np.arange(lo, hi + 1e-12, GRID_FRAMES / fps)
    chi2 = np.empty(grid.size)
    for i, tr in enumerate(grid):
        s = np.clip(tr - tw, 0.0, None) / 0.1
        n_pre = int(np.sum(s > 0))
        # Three hinge terms at most (as many for the smooth hand-off, which starts one power
        # higher, so the two models compare at equal freedom), fewer than the hand samples.
        order = min(min_hinge + 2, n_pre + min_hinge - 2)
        if order >= min_hinge:
            hinge = np.stack([s**k for k in range(min_hinge, order + 1)], axis=1)
            A = np.concatenate([poly, hinge], axis=1)
        else:
            A = poly
        chi2[i] = _sse(A, yw)[0] / sigma**2
    i_min = int(np.argmin(chi2))
    t_best = float(grid[i_min])
    # 1-sigma from the profile read as a likelihood over the grid, exp(-chi2 / 2), with chi2 scaled
    # by the window's reduced chi2 when the model misfits: the profile of a change point is jagged
    # and often has a second dip a frame or two away, which the width of the main dip (where chi2
    # rises by 1) ignores.
    n_par = 2 * (4 + min(3, max(0, int(np.sum(tw < t_best)) - 1)))
    dof = max(1, 2 * tw.size - n_par)
    scale = max(1.0, float(chi2[i_min]) / dof)
    w = np.exp(-(chi2 - chi2[i_min]) / (2.0 * scale))
    spread = float(np.sqrt(np.sum(w * (grid - t_best) ** 2) / np.sum(w)))
    # The two-segment model only approximates a hand's push: no claim below MIN_TIME_SIGMA_FRAMES
    # (the rendered 60 fps phone clip's abrupt releases came out 4 to 10 ms early with a profile
    # width of about 1 ms).
    time_sigma = max(spread, MIN_TIME_SIGMA_FRAMES / fps)
    n_hand = int(np.sum(tw < t_best))
    return ReleaseDetail(t_release_s=t_best, time_sigma_s=time_sigma, jump_z=0.0,
                         delta_chi2=float(sse0 / sigma**2 - chi2[i_min]) / scale, sigma_px=sigma,
                         grid_s=grid, chi2=chi2, n_hand=n_hand, chi2_scale=scale)


def _jump_ratio(t: np.ndarray, uv: np.ndarray, fps: float, t_r: float, tc: float, lo: float,
                hi: float) -> tuple[float, float]:
    """The hand's extra acceleration, in units of the free flight's own image acceleration (gravity's).

    Returns:
        (jump, hand): ``jump`` is the extra acceleration that switches off at t_r: a hand releases
        abruptly with several g (the renderer and real shots: about 5 g), a fading push ends near
        zero, and far less than one g is no jump at all, however significant it is statistically on
        a very clean track. ``hand`` is the extra acceleration along the ball's image velocity at
        release, averaged over the hand samples: a real push takes the ball from the set point to the release speed in a few tenths
        of a second, several g on average whether it ends abruptly or fades (docs/physics.md, P13), while a
        free flight whose image track merely bends off a cubic (perspective, drag, a detector's
        correlated errors) gives a hinge of a g or so.
    """
    win = (t >= lo - PRE_WINDOW_S) & (t <= hi + POST_WINDOW_S)
    tw, yw = t[win], uv[win]
    s = np.clip(t_r - tw, 0.0, None) / 0.1
    n_pre = int(np.sum(s > 0))
    order = min(4, n_pre)
    if order < 2:
        return 0.0, 0.0
    poly = _poly_design(tw, tc, 3)
    A = np.concatenate([poly, np.stack([s**k for k in range(2, order + 1)], axis=1)], axis=1)
    coef, *_ = np.linalg.lstsq(A, yw, rcond=None)
    sr = (t_r - tc) / 0.1
    free_acc = max(float(np.linalg.norm((2.0 * coef[2] + 6.0 * coef[3] * sr) / 0.01)), 1e-9)  # px/s^2
    jump = 2.0 * coef[4] / 0.01
    # d^2/dt^2 of sum_k a_k s^k at the hand samples (s = (t_r - t) / 0.1), px/s^2
    hs = s[s > 0]
    acc = sum(k * (k - 1) * coef[4 + i][None, :] * hs[:, None] ** (k - 2)
              for i, k in enumerate(range(2, order + 1))) / 0.01
    # Only the component along the ball's image velocity at release counts: the fingers push the
    # ball forward along its path (and against gravity), every sample the same way, while a hinge
    # fitted to a bend of the track or to correlated detector errors points anywhere.
    vel = (coef[1] + 2.0 * coef[2] * sr + 3.0 * coef[3] * sr**2) / 0.1           # px/s (2-vector)
    along = vel / max(float(np.linalg.norm(vel)), 1e-9)
    hand = float(np.mean(acc @ along))
    return float(np.linalg.norm(jump)) / free_acc, hand / free_acc


def release_profile(t: np.ndarray, uv: np.ndarray, fps: float, sigma: float,
                    t_lo: float | None = None, t_hi: float | None = None) -> ReleaseDetail | None:
    """Change-point fit of the two-segment model (module docstring) around the release.

    The scan starts at the coarse threshold estimate; while the profile minimum sits at an edge of
    the scan range the range (and the window of samples with it) is extended there, at most thrice.

    Args:
        t: (N,) sample times, s (detected samples only).
        uv: (N, 2) pixels.
        fps: frame rate (sets the scan grid).
        sigma: pixel noise (1-sigma per coordinate).
        t_lo, t_hi: a fixed scan range of t_r (no moving) when both are given.

    Returns:
        the best t_r with its 1-sigma and diagnostics (``jump_z``: the square root of the chi^2 gain
        of an acceleration jump over a smooth (C2) hand-off at the best time), or None when too short.
    """
    k0 = _coarse_start(t, uv, sigma)
    tc = float(t[k0])
    fixed = t_lo is not None and t_hi is not None
    lo = tc - SCAN_BEFORE_S if t_lo is None else t_lo
    hi = tc + SCAN_AFTER_S if t_hi is None else t_hi
    detail = None
    for _ in range(4):
        detail = _profile_window(t, uv, fps, sigma, lo, hi, tc)
        if detail is None or fixed:
            break
        g = detail.grid_s
        edge = 2.0 / fps
        # A minimum at an edge: EXTEND the range (one window of samples for all candidates, so
        # their chi^2 stay comparable) rather than moving it.
        if detail.t_release_s >= g[-1] - edge and g[-1] < t[-1] - 6.0 / fps:
            hi = hi + SCAN_AFTER_S
        elif detail.t_release_s <= g[0] + edge and g[0] > t[0] + 1.0 / fps:
            lo = lo - SCAN_AFTER_S
        else:
            break
    if detail is None:
        return None
    # Abrupt or fading: compare with the best smooth hand-off (no acceleration jump: hinge from
    # the cubic term on) over the same samples and range.
    g = detail.grid_s
    smooth = _profile_window(t, uv, fps, sigma, float(g[0]), float(g[-1]), tc, min_hinge=3)
    jump_chi2 = float(smooth.chi2.min() - detail.chi2.min()) if smooth is not None else 0.0
    jump_chi2 /= detail.chi2_scale   # in units of the fit's own residual level
    jump_ratio, hand_ratio = _jump_ratio(t, uv, fps, detail.t_release_s, tc, float(g[0]), float(g[-1]))
    return ReleaseDetail(t_release_s=detail.t_release_s, time_sigma_s=detail.time_sigma_s,
                         jump_z=math.sqrt(max(jump_chi2, 0.0)), delta_chi2=detail.delta_chi2,
                         sigma_px=sigma, grid_s=g, chi2=detail.chi2, n_hand=detail.n_hand,
                         chi2_scale=detail.chi2_scale, jump_ratio=jump_ratio, hand_ratio=hand_ratio)


def _wrist_release_time(flight: Flight, fps: float, wrist: WristTrack) -> float | None:
    """Time of the first of 2 consecutive frames with the wrist beyond the margin around the ball,
    after the LAST frame it was seen on the ball (the study's 4.4.1 trigger, made robust).

    A flying ball never comes back to the hand that threw it, so the separation that counts is the
    one that lasts. The first separation is not it: a pose error of a third of a ball radius trips
    the margin during the set and the dip (the wind-up) often enough that, on the release bench, the
    first trigger came 27-55 frames before the release on 3 of 55 shots and dragged the change point
    with it."""
    by_frame = {o.frame: o for o in flight.observations}
    frames = np.asarray(wrist.frames, dtype=np.int64)
    uv = np.asarray(wrist.uv, dtype=np.float64).reshape(-1, 2)
    conf = np.asarray(wrist.conf, dtype=np.float64).reshape(-1)
    off: dict[int, bool] = {}
    for f, p, c in zip(frames, uv, conf, strict=True):
        o = by_frame.get(int(f))
        if o is None or c < 0.3 or not np.all(np.isfinite(p)):
            continue
        r = o.radius_px if math.isfinite(o.radius_px) else 10.0
        off[int(f)] = math.hypot(p[0] - o.u, p[1] - o.v) > (1.0 + WRIST_MARGIN) * r
    on_frames = [f for f, is_off in off.items() if not is_off]
    if not on_frames:
        return None
    last_on = max(on_frames)
    for f in sorted(f for f in off if f > last_on):
        if off.get(f + 1, False):
            return f / fps
    return None


def frame_at_or_after(observations: Sequence[Observation], time_s: float, fps: float) -> int:
    """The first video frame whose time is at or after ``time_s``: a release's ``frame``.

    Observed or not: a release found between two observations (a gap the tracker did not bridge, the
    frames before a track picked the ball up only in flight) lies in a frame nobody measured, and the
    release frame must not contradict the release time (docs/result-format.md). Frame times come from
    the nearest observation at or before ``time_s`` (the first one when none is), stepping ``1 / fps``.
    """
    if not observations:
        raise ValueError("no observations")
    anchor = observations[0]
    for o in observations:
        if o.time_s <= time_s + 1e-9:
            anchor = o
        else:
            break
    return int(anchor.frame + math.ceil((time_s - anchor.time_s) * fps - 1e-6))


def first_index_at_or_after(observations: Sequence[Observation], time_s: float) -> int:
    """Index of the first observation at or after ``time_s`` (the last one when none is): a release's
    ``first_flight_index``, where the fit's free-flight samples start."""
    return next((i for i, o in enumerate(observations) if o.time_s >= time_s - 1e-9), len(observations) - 1)


def find_release(flight: Flight, fps: float, wrist: WristTrack | None = None) -> Release:
    """The release of one flight: its first free-flight frame and the (sub-frame) release time.

    Args:
        flight: tracked observations (distorted pixels); predicted (bridged) samples are not used
            for the change point.
        fps: video frame rate.
        wrist: optional shooting-wrist track; the first of 2 consecutive frames with the wrist off
            the ball bounds the release from above (the ball leaves the hand before the wrist is seen
            apart from it) and breaks ties when the ball alone cannot time the release.

    Returns:
        Release with ``frame`` = the first video frame at or after the release time (observed or
        not, :func:`frame_at_or_after`), ``time_s`` = the change point (sub-frame), ``confidence`` in
        [0, 1], ``method`` and ``first_flight_index`` (index into flight.observations: the first
        observation at or after the release time); a :class:`KinematicRelease` whose
        ``time_sigma_s`` is the 1-sigma of the time from the change-point profile.
    """
    obs = flight.observations
    det = [i for i, o in enumerate(obs) if o.source == "detected" and math.isfinite(o.u) and math.isfinite(o.v)]
    if not det:
        o = obs[0]
        return KinematicRelease(o.frame, o.time_s, 0.0, "kinematic:no-detections", 0)
    t = np.array([obs[i].time_s for i in det])
    frames = np.array([obs[i].frame for i in det])
    uv = np.array([[obs[i].u, obs[i].v] for i in det])
    sigma = noise_from_differences(frames, uv, order=3, floor=0.05, default=1.0)
    t_wrist = _wrist_release_time(flight, fps, wrist) if wrist is not None else None

    detail = release_profile(t, uv, fps, sigma)
    method = "kinematic"
    if detail is not None and t_wrist is not None:
        # The wrist separates AFTER release: scan no later than it, and not much before.
        detail_w = release_profile(t, uv, fps, sigma, t_lo=max(float(t[0]), t_wrist - 0.12),
                                   t_hi=t_wrist)
        if detail_w is not None and (detail.jump_z < JUMP_Z_ABRUPT or detail.jump_ratio < JUMP_MIN_G
                                     or detail.t_release_s > t_wrist):
            detail = detail_w
            method = "kinematic+wrist"

    radii = np.array([obs[i].radius_px for i in det])
    if (detail is None or detail.n_hand == 0 or detail.delta_chi2 < 9.0
            or (detail.hand_ratio < HAND_MIN_G and not _pushed_off_the_flight(detail, t, uv, radii))):
        # No hand phase in the track: the ball was already flying at its first sample (or the flight
        # is too short to tell). The chi^2 gain alone does not show a hand: on real footage the
        # detector's errors are correlated from frame to frame (differences understate them) and the
        # image track bends off a cubic, so a hinge that explains a pixel of misfit is "significant"
        # at any sigma the differences give; a push is several g of extra acceleration, a bend is not.
        # Where the splitter found the track ballistic from: the track's start when it starts in
        # flight, else past a held phase too rough or too short for a change point (the search
        # back from a flight finds the ball in the hands at the set point).
        t_start = float(t[0])
        if flight.ballistic_start_frame is not None:
            t_start = next((float(tt) for tt, ff in zip(t, frames, strict=True) if ff >= flight.ballistic_start_frame), t_start)
        t_r = t_start if t_wrist is None else min(t_start, t_wrist)
        conf = 0.3
        sig_t = float("nan")
        method = "kinematic:track-start" if t_wrist is None else "wrist"
    else:
        t_r = detail.t_release_s
        sig_t = detail.time_sigma_s
        frames_sigma = detail.time_sigma_s * fps
        conf = 1.0 / (1.0 + frames_sigma**2)
        if detail.jump_z < JUMP_Z_ABRUPT or detail.jump_ratio < JUMP_MIN_G:
            # The push fades out: the ball alone cannot time the release (docs/physics.md, P13: 15-45 ms), so
            # neither the profile's width nor a high confidence can stand.
            conf = min(conf, 0.35)
            sig_t = max(sig_t, FADING_TIME_SIGMA_S)
            method += ":fading"
    first = first_index_at_or_after(obs, t_r)
    logger.debug("release at %.4f s (frame %d), sigma %.1f ms, method %s", t_r, obs[first].frame,
                 (detail.time_sigma_s * 1e3) if detail else float("nan"), method)
    return KinematicRelease(frame=frame_at_or_after(obs, t_r, fps), time_s=t_r, confidence=float(round(conf, 3)),
                            method=method, first_flight_index=first, time_sigma_s=float(sig_t))


def release_time_sigma(flight: Flight, fps: float, release: Release) -> float:
    """1-sigma (s) of a kinematic release time from the change-point profile (NaN when unknown)."""
    obs = flight.observations
    det = [o for o in obs if o.source == "detected" and math.isfinite(o.u)]
    if len(det) < 8:
        return float("nan")
    t = np.array([o.time_s for o in det])
    frames = np.array([o.frame for o in det])
    uv = np.array([[o.u, o.v] for o in det])
    sigma = noise_from_differences(frames, uv, order=3, floor=0.05, default=1.0)
    if release.method.startswith("kinematic:track-start") or release.method == "wrist":
        return float("nan")
    d = release_profile(t, uv, fps, sigma, t_lo=release.time_s - 0.05, t_hi=release.time_s + 0.05)
    return float(d.time_sigma_s) if d is not None else float("nan")


HELD_TAIL_MAX_GAP_S = 0.5      # a held ball's track ends at most this long before the flight's first sample
HELD_TAIL_MAX_RADII = 3.0      # ...its last position within this many ball radii of the flight carried back
                               # (the push bends the hand's path off the flight's: outdoor clip 2.5)
HELD_TAIL_RADIUS_TOL = 0.25    # ...and its apparent radius within this fraction of the flight's
HELD_TAIL_FIT_S = 0.3          # the flight is carried back by a parabola fitted over its first this long
HELD_TAIL_MIN_FIT = 6          # ...on at least this many detected samples


def _pushed_off_the_flight(detail: ReleaseDetail, t: np.ndarray, uv: np.ndarray, radii: np.ndarray) -> bool:
    """Whether a hand phase too weak on average for ``HAND_MIN_G`` is still plainly a hand's push.

    The mean extra acceleration of a short push that builds up over a few frames (the ball starts
    from rest in the hands) can stay under ``HAND_MIN_G`` while the release itself is abrupt: the
    acceleration jumps at the change point (``JUMP_Z_ABRUPT``, ``JUMP_MIN_G``, the thresholds of an
    abrupt release) and the samples before it lie off the free flight carried back by more than the
    ball's own radius. A detector's error or a bent track is a pixel, not a ball's width: only a hand
    moves the ball that far off its flight. When the hand phase's own samples are rough (fingers over
    the ball: the measured centre jitters by a few pixels, the noise estimate from the differences
    grows and the jump loses its significance), a jump of at least ``JUMP_MIN_G`` still stands when
    at least ``PUSH_MIN_SAMPLES`` samples before it lie more than ``PUSH_OFF_RADII`` radii off the
    flight carried back: a hand phase tracked that long and that far off is no detector's error.

    Args:
        detail: the change-point profile of the flight.
        t: float64 (N,) times of the detected samples, seconds.
        uv: float64 (N, 2) their image positions, pixels.
        radii: float64 (N,) their apparent radii, pixels (NaN where unmeasured).
    """
    if detail.jump_ratio < JUMP_MIN_G:
        return False
    free = t > detail.t_release_s
    hand = ~free
    if free.sum() < 4 or not hand.any():
        return False
    tf = t[free] - detail.t_release_s
    dev = np.zeros(int(hand.sum()))
    for k in range(2):
        c = np.polyfit(tf, uv[free, k], 2)
        dev = np.maximum(dev, np.abs(np.polyval(c, t[hand] - detail.t_release_s) - uv[hand, k]))
    r = float(np.nanmedian(radii)) if np.isfinite(radii).any() else float("nan")
    if not np.isfinite(r):
        return False
    if detail.jump_z >= JUMP_Z_ABRUPT:
        return bool(float(dev.max()) > r)
    return int(np.count_nonzero(dev > PUSH_OFF_RADII * r)) >= PUSH_MIN_SAMPLES


def held_tail(flight: Flight, others: Sequence[Observation], fps: float,
              blocked: Sequence[tuple[float, float]] = ()) -> tuple[float, float, Observation] | None:
    """The held ball's last observation on the track that ended just before ``flight`` began (the
    guards of :func:`release_from_held_tail`), as (t_meet s, its distance px from the flight carried
    back, the observation); None when no track qualifies."""
    det = [o for o in flight.observations if o.source == "detected" and math.isfinite(o.u) and math.isfinite(o.v)]
    if len(det) < HELD_TAIL_MIN_FIT:
        return None
    t_f = det[0].time_s
    fit_obs = [o for o in det if o.time_s <= t_f + HELD_TAIL_FIT_S + 1e-9]
    if len(fit_obs) < HELD_TAIL_MIN_FIT:
        fit_obs = det[:HELD_TAIL_MIN_FIT]
    t = np.array([o.time_s for o in fit_obs]) - t_f
    A = np.stack([np.ones_like(t), t, t * t], axis=1)
    coef, *_ = np.linalg.lstsq(A, np.array([[o.u, o.v] for o in fit_obs]), rcond=None)
    radii = [o.radius_px for o in fit_obs if math.isfinite(o.radius_px) and o.radius_px > 0]
    if not radii:
        return None
    r_flight = float(np.median(radii))
    flight_tracks = {o.track_id for o in flight.observations}
    by_track: dict[int, list[Observation]] = {}
    for o in others:
        if o.track_id not in flight_tracks:
            by_track.setdefault(o.track_id, []).append(o)
    best: tuple[float, float, Observation] | None = None
    for obs in by_track.values():
        if max(o.time_s for o in obs) >= t_f - 1e-9:
            continue   # still there when the flight is: another ball, not the one that flies
        held = [o for o in obs if o.source == "detected" and math.isfinite(o.radius_px)]
        if not held:
            continue
        last = max(held, key=lambda o: o.time_s)
        t_e = last.time_s
        if t_f - t_e > HELD_TAIL_MAX_GAP_S + 1e-9:
            continue
        if abs(last.radius_px - r_flight) > HELD_TAIL_RADIUS_TOL * r_flight:
            continue
        if any(a < t_f and b > t_e for a, b in blocked):
            continue
        # the flight carried back over [t_e, t_f] on a 0.01-frame grid, nearest the held position
        grid = np.arange(t_e - t_f, 1e-9, 0.01 / fps)
        G = np.stack([np.ones_like(grid), grid, grid * grid], axis=1) @ coef
        d = np.hypot(G[:, 0] - last.u, G[:, 1] - last.v)
        k = int(np.argmin(d))
        if d[k] > HELD_TAIL_MAX_RADII * r_flight:
            continue
        t_meet = float(grid[k]) + t_f
        if best is None or t_e > best[2].time_s:
            best = (t_meet, float(d[k]), last)
    return best


def release_from_held_tail(flight: Flight, rel: Release, others: Sequence[Observation], fps: float,
                           blocked: Sequence[tuple[float, float]] = ()) -> KinematicRelease | None:
    """A release the flight's own track cannot time (``kinematic:track-start``), bracketed by the held
    ball's last observations on another track.

    The tracker often loses the ball in the shooter's hands and finds it again only in flight, a few
    frames after the release, as a new track. The track that ended just before (the ball carried into
    the set point) brackets the release from below: the hand pushes the ball FORWARD along the path it
    then flies, so the ball leaves the fingers at a point of the free flight beyond the held ball's
    last position, i.e. no earlier than the instant ``t_meet`` at which the flight, carried back in time
    (a parabola per image coordinate over its first ``HELD_TAIL_FIT_S``), passes nearest that position
    (and no earlier than the held sample itself). The flight's first sample bounds it from above. What
    happened in between nobody saw (the hand's push may be anything), so the release time is the middle
    of ``[max(t_held, t_meet), t_first]`` with the 1-sigma of a uniform spread over it (width / sqrt 12).

    The change-point model (:func:`release_profile`) is not used across the gap: with the hand phase
    ending several frames before the flight's first sample its hinge is fitted to nothing near the
    change point, and on the real outdoor clip it put the release 2 frames early with a 0.25-frame
    sigma that nothing supports.

    Guards (otherwise None): ``rel`` came from the flight's start; the candidate tail is the last
    detected observation of a track (not the flight's) that has no observation at or after the
    flight's first sample, ending at most ``HELD_TAIL_MAX_GAP_S`` before it; its apparent radius
    within ``HELD_TAIL_RADIUS_TOL`` of the flight's; the flight carried back passes within
    ``HELD_TAIL_MAX_RADII`` ball radii of it; no ``blocked`` interval (another flight's span, s)
    overlaps the gap. Of several, the latest tail.

    Args:
        flight: the flight (its first detected samples are carried back).
        rel: its release from :func:`find_release`.
        others: observations of other tracks (of no candidate flight).
        fps: frame rate.
        blocked: time spans (s) of other candidate flights.
    """
    if rel.method != "kinematic:track-start":
        return None
    best = held_tail(flight, others, fps, blocked)
    t_f = next((o.time_s for o in flight.observations if o.source == "detected" and math.isfinite(o.u)
                and math.isfinite(o.v)), 0.0)
    if best is None:
        return None
    t_meet, dist, last = best
    lo = max(last.time_s, t_meet)
    t_r = 0.5 * (lo + t_f)
    sig_t = max((t_f - lo) / math.sqrt(12.0), MIN_TIME_SIGMA_FRAMES / fps)
    conf = min(rel.confidence, 1.0 / (1.0 + (sig_t * fps) ** 2)) if rel.confidence > 0 else 0.0
    logger.debug("release from the held tail at frame %d (%.1f px from the flight carried back): "
                 "%.4f s in [%.4f, %.4f]", last.frame, dist, t_r, lo, t_f)
    own = flight.observations
    return KinematicRelease(frame=frame_at_or_after(own, t_r, fps), time_s=t_r, confidence=float(round(conf, 3)),
                            method="kinematic:held-tail", first_flight_index=first_index_at_or_after(own, t_r),
                            time_sigma_s=float(sig_t))
