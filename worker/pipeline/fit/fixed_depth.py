"""The reference study's fixed-depth method (``PipelineConfig.method == "fixed-depth"``).

The study's Sections 4.5-4.7 exactly: every undistorted point is unprojected at one camera-frame depth
(``config.fixed_depth_m``, default 3 m, or from the apparent size at release when None), moved to the
world frame, and the drag ODE is fitted to these 3D points with P0 held at the first point. Kept for
comparison only: the default method is ``reprojection``.
"""

from __future__ import annotations

import numpy as np

from worker.pipeline import physics
from worker.pipeline.fit.image_model import ball_image, undistort_pixels
from worker.pipeline.fit.observations import FitError, free_flight
from worker.pipeline.types import CameraPose, FitDiagnostics, Flight, PipelineConfig, Release, ShotFit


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
    obs = free_flight(flight, release)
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
                   diagnostics=FitDiagnostics(depth_m=depth, rmse_3d_m=rmse_m, residuals_px=e_uv,
                                              frames=obs.frames, times_s=obs.times))
