"""The closed-form start of the reprojection fit: the release state from rays under known gravity.

With known gravity ``(p0 + v0 t + g t^2/2 - C) x ray_t = 0`` is linear in (p0, v0) (docs/physics.md, P9: the closed
form); it is solved by weighted least squares together with the along-ray distances from the apparent
size, then corrected for drag in a pass or two. The refinement (``reprojection``) starts from it.
"""

from __future__ import annotations

import numpy as np

from worker.pipeline import physics
from worker.pipeline.fit.image_model import distance_from_radius, rays_world
from worker.pipeline.fit.model import FIT_STEP_S, PRIOR_SIGMA_R_PX, PRIOR_SIGMA_UV_PX
from worker.pipeline.types import CameraPose, PhysicsParams


def closed_form_start(pose: CameraPose, times_s: np.ndarray, uv: np.ndarray, radius_px: np.ndarray,
                      t0_s: float, params: PhysicsParams, sigma_uv_px: float = PRIOR_SIGMA_UV_PX,
                      sigma_r_px: float = PRIOR_SIGMA_R_PX, drag_passes: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Linear estimate of (p0, v0) at t0 from rays under known gravity (docs/physics.md, P9).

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
    d = rays_world(pose, uv)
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
