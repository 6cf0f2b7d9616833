"""The focal length's uncertainty in a shot's: the pose re-solved at fx (1 +/- s), the flight refitted.

``fit.reprojection.fit_reprojection`` builds the covariance of the release state (p0, v0) from the fit's
Jacobian, the release instant's sigma and the camera pose's covariance (``CalibrationReport.pose_covariance``).
That pose covariance is solvePnP's with the intrinsics held FIXED, so it says nothing about how well
the focal length is known, and a focal length is often the least known thing of all (a lens preset:
+/-10 % on a phone). Scaling fx alone would be wrong: the clicked points pin the pose, so another fx
moves the camera (mostly along its axis, and sideways where the points are off-centre), and the
flight seen through that camera lands elsewhere. The honest way is a sensitivity:

1. solve the calibration again with fx, fy multiplied by (1 + s) and by (1 - s), s the focal
   length's relative 1-sigma (``CalibrationReport.focal_sigma_rel``; everything else kept, the pose
   warm-started from the nominal one: ``camera.solve.solve_with_focal_scale``);
2. refit the shot's release state through each camera (warm-started from the nominal fit:
   ``fit.reprojection.refit_with_pose``);
3. add the central difference's spread to the covariance: with d = (x(+s) - x(-s)) / 2 the term is
   d d^T (= J s^2 J^T with J = dx / d(scale)).

For a linear Gaussian model this is exact: the nominal covariance is the state's covariance at a known
focal length, and adding the focal term is the Schur complement that marginalises the focal length
out. Speed, elevation, azimuth, position and the rim-plane crossing inherit it through
``result.build.shot_document``. The cost is two warm-started calibration refinements and two warm-started
flight solves (about 15 to 40 ms a shot; docs/method.md gives the measured figures).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace

import cv2
import numpy as np

from worker.pipeline.camera import solve
from worker.pipeline.errors import PipelineError
from worker.pipeline.fit import reprojection as fit
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationReport,
    Flight,
    PipelineConfig,
    Release,
    ShotFit,
)

log = logging.getLogger(__name__)

# A focal length known better than this adds nothing worth two refits.
MIN_FOCAL_SIGMA_REL = 1e-4


def focal_term(flight: Flight, release: Release, report: CalibrationReport, ci: CalibrationInput,
               nominal: ShotFit, sigma_rel: float | None = None, info: dict | None = None) -> np.ndarray | None:
    """Covariance (6, 6) of (p0, v0) due to the focal length's uncertainty, or None.

    Args:
        flight, release: what ``nominal`` was fitted on.
        report: the nominal calibration solve (its pose is the one ``nominal`` used).
        ci: the parsed calibration it was solved from.
        nominal: the reprojection fit through ``report.pose``.
        sigma_rel: the focal length's relative 1-sigma (default ``report.focal_sigma_rel``).
        info: when given, filled with ``steps`` and ``evaluations`` of the two refits (summed), or
            with ``error`` (why) when the term could not be computed.

    Returns:
        d d^T with d = (x(+s) - x(-s)) / 2, x = (p0, v0) refitted through the calibration re-solved at
        fx (1 + s) and fx (1 - s); None when there is nothing to add (no sigma, not a reprojection fit)
        or a re-solve or refit fails (a degenerate calibration: OpenCV refuses its re-solve; a fit
        without the diagnostics the refit needs): never raises for those, the shot keeps its nominal fit.
    """
    s = float(report.focal_sigma_rel if sigma_rel is None else sigma_rel)
    if not math.isfinite(s) or s < MIN_FOCAL_SIGMA_REL or nominal.method != "reprojection":
        return None
    states = []
    steps = evaluations = 0
    try:
        for sign in (1.0, -1.0):
            rep = solve.solve_with_focal_scale(ci, 1.0 + sign * s, report)
            one: dict = {}
            p0, v0 = fit.refit_with_pose(nominal, flight, release, rep.pose, info=one)
            steps, evaluations = steps + one["steps"], evaluations + one["evaluations"]
            states.append(np.concatenate([p0, v0]))
    except (PipelineError, np.linalg.LinAlgError, ValueError, cv2.error) as exc:
        # cv2.error: solvePnPRefineLM refuses a degenerate re-solve; a FitError (a PipelineError): a fit
        # whose diagnostics lack what refit_with_pose reads. Either way the shot keeps its nominal
        # fit and says so (with_focal_uncertainty's warning), rather than ending the analysis.
        why = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
        why = f"{type(exc).__name__}: {why}"[:200]
        log.warning("focal-length term not computed: %s", why)
        if info is not None:
            info["error"] = why
        return None
    if info is not None:
        info.update(steps=steps, evaluations=evaluations)
    d = 0.5 * (states[0] - states[1])
    if not np.all(np.isfinite(d)):
        if info is not None:
            info["error"] = "the refitted states are not finite"
        return None
    return np.outer(d, d)


def with_focal_uncertainty(flight: Flight, release: Release, report: CalibrationReport, ci: CalibrationInput,
                           config: PipelineConfig, nominal: ShotFit) -> ShotFit:
    """The shot's fit with the focal length's uncertainty added to its covariance.

    Args:
        flight, release: what ``nominal`` was fitted on.
        report: the calibration solve whose pose ``nominal`` used (``focal_sigma_rel`` says how well
            the focal length is known).
        ci: the parsed calibration.
        config: the engine options (unused today: the refit repeats the nominal fit's own settings).
        nominal: the reprojection fit (``fit.fit_reprojection``); any other fit is returned as it is.

    Returns:
        A new ShotFit: the same state, ``covariance`` + the focal term; ``diagnostics`` gains
        ``covariance_focal`` (6, 6), ``covariance_no_focal`` (the nominal covariance),
        ``focal_sigma_rel``, ``focal_source``, ``focal_ms`` (the term's cost), ``focal_steps`` and
        ``focal_evaluations`` (the two refits' Gauss-Newton steps and flight integrations, each
        step also one Jacobian of one batched integration). A shot whose term
        cannot be computed (a degenerate re-solve, a refit that fails) keeps its nominal state and
        covariance with a warning, and ``diagnostics.focal_error`` says why.
    """
    del config
    cov = np.asarray(nominal.covariance, dtype=np.float64)
    if nominal.method != "reprojection" or cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
        return nominal
    s = float(getattr(report, "focal_sigma_rel", 0.0) or 0.0)
    if s < MIN_FOCAL_SIGMA_REL:
        return nominal
    t0 = time.perf_counter()
    work: dict = {}
    term = focal_term(flight, release, report, ci, nominal, s, info=work)
    ms = (time.perf_counter() - t0) * 1e3
    diagnostics = replace(nominal.diagnostics, focal_sigma_rel=s,
                          focal_source=getattr(report, "focal_source", "unknown"), focal_ms=ms,
                          covariance_no_focal=cov, focal_steps=work.get("steps", 0),
                          focal_evaluations=work.get("evaluations", 0))
    if term is None:
        if "error" in work:
            diagnostics = replace(diagnostics, focal_error=work["error"])
        return replace(nominal, diagnostics=diagnostics, warnings=nominal.warnings + (
            f"the focal length's uncertainty (+/-{100 * s:.0f} %) could not be propagated: the "
            "uncertainties assume an exact focal length",))
    return replace(nominal, covariance=cov + term, diagnostics=replace(diagnostics, covariance_focal=term))


__all__ = ["focal_term", "with_focal_uncertainty"]
