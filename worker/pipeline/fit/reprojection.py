"""3D reconstruction of one free flight from one calibrated camera, and the per-shot outputs.

Two methods (``PipelineConfig.method``):

``reprojection`` (default)
    Unknowns: the release state P0 (m) and V0 (m/s) in the world frame at the release time. The drag
    ODE of :mod:`physics` is integrated from that state, each position is imaged through the calibrated
    camera WITH its distortion, and the model is compared with the tracked 2D centres (pixels) and the
    apparent ball radius (pixels) by robust least squares (``scipy.optimize.least_squares``, soft L1).
    Depth therefore comes from three cues at once: the apparent size (sphere silhouette), the
    image-space acceleration under known gravity and the perspective along the flight (PHYSICS.md,
    "Depth from one camera"); never from an assumed depth. The start is the closed form of PHYSICS.md:
    with known gravity ``(p0 + v0 t + g t^2/2 - C) x ray_t = 0`` is linear in (p0, v0), solved by
    weighted least squares together with the along-ray distances from the apparent size.

``fixed-depth``
    The reference study's Sections 4.5-4.7 exactly: every undistorted point is unprojected at one
    camera-frame depth (``config.fixed_depth_m``, default 3 m, or from the apparent size at release when
    None), moved to the world frame, and the drag ODE is fitted to these 3D points with P0 held at the
    first point. Kept for comparison only.

Image model of the ball (``silhouette=True``): a sphere of radius R whose centre is at distance D from
the camera centre is seen under the half angle asin(R/D). Its outline on the undistorted image plane
is an ellipse whose centre lies OUTWARD of the projected sphere centre by a factor Z^2/(Z^2 - R^2)
(Z the camera-frame depth) and whose semi-axes are R sqrt(D^2 - R^2)/(Z^2 - R^2) (radial) and
R/sqrt(Z^2 - R^2) (tangential). Off axis this matters: at 3 m and 30 deg off-axis with f = 1035 px the
outline centre is 1.3 px outward and the mean radius 24 % larger than f R / Z, i.e. a depth error of
the same size if ignored. The ellipse's axis end points are mapped through the lens distortion; their
mean is the modelled detection centre and the mean of the two distorted semi-axes the modelled
detection radius (a circle fitted to the outline, which is what the detectors measure).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from worker.pipeline import physics
from worker.pipeline.errors import PipelineError
from worker.pipeline.release.change_point import noise_from_differences
from worker.pipeline.types import (
    CameraPose,
    Flight,
    Intrinsics,
    PhysicsParams,
    PipelineConfig,
    Release,
    ShotFit,
)

logger = logging.getLogger(__name__)

# RK4 step used inside the fit. The flight is smooth (drag and lift change over seconds, not
# milliseconds), so a 200 ms step keeps the integration + Hermite interpolation error below 3e-5 m,
# a hundredth of a pixel at court distances (tests/pipeline/test_physics.py checks it against
# solve_ivp), at an eighth of the cost of the default step.
FIT_STEP_S = 0.2
# Robust loss scale in units of the per-channel noise sigma (residuals are whitened first).
F_SCALE = 2.0
# Prior noise levels before they are re-estimated from the fit's own residuals (pixels).
PRIOR_SIGMA_UV_PX = 1.0
PRIOR_SIGMA_R_PX = 0.5
# Noise floors: a tracked centre is never better than this (pixels); avoids infinite weights on
# noiseless synthetic data.
MIN_SIGMA_UV_PX = 0.02
MIN_SIGMA_R_PX = 0.02
# The Magnus lift is fitted as K |v| along n x v (constant backspin with C_L proportional to the
# spin parameter; physics.py). Weak prior: centred on no lift, 1 sigma = 0.1 / s, i.e. 7 % of g at
# 7 m/s and 5 % at 4.6 m/s (PHYSICS.md: 2 to 5 % of g for 1 to 3 rev/s). On flights made with the
# renderer's lift law (Sawicki et al.) this model left 0.03-0.05 deg of elevation bias where a lift
# quadratic in speed left 0.06-0.11 deg and no lift term 0.7-0.8 deg (docs/method.md).
LIFT_PRIOR_SIGMA = 0.1
# Weak prior on a fitted rolling-shutter readout (first to last row), s: 0 +/- 20 ms (phones read
# out in 5 to 30 ms, PHYSICS.md).
READOUT_PRIOR_SIGMA_S = 0.02
# Weak prior on a constant bias of the detector's radius (px) when it is fitted.
RADIUS_BIAS_PRIOR_PX = 0.3
# 1-sigma of a constant bias of the detector's radius (px) that the fit does NOT estimate: its effect
# on the state is added to the covariance (a "consider" term; the estimate is unchanged). Fitted on
# the 30 benchmark shots (bench/accuracy.py) the classic detector's radius is biased by -0.09 to -0.40
# px (median -0.17) whether the ball is 15 or 45 px: an edge effect (blur, the blob threshold) that is
# the same in every frame, so the frame-to-frame noise the covariance is built on cannot show it,
# and through the size cue it moves the depth (0.5 % in the court scenes: 4 cm of release position
# and +0.03 m/s of speed beyond their 1-sigma). docs/method.md, "How honest the 1-sigma are".
RADIUS_BIAS_CONSIDER_PX = 0.25
MIN_POINTS = 5
# 1-sigma (s) of a release time the release finder could not time (its time_sigma_s is NaN: the track
# starts in free flight, or the wrist alone placed it): the same 30 ms as a fading push timed from the
# ball (release.FADING_TIME_SIGMA_S, PHYSICS.md: 15-45 ms). Taken as 0 it made the state AT release
# look exact: on the benchmark two such shots were 2.5 and 35 sigma off in speed.
UNKNOWN_RELEASE_TIME_SIGMA_S = 0.03
# Vertices of the polygon that stands for the ball's outline in the image model (a multiple of 4).
# The polygon's centroid converges as 1/V^2: 24 vertices are within 0.01 px of the exact outline.
OUTLINE_VERTICES = 24
_OUTLINE_PHI = 2.0 * np.pi * np.arange(OUTLINE_VERTICES) / OUTLINE_VERTICES
_OUTLINE_COS, _OUTLINE_SIN = np.cos(_OUTLINE_PHI), np.sin(_OUTLINE_PHI)


class FitError(PipelineError, ValueError):
    """A flight cannot be fitted (too few free-flight observations, ball behind the camera...).

    A PipelineError (code ``fit_failed``) so the analysis skips the flight with a warning.
    """

    code = "fit_failed"


# --------------------------------------------------------------------------------------------------
# Camera model (a small local adapter so the fit does not depend on calibration.py's internals)
# --------------------------------------------------------------------------------------------------

def distort_normalised(intr: Intrinsics, xy: np.ndarray) -> np.ndarray:
    """Pixels of undistorted normalised image points.

    Args:
        intr: the lens (pinhole: OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]; fisheye k1..k4).
        xy: float64 (..., 2) normalised coordinates x = X/Z, y = Y/Z.

    Returns:
        float64 (..., 2) distorted pixel coordinates, identical to cv2.projectPoints /
        cv2.fisheye.projectPoints (checked in tests) but vectorised in numpy.
    """
    xy = np.asarray(xy, dtype=np.float64)
    x, y = xy[..., 0], xy[..., 1]
    d = list(intr.dist) + [0.0] * 12
    r2 = x * x + y * y
    if intr.model == "fisheye":
        k1, k2, k3, k4 = d[:4]
        r = np.sqrt(r2)
        th = np.arctan(r)
        th2 = th * th
        thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        scale = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
        xd, yd = x * scale, y * scale
    else:
        if len(intr.dist) > 12:
            raise FitError("tilted-sensor distortion (14 coefficients) is not supported by the fit")
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
    return np.stack([intr.fx * xd + intr.cx, intr.fy * yd + intr.cy], axis=-1)


def undistort_pixels(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates float64 (N, 2) of distorted pixels uv (N, 2)."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if intr.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, intr.K, intr.dist_array[:4])
    else:
        out = cv2.undistortPoints(pts, intr.K, intr.dist_array,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    return out.reshape(-1, 2)


def ball_image(pose: CameraPose, points_world: np.ndarray, radius_m: float,
               silhouette: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Image centre and radius of a ball (sphere) whose centre is at ``points_world``.

    Args:
        pose: the camera.
        points_world: float64 (..., 3) ball centres, metres, world frame.
        radius_m: ball radius, metres.
        silhouette: model the sphere's outline (see the module docstring); False images the centre
            point and uses radius f R / Z (the pinhole rule of thumb).

    Returns:
        (uv float64 (..., 2) pixels, distorted; radius float64 (...,) pixels).
    """
    pw = np.asarray(points_world, dtype=np.float64)
    shape = pw.shape[:-1]
    R = pose.R
    pc = pw.reshape(-1, 3) @ R.T + np.asarray(pose.tvec, dtype=np.float64).reshape(1, 3)
    X, Y, Z = pc[:, 0], pc[:, 1], pc[:, 2]
    intr = pose.intrinsics
    f_mean = 0.5 * (intr.fx + intr.fy)
    Zs = np.where(Z > radius_m * 1.01, Z, radius_m * 1.01)  # keep the math finite behind the camera
    if not silhouette:
        uv = distort_normalised(intr, np.stack([X / Zs, Y / Zs], axis=-1))
        return uv.reshape(shape + (2,)), (f_mean * radius_m / Zs).reshape(shape)
    R2 = radius_m * radius_m
    D2 = X * X + Y * Y + Z * Z
    den = Zs * Zs - R2
    cx_n, cy_n = X * Zs / den, Y * Zs / den
    a = radius_m * np.sqrt(np.maximum(D2 - R2, 0.0)) / den      # radial semi-axis (normalised)
    b = radius_m / np.sqrt(den)                                  # tangential semi-axis
    rho = np.sqrt(X * X + Y * Y)
    ok = rho > 1e-12
    er_x = np.where(ok, X / np.where(ok, rho, 1.0), 1.0)
    er_y = np.where(ok, Y / np.where(ok, rho, 1.0), 0.0)
    # The outline as a polygon of OUTLINE_VERTICES points, distorted in one vectorised call. The lens
    # stretches the outline unevenly, so the centre a detector measures (area centroid, or a circle
    # fitted to the outline) is the polygon's area centroid, not the image of the ellipse centre:
    # 0.5 px apart at 35 deg off-axis with k1 = -0.15 (tests/pipeline/test_fit.py).
    ca, sa = _OUTLINE_COS[:, None], _OUTLINE_SIN[:, None]
    px_x = cx_n[None] + a[None] * ca * er_x[None] - b[None] * sa * er_y[None]
    px_y = cy_n[None] + a[None] * ca * er_y[None] + b[None] * sa * er_x[None]
    q = distort_normalised(intr, np.stack([px_x, px_y], axis=-1))      # (V, M, 2)
    ref = q[0]                                   # local origin: keeps the cross products small
    x0, y0 = q[..., 0] - ref[None, :, 0], q[..., 1] - ref[None, :, 1]
    x1, y1 = np.roll(x0, -1, axis=0), np.roll(y0, -1, axis=0)
    cross = x0 * y1 - x1 * y0
    area = 0.5 * np.sum(cross, axis=0)
    area = np.where(np.abs(area) > 1e-12, area, 1e-12)
    u = np.sum((x0 + x1) * cross, axis=0) / (6.0 * area) + ref[:, 0]
    v = np.sum((y0 + y1) * cross, axis=0) / (6.0 * area) + ref[:, 1]
    uv = np.stack([u, v], axis=-1)
    # Radius: the mean of the two distorted semi-axes (vertices 0/half and quarter/three quarters),
    # which is what a circle fitted to the outline measures (within 0.01 px, tests).
    h, k = OUTLINE_VERTICES // 2, OUTLINE_VERTICES // 4
    a_px = 0.5 * np.hypot(x0[0] - x0[h], y0[0] - y0[h])
    b_px = 0.5 * np.hypot(x0[k] - x0[h + k], y0[k] - y0[h + k])
    r_px = 0.5 * (a_px + b_px)
    return uv.reshape(shape + (2,)), r_px.reshape(shape)


def _rays_world(pose: CameraPose, uv: np.ndarray) -> np.ndarray:
    """Unit viewing rays float64 (N, 3) in the world frame for distorted pixels uv (N, 2)."""
    xy = undistort_pixels(pose.intrinsics, uv)
    rays_c = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays_c /= np.linalg.norm(rays_c, axis=1, keepdims=True)
    return rays_c @ pose.R  # R^T applied to each row


def distance_from_radius(pose: CameraPose, uv: np.ndarray, radius_px: np.ndarray,
                         radius_m: float) -> np.ndarray:
    """Distance (N,) m from the camera centre to the ball centre implied by the apparent radius.

    Inverts the silhouette model to first order: the mean semi-axis of the outline is
    (R / D) (1 / cos th + 1 / cos^2 th) / 2 in normalised units, th the angle off the optical axis.
    """
    xy = undistort_pixels(pose.intrinsics, uv)
    cos_th = 1.0 / np.sqrt(1.0 + np.sum(xy * xy, axis=1))
    f_mean = 0.5 * (pose.intrinsics.fx + pose.intrinsics.fy)
    # radius in normalised units, corrected for the local lens scale (distortion) at the point
    eps = 1e-4
    p0 = distort_normalised(pose.intrinsics, xy)
    p1 = distort_normalised(pose.intrinsics, xy + np.array([eps, 0.0]))
    p2 = distort_normalised(pose.intrinsics, xy + np.array([0.0, eps]))
    scale = np.sqrt(np.abs((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
                           - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))) / eps
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, f_mean)
    r_n = np.asarray(radius_px, dtype=np.float64) / scale
    return radius_m / r_n * 0.5 * (1.0 / cos_th + 1.0 / cos_th**2)


# --------------------------------------------------------------------------------------------------
# Observations
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Obs:
    frames: np.ndarray    # int (N,)
    times: np.ndarray     # (N,) s
    uv: np.ndarray        # (N, 2) px, distorted
    r: np.ndarray         # (N,) px, NaN when unknown
    index: np.ndarray     # int (N,) indices into flight.observations


def _free_flight(flight: Flight, release: Release) -> _Obs:
    """The detected (not predicted) observations from the release's first free-flight sample on."""
    rows = []
    for i, o in enumerate(flight.observations):
        if i < release.first_flight_index or o.source != "detected":
            continue
        if not (math.isfinite(o.u) and math.isfinite(o.v)):
            continue
        rows.append((i, o))
    if len(rows) < MIN_POINTS:
        raise FitError(f"only {len(rows)} detected free-flight observations; at least {MIN_POINTS} "
                       "are needed to fit a flight")
    return _Obs(frames=np.array([o.frame for _, o in rows], dtype=np.int64),
                times=np.array([o.time_s for _, o in rows], dtype=np.float64),
                uv=np.array([[o.u, o.v] for _, o in rows], dtype=np.float64),
                r=np.array([o.radius_px if o.radius_px is not None else np.nan for _, o in rows],
                           dtype=np.float64),
                index=np.array([i for i, _ in rows], dtype=np.int64))


# --------------------------------------------------------------------------------------------------
# Closed-form start
# --------------------------------------------------------------------------------------------------

def closed_form_start(pose: CameraPose, times_s: np.ndarray, uv: np.ndarray, radius_px: np.ndarray,
                      t0_s: float, params: PhysicsParams, sigma_uv_px: float = PRIOR_SIGMA_UV_PX,
                      sigma_r_px: float = PRIOR_SIGMA_R_PX, drag_passes: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Linear estimate of (p0, v0) at t0 from rays under known gravity (PHYSICS.md's closed form).

    Each observation gives ``(p0 + v0 tau + g tau^2/2 + delta - C) x d = 0`` (two independent rows, d
    the unit world ray, C the camera centre; the residual is a distance perpendicular to the ray) and,
    when its radius is known, ``d . (p0 + v0 tau + g tau^2/2 + delta - C) = D_size`` (the distance
    along the ray from the apparent size). Rows are weighted by their expected metric noise, so the
    solve stays well scaled where the gravity cue alone would leave the depth ill-conditioned. The
    first solve has delta = 0 (no drag); ``drag_passes`` more solves use the drag (and prior lift)
    displacement delta(tau) of the previous solution's flight, which leaves the refinement little to do.

    Returns:
        p0 (3,) m and v0 (3,) m/s at t0_s.
    """
    tau = np.asarray(times_s, dtype=np.float64) - t0_s
    n = tau.size
    d = _rays_world(pose, uv)
    C = pose.position_m
    g = params.gravity_vec
    f_mean = 0.5 * (pose.intrinsics.fx + pose.intrinsics.fy)
    r = np.asarray(radius_px, dtype=np.float64)
    has_r = np.isfinite(r) & (r > 0.5)
    dist = np.full(n, np.nan)
    if np.any(has_r):
        dist[has_r] = distance_from_radius(pose, uv[has_r], r[has_r], params.radius_m)
    d_ref = float(np.nanmedian(dist)) if np.any(has_r) else 5.0
    # [d]_x for every observation: (n, 3, 3)
    Dx = np.zeros((n, 3, 3))
    Dx[:, 0, 1], Dx[:, 0, 2] = -d[:, 2], d[:, 1]
    Dx[:, 1, 0], Dx[:, 1, 2] = d[:, 2], -d[:, 0]
    Dx[:, 2, 0], Dx[:, 2, 1] = -d[:, 1], d[:, 0]
    A_perp = np.concatenate([Dx, tau[:, None, None] * Dx], axis=2)          # (n, 3, 6)
    w_perp = 1.0 / (sigma_uv_px * np.where(has_r, dist, d_ref) / f_mean)
    A_rad = np.concatenate([d, tau[:, None] * d], axis=1)[has_r]            # (m, 6)
    w_rad = 1.0 / (dist[has_r] * sigma_r_px / r[has_r])
    A_all = np.vstack([(w_perp[:, None, None] * A_perp).reshape(-1, 6), w_rad[:, None] * A_rad])
    delta = np.zeros((n, 3))
    x = np.zeros(6)
    for k in range(1 + max(0, drag_passes)):
        q = C[None, :] - 0.5 * g[None, :] * tau[:, None] ** 2 - delta       # (n, 3)
        b_perp = np.einsum("nij,nj->ni", Dx, q)
        b_rad = (dist + np.sum(d * q, axis=1))[has_r]
        b_all = np.concatenate([(w_perp[:, None] * b_perp).ravel(), w_rad * b_rad])
        x, *_ = np.linalg.lstsq(A_all, b_all, rcond=None)
        if k == max(0, drag_passes) or not np.all(np.isfinite(x)):
            break
        sim = physics.simulate(x[:3], x[3:6], tau + t0_s, params, t0_s, FIT_STEP_S)
        delta = sim - (x[None, :3] + tau[:, None] * x[None, 3:6] + 0.5 * g[None, :] * tau[:, None] ** 2)
    return x[:3], x[3:6]


# --------------------------------------------------------------------------------------------------
# Reprojection fit
# --------------------------------------------------------------------------------------------------

class _Model:
    """The forward model and its finite-difference Jacobian for one flight."""

    def __init__(self, pose: CameraPose, obs: _Obs, t0: float, params: PhysicsParams, fit_lift: bool,
                 silhouette: bool, sigma_uv: float, sigma_r: float, use_radius: bool,
                 fit_readout: bool = False, fit_rbias: bool = False) -> None:
        self.pose, self.obs, self.t0, self.params = pose, obs, t0, params
        self.fit_lift, self.silhouette = fit_lift, silhouette
        self.sigma_uv, self.sigma_r = sigma_uv, sigma_r
        self.r_mask = np.isfinite(obs.r) & use_radius
        self.fit_readout = fit_readout
        self.i_lift = 6 if fit_lift else -1
        self.i_ro = 6 + int(fit_lift) if fit_readout else -1
        self.fit_rbias = fit_rbias and bool(np.any(self.r_mask))
        self.i_rb = 6 + int(fit_lift) + int(fit_readout) if self.fit_rbias else -1
        self.n_par = 6 + int(fit_lift) + int(fit_readout) + int(self.fit_rbias)
        # Row fraction of each observation: a rolling shutter sees it readout * vrow after row 0.
        self.vrow = obs.uv[:, 1] / float(pose.intrinsics.image_size[1])
        self.n_evals = 0
        self.fast_jac = silhouette
        self._frozen: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def positions(self, X: np.ndarray) -> np.ndarray:
        """X (B, n_par) -> ball centres (B, N, 3) at the observation times, one batched integration."""
        # A trial step of the solver may propose an absurd lift; clipping it (far outside the prior)
        # keeps the integration finite without changing any physical solution.
        return self._integrate(X)[0]

    def _integrate(self, X: np.ndarray, velocity: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        k = np.clip(X[:, self.i_lift], -2.0, 2.0) if self.fit_lift else None
        times = self.obs.times
        if self.fit_readout:
            # one readout per batch: the Jacobian's readout column is analytic (velocity x row time)
            times = times + float(np.clip(X[0, self.i_ro], -0.1, 0.1)) * self.vrow
        out = physics.simulate_batch(X[:, :3], X[:, 3:6], times, self.params, self.t0, FIT_STEP_S,
                                     return_velocity=velocity, lift_linear=k)
        if velocity:
            return out[0], out[1]  # type: ignore[index]
        return out, None  # type: ignore[return-value]

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X (B, n_par) -> uv (B, N, 2), r (B, N)."""
        self.n_evals += X.shape[0]
        return ball_image(self.pose, self.positions(X), self.params.radius_m, self.silhouette)

    def residuals_from(self, uv: np.ndarray, r: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Whitened residuals (B, M) for predictions of a batch."""
        e_uv = (uv - self.obs.uv[None]) / self.sigma_uv
        parts = [e_uv.reshape(uv.shape[0], -1)]
        if np.any(self.r_mask):
            rb = X[:, self.i_rb][:, None] if self.fit_rbias else 0.0
            parts.append((r[:, self.r_mask] + rb - self.obs.r[None, self.r_mask]) / self.sigma_r)
        if self.fit_lift:
            parts.append((X[:, self.i_lift] / LIFT_PRIOR_SIGMA)[:, None])
        if self.fit_readout:
            parts.append((X[:, self.i_ro] / READOUT_PRIOR_SIGMA_S)[:, None])
        if self.fit_rbias:
            parts.append((X[:, self.i_rb] / RADIUS_BIAS_PRIOR_PX)[:, None])
        return np.concatenate(parts, axis=1)

    def fun(self, x: np.ndarray) -> np.ndarray:
        X = x[None, :]
        pos = self.positions(X)
        self.n_evals += 1
        uv, r = ball_image(self.pose, pos, self.params.radius_m, self.silhouette)
        if self.fast_jac:
            # Freeze the outline's offset and size ratio relative to the plain centre projection at
            # this state: the Jacobian then images only the centres (the frozen terms depend on the
            # viewing angle alone and change by a fraction of a per cent between iterations).
            uv_n, r_n = ball_image(self.pose, pos, self.params.radius_m, silhouette=False)
            self._frozen = (x.copy(), uv[0] - uv_n[0], r[0] / r_n[0])
        res = self.residuals_from(uv, r, X)[0]
        # A trial step far outside the physical range can make the flight blow up: a huge finite
        # residual makes the trust region shrink instead of aborting the solve.
        return np.where(np.isfinite(res), res, 1e6)

    def jac(self, x: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian (M, n_par) from ONE batched integration.

        The ODE is translation invariant (the flight from p0 + d is the flight from p0 moved by d), so
        the position columns need no integration: only the base state and the velocity (and lift)
        perturbations are integrated, together in one simulate_batch call.
        """
        h = 1e-6
        rows = [3, 4, 5] + ([self.i_lift] if self.fit_lift else [])   # integrated perturbations
        X = np.repeat(x[None, :], 1 + len(rows), axis=0)
        for j, col in enumerate(rows):
            X[1 + j, col] += h
        pos, vel = self._integrate(X, velocity=self.fit_readout)
        shifted = pos[0][None] + h * np.eye(3)[:, None, :]   # (3, N, 3): base moved along x, y, z
        parts = [pos[:1], shifted, pos[1:]]
        if self.fit_readout:
            assert vel is not None
            # a later readout sees each observation readout * vrow later: it moves along the flight
            parts.append((pos[0] + h * vel[0] * self.vrow[:, None])[None])
        allpos = np.concatenate(parts, axis=0)
        if self.fit_rbias:
            parts.append(pos[:1])              # the radius bias moves no ball: same positions
            allpos = np.concatenate(parts, axis=0)
        Xall = np.repeat(x[None, :], self.n_par + 1, axis=0)
        Xall[1:] += h * np.eye(self.n_par)
        self.n_evals += allpos.shape[0]
        if self.fast_jac and self._frozen is not None and np.array_equal(self._frozen[0], x):
            uv, r = ball_image(self.pose, allpos, self.params.radius_m, silhouette=False)
            uv = uv + self._frozen[1][None]
            r = r * self._frozen[2][None]
        else:
            uv, r = ball_image(self.pose, allpos, self.params.radius_m, self.silhouette)
        res = self.residuals_from(uv, r, Xall)
        return ((res[1:] - res[0][None, :]) / h).T


def _robust_sigma(e: np.ndarray, floor: float) -> float:
    e = np.asarray(e, dtype=np.float64).ravel()
    e = e[np.isfinite(e)]
    if e.size < 3:
        return floor
    return max(floor, 1.4826 * float(np.median(np.abs(e - np.median(e)))))


def fit_reprojection(flight: Flight, release: Release, pose: CameraPose, config: PipelineConfig, *,
                     fit_lift: bool = True, silhouette: bool = True, use_radius: bool = True,
                     release_time_sigma_s: float | None = None,
                     pose_covariance: np.ndarray | None = None, readout_s: float | None = None,
                     fit_readout: bool = False, fit_radius_bias: bool = False) -> ShotFit:
    """Fit the release state to the tracked 2D centres and radii by reprojection (the default method).

    Args:
        flight: the tracked flight (observations in distorted pixels).
        release: from :func:`release.find_release`; only observations from
            ``release.first_flight_index`` on and ``source == "detected"`` are used.
        pose: the calibrated camera (distortion included).
        config: physics parameters (``config.physics``; the ball radius is ``physics.radius_m``).
        fit_lift: also fit a backspin lift K |v| (1/s; weak prior centred on 0, LIFT_PRIOR_SIGMA);
            without it the lift of 2-5 % of g biases the elevation by 0.7-0.8 deg (docs/method.md).
            The fitted K is ``extra["lift_linear_per_s"]``; use :func:`flight_positions` /
            :func:`flight_state` to evaluate the fitted flight with it.
        silhouette: model the sphere outline's centre and size (module docstring).
        use_radius: use the apparent radius as an observation.
        release_time_sigma_s: 1-sigma of the release time; its effect on the state at the release
            instant is added to the covariance (default: ``release.time_sigma_s`` when the Release
            carries one, as release.KinematicRelease does, else 0; a NaN one, a release the finder
            could not time, counts as UNKNOWN_RELEASE_TIME_SIGMA_S).
        pose_covariance: optional (6, 6) covariance of the camera's (rvec, tvec)
            (CalibrationReport.pose_covariance); propagated linearly into the state's covariance, so
            the uncertainty includes the calibration's.
        readout_s: rolling-shutter readout time (first to last row, s): an observation at row v is
            taken at time_s + readout_s * v / height (0: global shutter; None: the config's
            ``rolling_shutter_readout_s`` when it has one, else 0). Unmodelled, 8 ms of readout cost
            0.9 deg of azimuth and 3 cm of position on the lab scene (docs/method.md).
        fit_readout: also fit the readout (weak prior 0 +/- 20 ms) on top of ``readout_s``; the
            estimate is ``extra["readout_fit_s"]`` (see :func:`estimate_readout` for a session).

    Returns:
        ShotFit with p0/v0 at ``release.time_s``, the 6x6 covariance of (p0, v0) (1-sigma^2, from the
        Jacobian scaled by the residual variance, plus the release-time term), the RMS pixel residual
        of the centres and ``extra`` diagnostics (noise estimates, lift, timings, residuals).

    Raises:
        FitError: fewer than MIN_POINTS detected free-flight observations or a degenerate solve.
    """
    t_start = time.perf_counter()
    params = config.physics
    obs = _free_flight(flight, release)
    if readout_s is None:
        readout_s = float(getattr(config, "rolling_shutter_readout_s", 0.0) or 0.0)
    if readout_s:
        # Each row is exposed readout_s * v / H later than the first (the renderer's and phones' way).
        h_img = float(pose.intrinsics.image_size[1])
        obs = _Obs(obs.frames, obs.times + readout_s * obs.uv[:, 1] / h_img, obs.uv, obs.r, obs.index)
    t0 = float(release.time_s)
    if readout_s:
        # The change point was found on frame times; the ball's rows were seen this much later.
        t0 += readout_s * float(obs.uv[0, 1]) / float(pose.intrinsics.image_size[1])
    warnings: list[str] = []

    p_init, v_init = closed_form_start(pose, obs.times, obs.uv, obs.r, t0, params)
    if not np.all(np.isfinite(np.concatenate([p_init, v_init]))):
        raise FitError("the closed-form start is not finite (degenerate rays)")
    x0 = np.concatenate([p_init, v_init] + ([np.zeros(1)] if fit_lift else [])
                        + ([np.zeros(1)] if fit_readout else []))

    # Noise levels of the two channels, measured model-free from the data (finite differences of
    # consecutive frames cancel the smooth flight): they set the relative weight of size versus
    # position, which matters for depth, and must not be constants tuned to a suite.
    sigma_uv = noise_from_differences(obs.frames, obs.uv, order=3, floor=MIN_SIGMA_UV_PX,
                                      default=PRIOR_SIGMA_UV_PX)
    sigma_r = noise_from_differences(obs.frames, obs.r[:, None], order=2, floor=MIN_SIGMA_R_PX,
                                     default=PRIOR_SIGMA_R_PX)
    model = _Model(pose, obs, t0, params, fit_lift, silhouette, sigma_uv, sigma_r, use_radius, fit_readout,
                   fit_radius_bias)
    if model.fit_rbias:
        x0 = np.concatenate([x0, np.zeros(1)])
    with np.errstate(over="ignore", invalid="ignore"):
        sol = least_squares(model.fun, x0, jac=model.jac, loss="soft_l1", f_scale=F_SCALE,
                            method="trf", x_scale="jac", xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=100)
    n_nfev = int(sol.nfev)
    # The tracker may carry a flight on past an impact (rim, board, floor): a run of gross misfits at
    # the end of the track is not free flight. Cut it and refit.
    uv_m, _ = model.predict(sol.x[None, :])
    d_px = np.linalg.norm(uv_m[0] - obs.uv, axis=1)
    thr = 4.0 * math.sqrt(2.0) * max(sigma_uv, _robust_sigma(uv_m[0] - obs.uv, MIN_SIGMA_UV_PX), 0.3)
    keep = d_px.size
    while keep > 0 and d_px[keep - 1] > thr:
        keep -= 1
    if d_px.size - keep >= 2 and keep >= MIN_POINTS + 3:
        warnings.append(f"free flight ends at frame {int(obs.frames[keep - 1])}: the last "
                        f"{d_px.size - keep} tracked frames do not follow it (an impact?) and are not fitted")
        obs = _Obs(obs.frames[:keep], obs.times[:keep], obs.uv[:keep], obs.r[:keep], obs.index[:keep])
        model = _Model(pose, obs, t0, params, fit_lift, silhouette, sigma_uv, sigma_r, use_radius,
                       fit_readout, fit_radius_bias)
        with np.errstate(over="ignore", invalid="ignore"):
            sol = least_squares(model.fun, sol.x, jac=model.jac, loss="soft_l1", f_scale=F_SCALE,
                                method="trf", x_scale="jac", xtol=1e-8, ftol=1e-8, gtol=1e-8,
                                max_nfev=100)
        n_nfev += int(sol.nfev)
    # Residuals far above the frame-to-frame noise mean a slowly varying misfit (a detector's
    # systematic error along the flight, an unmodelled effect): weight the channels by the scatter the
    # fit actually leaves, so the robust loss works at the right scale, and refit from the solution.
    uv_m, r_m = model.predict(sol.x[None, :])
    res_uv = _robust_sigma(uv_m[0] - obs.uv, MIN_SIGMA_UV_PX)
    res_r = _robust_sigma((r_m[0] - obs.r)[model.r_mask], MIN_SIGMA_R_PX) if np.any(model.r_mask) else sigma_r
    if res_uv > 1.5 * sigma_uv or res_r > 1.5 * sigma_r:
        sigma_uv, sigma_r = max(sigma_uv, res_uv), max(sigma_r, res_r)
        model.sigma_uv, model.sigma_r = sigma_uv, sigma_r
        with np.errstate(over="ignore", invalid="ignore"):
            sol = least_squares(model.fun, sol.x, jac=model.jac, loss="soft_l1", f_scale=F_SCALE,
                                method="trf", x_scale="jac", xtol=1e-8, ftol=1e-8, gtol=1e-8,
                                max_nfev=50)
        n_nfev += int(sol.nfev)
    x = sol.x
    t0_fit = t0
    p0, v0 = x[:3].copy(), x[3:6].copy()

    # Covariance from the Jacobian of the whitened (robustly weighted) residuals at the solution.
    model.fast_jac = False          # the covariance uses the exact image model's Jacobian
    res = model.fun(x)
    J = model.jac(x)
    z = res * res / (F_SCALE**2)
    w = 1.0 / np.sqrt(np.sqrt(1.0 + z))      # sqrt of soft_l1's rho'(z): IRLS weights
    Jw = J * w[:, None]
    m, n = J.shape
    dof = max(1, m - n - int(fit_lift) - int(fit_readout) - int(model.fit_rbias))   # prior rows are not data
    s2 = float(np.sum((w * res) ** 2) / dof)
    try:
        cov_full = np.linalg.inv(Jw.T @ Jw) * s2
    except np.linalg.LinAlgError:
        cov_full = np.full((n, n), np.nan)
        warnings.append("the fit's Jacobian is singular: no uncertainty")
    cov = cov_full[:6, :6].copy()
    cov_fit_only = cov.copy()

    sig_t = release_time_sigma_s
    if sig_t is None:
        sig_t = float(getattr(release, "time_sigma_s", 0.0))
    if not math.isfinite(sig_t):
        # The release finder could not time it (no hand phase in the track: the release lies before
        # the first tracked sample, by an amount the ball cannot tell): unknown is not exact.
        sig_t = UNKNOWN_RELEASE_TIME_SIGMA_S
    lift_k = float(x[model.i_lift]) if fit_lift else 0.0
    if sig_t and math.isfinite(sig_t) and sig_t > 0:
        # The state is reported AT the release time: an error dt there moves it along the flight.
        a0 = physics.acceleration(v0[None, :], params, lift_k)[0]
        gvec = np.concatenate([v0, a0])
        cov = cov + sig_t**2 * np.outer(gvec, gvec)
    cov_pose = np.zeros((6, 6))
    if pose_covariance is not None and np.all(np.isfinite(pose_covariance)):
        cov_pose = _pose_term(model, x, Jw, w, pose, np.asarray(pose_covariance, dtype=np.float64))[:6, :6]
        cov = cov + cov_pose
    cov_rbias = np.zeros((6, 6))
    if not model.fit_rbias and np.any(model.r_mask) and RADIUS_BIAS_CONSIDER_PX > 0:
        # d(residual)/d(bias): 1 / sigma_r on the radius rows (they follow the 2N centre rows)
        col = np.zeros(m)
        n_uv = 2 * obs.times.size
        col[n_uv:n_uv + int(np.sum(model.r_mask))] = 1.0 / sigma_r
        try:
            a = -np.linalg.solve(Jw.T @ Jw, Jw.T @ (w * col))
            cov_rbias = RADIUS_BIAS_CONSIDER_PX**2 * np.outer(a[:6], a[:6])
            cov = cov + cov_rbias
        except np.linalg.LinAlgError:
            pass

    uv_m, r_m = model.predict(x[None, :])
    e_uv = uv_m[0] - obs.uv
    e_r = r_m[0] - obs.r
    if fit_readout:
        # The release instant on the true time axis moves with the fitted readout (a few ms): report
        # the state there (the covariance's change over those ms is neglected).
        t_new = t0 + float(x[model.i_ro]) * float(model.vrow[0])
        p0, v0 = physics.state_at(p0, v0, t_new, params, t0, lift_k)
        t0 = t_new
    dist_px = np.linalg.norm(e_uv, axis=1)
    rmse = float(np.sqrt(np.mean(dist_px**2)))
    inliers = dist_px < 3.0 * max(sigma_uv, 0.5) * math.sqrt(2)
    if rmse > 3.0:
        warnings.append(f"the flight fits the camera model poorly (RMS {rmse:.1f} px)")
    if int(np.sum(~inliers)) > 0.2 * inliers.size:
        warnings.append(f"{int(np.sum(~inliers))} of {inliers.size} observations are outliers")
    pos_c = pose.to_camera(p0[None, :])[0]
    if pos_c[2] <= 0:
        raise FitError("the fitted release point lies behind the camera")
    # The flight itself (fit-only covariance) versus the release instant on it.
    sig_pos = np.sqrt(np.clip(np.diag(cov_fit_only)[:3], 0, None))
    if np.any(np.isfinite(sig_pos)) and float(np.nanmax(sig_pos)) > 0.25:
        warnings.append(f"the flight's position is poorly determined (1-sigma {float(np.nanmax(sig_pos)):.2f} m)")
    if sig_t and math.isfinite(sig_t) and sig_t > 0.015:
        warnings.append(f"release instant uncertain (1-sigma {1e3 * sig_t:.0f} ms: the push fades out or the "
                        "track starts late); the flight is measured, the state AT release less so")
    elapsed_ms = (time.perf_counter() - t_start) * 1e3
    extra = {
        "sigma_uv_px": sigma_uv, "sigma_r_px": sigma_r, "lift_linear_per_s": lift_k,
        "lift_mps2": lift_k * float(np.linalg.norm(v0)), "lift_fitted": fit_lift,
        "covariance_pose": cov_pose, "covariance_radius_bias": cov_rbias, "silhouette": silhouette, "use_radius": use_radius,
        "release_time_sigma_s": float(sig_t or 0.0), "covariance_fit_only": cov_fit_only,
        "readout_s": float(readout_s),
        "residuals_px": e_uv, "radius_residuals_px": e_r, "frames": obs.frames,
        "times_s": obs.times, "nfev": n_nfev, "elapsed_ms": elapsed_ms,
        "start_p0_m": p_init, "start_v0_mps": v_init, "chi2_dof": s2,
        # what refit_with_pose needs to solve the same problem through another camera
        "x_fit": x.copy(), "t0_fit_s": t0_fit, "fit_readout": fit_readout, "fit_radius_bias": model.fit_rbias,
        "rmse_radius_px": float(np.sqrt(np.nanmean(e_r[model.r_mask] ** 2))) if np.any(model.r_mask)
        else float("nan"),
    }
    if fit_lift:
        extra["lift_sigma"] = float(math.sqrt(max(cov_full[model.i_lift, model.i_lift], 0.0)))
        # the lift is strongly correlated with the release state (vy: about -0.9 on a court shot):
        # whoever propagates (p0, v0, K) together needs the cross terms, not just the two blocks
        extra["covariance_state_lift"] = cov_full[:6, model.i_lift].copy()
    if model.fit_rbias:
        extra["radius_bias_px"] = float(x[model.i_rb])
        extra["radius_bias_sigma_px"] = float(math.sqrt(max(cov_full[model.i_rb, model.i_rb], 0.0)))
    if fit_readout:
        extra["readout_fit_s"] = float(readout_s) + float(x[model.i_ro])
        extra["readout_sigma_s"] = float(math.sqrt(max(cov_full[model.i_ro, model.i_ro], 0.0)))
    logger.debug("reprojection fit: %d points, rmse %.2f px, %.1f ms", obs.times.size, rmse, elapsed_ms)
    return ShotFit(method="reprojection", release_time_s=t0, p0_m=p0, v0_mps=v0, covariance=cov,
                   rmse_px=rmse, n_points=int(obs.times.size), inlier_mask=inliers, physics=params,
                   warnings=tuple(warnings), extra=extra)


def refit_with_pose(nominal: ShotFit, flight: Flight, release: Release, pose: CameraPose,
                    max_iter: int = 2, step_tol: float = 0.01, info: dict | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The release state of a reprojection fit solved again through another camera.

    The same problem as the nominal fit's last solve (the same observations after any impact cut,
    the same noise levels, lift prior, readout and radius-bias terms, the same release time) with the
    camera replaced, warm-started from the nominal solution: a few iterations. Used to propagate an
    uncertainty of the camera that the linear pose term cannot (the focal length, whose change
    moves the solved pose: uncertainty.with_focal_uncertainty).

    Args:
        nominal: a ``fit_reprojection`` result for ``flight`` and ``release``.
        flight, release: what it was fitted on.
        pose: the other camera.
        max_iter: Gauss-Newton steps at most.
        step_tol: stop when a step is below this fraction of the move from the nominal state.
        info: when given, filled with ``steps`` (Gauss-Newton steps taken) and ``evaluations``
            (residual evaluations, each one integration of the flight).

    Returns:
        p0 (3,) m and v0 (3,) m/s at ``nominal.release_time_s``.

    Raises:
        FitError: ``nominal`` is not a reprojection fit made by this version.
    """
    ex = nominal.extra
    if nominal.method != "reprojection" or "x_fit" not in ex:
        raise FitError("refit_with_pose needs a reprojection fit")
    obs = _free_flight(flight, release)
    frames = np.asarray(ex["frames"], dtype=np.int64)
    keep = np.isin(obs.frames, frames)
    if int(keep.sum()) != frames.size:
        raise FitError("the flight does not hold the nominal fit's observations")
    obs = _Obs(obs.frames[keep], np.asarray(ex["times_s"], dtype=np.float64), obs.uv[keep], obs.r[keep],
               obs.index[keep])
    model = _Model(pose, obs, float(ex["t0_fit_s"]), nominal.physics, bool(ex["lift_fitted"]),
                   bool(ex["silhouette"]), float(ex["sigma_uv_px"]), float(ex["sigma_r_px"]),
                   bool(ex["use_radius"]), bool(ex["fit_readout"]), bool(ex["fit_radius_bias"]))
    x0 = np.asarray(ex["x_fit"], dtype=np.float64)
    x = x0.copy()

    def cost(res: np.ndarray) -> float:
        return float(np.sum(2.0 * (np.sqrt(1.0 + res * res / F_SCALE**2) - 1.0)))

    # Iteratively reweighted Gauss-Newton (soft_l1's weights) with step halving: from the nominal
    # solution the new optimum is a short, smooth move, and each step cuts its error about tenfold
    # (2 to 3 steps leave under 1 % of the move), where the trust region's cautious first steps took
    # 20 to 30 evaluations.
    steps, evaluations = 0, 1
    with np.errstate(over="ignore", invalid="ignore"):
        res = model.fun(x)
        c = cost(res)
        for _ in range(max(1, max_iter)):
            J = model.jac(x)
            w = 1.0 / np.sqrt(np.sqrt(1.0 + res * res / F_SCALE**2))
            try:
                dx = np.linalg.lstsq(J * w[:, None], -w * res, rcond=None)[0]
            except np.linalg.LinAlgError as exc:
                raise FitError(f"the refit's Jacobian is singular: {exc}") from None
            for _half in range(6):
                res_new = model.fun(x + dx)
                evaluations += 1
                c_new = cost(res_new)
                if c_new <= c or not np.isfinite(c):
                    break
                dx = 0.5 * dx
            else:
                break           # no step lowers the cost: at the optimum (or stuck)
            x, res, c = x + dx, res_new, c_new
            steps += 1
            if float(np.max(np.abs(dx[:6]))) <= step_tol * max(float(np.max(np.abs((x - x0)[:6]))), 1e-9):
                break
    if info is not None:
        info.update(steps=steps, evaluations=evaluations)
    if not np.all(np.isfinite(x)):
        raise FitError("the refit through the other camera did not converge")
    p0, v0 = x[:3].copy(), x[3:6].copy()
    t_fit = float(ex["t0_fit_s"])
    if abs(nominal.release_time_s - t_fit) > 0:
        lift_k = float(x[model.i_lift]) if model.fit_lift else 0.0
        p0, v0 = physics.state_at(p0, v0, nominal.release_time_s, nominal.physics, t_fit, lift_k)
    return p0, v0


def _pose_term(model: _Model, x: np.ndarray, Jw: np.ndarray, w: np.ndarray, pose: CameraPose,
               cov_pose: np.ndarray) -> np.ndarray:
    """Covariance of the fitted parameters caused by the camera pose's uncertainty (linear).

    The solution moves by dx = -(J^T J)^-1 J^T (dr/dq) dq for a pose change dq (q = rvec, tvec), so
    Cov_x += A Cov_q A^T with A = -(J^T J)^-1 J^T (dr/dq), all in whitened, IRLS-weighted residuals.
    """
    q0 = np.concatenate([np.asarray(pose.rvec, dtype=np.float64).ravel(),
                         np.asarray(pose.tvec, dtype=np.float64).ravel()])
    pos = model.positions(x[None, :])
    cols = []
    for k in range(6):
        h = 1e-6
        qp, qm = q0.copy(), q0.copy()
        qp[k] += h
        qm[k] -= h
        res = []
        for q in (qp, qm):
            pz = CameraPose(pose.intrinsics, q[:3], q[3:])
            uv, r = ball_image(pz, pos, model.params.radius_m, model.silhouette)
            res.append(model.residuals_from(uv, r, x[None, :])[0])
        cols.append((res[0] - res[1]) / (2 * h))
    Jq = np.stack(cols, axis=1) * w[:, None]
    try:
        A = -np.linalg.solve(Jw.T @ Jw, Jw.T @ Jq)
    except np.linalg.LinAlgError:
        return np.zeros((Jw.shape[1], Jw.shape[1]))
    return A @ cov_pose @ A.T


def _lift_k(fit: ShotFit) -> float:
    return float(fit.extra.get("lift_linear_per_s", 0.0) or 0.0)


def flight_positions(fit: ShotFit, times_s: np.ndarray) -> np.ndarray:
    """Positions (N, 3) m of the fitted flight (including a fitted lift) at times (N,) s."""
    return physics.simulate(fit.p0_m, fit.v0_mps, np.asarray(times_s, dtype=np.float64), fit.physics,
                            fit.release_time_s, lift_linear=_lift_k(fit))


def flight_state(fit: ShotFit, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) m and velocity (3,) m/s of the fitted flight at time t_s."""
    return physics.state_at(fit.p0_m, fit.v0_mps, t_s, fit.physics, fit.release_time_s, _lift_k(fit))


# --------------------------------------------------------------------------------------------------
# The study's fixed-depth method
# --------------------------------------------------------------------------------------------------

def fit_fixed_depth(flight: Flight, release: Release, pose: CameraPose, config: PipelineConfig) -> ShotFit:
    """The reference study's method (Sections 4.5-4.7), kept for comparison.

    Every detected free-flight centre is undistorted, unprojected at ONE camera-frame depth
    ``Z = config.fixed_depth_m`` (default 3 m; None: ``Z = f D / d_px`` from the apparent diameter at
    release), moved to the world frame with ``P_w = R^T (P_c - t)``, and the drag ODE is fitted to the
    3D points with P0 held at the first point (physics.fit_3d with p0_fixed). The state is reported at
    the first observation's time, as in the study.

    Returns:
        ShotFit (method ``fixed-depth``); ``covariance`` is NaN (the study reports none), ``rmse_px``
        is the pixel residual of the fitted flight reprojected through the camera.
    """
    params = config.physics
    obs = _free_flight(flight, release)
    intr = pose.intrinsics
    f_avg = 0.5 * (intr.fx + intr.fy)
    warnings: list[str] = []
    if config.fixed_depth_m is not None:
        depth = float(config.fixed_depth_m)
    else:
        r0 = obs.r[0] if np.isfinite(obs.r[0]) else float(np.nanmedian(obs.r[:5]))
        if not np.isfinite(r0) or r0 <= 0:
            raise FitError("no apparent ball size at release to set the fixed depth")
        depth = config.ball_diameter_m * f_avg / (2.0 * r0)
    xy = undistort_pixels(intr, obs.uv)
    pc = np.concatenate([xy * depth, np.full((xy.shape[0], 1), depth)], axis=1)
    pw = (pc - np.asarray(pose.tvec, dtype=np.float64).reshape(1, 3)) @ pose.R
    t0 = float(obs.times[0])
    p0, v0, rmse_m = physics.fit_3d(obs.times, pw, params, t0_s=t0, p0_fixed=pw[0])
    pos = physics.simulate(p0, v0, obs.times, params, t0)
    uv_m, _ = ball_image(pose, pos, params.radius_m, silhouette=False)
    e_uv = uv_m - obs.uv
    dist_px = np.linalg.norm(e_uv, axis=1)
    rmse_px = float(np.sqrt(np.mean(dist_px**2)))
    warnings.append(f"fixed-depth method: every point assumed {depth:.2f} m from the camera (study's "
                    "method, for comparison only)")
    return ShotFit(method="fixed-depth", release_time_s=t0, p0_m=np.asarray(p0), v0_mps=np.asarray(v0),
                   covariance=np.full((6, 6), np.nan), rmse_px=rmse_px, n_points=int(obs.times.size),
                   inlier_mask=np.ones(obs.times.size, dtype=bool), physics=params,
                   warnings=tuple(warnings),
                   extra={"depth_m": depth, "rmse_3d_m": rmse_m, "residuals_px": e_uv,
                          "frames": obs.frames, "times_s": obs.times})


def fit_shot(flight: Flight, release: Release, pose: CameraPose, config: PipelineConfig) -> ShotFit:
    """Dispatch on ``config.method`` (``reprojection`` or ``fixed-depth``)."""
    if config.method == "fixed-depth":
        return fit_fixed_depth(flight, release, pose, config)
    return fit_reprojection(flight, release, pose, config)


# --------------------------------------------------------------------------------------------------
# Per-shot outputs
# --------------------------------------------------------------------------------------------------

def _finite_or_none(x: float) -> float | None:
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
                                   _lift_k(fit))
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


def shot_metrics(fit: ShotFit, pose: CameraPose, frames: Sequence[int] | np.ndarray, fps: float,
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
               "time_s": _finite_or_none(fit.extra.get("release_time_sigma_s", float("nan")))}
    frames_arr = np.asarray(list(frames), dtype=np.int64)
    if release is not None:
        rel_frame = int(release.frame)
    elif "frames" in fit.extra and len(fit.extra["frames"]):
        rel_frame = int(fit.extra["frames"][0])       # the first fitted (free-flight) frame
    else:
        rel_frame = int(math.ceil(t0 * fps - 1e-6))
    last = int(frames_arr.max()) if frames_arr.size else rel_frame
    traj_frames = np.arange(rel_frame, max(last, rel_frame) + 1)
    traj_times = traj_frames / float(fps)
    traj = flight_positions(fit, traj_times) if traj_frames.size else np.zeros((0, 3))
    t_apex, p_apex = physics.apex(p0, v0, params, t0, lift_linear=_lift_k(fit))
    fit_doc = {"method": fit.method, "rmse_px": _finite_or_none(fit.rmse_px), "n_points": fit.n_points}
    for key in ("sigma_uv_px", "sigma_r_px", "rmse_radius_px", "lift_mps2", "lift_linear_per_s", "depth_m",
                "release_time_sigma_s", "readout_s"):  # no timings: the same clip gives the same document
        if key in fit.extra:
            fit_doc[key] = _finite_or_none(fit.extra[key])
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
        "uncertainty": unc,
        "apex_height_m": float(p_apex[1]), "apex_time_s": float(t_apex),
        "trajectory": [{"frame": int(f), "time_s": float(t), "position_m": [float(c) for c in p]}
                       for f, t, p in zip(traj_frames, traj_times, traj, strict=True)],
        "fit": fit_doc,
        "rim": rim_doc,
        "warnings": warnings,
    }
