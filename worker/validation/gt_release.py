"""The GT release ``T_GT`` and the GT shots (the study's Section 5.3; docs/validation.md, step 1).

Savitzky-Golay (window 25, order 2) second derivative of the 240 Hz vertical position; after an initial
upward acceleration, the first sample where a_y stays within +/-1.0 m/s^2 of -9.81 for 0.05 s. The GT
segment runs from ``T_GT`` to the impact and is fitted with the drag ODE. Entry point:
:func:`find_gt_releases` (tuned by :class:`GtReleaseParams`) -> [:class:`GtShot`].
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from worker.pipeline import physics
from worker.pipeline.types import PhysicsParams
from worker.validation.jsonable import json_ready
from worker.validation.truth_io import Truth, regrid

logger = logging.getLogger(__name__)

#: The study's physics for the GT fit (Section 3): g = 9.81 m/s^2, quadratic drag, no buoyancy or lift.
STUDY_GT_PHYSICS = PhysicsParams(g_mps2=9.81, buoyancy=False)


@dataclass(frozen=True)
class GtReleaseParams:
    """Settings of the GT release heuristic (defaults: the study's Section 5.3).

    Attributes:
        window: Savitzky-Golay window, samples (the study: 25 at 240 Hz).
        order: Savitzky-Golay polynomial order (2).
        g_mps2: the gravity the band is centred on (free fall reads a_y = -g).
        tol_mps2: half-width of the gravity band (1.0).
        min_duration_s: a_y must stay in the band this long (0.05 s, 12 samples at 240 Hz).
        launch_accel_mps2: a_y above this arms the search ("an initial upward acceleration").
        horiz_tol_mps2: free flight ends when the smoothed horizontal acceleration exceeds this
            (a board impact reverses X but may leave a_y in the band); drag and lift stay well below.
        extend_tol_m: after the smoothed signal leaves the band, the raw positions are followed while
            they stay this close to the free-flight fit (recovers the samples the smoothing window
            smeared); at least 4 times the fit's RMS residual is used.
        end_persist_s: the flight ends when the acceleration stays out of the band this long (or
            leaves it by three times the tolerance); shorter excursions are mocap noise.
        min_flight_s: shorter free flights are not shots.
        min_speed_mps: slower free flights are not shots (a small bounce or a ball rolling off the
            rim; a shot that reaches a basket leaves the hand at 3 m/s or more).
        reject_bounces: drop "launches" that are impacts: a short upward acceleration of a ball that
            was falling faster than ``bounce_fall_mps`` (a floor bounce or a drop), not a hand's push.
        bounce_fall_mps: see ``reject_bounces``.
        bounce_max_push_s: an upward acceleration lasting longer than this is a hand, not a bounce.
        max_gap_s: gaps of lost samples up to this long are bridged linearly; longer gaps split the
            trajectory.
        refine: use the change-point release (see ``_change_point``) as T_GT instead of the study's
            heuristic (off by default: the study's definition, whose delay is then reported).
        refine_window: samples before the heuristic's T_GT searched by the change-point fit.
        fit_model: ``study`` (the GT segment fitted with the given physics, as the study) or
            ``free`` (effective gravity and lift fitted too; see ``_fit_gt``).
    """

    window: int = 25
    order: int = 2
    g_mps2: float = 9.81
    tol_mps2: float = 1.0
    min_duration_s: float = 0.05
    launch_accel_mps2: float = 2.0
    horiz_tol_mps2: float = 3.0
    extend_tol_m: float = 0.004
    end_persist_s: float = 0.025
    min_flight_s: float = 0.1
    min_speed_mps: float = 2.0
    reject_bounces: bool = True
    bounce_fall_mps: float = 1.0
    bounce_max_push_s: float = 0.25
    max_gap_s: float = 0.05
    refine: bool = False
    fit_model: str = "study"
    refine_window: int = 25


@dataclass(frozen=True)
class GtShot:
    """One ground-truth shot: release by the heuristic, free-flight segment and fitted parameters.

    Attributes:
        t_gt_s: T_GT, seconds (truth time base).
        index: sample index of T_GT in the truth.
        end_index: last sample of the free-flight segment (inclusive).
        t_end_s: time of that sample (the impact), seconds.
        p_gt_m: (3,) raw truth position at T_GT, metres.
        p0_m, v0_mps: (3,) fitted state at T_GT (drag ODE), metres and m/s.
        speed_mps, elevation_deg, azimuth_deg: from v0_mps (the study's definitions).
        fit_rmse_m: RMS 3D residual of the fit over the segment, metres.
        t_arm_s: start of the upward acceleration that armed the search.
        t_refined_s: change-point release estimate (sub-sample; a diagnostic unless ``refine``).
        true_release_s: first ``flight`` sample of the phase column (None without phases).
        delay_s: T_GT - true_release_s (None without phases).
    """

    t_gt_s: float
    index: int
    end_index: int
    t_end_s: float
    p_gt_m: np.ndarray
    p0_m: np.ndarray
    v0_mps: np.ndarray
    speed_mps: float
    elevation_deg: float
    azimuth_deg: float
    fit_rmse_m: float
    t_arm_s: float
    t_refined_s: float
    true_release_s: float | None = None
    delay_s: float | None = None
    physics: PhysicsParams = field(default_factory=lambda: STUDY_GT_PHYSICS)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (lists and floats)."""
        return json_ready({
            "t_gt_s": self.t_gt_s, "t_end_s": self.t_end_s, "index": self.index, "end_index": self.end_index,
            "p_gt_m": self.p_gt_m, "p0_m": self.p0_m, "v0_mps": self.v0_mps,
            "speed_mps": self.speed_mps, "elevation_deg": self.elevation_deg,
            "azimuth_deg": self.azimuth_deg, "fit_rmse_m": self.fit_rmse_m, "t_arm_s": self.t_arm_s,
            "t_refined_s": self.t_refined_s, "true_release_s": self.true_release_s,
            "release_delay_s": self.delay_s,
        })


def _fill_gaps(times: np.ndarray, xyz: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, list[slice]]:
    """Bridge short NaN gaps linearly; return the filled positions and the runs of finite samples."""
    xyz = xyz.copy()
    finite = np.all(np.isfinite(xyz), axis=1)
    idx = np.flatnonzero(finite)
    if idx.size == 0:
        return xyz, []
    # Interior gaps no longer than max_gap_s are interpolated (mocap drops a frame or two).
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b - a > 1 and times[b] - times[a] <= max_gap_s + 1e-9:
            w = (times[a + 1:b] - times[a]) / (times[b] - times[a])
            xyz[a + 1:b] = xyz[a] + w[:, None] * (xyz[b] - xyz[a])
    finite = np.all(np.isfinite(xyz), axis=1)
    runs: list[slice] = []
    i, n = 0, finite.size
    while i < n:
        if not finite[i]:
            i += 1
            continue
        j = i
        while j < n and finite[j]:
            j += 1
        runs.append(slice(i, j))
        i = j
    return xyz, runs


def smoothed_acceleration(truth: Truth, params: GtReleaseParams | None = None) -> np.ndarray:
    """Savitzky-Golay second derivative of the truth positions, float64 (N, 3) m/s^2 (NaN in gaps).

    ``truth`` must be on a uniform grid (``truth_io.regrid``); N is its length.

    The study's Section 5.3 filter (window 25, order 2, delta = the sample period) applied to each
    run of finite samples; runs shorter than the window stay NaN.
    """
    prm = params or GtReleaseParams()
    truth = regrid(truth)
    dt = 1.0 / truth.rate_hz
    xyz, runs = _fill_gaps(truth.times_s, truth.xyz, prm.max_gap_s)
    acc = np.full_like(xyz, np.nan)
    for r in runs:
        if r.stop - r.start < prm.window:
            continue
        acc[r] = savgol_filter(xyz[r], prm.window, prm.order, deriv=2, delta=dt, axis=0)
    return acc


def find_gt_releases(truth: Truth, params: GtReleaseParams | None = None,
                     physics_params: PhysicsParams | None = None) -> list[GtShot]:
    """Every shot in a truth trajectory: the study's GT release heuristic and drag-ODE fit.

    Args:
        truth: the mocap trajectory (any rate; the window is in samples, 25 as the study at 240 Hz).
        params: heuristic settings (default: the study's).
        physics_params: physics of the GT fit (default: the study's, g 9.81 without buoyancy).

    Returns:
        GT shots in time order.
    """
    prm = params or GtReleaseParams()
    phys = physics_params or STUDY_GT_PHYSICS
    if len(truth) < prm.window:
        return []
    truth = regrid(truth)
    dt = 1.0 / truth.rate_hz
    t = truth.times_s
    xyz, _ = _fill_gaps(t, truth.xyz, prm.max_gap_s)
    acc = smoothed_acceleration(truth, prm)
    vel = np.full_like(xyz, np.nan)
    _, runs = _fill_gaps(t, truth.xyz, prm.max_gap_s)
    for r in runs:
        if r.stop - r.start >= prm.window:
            vel[r] = savgol_filter(xyz[r], prm.window, prm.order, deriv=1, delta=dt, axis=0)
    ay = acc[:, 1]
    a_h = np.hypot(acc[:, 0], acc[:, 2])
    with np.errstate(invalid="ignore"):
        in_band = np.abs(ay + prm.g_mps2) <= prm.tol_mps2
        flying = in_band & (a_h <= prm.horiz_tol_mps2)
        up = ay > prm.launch_accel_mps2
    m = max(1, int(math.ceil(prm.min_duration_s / dt - 1e-9)))
    n = len(truth)
    shots: list[GtShot] = []
    armed = False
    arm_start = 0
    i = 0
    while i < n:
        if up[i]:
            if not armed:
                arm_start = i  # the first upward acceleration since the last flight: the launch
            armed = True
            i += 1
            continue
        if not armed or not in_band[i] or i + m > n or not np.all(in_band[i:i + m]):
            i += 1
            continue
        # Free flight from i; it ends where the smoothed signal leaves the flight band for good (a
        # short excursion of mocap noise is not an impact; a large one is).
        j = _flight_end(i, flying, ay, a_h, prm, dt)
        armed = False
        if prm.reject_bounces and _is_bounce(vel, up, arm_start, i, dt, prm):
            logger.debug("truth %s: upward acceleration at %.3f s is an impact, not a launch",
                         truth.source, t[arm_start])
            i = j + 1
            continue
        shot = _gt_shot(truth, xyz, i, j, arm_start, prm, phys)
        if shot is not None:
            shots.append(shot)
            j = shot.end_index
        i = j + 1
    return shots


def _flight_end(i: int, flying: np.ndarray, ay: np.ndarray, a_h: np.ndarray, prm: GtReleaseParams,
                dt: float) -> int:
    """Last sample of the free flight that starts at sample i."""
    n = flying.size
    persist = max(1, int(round(prm.end_persist_s / dt)))
    with np.errstate(invalid="ignore"):
        big = (np.abs(ay + prm.g_mps2) > 3.0 * prm.tol_mps2) | (a_h > 3.0 * prm.horiz_tol_mps2) | ~np.isfinite(ay)
    j = i
    k = i + 1
    while k < n:
        if flying[k]:
            j = k
            k += 1
            continue
        if big[k]:
            break
        run_end = k
        while run_end < n and not flying[run_end] and not big[run_end]:
            run_end += 1
        if run_end - k >= persist or run_end >= n or big[min(run_end, n - 1)]:
            break
        k = run_end  # a brief excursion: the flight goes on
    return j


def _is_bounce(vel: np.ndarray, up: np.ndarray, arm_start: int, i_gt: int, dt: float,
               prm: GtReleaseParams) -> bool:
    """Whether the upward acceleration before a free flight was an impact (bounce) rather than a push."""
    if (i_gt - arm_start) * dt > prm.bounce_max_push_s:
        return False
    lo = max(0, arm_start - prm.window // 2)
    vy_before = vel[lo:arm_start + 1, 1]
    vy_before = vy_before[np.isfinite(vy_before)]
    return bool(vy_before.size and float(np.min(vy_before)) < -prm.bounce_fall_mps)


def _gt_shot(truth: Truth, xyz: np.ndarray, i: int, j: int, arm_start: int, prm: GtReleaseParams,
             phys: PhysicsParams) -> GtShot | None:
    t = truth.times_s
    n = len(truth)
    dt = 1.0 / truth.rate_hz
    if (t[j] - t[i]) < prm.min_flight_s or j - i + 1 < 4:
        return None
    seg = slice(i, j + 1)
    if not np.all(np.isfinite(xyz[seg])):
        return None
    # The smoothing window makes a_y leave the band about half a window before the impact: follow the
    # raw samples forward while they still continue the flight's last 0.2 s (a local quadratic, which
    # needs no physics model), then fit the drag ODE on the whole segment.
    stop = min(n - 1, j + prm.window)
    if stop > j:
        tail = np.arange(max(i, j - int(round(0.2 / dt)) + 1), j + 1)
        tau = t[tail] - t[j]
        A = np.stack([np.ones_like(tau), tau, tau * tau], axis=1)
        coef, *_ = np.linalg.lstsq(A, xyz[tail], rcond=None)
        local_rms = float(np.sqrt(np.mean(np.sum((A @ coef - xyz[tail]) ** 2, axis=1))))
        tol = max(prm.extend_tol_m, 4.0 * local_rms)
        ahead = np.arange(j + 1, stop + 1)
        ta = t[ahead] - t[j]
        pred = np.stack([np.ones_like(ta), ta, ta * ta], axis=1) @ coef
        dev = np.linalg.norm(pred - xyz[ahead], axis=1)
        ok = np.isfinite(dev) & (dev <= tol)
        k = 0
        while k < ok.size and ok[k]:
            k += 1
        j = j + k
        seg = slice(i, j + 1)
    p0, v0, rmse, phys = _fit_gt(t[seg], xyz[seg], phys, float(t[i]), prm.fit_model)
    speed, elev, azim = physics.release_angles(v0)
    if speed < prm.min_speed_mps:
        logger.debug("truth %s: a %.2f m/s free flight at %.3f s is not a shot", truth.source, speed, t[i])
        return None
    t_refined = _change_point(t, xyz, i, arm_start, p0, v0, phys, prm)
    i_use = i
    if prm.refine:
        # The first sample at or after the change point: the first free-flight sample.
        i_use = int(np.searchsorted(t, t_refined - 1e-9))
        seg = slice(i_use, j + 1)
        p0, v0, rmse, phys = _fit_gt(t[seg], xyz[seg], phys, float(t[i_use]), prm.fit_model)
        speed, elev, azim = physics.release_angles(v0)
    true_rel, delay = None, None
    if truth.phase is not None:
        true_rel = _true_release(truth, i_use, arm_start)
        if true_rel is not None:
            delay = float(t[i_use] - true_rel)
    return GtShot(t_gt_s=float(t[i_use]), index=i_use, end_index=j, t_end_s=float(t[j]),
                  p_gt_m=xyz[i_use].copy(), p0_m=p0, v0_mps=v0, speed_mps=speed, elevation_deg=elev,
                  azimuth_deg=azim, fit_rmse_m=rmse, t_arm_s=float(t[arm_start]),
                  t_refined_s=float(t_refined), true_release_s=true_rel, delay_s=delay, physics=phys)


def _fit_gt(times: np.ndarray, pts: np.ndarray, phys: PhysicsParams, t0: float, model: str
            ) -> tuple[np.ndarray, np.ndarray, float, PhysicsParams]:
    """Fit the GT segment: the study's fixed physics, or with gravity and lift free.

    ``study``: ``physics.fit_3d`` with ``phys`` (the study: g 9.81, drag, no buoyancy or lift).
    ``free``: also fits the effective gravity and a Magnus lift coefficient (a real ball has buoyancy
    and backspin; a fixed model bends the fitted release state toward the wrong curve).

    Returns:
        p0 (3,) m, v0 (3,) m/s at t0, RMS 3D residual m, and the physics used (fitted for ``free``).
    """
    if model == "study":
        p0, v0, rmse = physics.fit_3d(times, pts, phys, t0_s=t0)
        return p0, v0, rmse, phys
    if model != "free":
        raise ValueError(f"fit_model must be 'study' or 'free', not {model!r}")
    from dataclasses import replace

    from scipy.optimize import least_squares

    p_init, v_init, _ = physics.fit_3d(times, pts, phys, t0_s=t0)

    def resid(x: np.ndarray) -> np.ndarray:
        ph = replace(phys, g_mps2=float(x[6]), buoyancy=False, lift_per_speed=float(x[7]))
        return (physics.simulate(x[:3], x[3:6], times, ph, t0) - pts).ravel()

    x0 = np.concatenate([p_init, v_init, [phys.g_eff, phys.lift_per_speed]])
    sol = least_squares(resid, x0, method="trf", x_scale=np.array([0.1] * 3 + [1.0] * 3 + [1.0, 0.01]))
    fitted = replace(phys, g_mps2=float(sol.x[6]), buoyancy=False, lift_per_speed=float(sol.x[7]))
    res = sol.fun.reshape(-1, 3)
    rmse = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    return sol.x[:3].copy(), sol.x[3:6].copy(), rmse, fitted


def _change_point(t: np.ndarray, xyz: np.ndarray, i: int, arm_start: int, p0: np.ndarray, v0: np.ndarray,
                  phys: PhysicsParams, prm: GtReleaseParams) -> float:
    """Release time by a change-point fit on the raw samples before T_GT (a diagnostic by default).

    Before the release the ball departs from the fitted free flight as ``0.5 da (t_c - t)^2`` (the
    hand's extra acceleration ``da`` switching off at ``t_c``); ``t_c`` is searched on a 1/20 sample
    grid over ``refine_window`` samples before T_GT, ``da`` (3,) solved by least squares for each.
    """
    lo = max(arm_start, i - prm.refine_window)
    if i - lo < 3:
        return float(t[i])
    idx = np.arange(lo, i + 1)
    d = xyz[idx] - physics.simulate(p0, v0, t[idx], phys, float(t[i]))
    if not np.all(np.isfinite(d)):
        return float(t[i])
    cand = np.linspace(t[lo], t[i], (i - lo) * 20 + 1)
    b = 0.5 * np.clip(cand[:, None] - t[idx][None, :], 0.0, None) ** 2  # (C, M)
    bb = np.sum(b * b, axis=1)
    bd = b @ d  # (C, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = np.where(bb > 0, np.sum(bd * bd, axis=1) / bb, 0.0)
    # SSE = |d|^2 - |b.d|^2 / |b|^2: maximise the explained part.
    return float(cand[int(np.argmax(gain))])


def _true_release(truth: Truth, i: int, arm_start: int) -> float | None:
    """The first ``flight`` sample of the run that contains or precedes sample i (the exact release)."""
    ph = truth.phase
    assert ph is not None
    lo = max(0, min(arm_start, i) - int(round(0.5 * truth.rate_hz)))
    for k in range(i, lo - 1, -1):
        if ph[k] == "flight" and (k == 0 or ph[k - 1] != "flight"):
            return float(truth.times_s[k])
    # T_GT fell before the labelled release (the heuristic fired early): look ahead a little.
    hi = min(len(ph) - 1, i + int(round(0.5 * truth.rate_hz)))
    for k in range(i + 1, hi + 1):
        if ph[k] == "flight" and ph[k - 1] != "flight":
            return float(truth.times_s[k])
    return None
