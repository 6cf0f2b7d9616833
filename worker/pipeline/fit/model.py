"""The forward model of the reprojection fit: the release state integrated, imaged, whitened.

``FlightModel`` holds one flight's free-flight observations and the fit's settings (lift, readout,
radius bias, noise levels); it maps a parameter vector (p0, v0 [, lift K] [, readout] [, radius bias])
to whitened residuals (``fun``) and their finite-difference Jacobian from one batched integration
(``jac``). The constants here are the fit's step, robust loss scale, noise priors and parameter priors.
"""

from __future__ import annotations

import numpy as np

from worker.pipeline import physics
from worker.pipeline.fit.image_model import ball_image
from worker.pipeline.fit.observations import Observations
from worker.pipeline.types import CameraPose, PhysicsParams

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
# 7 m/s and 5 % at 4.6 m/s (docs/physics.md, P5: 2 to 5 % of g for 1 to 3 rev/s). On flights made with the
# renderer's lift law (Sawicki et al.) this model left 0.03-0.05 deg of elevation bias where a lift
# quadratic in speed left 0.06-0.11 deg and no lift term 0.7-0.8 deg (docs/method.md).
LIFT_PRIOR_SIGMA = 0.1
# Weak prior on a fitted rolling-shutter readout (first to last row), s: 0 +/- 20 ms (phones read
# out in 5 to 30 ms, docs/physics.md, P6).
READOUT_PRIOR_SIGMA_S = 0.02
# Weak prior on a constant bias of the detector's radius (px) when it is fitted.
RADIUS_BIAS_PRIOR_PX = 0.3


class FlightModel:
    """The forward model and its finite-difference Jacobian for one flight."""

    def __init__(self, pose: CameraPose, obs: Observations, t0: float, params: PhysicsParams, fit_lift: bool,
                 silhouette: bool, sigma_uv: float, sigma_r: float, use_radius: bool,
                 fit_readout: bool = False, fit_rbias: bool = False) -> None:
        self.pose, self.obs, self.t0, self.params = pose, obs, t0, params
        self.fit_lift, self.silhouette = fit_lift, silhouette
        self.sigma_uv, self.sigma_r = sigma_uv, sigma_r
        self.use_radius, self.rbias_requested = use_radius, fit_rbias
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

    def head(self, keep: int) -> FlightModel:
        """A new model of the first ``keep`` observations with the same settings and noise levels."""
        o = self.obs
        obs = Observations(o.frames[:keep], o.times[:keep], o.uv[:keep], o.r[:keep], o.index[:keep])
        return FlightModel(self.pose, obs, self.t0, self.params, self.fit_lift, self.silhouette, self.sigma_uv,
                           self.sigma_r, self.use_radius, self.fit_readout, self.rbias_requested)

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
