"""Validation against ground truth: the reference study's Section 5, so our figures stand beside its Table 1.

Steps (see docs/validation.md):

1. GT release ``T_GT`` (Section 5.3): Savitzky-Golay (window 25, order 2) second derivative of the
   240 Hz vertical position; after an initial upward acceleration (a_y above ``launch_accel_mps2``),
   the first sample where a_y stays within +/-1.0 m/s^2 of -9.81 for at least 0.05 s. The GT segment
   runs from ``T_GT`` to the impact (the smoothed acceleration leaves the band, vertically or
   horizontally, then extended sample by sample while the raw positions still follow the free-flight
   fit) and is fitted with the drag ODE (``physics.fit_3d``, g 9.81, no buoyancy as in the study) to
   give P0_GT, speed, elevation and azimuth at ``T_GT``. The truth's ``phase`` column is never used to
   find ``T_GT``; when present it gives the true release, and the heuristic's delay is reported.
2. Matching (Section 5.4): each detected release time (+ the synchronisation offset) is paired with
   the nearest ``T_GT`` within +/-0.5 s, one to one, closest pairs first. Unpaired detections are
   false shots; unpaired GT shots are misses.
3. Metrics (Section 5.5) per matched shot, aggregated as mean, SD (ddof 1), median and IQR.

Time convention: ``t_truth = t_video + offset_s`` (``offset_s`` is what ``sync_offset`` returns).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from worker.pipeline import physics
from worker.pipeline.errors import TruthError
from worker.pipeline.types import PhysicsParams
from worker.validation.truth_io import Truth, regrid

logger = logging.getLogger(__name__)

#: The study's physics for the GT fit (Section 3): g = 9.81 m/s^2, quadratic drag, no buoyancy or lift.
STUDY_GT_PHYSICS = PhysicsParams(g_mps2=9.81, buoyancy=False)

#: Metric keys of the ``metrics`` object, in the study's Table 1 order.
METRIC_KEYS: tuple[str, ...] = (
    "temporal_error_s", "release_position_error_m", "initial_offset_m", "rmse_m", "max_deviation_m",
    "tracked_pct", "speed_error_mps", "elevation_error_deg", "azimuth_error_deg",
)

#: Row labels of Table 1 for each metric key.
METRIC_LABELS: dict[str, str] = {
    "temporal_error_s": "Temporal error (s)",
    "release_position_error_m": "Initial release position error (m)",
    "initial_offset_m": "Initial spatial offset at T_GT (m)",
    "rmse_m": "3D RMSE (m)",
    "max_deviation_m": "Maximum deviation (m)",
    "tracked_pct": "GT trajectory tracked (%)",
    "speed_error_mps": "Speed MAE (m/s)",
    "elevation_error_deg": "Elevation angle MAE (deg)",
    "azimuth_error_deg": "Azimuth angle MAE (deg)",
}

#: The study's Table 1 (N = 67 shots): mean, SD, median, IQR per metric.
STUDY_TABLE_1: dict[str, dict[str, float]] = {
    "temporal_error_s": {"mean": 0.0270, "sd": 0.0164, "median": 0.0250, "iqr": 0.0209},
    "release_position_error_m": {"mean": 0.4202, "sd": 0.1407, "median": 0.4052, "iqr": 0.1894},
    "initial_offset_m": {"mean": 0.3831, "sd": 0.1242, "median": 0.3725, "iqr": 0.1828},
    "rmse_m": {"mean": 0.2392, "sd": 0.0751, "median": 0.2361, "iqr": 0.0750},
    "max_deviation_m": {"mean": 0.3863, "sd": 0.1498, "median": 0.3830, "iqr": 0.1534},
    "tracked_pct": {"mean": 94.75, "sd": 11.28, "median": 100.00, "iqr": 3.55},
    "speed_error_mps": {"mean": 0.5710, "sd": 0.2233, "median": 0.6047, "iqr": 0.2938},
    "elevation_error_deg": {"mean": 13.6223, "sd": 4.4362, "median": 13.8966, "iqr": 5.7872},
    "azimuth_error_deg": {"mean": 8.8472, "sd": 3.2349, "median": 9.0655, "iqr": 4.1196},
}
STUDY_N_SHOTS = 67

#: The study's Bland-Altman figures (Section 6.2, Figure 5): bias and 95% limits of agreement, mono - GT.
STUDY_BLAND_ALTMAN: dict[str, dict[str, float]] = {
    "speed_mps": {"bias": 0.57, "loa_low": 0.1, "loa_high": 1.01},
    "elevation_deg": {"bias": -13.62, "loa_low": -22.4, "loa_high": -4.99},
    "azimuth_deg": {"bias": -8.85, "loa_low": -15.0, "loa_high": -2.55},
}

PARAM_KEYS: tuple[str, ...] = ("speed_mps", "elevation_deg", "azimuth_deg")
_PARAM_ERROR_KEY = {"speed_mps": "speed_error_mps", "elevation_deg": "elevation_error_deg",
                    "azimuth_deg": "azimuth_error_deg"}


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
        return _clean({
            "t_gt_s": self.t_gt_s, "t_end_s": self.t_end_s, "index": self.index, "end_index": self.end_index,
            "p_gt_m": self.p_gt_m, "p0_m": self.p0_m, "v0_mps": self.v0_mps,
            "speed_mps": self.speed_mps, "elevation_deg": self.elevation_deg,
            "azimuth_deg": self.azimuth_deg, "fit_rmse_m": self.fit_rmse_m, "t_arm_s": self.t_arm_s,
            "t_refined_s": self.t_refined_s, "true_release_s": self.true_release_s,
            "release_delay_s": self.delay_s,
        })


# --------------------------------------------------------------------------------------------------
# GT release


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


# --------------------------------------------------------------------------------------------------
# Result documents


@dataclass(frozen=True)
class MonoShot:
    """One detected shot of a result document, times already on the truth's time base."""

    index: int
    t_release_s: float
    p0_m: np.ndarray | None
    v0_mps: np.ndarray | None
    traj_t_s: np.ndarray
    traj_xyz: np.ndarray
    speed_mps: float | None
    elevation_deg: float | None
    azimuth_deg: float | None


def _vec3(value: Any, where: str) -> np.ndarray | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TruthError(f"result: {where} must be 3 numbers ({exc})") from exc
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise TruthError(f"result: {where} must be 3 finite numbers, got {value!r}")
    return arr


def _num(value: Any, where: str, required: bool = False) -> float | None:
    if value is None:
        if required:
            raise TruthError(f"result: {where} is missing")
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise TruthError(f"result: {where} must be a finite number, got {value!r}")
    return float(value)


def parse_result(result_doc: Mapping[str, Any], offset_s: float = 0.0) -> list[MonoShot]:
    """The detected shots of a ``monoshot.result/1`` document, shifted to the truth's time base.

    Raises:
        TruthError: the document is not a result or a shot lacks its release time.
    """
    if not isinstance(result_doc, Mapping):
        raise TruthError("result: not a JSON object")
    schema = result_doc.get("schema")
    if schema is not None and not str(schema).startswith("monoshot.result/"):
        raise TruthError(f"result: schema {schema!r} is not a monoshot result (monoshot.result/1)")
    shots = result_doc.get("shots")
    if not isinstance(shots, list):
        raise TruthError("result: no 'shots' list (is this a monoshot analyze result?)")
    out: list[MonoShot] = []
    for k, s in enumerate(shots):
        where = f"shots[{k}]"
        if not isinstance(s, Mapping) or not isinstance(s.get("release"), Mapping):
            raise TruthError(f"result: {where} has no 'release' object")
        rel = s["release"]
        t_rel = _num(rel.get("time_s"), f"{where}.release.time_s", required=True)
        assert t_rel is not None
        p0 = _vec3(rel.get("position_m"), f"{where}.release.position_m")
        v0 = _vec3(rel.get("velocity_mps"), f"{where}.release.velocity_mps")
        tt: list[float] = []
        pp: list[np.ndarray] = []
        traj = s.get("trajectory") or []
        if not isinstance(traj, list):
            raise TruthError(f"result: {where}.trajectory must be a list")
        for q, sample in enumerate(traj):
            if not isinstance(sample, Mapping):
                raise TruthError(f"result: {where}.trajectory[{q}] is not an object")
            ts = _num(sample.get("time_s"), f"{where}.trajectory[{q}].time_s", required=True)
            ps = _vec3(sample.get("position_m"), f"{where}.trajectory[{q}].position_m")
            if ps is None:
                raise TruthError(f"result: {where}.trajectory[{q}].position_m is missing")
            assert ts is not None
            tt.append(ts + offset_s)
            pp.append(ps)
        traj_t = np.asarray(tt, dtype=np.float64)
        traj_p = np.asarray(pp, dtype=np.float64).reshape(-1, 3)
        order = np.argsort(traj_t, kind="stable")
        traj_t, traj_p = traj_t[order], traj_p[order]
        if traj_t.size > 1:
            keep = np.concatenate([[True], np.diff(traj_t) > 0])
            traj_t, traj_p = traj_t[keep], traj_p[keep]
        out.append(MonoShot(index=k, t_release_s=t_rel + offset_s, p0_m=p0, v0_mps=v0, traj_t_s=traj_t,
                            traj_xyz=traj_p,
                            speed_mps=_num(s.get("speed_mps"), f"{where}.speed_mps"),
                            elevation_deg=_num(s.get("elevation_deg"), f"{where}.elevation_deg"),
                            azimuth_deg=_num(s.get("azimuth_deg"), f"{where}.azimuth_deg")))
    return out


def result_physics(result_doc: Mapping[str, Any]) -> PhysicsParams:
    """The physics a result was fitted with (its ``options.physics``), else the engine's default."""
    opts = result_doc.get("options") if isinstance(result_doc, Mapping) else None
    phys = opts.get("physics") if isinstance(opts, Mapping) else None
    if not isinstance(phys, Mapping):
        return PhysicsParams()
    names = {f.name for f in fields(PhysicsParams)}
    kwargs = {k: v for k, v in phys.items() if k in names}
    try:
        return PhysicsParams(**kwargs)
    except TypeError as exc:
        raise TruthError(f"result: options.physics is not usable ({exc})") from exc


class _MonoModel:
    """Positions and velocities of a detected shot at any time.

    With ``release.velocity_mps`` the result's fitted state is integrated with its own physics
    (``options.physics``). Otherwise the trajectory samples are used: linear interpolation inside
    their span, and a local quadratic (fitted to the samples within ``local_s`` of the asked time)
    for velocities and for extrapolation outside it; that needs no assumption about the physics.
    """

    def __init__(self, shot: MonoShot, phys: PhysicsParams, local_s: float = 0.1) -> None:
        self.shot = shot
        self.phys = phys
        self.local_s = local_s
        self._state: tuple[np.ndarray, np.ndarray, float] | None = None
        if shot.v0_mps is not None and shot.p0_m is not None:
            self._state = (shot.p0_m, shot.v0_mps, shot.t_release_s)
            self.source = "velocity"
        elif shot.traj_t_s.size >= 3:
            self.source = "trajectory"
        else:
            self.source = "none"

    def samples(self, t_lo: float, t_hi: float, rate_hz: float = 240.0) -> tuple[np.ndarray, np.ndarray]:
        """The reconstructed trajectory as reported: its samples, else the model at ``rate_hz``."""
        s = self.shot
        if s.traj_t_s.size >= 2:
            return s.traj_t_s, s.traj_xyz
        if self._state is None:
            return np.empty(0), np.empty((0, 3))
        start = s.t_release_s
        if t_hi <= start:
            return np.empty(0), np.empty((0, 3))
        times = start + np.arange(0.0, t_hi - start + 1e-9, 1.0 / rate_hz)
        return times, self.position(times)

    def _local_quadratic(self, t_s: float) -> np.ndarray | None:
        """Polynomial coefficients (deg + 1, 3) [p, v, a/2, ...] about t_s from the nearest samples."""
        s = self.shot
        if s.traj_t_s.size < 3:
            return None
        ts = s.traj_t_s
        anchor = float(np.clip(t_s, ts[0], ts[-1]))
        sel = np.abs(ts - anchor) <= self.local_s
        if int(sel.sum()) < 3:
            sel = np.zeros(ts.size, dtype=bool)
            sel[np.argsort(np.abs(ts - anchor))[:3]] = True
        tau = ts[sel] - t_s
        # A cubic where the samples allow: drag changes the acceleration along a 0.1 s window.
        deg = 3 if int(sel.sum()) >= 6 else 2
        A = np.stack([tau**k for k in range(deg + 1)], axis=1)
        coef, *_ = np.linalg.lstsq(A, s.traj_xyz[sel], rcond=None)
        return coef

    def position(self, times: np.ndarray) -> np.ndarray:
        """(N, 3) positions; inside the sample span by interpolation, outside by the model."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        s = self.shot
        out = np.full((times.size, 3), np.nan)
        inside = np.zeros(times.size, dtype=bool)
        if s.traj_t_s.size >= 2:
            inside = (times >= s.traj_t_s[0] - 1e-9) & (times <= s.traj_t_s[-1] + 1e-9)
            for c in range(3):
                out[inside, c] = np.interp(times[inside], s.traj_t_s, s.traj_xyz[:, c])
        outside = np.flatnonzero(~inside)
        if outside.size and self._state is not None:
            p0, v0, t0 = self._state
            out[outside] = physics.simulate(p0, v0, times[outside], self.phys, t0)
        elif outside.size:
            for k in outside:
                coef = self._local_quadratic(float(times[k]))
                if coef is not None:
                    out[k] = coef[0]
        return out

    def velocity(self, t_s: float) -> np.ndarray | None:
        """(3,) velocity at t_s, m/s (None when the result gives no way to know)."""
        if self._state is not None:
            p0, v0, t0 = self._state
            return physics.state_at(p0, v0, t_s, self.phys, t0)[1]
        coef = self._local_quadratic(t_s)
        return None if coef is None else coef[1]


# --------------------------------------------------------------------------------------------------
# Matching and metrics


def match_shots(t_mono_s: Sequence[float], t_gt_s: Sequence[float], tolerance_s: float = 0.5
                ) -> list[tuple[int, int]]:
    """One-to-one pairs (detection index, GT index) within +/- tolerance_s, closest pairs first."""
    pairs = sorted(((abs(a - b), i, j) for i, a in enumerate(t_mono_s) for j, b in enumerate(t_gt_s)
                    if abs(a - b) <= tolerance_s), key=lambda x: (x[0], x[1], x[2]))
    used_i: set[int] = set()
    used_j: set[int] = set()
    out: list[tuple[int, int]] = []
    for _, i, j in pairs:
        if i in used_i or j in used_j:
            continue
        used_i.add(i)
        used_j.add(j)
        out.append((i, j))
    return sorted(out)


def _wrap_deg(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


def _gt_window_end(truth: Truth, gt: GtShot, x_end: float | None) -> float:
    """End of the GT analysis window: the first crossing of X = x_end after T_GT, else the impact."""
    t = truth.times_s[gt.index:gt.end_index + 1]
    x = truth.xyz[gt.index:gt.end_index + 1, 0]
    if x_end is None:
        return float(t[-1])
    return _first_crossing(t, x, x_end, float(t[-1]))


def _first_crossing(t: np.ndarray, x: np.ndarray, x_end: float, default: float) -> float:
    """Time at which x first reaches x_end (linear between samples), else ``default``."""
    if x.size and x[0] >= x_end:
        return float(t[0])
    above = np.flatnonzero(np.isfinite(x) & (x >= x_end))
    if above.size == 0:
        return default
    k = int(above[0])
    frac = (x_end - x[k - 1]) / (x[k] - x[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def _interp_truth(truth: Truth, times: np.ndarray) -> np.ndarray:
    """Raw truth positions at ``times`` (linear between the 240 Hz samples, over lost ones), (N, 3) m."""
    ok = np.all(np.isfinite(truth.xyz), axis=1)
    return np.stack([np.interp(times, truth.times_s[ok], truth.xyz[ok, c]) for c in range(3)], axis=1)


def shot_metrics(truth: Truth, gt: GtShot, mono: MonoShot, phys_mono: PhysicsParams,
                 x_end: float | None = 2.8) -> dict[str, Any]:
    """The study's Section 5.5 metrics for one matched shot.

    Returns:
        A JSON-ready record: the nine metric keys (absolute errors), signed parameter errors, the GT
        and monocular parameters at T_GT and details (overlap, sources).
    """
    model = _MonoModel(mono, phys_mono)
    t_gt = gt.t_gt_s
    rec: dict[str, Any] = {"status": "matched", "detection_index": mono.index, "t_mono_s": mono.t_release_s,
                           "t_gt_s": t_gt}
    rec["temporal_error_signed_s"] = mono.t_release_s - t_gt
    rec["temporal_error_s"] = abs(mono.t_release_s - t_gt)
    rec["release_position_error_m"] = (float(np.linalg.norm(mono.p0_m - gt.p0_m))
                                       if mono.p0_m is not None else math.nan)
    p_at = model.position(np.array([t_gt]))[0]
    rec["initial_offset_m"] = float(np.linalg.norm(p_at - gt.p0_m))

    # Trajectory comparison over the analysis window [T_GT, GT reaches X = x_end (or its impact)],
    # on the monocular samples inside it (up to the monocular track's natural end), GT interpolated
    # to their times. The window is the GT's, in time, for both: a monocular X bias must show in the
    # RMSE, not as a shorter "tracked" percentage.
    t_win_end = _gt_window_end(truth, gt, x_end)
    tm, pm = model.samples(t_gt, t_win_end)
    if tm.size:
        keep = tm >= t_gt - 1e-9
        tm, pm = tm[keep], pm[keep]
    t_mono_end = float(tm[-1]) if tm.size else math.nan
    ov_lo = max(t_gt, float(tm[0])) if tm.size else math.nan
    ov_hi = min(t_win_end, t_mono_end) if tm.size else math.nan
    gt_dur = t_win_end - t_gt
    if tm.size and ov_hi >= ov_lo:
        sel = (tm >= ov_lo - 1e-9) & (tm <= ov_hi + 1e-9)
        ts, ps = tm[sel], pm[sel]
    else:
        ts, ps = np.empty(0), np.empty((0, 3))
    if ts.size:
        d = np.linalg.norm(ps - _interp_truth(truth, ts), axis=1)
        rec["rmse_m"] = float(np.sqrt(np.mean(d * d)))
        rec["max_deviation_m"] = float(np.max(d))
        overlap = ov_hi - ov_lo
        rec["tracked_pct"] = float(100.0 * min(1.0, overlap / gt_dur)) if gt_dur > 0 else 100.0
    else:
        overlap = 0.0
        rec["rmse_m"] = math.nan
        rec["max_deviation_m"] = math.nan
        rec["tracked_pct"] = 0.0
    rec["n_compared"] = int(ts.size)
    rec["overlap_s"] = overlap
    rec["gt_window_s"] = gt_dur

    # Release parameters on the aligned trajectories: both at T_GT.
    v_mono = model.velocity(t_gt)
    if v_mono is not None:
        sp, el, az = physics.release_angles(v_mono)
        source = model.source
    elif None not in (mono.speed_mps, mono.elevation_deg, mono.azimuth_deg):
        sp, el, az = mono.speed_mps, mono.elevation_deg, mono.azimuth_deg  # type: ignore[assignment]
        source = "reported"
    else:
        sp = el = az = math.nan
        source = "none"
    mono_params = {"speed_mps": sp, "elevation_deg": el, "azimuth_deg": az}
    signed = {"speed_mps": sp - gt.speed_mps, "elevation_deg": el - gt.elevation_deg,
              "azimuth_deg": _wrap_deg(az - gt.azimuth_deg) if math.isfinite(az) else math.nan}
    for k, ek in _PARAM_ERROR_KEY.items():
        rec[ek] = abs(signed[k])
    rec["signed"] = signed
    rec["mono"] = {**mono_params, "params_at": "t_gt", "source": source, "p0_m": mono.p0_m,
                   "position_at_t_gt_m": p_at}
    # What the user reads: the reported parameters at the detected release, against the GT free
    # flight's state at that same instant (extrapolated back through the hand phase when early).
    reported: dict[str, Any] = {}
    if None not in (mono.speed_mps, mono.elevation_deg, mono.azimuth_deg):
        _, v_gt_at = physics.state_at(gt.p0_m, gt.v0_mps, mono.t_release_s, gt.physics, t_gt)
        g_sp, g_el, g_az = physics.release_angles(v_gt_at)
        reported = {"speed_mps": mono.speed_mps - g_sp, "elevation_deg": mono.elevation_deg - g_el,  # type: ignore[operator]
                    "azimuth_deg": _wrap_deg(mono.azimuth_deg - g_az)}  # type: ignore[operator]
    rec["reported_signed_at_release"] = reported
    rec["gt"] = gt.to_dict()
    return rec


def _stats(values: Iterable[float]) -> dict[str, float | None]:
    """mean, SD (ddof 1), median and IQR (75th - 25th percentile) of the finite values (None if none)."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if arr.size == 0:
        return {"mean": None, "sd": None, "median": None, "iqr": None}
    q25, q50, q75 = np.percentile(arr, [25, 50, 75])
    return {"mean": float(np.mean(arr)), "sd": float(np.std(arr, ddof=1)) if arr.size > 1 else None,
            "median": float(q50), "iqr": float(q75 - q25)}


def _matched(records: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in records if r.get("status", "matched") == "matched"]


def aggregate(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, float | None]]:
    """The ``metrics`` object from per-shot records (matched ones; any number of clips pooled).

    Args:
        records: per-shot dicts as in ``validate(...)["shots"]`` (records whose ``status`` is not
            ``matched`` are ignored, so the ``shots`` lists of several clips can simply be concatenated).

    Returns:
        ``{metric: {"mean", "sd", "median", "iqr"}}`` for the nine METRIC_KEYS (None where no value).
    """
    rows = _matched(records)
    return {k: _stats(r.get(k, math.nan) if r.get(k) is not None else math.nan for r in rows)
            for k in METRIC_KEYS}


def bland_altman(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Bias and 95% limits of agreement (bias +/- 1.96 SD) of mono - GT for speed, elevation, azimuth.

    Returns:
        ``{param: {"n", "bias", "sd", "loa_low", "loa_high", "mean": [...], "diff": [...]}}``; the
        per-shot means ((mono + GT) / 2) and differences are kept for the plots.
    """
    rows = _matched(records)
    out: dict[str, dict[str, Any]] = {}
    for k in PARAM_KEYS:
        diffs, means = [], []
        for r in rows:
            d = (r.get("signed") or {}).get(k)
            g = (r.get("gt") or {}).get(k)
            if d is None or g is None or not math.isfinite(d):
                continue
            diffs.append(float(d))
            # mono = GT + diff; the Bland-Altman x axis is the mean of the two methods.
            means.append(float(g) + 0.5 * float(d))
        arr = np.asarray(diffs)
        if arr.size:
            bias = float(arr.mean())
            sd = float(arr.std(ddof=1)) if arr.size > 1 else math.nan
            out[k] = {"n": int(arr.size), "bias": bias, "sd": sd, "loa_low": bias - 1.96 * sd,
                      "loa_high": bias + 1.96 * sd, "mean": means, "diff": diffs}
        else:
            out[k] = {"n": 0, "bias": None, "sd": None, "loa_low": None, "loa_high": None,
                      "mean": [], "diff": []}
    return _clean(out)


def _delay_stats(records: Iterable[Mapping[str, Any]]) -> dict[str, float | None] | None:
    raw = [(r.get("gt") or {}).get("release_delay_s") for r in records if r.get("status") in
           ("matched", "missed")]
    delays = [float(d) for d in raw if d is not None]
    return _stats(delays) if delays else None


def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The validation document from per-shot records (matched, ``false_shot`` and ``missed``).

    Exactly ``matched``, ``truth_shots``, ``false_shots``, ``metrics`` and ``shots``, plus
    ``gt_release_delay_s`` when the GT shots know their true release (a phase column). Bland-Altman
    figures are derived from ``shots`` with :func:`bland_altman`.
    """
    matched = _matched(records)
    doc: dict[str, Any] = {
        "matched": len(matched),
        "truth_shots": sum(1 for r in records if r.get("status", "matched") in ("matched", "missed")),
        "false_shots": sum(1 for r in records if r.get("status") == "false_shot"),
        "metrics": aggregate(records),
        "shots": [dict(r) for r in records],
    }
    delay = _delay_stats(records)
    if delay is not None:
        doc["gt_release_delay_s"] = delay
    return _clean(doc)


def combine(docs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Pool several clips' validation documents into one (counts summed, metrics over all shots)."""
    records: list[Mapping[str, Any]] = []
    for d in docs:
        records.extend(d.get("shots", []))
    return summarize(records)


def validate(truth: Truth, result_doc: Mapping[str, Any], offset_s: float = 0.0, x_end: float | None = 2.8,
             physics: PhysicsParams | None = None, gt_params: GtReleaseParams | None = None,
             tolerance_s: float = 0.5, gt_shots: list[GtShot] | None = None) -> dict[str, Any]:
    """Validate a result document against a truth trajectory (the study's Section 5).

    Args:
        truth: the ground truth (see ``truth_io.load_truth``).
        result_doc: a ``monoshot.result/1`` document.
        offset_s: truth time = video time + offset_s (from ``sync_offset``).
        x_end: the trajectory comparison stops where X reaches this (metres; the study: 2.8 in its lab;
            None compares up to the impact).
        physics: physics of the GT fit (default: the study's, g 9.81, no buoyancy).
        gt_params: settings of the release heuristic.
        tolerance_s: matching window (+/- seconds).
        gt_shots: precomputed ``find_gt_releases`` output (to validate several results on one truth).

    Returns:
        ``{"matched", "truth_shots", "false_shots", "metrics", "shots"[, "gt_release_delay_s"]}``;
        ``shots`` holds one record per matched shot, per false shot
        (``status: false_shot``) and per missed GT shot (``status: missed``).

    Raises:
        TruthError: a malformed result document.
    """
    truth = regrid(truth)  # GT indices refer to the uniform grid
    gts = gt_shots if gt_shots is not None else find_gt_releases(truth, gt_params, physics)
    monos = parse_result(result_doc, offset_s)
    phys_mono = result_physics(result_doc)
    pairs = match_shots([m.t_release_s for m in monos], [g.t_gt_s for g in gts], tolerance_s)
    records: list[dict[str, Any]] = []
    paired_mono = {i for i, _ in pairs}
    paired_gt = {j for _, j in pairs}
    for i, j in pairs:
        rec = shot_metrics(truth, gts[j], monos[i], phys_mono, x_end)
        rec["gt_index"] = j
        records.append(rec)
    for i, m in enumerate(monos):
        if i not in paired_mono:
            near = min((abs(m.t_release_s - g.t_gt_s) for g in gts), default=math.nan)
            records.append({"status": "false_shot", "detection_index": i, "t_mono_s": m.t_release_s,
                            "nearest_gt_s": near})
    for j, g in enumerate(gts):
        if j not in paired_gt:
            records.append({"status": "missed", "gt_index": j, "t_gt_s": g.t_gt_s, "gt": g.to_dict()})
    return summarize(records)


def _clean(obj: Any) -> Any:
    """JSON-ready: numpy to Python, NaN/inf to None."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_clean(v) for v in obj.tolist()]
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


# --------------------------------------------------------------------------------------------------
# Synchronisation (Section 5.2.1): a dropped ball's first floor impact in the video and in the mocap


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
        return _clean(asdict(self))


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
    """Ball image rows per frame: (times_s (N,), v_px (N,) NaN where not found, fps, detector name)."""
    if detector not in ("auto", "engine", "simple"):
        raise ValueError(f"detector must be auto, engine or simple, not {detector!r}")
    import cv2

    frames, fps = _read_clip(clip, max_frames)
    if not frames:
        raise TruthError(f"{clip}: no frames could be read")
    h, w = frames[0].shape[:2]
    vs = np.full(len(frames), np.nan)
    name = "simple"
    try:
        from worker.pipeline.detect import detectors as detect_mod
    except ImportError:
        detect_mod = None  # type: ignore[assignment]
    if detector != "simple" and detect_mod is not None and hasattr(detect_mod, "make_detector"):
        from worker.pipeline.types import PipelineConfig

        det = detect_mod.make_detector(PipelineConfig(), (w, h))
        name = "engine-classic"
        for i, f in enumerate(frames):
            found = det.detect(f, None)
            if found:
                vs[i] = found[0].v
        if int(np.isfinite(vs).sum()) >= 10 or detector == "engine":
            return np.arange(len(frames)) / fps, vs, fps, name
        logger.info("sync: the engine's detector found the ball in %d frames; using the simple one",
                    int(np.isfinite(vs).sum()))
        vs[:] = np.nan
        name = "simple"
    # Simple detector: orange pixels that differ from the clip's median frame (what does not move).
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
    return np.arange(len(frames)) / fps, vs, fps, name


def _read_clip(clip: str | Path, max_frames: int | None) -> tuple[list[np.ndarray], float]:
    """All frames (BGR) of a short clip and its frame rate; the engine's reader when it exists."""
    path = Path(clip)
    if not path.is_file():
        raise TruthError(f"sync clip not found: {path}")
    try:
        from worker.pipeline.video import decode as video_mod
    except ImportError:
        video_mod = None  # type: ignore[assignment]
    frames: list[np.ndarray] = []
    if video_mod is not None and hasattr(video_mod, "iter_frames") and hasattr(video_mod, "probe"):
        info = video_mod.probe(path)
        for _, _, f in video_mod.iter_frames(path, 0, max_frames):
            frames.append(f)
        return frames, float(info.fps)
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise TruthError(f"{path}: cannot open the video")
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    try:
        while max_frames is None or len(frames) < max_frames:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
    finally:
        cap.release()
    if not fps or not math.isfinite(fps):
        raise TruthError(f"{path}: the video does not state its frame rate")
    return frames, fps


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
