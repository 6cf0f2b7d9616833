"""The engine's entry point: one video + one calibration -> a ``monoshot.result/1`` document.

Stages (each in its own pure module): probe and decode (video), calibration solve (calibration),
ball detection and tracking (detect, track), flight splitting (track), release (release), 3D fit
(fit), per-shot metrics (fit.shot_metrics). The CLI, the worker and notebooks all call
``analyze_video``; it never touches HTTP or a database.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from worker.pipeline import physics
from worker.pipeline.body import pose
from worker.pipeline.camera import calibration as calib_mod
from worker.pipeline.detect import detectors as detect
from worker.pipeline.errors import PipelineError
from worker.pipeline.fit import reprojection as fit
from worker.pipeline.fit import uncertainty
from worker.pipeline.options import config_from_options
from worker.pipeline.release import change_point as release
from worker.pipeline.release import net as release_net
from worker.pipeline.track import tracker as track
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationReport,
    Flight,
    Observation,
    PhysicsParams,
    PipelineConfig,
    Release,
    ShotFit,
    VideoInfo,
    WristTrack,
)
from worker.pipeline.video import decode as video

log = logging.getLogger(__name__)

SCHEMA = "monoshot.result/1"
Progress = Callable[[float, str], None]

# Share of the progress bar given to decoding + detection; the rest is per-shot fitting.
_DETECT_SHARE = 0.9
# A fitted flight is kept as a shot only when it is physically plausible: basketball shots leave the
# hand at 2 to 15 m/s; a fit whose residual is far above the detector's noise is not a free flight.
_MIN_SPEED_MPS = 1.5
_MAX_SPEED_MPS = 16.0
_MAX_RMSE_PX = 6.0
# A shot leaves the hand upward (set shots 45-58 deg, line drives above 25): a fitted "release" pointing
# at the floor is a ball falling off the rim or the board.
_MIN_ELEVATION_DEG = 10.0
_RIM_NAME = re.compile(r"\b(rim|hoop|basket)\b", re.IGNORECASE)


def _scaled_progress(progress: Progress | None, lo: float, hi: float) -> Progress:
    def cb(fraction: float, stage: str = "") -> None:
        if progress is not None:
            progress(lo + (hi - lo) * max(0.0, min(1.0, fraction)), stage)
    return cb


def _rim_point(ci: CalibrationInput) -> np.ndarray | None:
    """The rim centre (internal right-handed frame) when the calibration names one, else None."""
    for p in ci.points:
        if _RIM_NAME.search(p.name):
            return calib_mod.from_user_frame(np.asarray(p.world, dtype=np.float64), ci.handedness)
    return None


def _mirror_z(doc_shot: dict[str, Any]) -> None:
    """Report a shot in a left-handed user frame: flip Z of every position/velocity, negate azimuth."""

    def flip(v: Any) -> Any:
        return [v[0], v[1], -v[2]] if isinstance(v, list) and len(v) == 3 else v

    rel = doc_shot.get("release", {})
    for key in ("position_m", "velocity_mps"):
        if key in rel:
            rel[key] = flip(rel[key])
    for sample in doc_shot.get("trajectory", []):
        sample["position_m"] = flip(sample["position_m"])
    if "azimuth_deg" in doc_shot and doc_shot["azimuth_deg"] is not None:
        doc_shot["azimuth_deg"] = -doc_shot["azimuth_deg"]
    rim = doc_shot.get("rim")
    if isinstance(rim, dict):
        for key in ("position_m", "velocity_mps"):
            if key in rim:
                rim[key] = flip(rim[key])
        if rim.get("left_right_m") is not None:
            rim["left_right_m"] = -rim["left_right_m"]


def _image_velocity(obs: Sequence[Observation]) -> np.ndarray | None:
    """Mean image velocity (px/frame, (2,)) over a few detected observations, None when too few."""
    det = [o for o in obs if o.source == "detected"]
    if len(det) < 2 or det[-1].frame == det[0].frame:
        return None
    return np.array([det[-1].u - det[0].u, det[-1].v - det[0].v]) / float(det[-1].frame - det[0].frame)


def _bounce_reason(flight: Flight, rel: Release) -> str | None:
    """Why the change point looks like a bounce (rim, board, floor) rather than a hand's release.

    A hand lets go of the ball with the velocity it gave it: position AND velocity are continuous at a
    release, and just before it the ball already moves the way it flies (PHYSICS.md, the hand's push).
    A bounce reverses the velocity in one frame. So the image velocity over the last frames before the
    change point must point within 60 deg of the velocity just after it; a track that starts at the
    release (the clip begins at the set point) has nothing to compare and passes.
    """
    i = rel.first_flight_index
    # the first free-flight observation (the release frame itself may be one nobody measured)
    f0 = flight.observations[min(i, len(flight.observations) - 1)].frame
    before = [o for o in flight.observations[max(0, i - 4):i] if f0 - o.frame <= 5]
    after = list(flight.observations[i:i + 4])
    v_pre, v_post = _image_velocity(before), _image_velocity(after)
    if v_pre is None or v_post is None:
        return None
    n_pre, n_post = float(np.linalg.norm(v_pre)), float(np.linalg.norm(v_post))
    if n_pre < 0.25 * n_post:   # the ball was nearly still in the hands: a release from rest
        return None
    cos = float(v_pre @ v_post) / (n_pre * n_post)
    if cos < 0.5:
        return f"the ball's direction changes by {np.degrees(np.arccos(np.clip(cos, -1, 1))):.0f} deg " \
               "at its start (a bounce, not a release)"
    return None


def _readout_s(ci: CalibrationInput, config: PipelineConfig) -> float:
    """The sensor's rolling-shutter readout: the option wins over the calibration file's value."""
    if config.rolling_shutter_readout_s is not None:
        return float(config.rolling_shutter_readout_s)
    return float(ci.rolling_shutter_readout_s)


def _plausible(shot: dict[str, Any]) -> str | None:
    """None when the fitted flight looks like a shot, else the reason it was dropped."""
    speed = shot.get("speed_mps")
    rmse = shot.get("fit", {}).get("rmse_px")
    if speed is None or not math.isfinite(speed):
        return "the fit did not converge"
    if not _MIN_SPEED_MPS <= speed <= _MAX_SPEED_MPS:
        return f"implausible release speed {speed:.1f} m/s"
    elevation = shot.get("elevation_deg")
    if elevation is not None and elevation < _MIN_ELEVATION_DEG:
        return f"it leaves at {elevation:.0f} deg (falling, not shot upward)"
    if rmse is not None and rmse > _MAX_RMSE_PX:
        return f"the flight is not ballistic (fit residual {rmse:.1f} px)"
    return None


def _observations_doc(flight: Flight, joined: Sequence[Observation] = ()) -> list[dict[str, Any]]:
    """The flight's observations for the document; those in ``joined`` (later tracks added by
    join_later_observations) carry ``"joined": true``."""
    later = {(o.frame, o.track_id) for o in joined}
    out = []
    for o in flight.observations:
        doc = {"frame": o.frame, "time_s": round(o.time_s, 6), "u": round(o.u, 3), "v": round(o.v, 3),
               "radius_px": None if not math.isfinite(o.radius_px) else round(o.radius_px, 3),
               "source": o.source}
        if (o.frame, o.track_id) in later:
            doc["joined"] = True
        out.append(doc)
    return out


def _fit_flight(flight: Flight, rel: Release, report: CalibrationReport, ci: CalibrationInput,
                config: PipelineConfig, method: str) -> ShotFit:
    """The 3D fit of one flight by ``method`` with everything the calibration knows about the camera."""
    if method == "fixed-depth":
        return fit.fit_fixed_depth(flight, rel, report.pose, config)
    return fit.fit_reprojection(flight, rel, report.pose, config, pose_covariance=report.pose_covariance,
                                readout_s=_readout_s(ci, config))


# --------------------------------------------------------------------------------------------------
# The flight's later part: observations after the ball left the frame or was lost
# --------------------------------------------------------------------------------------------------

#: the rim's inner radius (a 46 cm ring), metres; a ball whose centre passes within it went through
RIM_RING_RADIUS_M = 0.4572 / 2
_BOARD_NAME = re.compile(r"\b(back)?board\b", re.IGNORECASE)


@dataclass(frozen=True)
class JoinParams:
    """Tuning of the join of a shot's later part (:func:`join_later_observations`).

    Attributes:
        gate_chi2: Mahalanobis gate on a later detection's image position (2 dof; 9.21 keeps 99 %)
            against the fitted flight's prediction, whose covariance is the fit's (state, lift, camera
            pose) carried forward plus ``floor_radii``.
        floor_radii: 1-sigma, in ball radii, of the prediction error the covariance does not hold (the
            detector's and the model's systematic misfit over a long extrapolation): the gate is never
            tighter than sqrt(gate_chi2) * floor_radii radii (0.76 by default).
        max_radii: never join a detection farther than this from the prediction, whatever its spread.
        radius_tol: accepted relative difference of the detected and the predicted apparent radius
            (or 3 sigma of the prediction's, when more): a ball at another depth has another size
            even where it lies on the same rays (15 %: 1.2 m at 8 m).
        min_run: detections of one track in a row the prediction must explain before any is joined.
        max_rounds: join-and-refit rounds (each searches on from the last joined frame with the refit's
            tighter prediction).
        contact_margin_m: slack added to the ball's radius where the predicted flight nears the rim ring
            or the board: the join stops at the first possible contact.
        fit_joined_radius: also fit the joined observations' apparent radius (it gates them either
            way). Off: the ball is found again where it is hardest to see (at the frame's edge, after
            being lost against the background), where the detector's radius is least reliable and its
            bias is not the shot's own track's (the real indoor clip: 0.7 px small on the frames near
            the ceiling lights, against 0.1 px on the rest; the rendered apex-cropped clip: 3.7 px small
            where the ball re-enters), and the size cue of the depth is carried by the shot's own
            track; the joined centres carry what the descent adds (the flight's shape and direction:
            on the rendered clips fitting their radius changed speed, elevation and azimuth by under
            0.02 and the rim crossing by 1 cm).
        max_rms_growth: the refit may raise the RMS residual of the flight's own points to at most this
            factor (plus ``rms_slack_px``) times what it was: joined points that pull the flight off its
            own track are not its free flight.
        rms_slack_px: see ``max_rms_growth``.
        explained_radii: after the refit each joined point lies within this many radii of the flight
            (and their RMS within ``sqrt(gate_chi2) * floor_radii`` radii; their radii's RMS residual
            within 3 sigma of the radius noise or ``radius_tol``).
    """

    gate_chi2: float = 9.21
    floor_radii: float = 0.25
    max_radii: float = 1.5
    radius_tol: float = 0.15
    min_run: int = 3
    max_rounds: int = 8
    contact_margin_m: float = 0.03
    fit_joined_radius: bool = False
    max_rms_growth: float = 1.5
    rms_slack_px: float = 0.5
    explained_radii: float = 0.5


def _board_plane(ci: CalibrationInput) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The backboard's plane when the calibration names 3 or more non-collinear board points:
    (centroid (3,), unit normal (3,), the points (K, 3)), internal frame; else None."""
    pts = [calib_mod.from_user_frame(np.asarray(p.world, dtype=np.float64), ci.handedness)
           for p in ci.points if _BOARD_NAME.search(p.name)]
    if len(pts) < 3:
        return None
    P = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    c = P.mean(axis=0)
    _, s, vt = np.linalg.svd(P - c)
    if s[1] < 0.1:   # collinear (an edge only): no plane
        return None
    return c, vt[2], P


def _perturbed_flights(shot_fit: ShotFit, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fitted flight and its central-difference perturbations at ``times``: positions
    (1 + 2 n, N, 3) (row 0 the flight, rows 1 + 2j / 2 + 2j the parameter j stepped up / down), the
    steps (n,) and the parameters' covariance (n, n). The parameters are the release state and, when
    fitted, the lift; the covariance is the fit's own plus the camera pose's (the release-time term
    is left out: it moves the release along the flight, not the flight)."""
    ex = shot_fit.extra
    cov6 = np.asarray(ex.get("covariance_fit_only", shot_fit.covariance), dtype=np.float64)
    cov_pose = np.asarray(ex.get("covariance_pose", np.zeros((6, 6))), dtype=np.float64)
    if cov_pose.shape == (6, 6) and np.all(np.isfinite(cov_pose)):
        cov6 = cov6 + cov_pose
    lift_k = float(ex.get("lift_linear_per_s", 0.0) or 0.0)
    lift_sigma = float(ex.get("lift_sigma", 0.0) or 0.0)
    n_par = 7 if lift_sigma > 0 else 6
    C = np.zeros((n_par, n_par))
    if cov6.shape == (6, 6) and np.all(np.isfinite(cov6)):
        C[:6, :6] = cov6
    if n_par == 7:
        C[6, 6] = lift_sigma**2
        cross = np.asarray(ex.get("covariance_state_lift", np.zeros(6)), dtype=np.float64).reshape(-1)
        if cross.shape == (6,) and np.all(np.isfinite(cross)):
            C[:6, 6] = C[6, :6] = cross
    steps = np.maximum(1e-4, 0.1 * np.sqrt(np.clip(np.diag(C), 0.0, None)))
    X = np.tile(np.r_[shot_fit.p0_m, shot_fit.v0_mps, lift_k], (1 + 2 * n_par, 1))
    for j in range(n_par):
        X[1 + 2 * j, j] += steps[j]
        X[2 + 2 * j, j] -= steps[j]
    P = np.asarray(physics.simulate_batch(X[:, :3], X[:, 3:6], np.asarray(times, dtype=np.float64),
                                          shot_fit.physics, shot_fit.release_time_s, lift_linear=X[:, 6]))
    return P, steps, C


def _contact_time(shot_fit: ShotFit, t_from: float, rim: np.ndarray | None,
                  board: tuple[np.ndarray, np.ndarray, np.ndarray] | None, margin_m: float,
                  horizon_s: float = 3.0) -> float:
    """The first time after ``t_from`` the fitted flight could touch something: the floor, the rim
    ring (or come down through its plane), the board; ``t_from`` itself when it already has. The
    ball's reach is its radius plus ``margin_m`` plus twice the 1-sigma of the predicted position (a
    flight whose place is uncertain could touch earlier)."""
    h = 1.0 / 240.0
    times = t_from + np.arange(int(math.ceil(horizon_s / h)) + 1) * h
    Pb, steps, C = _perturbed_flights(shot_fit, times)
    P = Pb[0]
    J = (Pb[1::2] - Pb[2::2]) / (2.0 * steps[:, None, None])           # (n, T, 3)
    sigma = np.sqrt(np.clip(np.einsum("jta,jk,kta->t", J, C, J), 0.0, None))
    r_ball = float(shot_fit.physics.radius_m)
    reach = r_ball + margin_m + 2.0 * sigma
    hit = P[:, 1] <= r_ball
    if rim is not None:
        d = P - rim[None, :]
        torus = np.hypot(np.hypot(d[:, 0], d[:, 2]) - RIM_RING_RADIUS_M, d[:, 1])
        hit |= torus <= reach
        # down through the ring's plane (or below it and falling already)
        y = P[:, 1]
        hit |= np.r_[False, (y[:-1] >= rim[1]) & (y[1:] < rim[1])]
        if y.size > 1 and y[0] < rim[1] and y[1] < y[0]:
            hit[0] = True
    if board is not None:
        c, n, bp = board
        dist = (P - c[None, :]) @ n
        # within the board's outline (its points' extent in the plane), grown by the ball's reach
        e1 = bp[1] - bp[0] - ((bp[1] - bp[0]) @ n) * n
        e1 = e1 / max(float(np.linalg.norm(e1)), 1e-9)
        e2 = np.cross(n, e1)
        a1, a2 = (bp - c) @ e1, (bp - c) @ e2
        q1, q2 = (P - c[None, :]) @ e1, (P - c[None, :]) @ e2
        inside = (q1 >= a1.min() - reach) & (q1 <= a1.max() + reach) & (q2 >= a2.min() - reach) \
            & (q2 <= a2.max() + reach)
        hit |= inside & (np.abs(dist) <= reach)
    idx = np.flatnonzero(hit)
    return float(times[idx[0]]) if idx.size else float(times[-1])


def _predict_with_spread(shot_fit: ShotFit, pose: Any, times: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fitted flight imaged at ``times``: centres (N, 2), radii (N,), the 2x2 covariance of each
    centre (N, 2, 2) and the 1-sigma of each radius (N,), linearly from :func:`_perturbed_flights`."""
    P, steps, C = _perturbed_flights(shot_fit, times)
    uv, r = fit.ball_image(pose, P, shot_fit.physics.radius_m, bool(shot_fit.extra.get("silhouette", True)))
    J = (uv[1::2] - uv[2::2]) / (2.0 * steps[:, None, None])          # (n, N, 2)
    S = np.einsum("jna,jk,knb->nab", J, C, J)
    Jr = (r[1::2] - r[2::2]) / (2.0 * steps[:, None])                   # (n, N)
    sd_r = np.sqrt(np.clip(np.einsum("jn,jk,kn->n", Jr, C, Jr), 0.0, None))
    return uv[0], r[0], S, sd_r


def _gated(shot_fit: ShotFit, pose: Any, pool: Sequence[Observation], readout_s: float, height_px: float,
           p: JoinParams) -> tuple[np.ndarray, np.ndarray]:
    """Per observation of ``pool``: whether the fitted flight predicts it (bool (N,)) and its squared
    Mahalanobis distance to the prediction (N,)."""
    times = np.array([o.time_s + readout_s * o.v / height_px for o in pool])
    uv_p, r_p, S, sd_r = _predict_with_spread(shot_fit, pose, times)
    obs_uv = np.array([[o.u, o.v] for o in pool])
    obs_r = np.array([o.radius_px for o in pool])
    sigma_uv = float(shot_fit.extra.get("sigma_uv_px", 1.0) or 1.0)
    y = obs_uv - uv_p
    floor = (p.floor_radii * r_p) ** 2 + sigma_uv**2
    S = S + floor[:, None, None] * np.eye(2)[None]
    d2 = np.einsum("na,nab,nb->n", y, np.linalg.inv(S), y)
    r_tol = np.maximum(p.radius_tol * r_p, 3.0 * sd_r)
    ok = (d2 <= p.gate_chi2) & (np.hypot(y[:, 0], y[:, 1]) <= p.max_radii * r_p) & np.isfinite(d2) \
        & (np.abs(obs_r - r_p) <= r_tol)
    return ok, d2


def _first_run(pool: Sequence[Observation], ok: np.ndarray, d2: np.ndarray, min_run: int
               ) -> tuple[list[Observation], bool]:
    """The earliest run of one track's detections that the prediction explains: from its first gated
    detection on while they stay gated (one isolated miss is skipped, not joined). Returns the run
    (empty when no track has ``min_run`` in a row) and whether its track went on off the prediction
    (the ball hit something, or the prediction is still too rough)."""
    by_track: dict[int, list[int]] = {}
    for i, o in enumerate(pool):
        by_track.setdefault(o.track_id, []).append(i)
    best: tuple[int, float, list[int], bool] | None = None
    for idx in by_track.values():
        k0 = next((k for k, i in enumerate(idx) if ok[i]), None)
        if k0 is None:
            continue
        run, departed, k = [idx[k0]], False, k0 + 1
        while k < len(idx):
            if ok[idx[k]]:
                run.append(idx[k])
                k += 1
            elif k + 1 < len(idx) and ok[idx[k + 1]]:
                k += 1          # one stray detection: skipped
            else:
                departed = True
                break
        if len(run) < min_run:
            continue
        key = (pool[run[0]].frame, float(np.mean(d2[run])))
        if best is None or key < (best[0], best[1]):
            best = (key[0], key[1], run, departed)
    if best is None:
        return [], False
    return [pool[i] for i in best[2]], best[3]


def _own_rms(shot_fit: ShotFit, frames: set[int]) -> float:
    fr = np.asarray(shot_fit.extra.get("frames", []), dtype=np.int64)
    res = np.asarray(shot_fit.extra.get("residuals_px", np.zeros((0, 2))), dtype=np.float64)
    sel = np.isin(fr, sorted(frames))
    if not np.any(sel):
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(res[sel] ** 2, axis=1))))


def join_later_observations(flight: Flight, rel: Release, shot_fit: ShotFit, pool: Sequence[Observation],
                            report: CalibrationReport, ci: CalibrationInput, config: PipelineConfig,
                            rim: np.ndarray | None = None, params: JoinParams | None = None
                            ) -> tuple[Flight, ShotFit, list[Observation]]:
    """Join the later part of a shot's flight that the tracker followed as other tracks.

    A ball that leaves the frame at its apex, or is lost against a busy background, comes back as a
    new track that the splitter never joins to the flight (bridging stops after a few frames), so
    the fit sees only the rise and the rim crossing is a long extrapolation. Here the fitted 3D flight
    is carried forward and imaged: a later run of another track's detections (after a gap of any length)
    that falls inside the prediction's gate (the fit's covariance carried forward plus a floor of a
    quarter radius, never beyond ``max_radii``) with a consistent apparent radius is added and the
    flight refitted; with the refit's tighter prediction the search goes on from there. It stops
    before the first possible contact of the fitted flight (floor, rim ring or its plane, board), at
    a track that leaves the prediction (an impact), and at a refit in which the joined points are
    not explained or pull the flight off its own points (another ball, a rebound). A flight whose own
    track goes on right after its end ended at an impact (the splitter's verdict): nothing is joined.

    Args:
        flight, rel, shot_fit: the shot as fitted on its own track (reprojection).
        pool: the other observations it may be joined with (tracks of no other candidate flight).
        report, ci, config: calibration and options (as for the fit).
        rim: the rim centre (internal frame) when the calibration names one.
        params: tuning.

    Returns:
        (the flight the refit saw: its own observations, then the joined ones, by default without
        their radius (``JoinParams.fit_joined_radius``); the refit; the joined observations as
        detected); the inputs unchanged and ``[]`` when nothing is joined.
    """
    p = params or JoinParams()
    own = tuple(flight.observations)
    own_frames = {o.frame for o in own if o.source == "detected"}
    if not own_frames:
        return flight, shot_fit, []
    rms0 = _own_rms(shot_fit, own_frames)
    if not math.isfinite(rms0):
        return flight, shot_fit, []
    # A flight whose own track goes on right after it ended where the splitter saw the ball stop
    # following a parabola (an impact): nothing later is its free flight. Joining is for a ball lost.
    own_tracks = {o.track_id for o in own}
    end = max(own_frames)
    if any(o.track_id in own_tracks and o.source == "detected" and end < o.frame <= end + 3 for o in pool):
        return flight, shot_fit, []
    board = _board_plane(ci)
    readout = float(shot_fit.extra.get("readout_s", 0.0) or 0.0)
    height_px = float(report.pose.intrinsics.image_size[1])
    cands = sorted((o for o in pool if o.source == "detected" and math.isfinite(o.radius_px)
                    and math.isfinite(o.u) and math.isfinite(o.v) and o.track_id not in own_tracks),
                   key=lambda o: (o.frame, o.track_id))
    joined: list[Observation] = []
    cur = shot_fit
    last_t = max(o.time_s for o in own if o.source == "detected")
    # a track whose run left the prediction: only its next detections may go on (the refit may
    # explain them); nothing else is searched after it (the ball hit something, or it is not ours)
    going_on: int | None = None
    for _ in range(p.max_rounds):
        t_stop = _contact_time(cur, last_t, rim, board, p.contact_margin_m)
        window = [o for o in cands if last_t + 1e-9 < o.time_s < t_stop]
        if going_on is not None:
            window = [o for o in window if o.track_id == going_on]
        if not window:
            break
        ok, d2 = _gated(cur, report.pose, window, readout, height_px, p)
        log.debug("join after frame %d up to %.3f s: %d of %d later detections gated", max(
            o.frame for o in own + tuple(joined)), t_stop, int(np.sum(ok)), len(window))
        min_run = 1 if going_on is not None else p.min_run
        run, departed = _first_run(window, ok, d2, min_run)
        if not run or (going_on is not None and run[0] is not window[0]):
            break
        trial, run, cut = _refit_with(own, joined, run, min_run, rel, report, ci, config, own_frames, rms0, p)
        if trial is None:
            break
        departed = departed or cut
        joined.extend(run)
        cur = trial
        last_t = run[-1].time_s
        going_on = run[-1].track_id if departed else None
        log.info("joined frames %d-%d (track %d) to the flight released at frame %d", run[0].frame,
                 run[-1].frame, run[0].track_id, rel.frame)
    # the refit knows the flight best: joined points at or after ITS first possible contact may be
    # past an impact; drop them and refit (once: the contact moves little)
    if joined:
        t_contact = _contact_time(cur, max(o.time_s for o in own if o.source == "detected"), rim, board,
                                  p.contact_margin_m)
        before = [o for o in joined if o.time_s < t_contact]
        if len(before) < len(joined):
            log.info("joined frames from %d on dropped: past the refitted flight's first possible contact",
                     joined[len(before)].frame if len(before) < len(joined) else -1)
            joined = before
            cur = shot_fit
            if len(joined) >= p.min_run:
                try:
                    trial = _fit_flight(_flight_with(own, joined, p), rel, report, ci, config, "reprojection")
                except PipelineError:
                    trial = None
                if trial is not None and _explained(trial, joined, own_frames, rms0, p):
                    cur = trial
                else:
                    joined = []
            else:
                joined = []
    if not joined:
        return flight, shot_fit, []
    return _flight_with(own, joined, p), cur, joined


def _flight_with(own: tuple[Observation, ...], joined: Sequence[Observation], p: JoinParams) -> Flight:
    """The flight the fit sees: its own observations, then the joined ones (their radius left out
    unless ``p.fit_joined_radius``)."""
    later = tuple(joined) if p.fit_joined_radius else position_only(joined)
    return Flight(own + later)


def position_only(obs: Sequence[Observation]) -> tuple[Observation, ...]:
    """Observations with their apparent radius left out (NaN): a fit uses their centres only."""
    return tuple(replace(o, radius_px=math.nan) for o in obs)


def _refit_with(own: tuple[Observation, ...], joined: list[Observation], run: list[Observation], min_run: int,
                rel: Release, report: CalibrationReport, ci: CalibrationInput, config: PipelineConfig,
                own_frames: set[int], rms0: float, p: JoinParams
                ) -> tuple[ShotFit | None, list[Observation], bool]:
    """Refit with ``run`` joined; where its end is not explained (the fit cuts it, or a point lies
    more than ``explained_radii`` from the refitted flight: the ball hit something there) cut the run
    before it and refit. Returns (the refit or None, the run kept, whether it was cut)."""
    cut = False
    for _ in range(4):
        if len(run) < min_run:
            return None, [], cut
        try:
            trial = _fit_flight(_flight_with(own, joined + run, p), rel, report, ci, config, "reprojection")
        except PipelineError:
            return None, [], cut
        fitted = set(np.asarray(trial.extra.get("frames", []), dtype=np.int64).tolist())
        kept = [o for o in run if o.frame in fitted]
        if len(kept) < len(run):
            run, cut = kept, True        # the fit cut the run's end: it left the flight there
            continue
        if _explained(trial, joined + run, own_frames, rms0, p):
            return trial, run, cut
        fr = np.asarray(trial.extra["frames"], dtype=np.int64)
        res = np.hypot(*np.asarray(trial.extra["residuals_px"], dtype=np.float64).T)
        by_frame = dict(zip(fr.tolist(), res.tolist(), strict=True))
        bad = next((k for k, o in enumerate(run) if by_frame[o.frame] > p.explained_radii * o.radius_px), None)
        run, cut = run[:bad if bad is not None else len(run) - 1], True
    return None, [], cut


def _explained(trial: ShotFit, run: Sequence[Observation], own_frames: set[int], rms0: float,
               p: JoinParams) -> bool:
    """Whether a refit with ``run`` joined explains it and still explains the flight's own points."""
    if not math.isfinite(trial.rmse_px) or trial.rmse_px > _MAX_RMSE_PX:
        return False
    rms_own = _own_rms(trial, own_frames)
    if not math.isfinite(rms_own) or rms_own > p.max_rms_growth * rms0 + p.rms_slack_px:
        return False
    fr = np.asarray(trial.extra["frames"], dtype=np.int64)
    res = np.asarray(trial.extra["residuals_px"], dtype=np.float64)
    run_frames = [o.frame for o in run]
    e = np.hypot(*res[np.isin(fr, run_frames)].T)
    r = float(np.median([o.radius_px for o in run]))
    if not (e.size and float(np.max(e)) <= p.explained_radii * r
            and float(np.sqrt(np.mean(e**2))) <= math.sqrt(p.gate_chi2) * p.floor_radii * r):
        return False
    # the size too: a ball at another depth on the same rays fits the centres, not the radii
    er = np.asarray(trial.extra.get("radius_residuals_px", np.zeros(fr.size)), dtype=np.float64)
    er = er[np.isin(fr, run_frames)]
    er = er[np.isfinite(er)]
    sigma_r = float(trial.extra.get("sigma_r_px", 0.5) or 0.5)
    return not er.size or float(np.sqrt(np.mean(er**2))) <= max(3.0 * sigma_r, p.radius_tol * r)


def _hybrid_release(flight: Flight, kinematic: Release, fps: float, estimator: pose.PoseEstimator,
                    read_frame: Callable[[int], np.ndarray], config: PipelineConfig
                    ) -> tuple[Release, WristTrack | None, dict[str, Any]]:
    """The study's hybrid release: kinematic change point, wrist trigger, ReleaseRelationNet.

    Pose runs only on the frames around the kinematic candidate (20 before, 15 after); see
    docs/release-model.md for the rule that keeps the hybrid no worse than the ball alone. The third
    value is what it cost on this shot: ``frames`` (pose runs), ``pose_ms``, ``decode_ms``, ``total_ms``.
    """
    t_start = time.perf_counter()
    cost: dict[str, Any] = {}
    wrist = pose.shooter_wrist_track(flight, kinematic.frame, read_frame, estimator, before=20, after=15,
                                     cost=cost)
    if wrist is None:
        cost["total_ms"] = round((time.perf_counter() - t_start) * 1e3, 1)
        return kinematic, None, cost
    candidate = release.find_release(flight, fps, wrist=wrist)
    refined = release_net.refine_release(flight, candidate, wrist, read_frame, model_path=config.release_model,
                                         fps=fps, kinematic=kinematic)
    cost["total_ms"] = round((time.perf_counter() - t_start) * 1e3, 1)
    return refined, wrist, cost


def make_pose_estimator(config: PipelineConfig) -> pose.PoseEstimator | None:
    """The pose backend the options ask for (None: no pose)."""
    if not config.pose_model:
        return None
    return pose.open_estimator(config.pose_model, config.conf_threshold, config.nms_iou)


def _drop_overlapping(shots: list[dict[str, Any]], warnings: list[str]) -> list[dict[str, Any]]:
    """One ball is not carried and flown twice at once: of shots whose tracks (hand phase and flight)
    overlap in time keep the one fitted on more points (a track split by one bad detection, or tracked
    twice, otherwise counts twice). A shot's joined later part is not its track: the next shot's hand
    phase may overlap its descent."""
    def span(s: dict[str, Any]) -> tuple[int, int]:
        frames = [o["frame"] for o in s["observations"] if not o.get("joined")] or [s["release"]["frame"]]
        return min(frames), max(frames)

    kept: list[dict[str, Any]] = []
    for shot in sorted(shots, key=lambda s: -s["fit"].get("n_points", 0)):
        a0, a1 = span(shot)
        clash = next((k for k in kept if a0 <= span(k)[1] and span(k)[0] <= a1), None)
        if clash is None:
            kept.append(shot)
        else:
            warnings.append(f"flight released at frame {shot['release']['frame']} overlaps the shot released "
                            f"at frame {clash['release']['frame']}: kept once")
    return sorted(kept, key=lambda s: s["release"]["frame"])


def analyze_flights(flights: list[Flight], report: CalibrationReport, ci: CalibrationInput,
                    config: PipelineConfig, fps: float, progress: Progress | None = None,
                    pose_estimator: pose.PoseEstimator | None = None,
                    read_frame: Callable[[int], np.ndarray] | None = None,
                    observations: Sequence[Observation] | None = None
                    ) -> tuple[list[dict[str, Any]], list[str]]:
    """Release + fit + metrics for each candidate flight. Returns (shots, warnings).

    With a pose estimator (and frame access), the shooting wrist around the kinematic candidate
    refines the release (see release.find_release). With ``observations`` (every tracked one), a
    shot's later part that other tracks followed (the ball left the frame or was lost) is joined to
    it and the flight refitted (join_later_observations); observations of other candidate flights are
    never joined.
    """
    shots: list[dict[str, Any]] = []
    warnings: list[str] = []
    rim = _rim_point(ci)
    in_flights = {(o.frame, o.track_id) for f in flights for o in f.observations}
    pool = [o for o in (observations or ()) if (o.frame, o.track_id) not in in_flights]
    for i, flight in enumerate(flights):
        if progress:
            progress(i / max(1, len(flights)), "fit")
        rel = release.find_release(flight, fps)
        wrist = None
        pose_cost: dict[str, Any] | None = None
        if pose_estimator is not None and read_frame is not None:
            rel, wrist, pose_cost = _hybrid_release(flight, rel, fps, pose_estimator, read_frame, config)
            if wrist is None:
                warnings.append(f"flight at frame {flight.start_frame}: no wrist near the ball; "
                                "release from the ball's motion alone")
        if rel.method == "kinematic:track-start" and observations:
            # the track starts in flight: the held ball's last observations on the track that ended
            # just before bracket the release (release.release_from_held_tail)
            blocked = [(f.observations[0].time_s, f.observations[-1].time_s) for f in flights if f is not flight]
            rel = release.release_from_held_tail(flight, rel, pool, fps, blocked=blocked) or rel
        frames = np.arange(rel.frame, flight.end_frame + 1)
        # Whether a flight is a shot must not depend on the 3D method chosen for the numbers: the
        # reprojection fit (pixels against the camera model) decides, then the method reports.
        try:
            shot_fit = _fit_flight(flight, rel, report, ci, config, "reprojection")
        except PipelineError as exc:
            warnings.append(f"flight at frame {flight.start_frame} skipped: {exc}")
            continue
        shot = fit.shot_metrics(shot_fit, report.pose, frames, fps, rim=rim, release=rel)
        reason = _plausible(shot) or _bounce_reason(flight, rel)
        if reason is not None:
            warnings.append(f"flight at frames {flight.start_frame}-{flight.end_frame} is not a shot: {reason}")
            continue
        joined: list[Observation] = []
        own_obs = flight.observations
        if pool:
            flight_j, fit_j, joined = join_later_observations(flight, rel, shot_fit, pool, report, ci, config,
                                                              rim=rim)
            if joined:
                frames_j = np.arange(rel.frame, flight_j.end_frame + 1)
                shot_j = fit.shot_metrics(fit_j, report.pose, frames_j, fps, rim=rim, release=rel)
                if _plausible(shot_j) is None:
                    flight, shot_fit, shot, frames = flight_j, fit_j, shot_j, frames_j
                else:
                    joined = []
        if config.method != "fixed-depth":
            # the focal length's uncertainty (docs/method.md, Uncertainty): once, on the shot's final fit
            shot_fit = uncertainty.with_focal_uncertainty(flight, rel, report, ci, config, shot_fit)
            shot = fit.shot_metrics(shot_fit, report.pose, frames, fps, rim=rim, release=rel)
        if config.method == "fixed-depth":
            try:
                shot = fit.shot_metrics(_fit_flight(flight, rel, report, ci, config, "fixed-depth"),
                                        report.pose, frames, fps, rim=rim, release=rel)
            except PipelineError as exc:
                warnings.append(f"flight at frame {flight.start_frame}: fixed-depth fit failed: {exc}")
                continue
        shot["release"]["frame"] = int(rel.frame)
        shot["release"].setdefault("time_s", float(rel.time_s))
        shot["release"]["confidence"] = round(float(rel.confidence), 3)
        shot["release"]["method"] = rel.method
        shot["observations"] = _observations_doc(Flight(own_obs + tuple(joined)), joined)
        shot["fit"]["n_joined"] = len(joined)
        if pose_cost is not None:
            shot["pose"] = {"model": str(config.pose_model), **pose_cost}
        if wrist is not None:
            shot["wrist"] = [{"frame": int(f), "u": round(float(p[0]), 2), "v": round(float(p[1]), 2),
                              "conf": round(float(c), 3), "keypoint": wrist.keypoint}
                             for f, p, c in zip(wrist.frames, wrist.uv, wrist.conf, strict=True)]
        if ci.handedness == "left":
            _mirror_z(shot)
        shots.append(shot)
        if joined:
            # one ball's later part belongs to one shot: what this shot joined is no other's to join
            taken = {(o.frame, o.track_id) for o in joined}
            pool = [o for o in pool if (o.frame, o.track_id) not in taken]
    shots = _drop_overlapping(shots, warnings)
    for n, shot in enumerate(shots):
        shot["index"] = n
    if progress:
        progress(1.0, "fit")
    return shots, warnings


def track_clip(video_path: str | Path, config: PipelineConfig, progress: Progress | None = None,
               info: VideoInfo | None = None) -> tuple[VideoInfo, list[Observation]]:
    """Probe (unless ``info`` is that probe already), decode and track the ball through a whole clip."""
    path = Path(video_path)
    if info is None:
        if not path.is_file():
            raise PipelineError(f"video not found: {path}", code="source_missing")
        info = video.probe(path)
    detector = detect.make_detector(config, (info.width, info.height))
    observations = track.track_video(video.iter_frames(path), detector, config, progress=progress,
                                     frame_count=info.frame_count if info.frame_count > 0 else None)
    return info, observations


def build_document(info: VideoInfo, ci: CalibrationInput, report: CalibrationReport,
                   observations: list[Observation], config: PipelineConfig,
                   progress: Progress | None = None, pose_estimator: pose.PoseEstimator | None = None,
                   read_frame: Callable[[int], np.ndarray] | None = None) -> dict[str, Any]:
    """From tracked observations to the result document (cheap: the fit stage only)."""
    fps = info.fps_float
    flights = track.split_flights(observations, config, fps)
    log.info("%d observations, %d candidate flights", len(observations), len(flights))
    shots, warnings = analyze_flights(flights, report, ci, config, fps, progress=progress,
                                      pose_estimator=pose_estimator, read_frame=read_frame,
                                      observations=observations)
    if not shots:
        warnings.append("no shot found: check that the ball is visible and the camera is fixed")
    calib_doc = calib_mod.report_to_dict(report)
    intr = report.pose.intrinsics
    calib_doc["intrinsics"] = {"model": intr.model, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                               "dist": list(intr.dist), "image_size": list(intr.image_size)}
    return {
        "schema": SCHEMA,
        "video": {"fps": round(fps, 6), "fps_fraction": f"{info.fps.numerator}/{info.fps.denominator}",
                  "frame_count": info.frame_count, "width": info.width, "height": info.height,
                  "duration_s": round(info.duration_s, 6)},
        "calibration": calib_doc,
        "options": options_doc(config),
        "shots": shots,
        "warnings": list(report.warnings) + warnings,
    }


def options_doc(config: PipelineConfig) -> dict[str, Any]:
    """The options a result was computed with (enough to re-fit a shot the same way)."""
    return {"method": config.method, "detector": config.detector, "ball_model": config.ball_model,
            "ball_class": config.ball_class, "rolling_shutter_readout_s": config.rolling_shutter_readout_s,
            "physics": {f.name: getattr(config.physics, f.name) for f in fields(PhysicsParams)}}


def prepare_calibration(calibration: Mapping[str, Any] | str | Path | CalibrationInput,
                        video_size: tuple[int, int] | None) -> tuple[CalibrationInput, CalibrationReport]:
    """Parse (scaling to the video size) and solve a calibration."""
    ci = calibration if isinstance(calibration, CalibrationInput) else \
        calib_mod.load_calibration(calibration, video_size=video_size)
    return ci, calib_mod.solve_calibration(ci)


def analyze_video(video_path: str | Path, calibration: Mapping[str, Any] | str | Path | CalibrationInput,
                  config: PipelineConfig | None = None, progress: Progress | None = None) -> dict[str, Any]:
    """Analyse one clip.

    Args:
        video_path: any file OpenCV/FFmpeg decodes.
        calibration: the engine calibration JSON (dict or path) or a parsed CalibrationInput.
        config: engine options (default PipelineConfig()).
        progress: ``(fraction 0..1, stage)`` callback; stages probe, calibrate, detect, fit, done.

    Returns:
        The ``monoshot.result/1`` document (see docs/result-format.md).

    Raises:
        PipelineError: bad video, calibration or model (a user's problem, with a message).
    """
    config = config or PipelineConfig()
    path = Path(video_path)
    if not path.is_file():
        raise PipelineError(f"video not found: {path}", code="source_missing")
    if progress:
        progress(0.0, "probe")
    info = video.probe(path)
    if progress:
        progress(0.01, "calibrate")
    # Solve before decoding so a bad calibration fails in milliseconds, not after the whole clip.
    ci, report = prepare_calibration(calibration, (info.width, info.height))
    estimator = make_pose_estimator(config)
    if estimator is not None:
        # Fail before decoding the whole clip when the release model is missing or broken.
        release_net.load_release_net(config.release_model)
    _, observations = track_clip(path, config, progress=_scaled_progress(progress, 0.02, _DETECT_SHARE),
                                 info=info)
    doc = build_document(info, ci, report, observations, config,
                         progress=_scaled_progress(progress, _DETECT_SHARE, 1.0), pose_estimator=estimator,
                         read_frame=video.FrameWindow(path) if estimator else None)
    if progress:
        progress(1.0, "done")
    return doc


def refit_shot(shot: Mapping[str, Any], calibration: Mapping[str, Any] | CalibrationInput,
               options: Mapping[str, Any] | None = None, release_frame: int | None = None,
               excluded_frames: Sequence[int] = (), video_size: tuple[int, int] | None = None
               ) -> dict[str, Any]:
    """Re-fit one shot of a result after a coach's correction (no video decoding).

    Args:
        shot: a shot of a ``monoshot.result/1`` document (its ``observations`` are re-used).
        calibration: the calibration the job used.
        options: the job's options (``result["options"]`` works).
        release_frame: the coach's release frame (None: find it again).
        excluded_frames: frames whose detections the coach rejected.
        video_size: (width, height) of the clip, to scale the calibration like the job did.

    Returns:
        A new shot dict in the result schema, with ``"correction"`` recording what changed.
    """
    opts = dict(options or {})
    opts.pop("fps", None)
    config = config_from_options(opts)
    ci, report = prepare_calibration(calibration, video_size)
    excluded = {int(f) for f in excluded_frames}
    kept = [o for o in shot.get("observations", []) if int(o["frame"]) not in excluded]
    # the shot's own track first, then the later part joined to it (join_later_observations)
    kept = [o for o in kept if not o.get("joined")] + [o for o in kept if o.get("joined")]
    # a joined observation's radius is left out of the fit, as the engine did (JoinParams)
    fit_radius = JoinParams().fit_joined_radius
    obs = [Observation(frame=int(o["frame"]), time_s=float(o["time_s"]), u=float(o["u"]), v=float(o["v"]),
                       radius_px=float("nan") if o.get("radius_px") is None or (o.get("joined") and not fit_radius)
                       else float(o["radius_px"]),
                       source=o.get("source", "detected"))
           for o in kept]
    n_own = sum(1 for o in kept if not o.get("joined"))
    if len(obs) < 4 or n_own < 4:
        raise PipelineError("too few observations left to fit this shot; include more frames")
    frames = np.array([o.frame for o in obs], dtype=float)
    times = np.array([o.time_s for o in obs])
    fps = float((frames[-1] - frames[0]) / (times[-1] - times[0])) if times[-1] > times[0] else 30.0
    flight = Flight(tuple(obs))
    if release_frame is None:
        # the release is where the shot's own track leaves the hand: its joined descent is no part of it
        rel = release.find_release(Flight(tuple(obs[:n_own])), fps)
    else:
        idx = int(np.searchsorted(frames[:n_own], release_frame))
        if idx >= n_own - 3:
            raise PipelineError(f"release frame {release_frame} leaves too few frames of flight to fit")
        t_rel = float(times[0] + (release_frame - frames[0]) / fps)
        rel = Release(frame=int(release_frame), time_s=t_rel, confidence=1.0, method="manual",
                      first_flight_index=idx)
    shot_fit = _fit_flight(flight, rel, report, ci, config, config.method)
    shot_fit = uncertainty.with_focal_uncertainty(flight, rel, report, ci, config, shot_fit)
    new = fit.shot_metrics(shot_fit, report.pose, np.arange(rel.frame, flight.end_frame + 1), fps,
                           rim=_rim_point(ci), release=rel)
    new["release"]["frame"] = int(rel.frame)
    new["release"]["confidence"] = round(float(rel.confidence), 3)
    new["release"]["method"] = rel.method
    new["fit"]["n_joined"] = len(obs) - n_own
    new["observations"] = [dict(o) for o in shot.get("observations", [])]
    for o in new["observations"]:
        if int(o["frame"]) in excluded:
            o["excluded"] = True
    new["index"] = shot.get("index", 0)
    new["correction"] = {"release_frame": release_frame, "excluded_frames": sorted(excluded)}
    if ci.handedness == "left":
        _mirror_z(new)
    return new
