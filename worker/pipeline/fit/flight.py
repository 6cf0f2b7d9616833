"""A shot's fitted flight: fit it by the configured method, and evaluate it at any time.

``fit_shot`` dispatches on ``config.method``; ``flight_positions`` / ``flight_state`` integrate the
fitted release state (with the fitted lift, ``fitted_lift``) to the times asked for.
"""

from __future__ import annotations

import numpy as np

from worker.pipeline import physics
from worker.pipeline.fit.fixed_depth import fit_fixed_depth
from worker.pipeline.fit.reprojection import fit_reprojection
from worker.pipeline.types import CameraPose, Flight, PipelineConfig, Release, ShotFit


def fitted_lift(fit: ShotFit) -> float:
    """The fitted lift K (1/s, ``diagnostics.lift_linear_per_s``); 0 for a fit without one."""
    return float(fit.diagnostics.lift_linear_per_s or 0.0)


def flight_positions(fit: ShotFit, times_s: np.ndarray) -> np.ndarray:
    """Positions (N, 3) m of the fitted flight (including a fitted lift) at times (N,) s."""
    return physics.simulate(fit.p0_m, fit.v0_mps, np.asarray(times_s, dtype=np.float64), fit.physics,
                            fit.release_time_s, lift_linear=fitted_lift(fit))


def flight_state(fit: ShotFit, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) m and velocity (3,) m/s of the fitted flight at time t_s."""
    return physics.state_at(fit.p0_m, fit.v0_mps, t_s, fit.physics, fit.release_time_s, fitted_lift(fit))


def fit_shot(flight: Flight, release: Release, pose: CameraPose, config: PipelineConfig) -> ShotFit:
    """Dispatch on ``config.method`` (``reprojection`` or ``fixed-depth``)."""
    if config.method == "fixed-depth":
        return fit_fixed_depth(flight, release, pose, config)
    return fit_reprojection(flight, release, pose, config)
