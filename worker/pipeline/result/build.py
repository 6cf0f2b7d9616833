"""The builder of each shot's part of the ``monoshot.result/1`` document (docs/result-format.md).

``shot_document`` turns a fitted flight (``fit``) into the per-shot dict: the release state and angles
with their 1-sigma, the apex, the trajectory at every frame, the fit's diagnostics and, when the
calibration names a rim, where the flight comes down through the rim plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from worker.pipeline import physics
from worker.pipeline.fit.flight import fitted_lift, flight_positions
from worker.pipeline.types import CameraPose, PhysicsParams, Release, ShotFit


def _finite_or_none(x: float | None) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def _plane_crossings(p0: np.ndarray, v0: np.ndarray, params: PhysicsParams, height_m: float, t0: float,
                     lift_k: float, t_max_s: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First downward crossings of y = height_m for a batch of flights, in one integration.

    Args:
        p0, v0: (B, 3) states at t0.

    Returns:
        times (B,) s, positions (B, 3), velocities (B, 3); NaN rows where a flight never comes down
        through the plane. The crossing is solved on the cubic Hermite segment between 1/120 s nodes
        (Newton), exact to far below a millimetre.
    """
    h = 1.0 / 120.0
    times = t0 + np.arange(int(math.ceil(t_max_s / h)) + 1) * h
    lin = np.full(p0.shape[0], lift_k) if lift_k else None
    P, V = physics.simulate_batch(p0, v0, times, params, t0, return_velocity=True, lift_linear=lin)
    y, vy = P[:, :, 1], V[:, :, 1]
    cond = (vy[:, 1:] < 0) & (y[:, :-1] >= height_m) & (y[:, 1:] < height_m)
    has = cond.any(axis=1)
    i = np.where(has, np.argmax(cond, axis=1), 0)
    rows = np.arange(p0.shape[0])
    pa, pb, va, vb = P[rows, i], P[rows, i + 1], V[rows, i], V[rows, i + 1]
    s = np.clip((pa[:, 1] - height_m) / np.maximum(pa[:, 1] - pb[:, 1], 1e-12), 0.0, 1.0)
    for _ in range(6):
        s2, s3 = s * s, s * s * s
        yv = (2 * s3 - 3 * s2 + 1) * pa[:, 1] + (s3 - 2 * s2 + s) * h * va[:, 1] + \
            (-2 * s3 + 3 * s2) * pb[:, 1] + (s3 - s2) * h * vb[:, 1]
        dy = (6 * s2 - 6 * s) * pa[:, 1] + (3 * s2 - 4 * s + 1) * h * va[:, 1] + \
            (-6 * s2 + 6 * s) * pb[:, 1] + (3 * s2 - 2 * s) * h * vb[:, 1]
        s = np.clip(s - (yv - height_m) / np.where(np.abs(dy) > 1e-12, dy, -1e-12), 0.0, 1.0)
    s2, s3 = (s * s)[:, None], (s * s * s)[:, None]
    sc = s[:, None]
    pos = (2 * s3 - 3 * s2 + 1) * pa + (s3 - 2 * s2 + sc) * h * va + (-2 * s3 + 3 * s2) * pb + (s3 - s2) * h * vb
    vel = ((6 * s2 - 6 * sc) * pa + (-6 * s2 + 6 * sc) * pb) / h + (3 * s2 - 4 * sc + 1) * va + (3 * s2 - 2 * sc) * vb
    t = times[i] + s * h
    t[~has] = np.nan
    pos[~has] = np.nan
    vel[~has] = np.nan
    return t, pos, vel


def _rim_metrics(fit: ShotFit, rim: np.ndarray) -> dict | None:
    """Entry angle, depth and left-right where the flight comes down through the rim plane.

    Depth is along the horizontal direction from the release point to the rim centre (positive:
    beyond the centre, toward the back of the rim); left-right is positive to the shooter's right
    (forward x up, +Z for a shot along +X). Their 1-sigma are propagated from the state's covariance
    by central differences (one batched integration for the 13 flights).
    """
    p0, v0, t0, params = fit.p0_m, fit.v0_mps, fit.release_time_s, fit.physics
    rim = np.asarray(rim, dtype=np.float64).reshape(3)
    shot = rim - p0
    shot[1] = 0.0
    nrm = float(np.linalg.norm(shot))
    s_hat = shot / nrm if nrm > 1e-6 else np.array([1.0, 0.0, 0.0])
    right = np.cross(s_hat, np.array([0.0, 1.0, 0.0]))  # forward x up = the shooter's right
    cov = np.asarray(fit.covariance, dtype=np.float64)
    with_cov = cov.shape == (6, 6) and bool(np.all(np.isfinite(cov)))
    steps = np.maximum(1e-4, 0.5 * np.sqrt(np.clip(np.diag(cov), 1e-12, None))) if with_cov else np.zeros(0)
    D = np.zeros((1 + 2 * steps.size, 6))
    for j, hstep in enumerate(steps):
        D[1 + 2 * j, j], D[2 + 2 * j, j] = hstep, -hstep
    t, pos, vel = _plane_crossings(p0[None] + D[:, :3], v0[None] + D[:, 3:], params, float(rim[1]), t0,
                                   fitted_lift(fit))
    if not np.isfinite(t[0]):
        return None
    d = pos - rim[None]
    vals = np.stack([np.degrees(np.arctan2(-vel[:, 1], np.hypot(vel[:, 0], vel[:, 2]))), d @ s_hat, d @ right],
                    axis=1)
    out = {"entry_angle_deg": float(vals[0, 0]), "depth_m": float(vals[0, 1]), "left_right_m": float(vals[0, 2]),
           "time_s": float(t[0]), "position_m": [float(c) for c in pos[0]],
           "rim_centre_m": [float(c) for c in rim]}
    if with_cov and np.all(np.isfinite(vals)):
        Jr = np.stack([(vals[1 + 2 * j] - vals[2 + 2 * j]) / (2 * steps[j]) for j in range(6)], axis=1)
        sig = np.sqrt(np.clip(np.diag(Jr @ cov @ Jr.T), 0, None))
        out["uncertainty"] = {"entry_angle_deg": float(sig[0]), "depth_m": float(sig[1]),
                              "left_right_m": float(sig[2])}
    return out


def shot_document(fit: ShotFit, pose: CameraPose, frames: Sequence[int] | np.ndarray, fps: float,
                  rim: np.ndarray | Sequence[float] | None = None, release: Release | None = None) -> dict:
    """The per-shot part of the ``monoshot.result/1`` document.

    Args:
        fit: a fitted flight.
        pose: the camera (unused by the numbers today; kept for frame-dependent outputs).
        frames: frame indices of the tracked flight (the trajectory is sampled at every frame from the
            release frame to the last of these).
        fps: video frame rate.
        rim: world position (3,) of the rim centre when the calibration names one, else None.
        release: the release used by the fit (its frame, confidence and method are reported).

    Returns:
        dict with ``release`` {frame, time_s, position_m, velocity_mps, height_m, confidence, method},
        ``speed_mps``, ``elevation_deg``, ``azimuth_deg``, ``uncertainty`` {speed_mps, elevation_deg,
        azimuth_deg, position_m [sx, sy, sz], velocity_mps [...], time_s (of the release time; 0
        when it was given exactly)}, ``apex_height_m``, ``trajectory``
        [{frame, time_s, position_m}], ``fit`` {method, rmse_px, n_points, ...}, ``rim`` or None and
        ``warnings``. Unknown uncertainties are None.
    """
    del pose
    p0, v0, t0, params = fit.p0_m, fit.v0_mps, fit.release_time_s, fit.physics
    speed, elev, azim = physics.release_angles(v0)
    rel_frame = _release_frame(fit, fps, release)
    t_apex, p_apex = physics.apex(p0, v0, params, t0, lift_linear=fitted_lift(fit))
    rim_doc = _rim_metrics(fit, np.asarray(rim, dtype=np.float64)) if rim is not None else None
    warnings = list(fit.warnings)
    if rim is not None and rim_doc is None:
        warnings.append("the fitted flight does not come down through the rim plane")
    rel_doc = {"frame": rel_frame, "time_s": float(t0), "position_m": [float(c) for c in p0],
               "velocity_mps": [float(c) for c in v0], "height_m": float(p0[1])}
    if release is not None:
        rel_doc["confidence"] = float(release.confidence)
        rel_doc["method"] = release.method
    return {
        "release": rel_doc,
        "speed_mps": float(speed), "elevation_deg": float(elev), "azimuth_deg": float(azim),
        "uncertainty": _uncertainty(fit),
        "apex_height_m": float(p_apex[1]), "apex_time_s": float(t_apex),
        "trajectory": _trajectory(fit, frames, fps, rel_frame),
        "fit": _fit_document(fit),
        "rim": rim_doc,
        "warnings": warnings,
    }


def _uncertainty(fit: ShotFit) -> dict:
    """The shot's ``uncertainty``: 1-sigma of the angles, speed, state and release time (None: unknown)."""
    v0 = fit.v0_mps
    cov = np.asarray(fit.covariance, dtype=np.float64)
    unc: dict = {"speed_mps": None, "elevation_deg": None, "azimuth_deg": None,
                 "position_m": [None, None, None], "velocity_mps": [None, None, None]}
    if cov.shape == (6, 6) and np.all(np.isfinite(cov)):
        ja = physics.angles_jacobian(v0)
        ca = ja @ cov[3:, 3:] @ ja.T
        sa = np.sqrt(np.clip(np.diag(ca), 0, None))
        unc = {"speed_mps": float(sa[0]), "elevation_deg": float(sa[1]), "azimuth_deg": float(sa[2]),
               "position_m": [float(s) for s in np.sqrt(np.clip(np.diag(cov)[:3], 0, None))],
               "velocity_mps": [float(s) for s in np.sqrt(np.clip(np.diag(cov)[3:], 0, None))],
               "time_s": _finite_or_none(fit.diagnostics.release_time_sigma_s)}
    return unc


def _release_frame(fit: ShotFit, fps: float, release: Release | None) -> int:
    """The release's frame: the release's own, else the first fitted frame, else the frame at its time."""
    if release is not None:
        return int(release.frame)
    frames = fit.diagnostics.frames
    if frames is not None and len(frames):
        return int(frames[0])       # the first fitted (free-flight) frame
    return int(math.ceil(fit.release_time_s * fps - 1e-6))


def _trajectory(fit: ShotFit, frames: Sequence[int] | np.ndarray, fps: float, rel_frame: int) -> list[dict]:
    """The fitted flight at every frame from the release frame to the last tracked one."""
    frames_arr = np.asarray(list(frames), dtype=np.int64)
    last = int(frames_arr.max()) if frames_arr.size else rel_frame
    traj_frames = np.arange(rel_frame, max(last, rel_frame) + 1)
    traj_times = traj_frames / float(fps)
    traj = flight_positions(fit, traj_times) if traj_frames.size else np.zeros((0, 3))
    return [{"frame": int(f), "time_s": float(t), "position_m": [float(c) for c in p]}
            for f, t, p in zip(traj_frames, traj_times, traj, strict=True)]


def _fit_document(fit: ShotFit) -> dict:
    """The shot's ``fit``: method, RMS residual, points and the fit's noise and lift figures."""
    fit_doc = {"method": fit.method, "rmse_px": _finite_or_none(fit.rmse_px), "n_points": fit.n_points}
    for key in ("sigma_uv_px", "sigma_r_px", "rmse_radius_px", "lift_mps2", "lift_linear_per_s", "depth_m",
                "release_time_sigma_s", "readout_s"):  # no timings: the same clip gives the same document
        value = getattr(fit.diagnostics, key)
        if value is not None:
            fit_doc[key] = _finite_or_none(value)
    return fit_doc
