"""The reprojection fit (the default method): the release state fitted to the pixels of one camera.

Unknowns: the release state P0 (m) and V0 (m/s) in the world frame at the release time. The drag ODE of
:mod:`physics` is integrated from that state, each position is imaged through the calibrated camera
WITH its distortion (:mod:`fit.image_model`), and the model (:class:`fit.model.FlightModel`) is compared
with the tracked 2D centres (pixels) and the apparent ball radius (pixels) by robust least squares
(``scipy.optimize.least_squares``, soft L1). Depth therefore comes from three cues at once: the apparent
size (sphere silhouette), the image-space acceleration under known gravity and the perspective along
the flight (docs/physics.md, P7); never from an assumed depth. The start is the closed
form of docs/physics.md, P9 (:mod:`fit.closed_form`).

``fit_reprojection`` fits a flight; ``refit_with_pose`` solves the same problem again through another
camera, warm-started (the focal length's uncertainty, :mod:`fit.uncertainty`). The study's fixed-depth
method is :mod:`fit.fixed_depth`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from worker.pipeline import physics
from worker.pipeline.fit.closed_form import closed_form_start
from worker.pipeline.fit.image_model import ball_image
from worker.pipeline.fit.model import (
    F_SCALE,
    MIN_SIGMA_R_PX,
    MIN_SIGMA_UV_PX,
    PRIOR_SIGMA_R_PX,
    PRIOR_SIGMA_UV_PX,
    FlightModel,
)
from worker.pipeline.fit.observations import MIN_POINTS, FitError, Observations, free_flight
from worker.pipeline.release.change_point import noise_from_differences
from worker.pipeline.types import (
    CameraPose,
    FitDiagnostics,
    Flight,
    PhysicsParams,
    PipelineConfig,
    Release,
    ShotFit,
)

logger = logging.getLogger(__name__)

# 1-sigma of a constant bias of the detector's radius (px) that the fit does NOT estimate: its effect
# on the state is added to the covariance (a "consider" term; the estimate is unchanged). Fitted on
# the 30 benchmark shots (bench/accuracy.py) the classic detector's radius is biased by -0.09 to -0.40
# px (median -0.17) whether the ball is 15 or 45 px: an edge effect (blur, the blob threshold) that is
# the same in every frame, so the frame-to-frame noise the covariance is built on cannot show it,
# and through the size cue it moves the depth (0.5 % in the court scenes: 4 cm of release position
# and +0.03 m/s of speed beyond their 1-sigma). docs/method.md, "How honest the 1-sigma are".
RADIUS_BIAS_CONSIDER_PX = 0.25
# 1-sigma (s) of a release time the release finder could not time (its time_sigma_s is NaN: the track
# starts in free flight, or the wrist alone placed it): the same 30 ms as a fading push timed from the
# ball (release.FADING_TIME_SIGMA_S, docs/physics.md, P13: 15-45 ms). Taken as 0 it made the state AT release
# look exact: on the benchmark two such shots were 2.5 and 35 sigma off in speed.
UNKNOWN_RELEASE_TIME_SIGMA_S = 0.03
# The FitDiagnostics fields refit_with_pose rebuilds the nominal fit's problem from.
_REFIT_NEEDS = ("frames", "times_s", "t0_fit_s", "lift_fitted", "silhouette", "sigma_uv_px", "sigma_r_px",
                "use_radius", "fit_readout", "fit_radius_bias")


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
            The fitted K is ``diagnostics.lift_linear_per_s``; use :func:`fit.flight.flight_positions` /
            :func:`fit.flight.flight_state` to evaluate the fitted flight with it.
        silhouette: model the sphere outline's centre and size (:mod:`fit.image_model`'s docstring).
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
            estimate is ``diagnostics.readout_fit_s`` (see :func:`estimate_readout` for a session).

    Returns:
        ShotFit with p0/v0 at ``release.time_s``, the 6x6 covariance of (p0, v0) (1-sigma^2, from the
        Jacobian scaled by the residual variance, plus the release-time term), the RMS pixel residual
        of the centres and its ``diagnostics`` (noise estimates, lift, timings, residuals).

    Raises:
        FitError: fewer than MIN_POINTS detected free-flight observations or a degenerate solve.
    """
    t_start = time.perf_counter()
    params = config.physics
    obs, t0, readout_s = _observations_on_time_axis(flight, release, pose, config, readout_s)
    warnings: list[str] = []
    p_init, v_init, x0 = _start(pose, obs, t0, params, fit_lift, fit_readout)
    sigma_uv, sigma_r = _noise_levels(obs)
    model = FlightModel(pose, obs, t0, params, fit_lift, silhouette, sigma_uv, sigma_r, use_radius, fit_readout,
                        fit_radius_bias)
    model, x, n_nfev = _solve_robustly(model, x0, warnings)
    obs, sigma_uv, sigma_r = model.obs, model.sigma_uv, model.sigma_r
    t0_fit = t0

    lin = _linearise(model, x, warnings)
    cov_fit_only = lin.cov_full[:6, :6].copy()
    sig_t = _release_time_sigma(release, release_time_sigma_s)
    lift_k = float(x[model.i_lift]) if fit_lift else 0.0
    cov, cov_pose, cov_rbias = _covariance(model, x, lin, sig_t, lift_k, pose_covariance)

    uv_m, r_m = model.predict(x[None, :])
    e_uv = uv_m[0] - obs.uv
    e_r = r_m[0] - obs.r
    p0, v0, t0 = _release_state(model, x, t0, lift_k)
    rmse, inliers = _judge(pose, p0, e_uv, sigma_uv, cov_fit_only, sig_t, warnings)
    elapsed_ms = (time.perf_counter() - t_start) * 1e3
    diagnostics = FitDiagnostics(
        sigma_uv_px=sigma_uv, sigma_r_px=sigma_r, lift_linear_per_s=lift_k,
        lift_mps2=lift_k * float(np.linalg.norm(v0)), lift_fitted=fit_lift,
        covariance_pose=cov_pose, covariance_radius_bias=cov_rbias, silhouette=silhouette, use_radius=use_radius,
        release_time_sigma_s=float(sig_t or 0.0), covariance_fit_only=cov_fit_only,
        readout_s=float(readout_s),
        residuals_px=e_uv, radius_residuals_px=e_r, frames=obs.frames,
        times_s=obs.times, nfev=n_nfev, elapsed_ms=elapsed_ms,
        start_p0_m=p_init, start_v0_mps=v_init, chi2_dof=lin.s2,
        # what refit_with_pose needs to solve the same problem through another camera
        x_fit=x.copy(), t0_fit_s=t0_fit, fit_readout=fit_readout, fit_radius_bias=model.fit_rbias,
        rmse_radius_px=float(np.sqrt(np.nanmean(e_r[model.r_mask] ** 2))) if np.any(model.r_mask)
        else float("nan"),
        **_fitted_terms(model, x, lin.cov_full, readout_s),
    )
    logger.debug("reprojection fit: %d points, rmse %.2f px, %.1f ms", obs.times.size, rmse, elapsed_ms)
    return ShotFit(method="reprojection", release_time_s=t0, p0_m=p0, v0_mps=v0, covariance=cov,
                   rmse_px=rmse, n_points=int(obs.times.size), inlier_mask=inliers, physics=params,
                   warnings=tuple(warnings), diagnostics=diagnostics)


def _observations_on_time_axis(flight: Flight, release: Release, pose: CameraPose, config: PipelineConfig,
                               readout_s: float | None) -> tuple[Observations, float, float]:
    """The free-flight observations at the times their rows were seen, the release time, the readout.

    ``readout_s`` None: the config's ``rolling_shutter_readout_s`` (0 without one).
    """
    obs = free_flight(flight, release)
    if readout_s is None:
        readout_s = float(getattr(config, "rolling_shutter_readout_s", 0.0) or 0.0)
    if readout_s:
        # Each row is exposed readout_s * v / H later than the first (the renderer's and phones' way).
        h_img = float(pose.intrinsics.image_size[1])
        obs = Observations(obs.frames, obs.times + readout_s * obs.uv[:, 1] / h_img, obs.uv, obs.r, obs.index)
    t0 = float(release.time_s)
    if readout_s:
        # The change point was found on frame times; the ball's rows were seen this much later.
        t0 += readout_s * float(obs.uv[0, 1]) / float(pose.intrinsics.image_size[1])
    return obs, t0, readout_s


def _start(pose: CameraPose, obs: Observations, t0: float, params: PhysicsParams, fit_lift: bool,
           fit_readout: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed-form (p0, v0) and the parameter vector started from it (no lift, no readout)."""
    p_init, v_init = closed_form_start(pose, obs.times, obs.uv, obs.r, t0, params)
    if not np.all(np.isfinite(np.concatenate([p_init, v_init]))):
        raise FitError("the closed-form start is not finite (degenerate rays)")
    x0 = np.concatenate([p_init, v_init] + ([np.zeros(1)] if fit_lift else [])
                        + ([np.zeros(1)] if fit_readout else []))
    return p_init, v_init, x0


def _noise_levels(obs: Observations) -> tuple[float, float]:
    """The centres' and the radii's white-noise sigma (px), measured model-free from the data.

    Finite differences of consecutive frames cancel the smooth flight: the two sigmas set the relative
    weight of size versus position, which matters for depth, and must not be constants tuned to a suite.
    """
    sigma_uv = noise_from_differences(obs.frames, obs.uv, order=3, floor=MIN_SIGMA_UV_PX,
                                      default=PRIOR_SIGMA_UV_PX)
    sigma_r = noise_from_differences(obs.frames, obs.r[:, None], order=2, floor=MIN_SIGMA_R_PX,
                                     default=PRIOR_SIGMA_R_PX)
    return sigma_uv, sigma_r


def _least_squares(model: FlightModel, x0: np.ndarray, max_nfev: int) -> OptimizeResult:
    """scipy's trust-region solve of the model's whitened residuals under the soft-L1 loss."""
    with np.errstate(over="ignore", invalid="ignore"):
        return least_squares(model.fun, x0, jac=model.jac, loss="soft_l1", f_scale=F_SCALE,
                             method="trf", x_scale="jac", xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=max_nfev)


def _solve_robustly(model: FlightModel, x0: np.ndarray, warnings: list[str]
                    ) -> tuple[FlightModel, np.ndarray, int]:
    """Solve, cut a misfit after an impact and refit, reweight to the scatter left and refit.

    Returns:
        the model solved last (its observations after any cut, its noise levels after any reweight),
        the solution and the residual evaluations the solves took.
    """
    if model.fit_rbias:
        x0 = np.concatenate([x0, np.zeros(1)])
    sol = _least_squares(model, x0, max_nfev=100)
    n_nfev = int(sol.nfev)
    cut = _cut_after_impact(model, sol.x, warnings)
    if cut is not None:
        model = cut
        sol = _least_squares(model, sol.x, max_nfev=100)
        n_nfev += int(sol.nfev)
    if _reweight(model, sol.x):
        sol = _least_squares(model, sol.x, max_nfev=50)
        n_nfev += int(sol.nfev)
    return model, sol.x, n_nfev


def _cut_after_impact(model: FlightModel, x: np.ndarray, warnings: list[str]) -> FlightModel | None:
    """The model without a run of gross misfits at the end of the track, or None when there is none.

    The tracker may carry a flight on past an impact (rim, board, floor): a run of gross misfits at
    the end of the track is not free flight. It is cut (with a warning) so the caller refits.
    """
    obs = model.obs
    uv_m, _ = model.predict(x[None, :])
    d_px = np.linalg.norm(uv_m[0] - obs.uv, axis=1)
    thr = 4.0 * math.sqrt(2.0) * max(model.sigma_uv, _robust_sigma(uv_m[0] - obs.uv, MIN_SIGMA_UV_PX), 0.3)
    keep = d_px.size
    while keep > 0 and d_px[keep - 1] > thr:
        keep -= 1
    if d_px.size - keep < 2 or keep < MIN_POINTS + 3:
        return None
    warnings.append(f"free flight ends at frame {int(obs.frames[keep - 1])}: the last "
                    f"{d_px.size - keep} tracked frames do not follow it (an impact?) and are not fitted")
    return model.head(keep)


def _reweight(model: FlightModel, x: np.ndarray) -> bool:
    """Raise the model's noise levels to the scatter the fit leaves; True when they changed.

    Residuals far above the frame-to-frame noise mean a slowly varying misfit (a detector's
    systematic error along the flight, an unmodelled effect): weighting the channels by the scatter the
    fit actually leaves makes the robust loss work at the right scale (the caller refits).
    """
    uv_m, r_m = model.predict(x[None, :])
    obs, sigma_uv, sigma_r = model.obs, model.sigma_uv, model.sigma_r
    res_uv = _robust_sigma(uv_m[0] - obs.uv, MIN_SIGMA_UV_PX)
    res_r = _robust_sigma((r_m[0] - obs.r)[model.r_mask], MIN_SIGMA_R_PX) if np.any(model.r_mask) else sigma_r
    if res_uv > 1.5 * sigma_uv or res_r > 1.5 * sigma_r:
        model.sigma_uv, model.sigma_r = max(sigma_uv, res_uv), max(sigma_r, res_r)
        return True
    return False


def _robust_sigma(e: np.ndarray, floor: float) -> float:
    e = np.asarray(e, dtype=np.float64).ravel()
    e = e[np.isfinite(e)]
    if e.size < 3:
        return floor
    return max(floor, 1.4826 * float(np.median(np.abs(e - np.median(e)))))


class _Linearised(NamedTuple):
    """The robustly weighted linearisation at the solution."""

    w: np.ndarray          # (M,) IRLS weights (sqrt of soft_l1's rho'(z))
    Jw: np.ndarray         # (M, n_par) weighted Jacobian of the whitened residuals
    s2: float              # residual variance per degree of freedom
    cov_full: np.ndarray   # (n_par, n_par) covariance of all fitted parameters


def _linearise(model: FlightModel, x: np.ndarray, warnings: list[str]) -> _Linearised:
    """Covariance from the Jacobian of the whitened (robustly weighted) residuals at the solution."""
    model.fast_jac = False          # the covariance uses the exact image model's Jacobian
    res = model.fun(x)
    J = model.jac(x)
    z = res * res / (F_SCALE**2)
    w = 1.0 / np.sqrt(np.sqrt(1.0 + z))      # sqrt of soft_l1's rho'(z): IRLS weights
    Jw = J * w[:, None]
    m, n = J.shape
    dof = max(1, m - n - int(model.fit_lift) - int(model.fit_readout) - int(model.fit_rbias))  # prior rows are not data
    s2 = float(np.sum((w * res) ** 2) / dof)
    try:
        cov_full = np.linalg.inv(Jw.T @ Jw) * s2
    except np.linalg.LinAlgError:
        cov_full = np.full((n, n), np.nan)
        warnings.append("the fit's Jacobian is singular: no uncertainty")
    return _Linearised(w, Jw, s2, cov_full)


def _release_time_sigma(release: Release, release_time_sigma_s: float | None) -> float:
    """The release time's 1-sigma (s): the one given, else the release's, UNKNOWN_... when NaN."""
    sig_t = release_time_sigma_s
    if sig_t is None:
        sig_t = float(getattr(release, "time_sigma_s", 0.0))
    if not math.isfinite(sig_t):
        # The release finder could not time it (no hand phase in the track: the release lies before
        # the first tracked sample, by an amount the ball cannot tell): unknown is not exact.
        sig_t = UNKNOWN_RELEASE_TIME_SIGMA_S
    return sig_t


def _covariance(model: FlightModel, x: np.ndarray, lin: _Linearised, sig_t: float, lift_k: float,
                pose_covariance: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The state's covariance (6, 6): the fit's plus the release time's, the pose's and the radius bias's.

    Returns:
        the total, the pose's term and the radius bias's consider term (zeros when not added).
    """
    cov = lin.cov_full[:6, :6].copy()
    v0 = x[3:6].copy()
    if sig_t and math.isfinite(sig_t) and sig_t > 0:
        # The state is reported AT the release time: an error dt there moves it along the flight.
        a0 = physics.acceleration(v0[None, :], model.params, lift_k)[0]
        gvec = np.concatenate([v0, a0])
        cov = cov + sig_t**2 * np.outer(gvec, gvec)
    cov_pose = np.zeros((6, 6))
    if pose_covariance is not None and np.all(np.isfinite(pose_covariance)):
        cov_pose = _pose_term(model, x, lin.Jw, lin.w, model.pose,
                              np.asarray(pose_covariance, dtype=np.float64))[:6, :6]
        cov = cov + cov_pose
    cov_rbias = _radius_bias_term(model, lin)
    if cov_rbias is not None:
        cov = cov + cov_rbias
    return cov, cov_pose, (cov_rbias if cov_rbias is not None else np.zeros((6, 6)))


def _radius_bias_term(model: FlightModel, lin: _Linearised) -> np.ndarray | None:
    """The consider term (6, 6) of a radius bias the fit does not estimate; None when not added."""
    if model.fit_rbias or not np.any(model.r_mask) or RADIUS_BIAS_CONSIDER_PX <= 0:
        return None
    Jw, w = lin.Jw, lin.w
    # d(residual)/d(bias): 1 / sigma_r on the radius rows (they follow the 2N centre rows)
    col = np.zeros(Jw.shape[0])
    n_uv = 2 * model.obs.times.size
    col[n_uv:n_uv + int(np.sum(model.r_mask))] = 1.0 / model.sigma_r
    try:
        a = -np.linalg.solve(Jw.T @ Jw, Jw.T @ (w * col))
    except np.linalg.LinAlgError:
        return None
    return RADIUS_BIAS_CONSIDER_PX**2 * np.outer(a[:6], a[:6])


def _release_state(model: FlightModel, x: np.ndarray, t0: float, lift_k: float
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """The fitted (p0, v0) and the time they are reported at (moved by a fitted readout)."""
    p0, v0 = x[:3].copy(), x[3:6].copy()
    if model.fit_readout:
        # The release instant on the true time axis moves with the fitted readout (a few ms): report
        # the state there (the covariance's change over those ms is neglected).
        t_new = t0 + float(x[model.i_ro]) * float(model.vrow[0])
        p0, v0 = physics.state_at(p0, v0, t_new, model.params, t0, lift_k)
        t0 = t_new
    return p0, v0, t0


def _judge(pose: CameraPose, p0: np.ndarray, e_uv: np.ndarray, sigma_uv: float, cov_fit_only: np.ndarray,
           sig_t: float, warnings: list[str]) -> tuple[float, np.ndarray]:
    """RMS pixel residual and inlier mask of the centres; warns about a poor fit, raises on a bad one.

    Raises:
        FitError: the fitted release point lies behind the camera.
    """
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
    return rmse, inliers


def _fitted_terms(model: FlightModel, x: np.ndarray, cov_full: np.ndarray, readout_s: float) -> dict[str, Any]:
    """The :class:`FitDiagnostics` fields of the optional parameters the model fitted (lift, radius
    bias, readout), by name."""
    terms: dict[str, Any] = {}
    if model.fit_lift:
        terms["lift_sigma_per_s"] = float(math.sqrt(max(cov_full[model.i_lift, model.i_lift], 0.0)))
        # the lift is strongly correlated with the release state (vy: about -0.9 on a court shot):
        # whoever propagates (p0, v0, K) together needs the cross terms, not just the two blocks
        terms["covariance_state_lift"] = cov_full[:6, model.i_lift].copy()
    if model.fit_rbias:
        terms["radius_bias_px"] = float(x[model.i_rb])
        terms["radius_bias_sigma_px"] = float(math.sqrt(max(cov_full[model.i_rb, model.i_rb], 0.0)))
    if model.fit_readout:
        terms["readout_fit_s"] = float(readout_s) + float(x[model.i_ro])
        terms["readout_sigma_s"] = float(math.sqrt(max(cov_full[model.i_ro, model.i_ro], 0.0)))
    return terms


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
        nominal: a :func:`fit_reprojection` result for ``flight`` and ``release``.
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
    d = nominal.diagnostics
    if nominal.method != "reprojection" or d.x_fit is None:
        raise FitError("refit_with_pose needs a reprojection fit")
    model = _nominal_model(nominal, flight, release, pose)
    x, steps, evaluations = _gauss_newton(model, np.asarray(d.x_fit, dtype=np.float64), max_iter, step_tol)
    if info is not None:
        info.update(steps=steps, evaluations=evaluations)
    if not np.all(np.isfinite(x)):
        raise FitError("the refit through the other camera did not converge")
    p0, v0 = x[:3].copy(), x[3:6].copy()
    t_fit = float(d.t0_fit_s)  # type: ignore[arg-type]  # set with x_fit, and _nominal_model checked it
    if abs(nominal.release_time_s - t_fit) > 0:
        lift_k = float(x[model.i_lift]) if model.fit_lift else 0.0
        p0, v0 = physics.state_at(p0, v0, nominal.release_time_s, nominal.physics, t_fit, lift_k)
    return p0, v0


def _nominal_model(nominal: ShotFit, flight: Flight, release: Release, pose: CameraPose) -> FlightModel:
    """The model of the nominal fit's last solve (its observations, noise levels, terms) through ``pose``."""
    d = nominal.diagnostics
    missing = [name for name in _REFIT_NEEDS if getattr(d, name) is None]
    if missing:
        raise FitError(f"the nominal fit's diagnostics lack {', '.join(missing)}")
    obs = free_flight(flight, release)
    frames = np.asarray(d.frames, dtype=np.int64)
    keep = np.isin(obs.frames, frames)
    if int(keep.sum()) != frames.size:
        raise FitError("the flight does not hold the nominal fit's observations")
    obs = Observations(obs.frames[keep], np.asarray(d.times_s, dtype=np.float64), obs.uv[keep], obs.r[keep],
                       obs.index[keep])
    return FlightModel(pose, obs, float(d.t0_fit_s), nominal.physics, bool(d.lift_fitted),  # type: ignore[arg-type]
                       bool(d.silhouette), float(d.sigma_uv_px), float(d.sigma_r_px),  # type: ignore[arg-type]
                       bool(d.use_radius), bool(d.fit_readout), bool(d.fit_radius_bias))


def _soft_l1_cost(res: np.ndarray) -> float:
    return float(np.sum(2.0 * (np.sqrt(1.0 + res * res / F_SCALE**2) - 1.0)))


def _gauss_newton(model: FlightModel, x0: np.ndarray, max_iter: int, step_tol: float
                  ) -> tuple[np.ndarray, int, int]:
    """Iteratively reweighted Gauss-Newton (soft_l1's weights) with step halving, from ``x0``.

    From the nominal solution the new optimum is a short, smooth move, and each step cuts its error
    about tenfold (2 to 3 steps leave under 1 % of the move), where the trust region's cautious first
    steps took 20 to 30 evaluations.

    Returns:
        the solution, the steps taken and the residual evaluations.
    """
    x = x0.copy()
    steps, evaluations = 0, 1
    with np.errstate(over="ignore", invalid="ignore"):
        res = model.fun(x)
        c = _soft_l1_cost(res)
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
                c_new = _soft_l1_cost(res_new)
                if c_new <= c or not np.isfinite(c):
                    break
                dx = 0.5 * dx
            else:
                break           # no step lowers the cost: at the optimum (or stuck)
            x, res, c = x + dx, res_new, c_new
            steps += 1
            if float(np.max(np.abs(dx[:6]))) <= step_tol * max(float(np.max(np.abs((x - x0)[:6]))), 1e-9):
                break
    return x, steps, evaluations


def _pose_term(model: FlightModel, x: np.ndarray, Jw: np.ndarray, w: np.ndarray, pose: CameraPose,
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
