"""Joining a shot's later part: observations after the ball left the frame or was lost.

Entry point: :func:`join_later_observations` (tuned by :class:`JoinParams`); :func:`position_only`
gives observations whose radius a fit leaves out. See docs/engine.md (join the later part).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from worker.pipeline import physics
from worker.pipeline.camera import frames as calib_mod
from worker.pipeline.errors import PipelineError
from worker.pipeline.fit.image_model import ball_image
from worker.pipeline.shots.decide import MAX_RMSE_PX
from worker.pipeline.shots.flight_fit import fit_flight
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationReport,
    Flight,
    Observation,
    PipelineConfig,
    Release,
    ShotFit,
)

log = logging.getLogger(__name__)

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
    diag = shot_fit.diagnostics
    cov6 = np.asarray(shot_fit.covariance if diag.covariance_fit_only is None else diag.covariance_fit_only,
                      dtype=np.float64)
    cov_pose = np.asarray(np.zeros((6, 6)) if diag.covariance_pose is None else diag.covariance_pose,
                          dtype=np.float64)
    if cov_pose.shape == (6, 6) and np.all(np.isfinite(cov_pose)):
        cov6 = cov6 + cov_pose
    lift_k = float(diag.lift_linear_per_s or 0.0)
    lift_sigma = float(diag.lift_sigma_per_s or 0.0)
    n_par = 7 if lift_sigma > 0 else 6
    C = np.zeros((n_par, n_par))
    if cov6.shape == (6, 6) and np.all(np.isfinite(cov6)):
        C[:6, :6] = cov6
    if n_par == 7:
        C[6, 6] = lift_sigma**2
        cross = np.asarray(np.zeros(6) if diag.covariance_state_lift is None else diag.covariance_state_lift,
                           dtype=np.float64).reshape(-1)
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
    uv, r = ball_image(pose, P, shot_fit.physics.radius_m, shot_fit.diagnostics.silhouette is not False)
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
    sigma_uv = float(shot_fit.diagnostics.sigma_uv_px or 1.0)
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
    diag = shot_fit.diagnostics
    fr = np.asarray([] if diag.frames is None else diag.frames, dtype=np.int64)
    res = np.asarray(np.zeros((0, 2)) if diag.residuals_px is None else diag.residuals_px, dtype=np.float64)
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
    if not math.isfinite(rms0) or _ended_at_impact(own, own_frames, pool):
        return flight, shot_fit, []
    shot = _Shot(own, own_frames, rms0, rel, report, ci, config, rim, _board_plane(ci), p)
    joined, cur = _join_rounds(shot, shot_fit, pool)
    if joined:
        joined, cur = _drop_past_contact(shot, shot_fit, joined, cur)
    if not joined:
        return flight, shot_fit, []
    return _flight_with(own, joined, p), cur, joined


@dataclass(frozen=True)
class _Shot:
    """What one join works with: the shot's own track and fit quality, the calibration, the options
    and the obstacles (rim centre, board plane) that bound its free flight."""

    own: tuple[Observation, ...]
    own_frames: set[int]
    rms0: float
    rel: Release
    report: CalibrationReport
    ci: CalibrationInput
    config: PipelineConfig
    rim: np.ndarray | None
    board: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    p: JoinParams


def _ended_at_impact(own: tuple[Observation, ...], own_frames: set[int], pool: Sequence[Observation]) -> bool:
    """Whether the flight's own track goes on right after it ended: the splitter saw the ball stop
    following a parabola there (an impact), so nothing later is its free flight. Joining is for a
    ball lost."""
    own_tracks = {o.track_id for o in own}
    end = max(own_frames)
    return any(o.track_id in own_tracks and o.source == "detected" and end < o.frame <= end + 3 for o in pool)


def _join_rounds(s: _Shot, shot_fit: ShotFit, pool: Sequence[Observation]
                 ) -> tuple[list[Observation], ShotFit]:
    """Join-and-refit rounds up to the fitted flight's first possible contact: (joined, last refit)."""
    p = s.p
    own_tracks = {o.track_id for o in s.own}
    readout = float(shot_fit.diagnostics.readout_s or 0.0)
    height_px = float(s.report.pose.intrinsics.image_size[1])
    cands = sorted((o for o in pool if o.source == "detected" and math.isfinite(o.radius_px)
                    and math.isfinite(o.u) and math.isfinite(o.v) and o.track_id not in own_tracks),
                   key=lambda o: (o.frame, o.track_id))
    joined: list[Observation] = []
    cur = shot_fit
    last_t = max(o.time_s for o in s.own if o.source == "detected")
    # a track whose run left the prediction: only its next detections may go on (the refit may
    # explain them); nothing else is searched after it (the ball hit something, or it is not ours)
    going_on: int | None = None
    for _ in range(p.max_rounds):
        t_stop = _contact_time(cur, last_t, s.rim, s.board, p.contact_margin_m)
        window = [o for o in cands if last_t + 1e-9 < o.time_s < t_stop]
        if going_on is not None:
            window = [o for o in window if o.track_id == going_on]
        if not window:
            break
        ok, d2 = _gated(cur, s.report.pose, window, readout, height_px, p)
        log.debug("join after frame %d up to %.3f s: %d of %d later detections gated", max(
            o.frame for o in s.own + tuple(joined)), t_stop, int(np.sum(ok)), len(window))
        min_run = 1 if going_on is not None else p.min_run
        run, departed = _first_run(window, ok, d2, min_run)
        if not run or (going_on is not None and run[0] is not window[0]):
            break
        trial, run, cut = _refit_with(s.own, joined, run, min_run, s.rel, s.report, s.ci, s.config,
                                      s.own_frames, s.rms0, p)
        if trial is None:
            break
        departed = departed or cut
        joined.extend(run)
        cur = trial
        last_t = run[-1].time_s
        going_on = run[-1].track_id if departed else None
        log.info("joined frames %d-%d (track %d) to the flight released at frame %d", run[0].frame,
                 run[-1].frame, run[0].track_id, s.rel.frame)
    return joined, cur


def _drop_past_contact(s: _Shot, shot_fit: ShotFit, joined: list[Observation], cur: ShotFit
                       ) -> tuple[list[Observation], ShotFit]:
    """The refit knows the flight best: joined points at or after ITS first possible contact may be
    past an impact; drop them and refit (once: the contact moves little). Returns (joined, refit);
    ``([], shot_fit)`` when too few are left or the refit does not explain them."""
    p = s.p
    t_contact = _contact_time(cur, max(o.time_s for o in s.own if o.source == "detected"), s.rim, s.board,
                              p.contact_margin_m)
    before = [o for o in joined if o.time_s < t_contact]
    if len(before) == len(joined):
        return joined, cur
    log.info("joined frames from %d on dropped: past the refitted flight's first possible contact",
             joined[len(before)].frame)
    if len(before) < p.min_run:
        return [], shot_fit
    try:
        trial = fit_flight(_flight_with(s.own, before, p), s.rel, s.report, s.ci, s.config, "reprojection")
    except PipelineError:
        trial = None
    if trial is not None and _explained(trial, before, s.own_frames, s.rms0, p):
        return before, trial
    return [], shot_fit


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
            trial = fit_flight(_flight_with(own, joined + run, p), rel, report, ci, config, "reprojection")
        except PipelineError:
            return None, [], cut
        trial_frames = trial.diagnostics.frames
        fitted = set(np.asarray([] if trial_frames is None else trial_frames, dtype=np.int64).tolist())
        kept = [o for o in run if o.frame in fitted]
        if len(kept) < len(run):
            run, cut = kept, True        # the fit cut the run's end: it left the flight there
            continue
        if _explained(trial, joined + run, own_frames, rms0, p):
            return trial, run, cut
        fr = np.asarray(trial.diagnostics.frames, dtype=np.int64)
        res = np.hypot(*np.asarray(trial.diagnostics.residuals_px, dtype=np.float64).T)
        by_frame = dict(zip(fr.tolist(), res.tolist(), strict=True))
        bad = next((k for k, o in enumerate(run) if by_frame[o.frame] > p.explained_radii * o.radius_px), None)
        run, cut = run[:bad if bad is not None else len(run) - 1], True
    return None, [], cut


def _explained(trial: ShotFit, run: Sequence[Observation], own_frames: set[int], rms0: float,
               p: JoinParams) -> bool:
    """Whether a refit with ``run`` joined explains it and still explains the flight's own points."""
    if not math.isfinite(trial.rmse_px) or trial.rmse_px > MAX_RMSE_PX:
        return False
    rms_own = _own_rms(trial, own_frames)
    if not math.isfinite(rms_own) or rms_own > p.max_rms_growth * rms0 + p.rms_slack_px:
        return False
    diag = trial.diagnostics
    fr = np.asarray(diag.frames, dtype=np.int64)
    res = np.asarray(diag.residuals_px, dtype=np.float64)
    run_frames = [o.frame for o in run]
    e = np.hypot(*res[np.isin(fr, run_frames)].T)
    r = float(np.median([o.radius_px for o in run]))
    if not (e.size and float(np.max(e)) <= p.explained_radii * r
            and float(np.sqrt(np.mean(e**2))) <= math.sqrt(p.gate_chi2) * p.floor_radii * r):
        return False
    # the size too: a ball at another depth on the same rays fits the centres, not the radii
    er = np.asarray(np.zeros(fr.size) if diag.radius_residuals_px is None else diag.radius_residuals_px,
                    dtype=np.float64)
    er = er[np.isin(fr, run_frames)]
    er = er[np.isfinite(er)]
    sigma_r = float(diag.sigma_r_px or 0.5)
    return not er.size or float(np.sqrt(np.mean(er**2))) <= max(3.0 * sigma_r, p.radius_tol * r)
