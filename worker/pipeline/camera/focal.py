"""The focal length of a calibration: how well its source knows it, and its estimate from the clicks.

``focal_prior`` gives the relative 1-sigma and source of the focal length a calibration's
``intrinsics`` state (docs/calibration.md, "How well the focal length is known"); ``estimate_focal``
fits it together with the pose when the file asks for it (``"estimate_focal": true``), and
``resolve_focal`` is what ``load_calibration`` does with both.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from worker.pipeline.camera import lens_presets
from worker.pipeline.camera.frames import Handedness, from_user_frame
from worker.pipeline.camera.parse import fail, parse_number
from worker.pipeline.camera.projection import project
from worker.pipeline.camera.solve import (
    COPLANAR_RMS_M,
    DEFAULT_RANSAC_THRESHOLD_PX,
    MIN_CLICK_SIGMA_PX,
    RECOMMENDED_POINTS,
    point_geometry,
    solve_pose,
)
from worker.pipeline.types import CalibrationPoint, Intrinsics

log = logging.getLogger(__name__)

# A starting focal length 30 % off leaves tens of pixels of error; beyond this the start is not a pose.
_FOCAL_START_RMS_PX = 40.0
# Relative 1-sigma of the focal length by where it came from (docs/calibration.md, "How well the focal
# length is known"); a preset has its own (lens_presets.FOCAL_SIGMA_REL), an estimate its fit's.
# Typed in: 2 %, the spread of checkerboard calibrations of one camera between units, sessions and
# small mode changes (a stabiliser or digital zoom changes it by far more: say so with fx_sigma_rel).
GIVEN_FOCAL_SIGMA_REL = 0.02
# A Gyroflow profile is a checkerboard fit of the exact camera model and mode: unit-to-unit only.
GYROFLOW_FOCAL_SIGMA_REL = 0.01
FOCAL_SOURCES = ("given", "preset", "gyroflow", "estimated")


def focal_prior(intr_src: Any) -> tuple[float, str]:
    """(relative 1-sigma, source) of the focal length given by a calibration's ``intrinsics``.

    A preset: its documented tolerance; a Gyroflow profile: GYROFLOW_FOCAL_SIGMA_REL; numbers typed
    in: GIVEN_FOCAL_SIGMA_REL. ``intrinsics.fx_sigma_rel`` (a fraction, 0.01 = 1 %) overrides any of
    them; ``intrinsics.fx_source`` (written back by ``calibration_to_dict``) names the source. With
    ``estimate_focal`` the fit's own sigma replaces this one, or the larger of the two when
    ``fx_sigma_rel`` is stated (``load_calibration``).
    """
    if isinstance(intr_src, str):
        if intr_src.lower().endswith(".json"):
            return GYROFLOW_FOCAL_SIGMA_REL, "gyroflow"
        return lens_presets.focal_sigma_rel(intr_src), "preset"
    if not isinstance(intr_src, Mapping):
        return GIVEN_FOCAL_SIGMA_REL, "given"
    if "fisheye_params" in intr_src or "gyroflow" in intr_src:
        sigma, source = GYROFLOW_FOCAL_SIGMA_REL, "gyroflow"
    elif "preset" in intr_src:
        sigma, source = lens_presets.focal_sigma_rel(str(intr_src["preset"])), "preset"
    else:
        sigma, source = GIVEN_FOCAL_SIGMA_REL, "given"
    if intr_src.get("fx_source") is not None:
        if intr_src["fx_source"] not in FOCAL_SOURCES:
            raise fail(f"intrinsics.fx_source must be one of {', '.join(FOCAL_SOURCES)}, got "
                       f"{intr_src['fx_source']!r}")
        source = str(intr_src["fx_source"])
    if intr_src.get("fx_sigma_rel") is not None:
        sigma = parse_number(intr_src["fx_sigma_rel"], "intrinsics.fx_sigma_rel")
        if not 0.0 <= sigma < 0.5:
            raise fail(f"intrinsics.fx_sigma_rel is the focal length's relative 1-sigma (0.02 = 2 %), in "
                       f"[0, 0.5); got {sigma!r}")
    return float(sigma), source


def estimate_focal(intr: Intrinsics, points: tuple[CalibrationPoint, ...], handedness: Handedness = "right"
                   ) -> Intrinsics:
    """The intrinsics with the focal length fitted to the points (see ``estimate_focal_and_sigma``)."""
    return estimate_focal_and_sigma(intr, points, handedness)[0]


def estimate_focal_and_sigma(intr: Intrinsics, points: tuple[CalibrationPoint, ...], handedness: Handedness = "right"
                             ) -> tuple[Intrinsics, float | None]:
    """Refine the focal length together with the pose from the clicked points.

    For a camera without a lens profile (a phone: presets are +/-10 % on fx), the focal length is
    observable from 6 or more points spread in depth and height: LM over (rvec, tvec, log scale) with
    fx/fy, the principal point and the distortion fixed. Used by ``load_calibration`` when the file
    says ``"intrinsics": {..., "estimate_focal": true}``.

    Args:
        intr: the starting intrinsics (a preset or a guess within about 30 %).
        points: the clicked points (user frame).
        handedness: the points' frame.

    Returns:
        The intrinsics with fx, fy scaled by the estimated factor and the factor's relative 1-sigma
        (from the LM covariance over pose and scale together, residual variance floored at
        MIN_CLICK_SIGMA_PX^2): unchanged intrinsics and None when the points do not form a
        consistent right-handed set (``solve_calibration`` then explains what is wrong).

    Raises:
        CalibrationError: fewer than 6 points, all points in one plane, or no stable estimate.
    """
    world = from_user_frame(np.array([p.world for p in points], dtype=np.float64), handedness)
    uv = np.array([p.image for p in points], dtype=np.float64)
    n = world.shape[0]
    _, plane_rms = point_geometry(world)
    if n < RECOMMENDED_POINTS or plane_rms < COPLANAR_RMS_M:
        raise fail(f"estimating the focal length needs {RECOMMENDED_POINTS} or more points that are not "
                   f"all in one plane (add the rim, backboard corners or marks at known heights), or give "
                   f"fx/fy from a lens calibration")
    sol = solve_pose(intr, world, uv, False, DEFAULT_RANSAC_THRESHOLD_PX)
    if sol is None or not sol.consistent(_FOCAL_START_RMS_PX):
        log.info("focal length not estimated: the points do not yet fit a right-handed pose")
        return intr, None
    w_in, uv_in = world[sol.inliers], uv[sol.inliers]

    def with_scale(scale: float) -> Intrinsics:
        return Intrinsics(intr.model, intr.fx * scale, intr.fy * scale, intr.cx, intr.cy, tuple(intr.dist),
                          tuple(intr.image_size))  # type: ignore[arg-type]

    def residual(x: np.ndarray) -> np.ndarray:
        return (project(with_scale(math.exp(x[6])), x[:3], x[3:6], w_in) - uv_in).ravel()

    x0 = np.concatenate([sol.rvec, sol.tvec, [0.0]])
    fit = least_squares(residual, x0, method="lm" if 2 * len(w_in) >= 7 else "trf", xtol=1e-12, ftol=1e-12,
                        max_nfev=5000)
    scale = math.exp(float(fit.x[6]))
    dof = 2 * len(w_in) - 7
    res = fit.fun
    s2 = max(float(res @ res) / max(dof, 1), MIN_CLICK_SIGMA_PX ** 2)
    cov = s2 * np.linalg.pinv(fit.jac.T @ fit.jac)
    sigma_rel = math.sqrt(max(float(cov[6, 6]), 0.0))
    if not fit.success or not (0.5 < scale < 2.0) or sigma_rel > 0.1:
        raise fail(f"the focal length cannot be estimated from these points (scale {scale:.2f} +/- "
                   f"{100 * sigma_rel:.0f} %): add points spread in depth and height, or give fx/fy from a "
                   f"lens calibration")
    log.info("focal length estimated from %d points: fx %.1f -> %.1f px (+/- %.1f %%)", len(w_in), intr.fx,
             intr.fx * scale, 100 * sigma_rel)
    return with_scale(scale), sigma_rel


def resolve_focal(intr_src: Any, intr: Intrinsics, points: tuple[CalibrationPoint, ...], handedness: Handedness
                  ) -> tuple[Intrinsics, float, str]:
    """The intrinsics, the focal length's relative 1-sigma and its source for a calibration's ``intrinsics``.

    The source's prior (``focal_prior``), or with ``"estimate_focal": true`` the focal length fitted to
    the clicked points and the fit's sigma (the larger of it and a stated ``fx_sigma_rel``).
    """
    focal_sigma, focal_source = focal_prior(intr_src)
    if isinstance(intr_src, Mapping) and intr_src.get("estimate_focal", False) is not False:
        if intr_src["estimate_focal"] is not True:
            raise fail("intrinsics.estimate_focal must be true or false")
        intr, est_sigma = estimate_focal_and_sigma(intr, points, handedness)
        if est_sigma is not None:
            # An explicit fx_sigma_rel next to estimate_focal: the larger of the two. The fit's sigma
            # is the least the clicks allow for the value actually used (the fitted one, not the
            # user's), so a smaller statement (0 = "exact") cannot narrow it; a larger one says what
            # the fit cannot see (a stabiliser or zoom that changes fx between the clicked frame and
            # the shot) and widens it. The source stays "estimated" (the fx is the fit's), and
            # calibration_to_dict writes this sigma back, which reloads as it is.
            stated = intr_src.get("fx_sigma_rel") is not None
            focal_sigma = max(est_sigma, focal_sigma) if stated else est_sigma
            focal_source = "estimated"
    return intr, focal_sigma, focal_source
