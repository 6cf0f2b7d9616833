"""Solving the camera pose from the clicked points, judging it, and the report the service returns.

Solving follows docs/physics.md, P10: an initial SQPnP (or RANSAC with 6 or more points) solution
is always refined by Levenberg-Marquardt on the inliers in distorted pixel space, since EPnP alone on 4
to 6 points is 10 to 20 times worse. The solved ``CameraPose`` maps the INTERNAL right-handed world
frame (:mod:`camera.frames`) to the camera. The meaning of every warning is in docs/calibration.md.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from worker.pipeline.camera.frames import from_user_frame, to_user_frame
from worker.pipeline.camera.parse import fail, parse_vector
from worker.pipeline.camera.projection import object_points, project, undistort_points
from worker.pipeline.errors import CalibrationError, HandednessError
from worker.pipeline.types import CalibrationInput, CalibrationReport, CameraPose, Intrinsics

log = logging.getLogger(__name__)

MIN_POINTS = 4
# Below this many points RANSAC cannot reject an outlier and a single bad click moves the pose.
RECOMMENDED_POINTS = 6
# Warning thresholds (docs/calibration.md explains each).
RMS_WARN_PX = 3.0
HULL_WARN_FRACTION = 0.10
# Second singular value / first of the centred world points: below REFUSE the points are on a line
# (the roll about that line is undetermined), below WARN they are nearly so.
COLLINEAR_REFUSE_RATIO = 1e-3
COLLINEAR_WARN_RATIO = 0.05
# RMS distance of the world points from their best plane below which we call them coplanar.
COPLANAR_RMS_M = 0.02
COPLANAR_FEW_POINTS = 8
DEFAULT_RANSAC_THRESHOLD_PX = 8.0
# A solve whose RMS error exceeds this fraction of the image diagonal (44 px at 1080p) fits no camera:
# refused. Between RMS_WARN_PX and this, it is accepted with a warning (a slightly wrong lens preset
# gives 5 to 20 px and the user should still see where the error is).
REFUSE_RMS_DIAGONAL_FRACTION = 0.02
# A clicked point is never known better than about half a pixel; with 4 or 5 points the residual
# variance has 2 to 4 degrees of freedom and can be near zero by chance, so the covariance uses at
# least this sigma (docs/calibration.md).
MIN_CLICK_SIGMA_PX = 0.5
_LM_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def _refine(intr: Intrinsics, world: np.ndarray, uv: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the distorted pixel residuals (pinhole: OpenCV; fisheye: scipy)."""
    r0 = np.asarray(rvec, dtype=np.float64).reshape(3, 1).copy()
    t0 = np.asarray(tvec, dtype=np.float64).reshape(3, 1).copy()
    if intr.model == "pinhole":
        r, t = cv2.solvePnPRefineLM(object_points(world), np.ascontiguousarray(uv.reshape(-1, 1, 2)), intr.K,
                                    intr.dist_array, r0, t0, criteria=_LM_CRITERIA)
        return r.reshape(3), t.reshape(3)

    def residual(x: np.ndarray) -> np.ndarray:
        return (project(intr, x[:3], x[3:], world) - uv).ravel()

    x0 = np.concatenate([r0.ravel(), t0.ravel()])
    method = "lm" if uv.size >= 6 else "trf"
    sol = least_squares(residual, x0, method=method, xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    return sol.x[:3].copy(), sol.x[3:].copy()


def _pose_jacobian(intr: Intrinsics, world: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """float64 (2N, 6) d(u, v) / d(rvec, tvec)."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3, 1)
    t = np.asarray(tvec, dtype=np.float64).reshape(3, 1)
    if intr.model == "pinhole":
        _, jac = cv2.projectPoints(object_points(world), r, t, intr.K, intr.dist_array)
        return np.asarray(jac)[:, :6]
    # cv2.fisheye's jacobian columns are documented only loosely; central differences are exact enough.
    x = np.concatenate([r.ravel(), t.ravel()])
    jac = np.zeros((2 * world.shape[0], 6))
    for k in range(6):
        h = 1e-7 * max(1.0, abs(x[k]))
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        jac[:, k] = (project(intr, xp[:3], xp[3:], world) - project(intr, xm[:3], xm[3:], world)).ravel() / (2 * h)
    return jac


def _initial_candidates(world: np.ndarray, xy: np.ndarray, coplanar: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Initial poses from undistorted normalised points (identity camera matrix)."""
    eye = np.eye(3)
    obj = object_points(world)
    img = np.ascontiguousarray(xy.reshape(-1, 1, 2))
    cands: list[tuple[np.ndarray, np.ndarray]] = []
    methods = [cv2.SOLVEPNP_SQPNP]
    if coplanar:
        methods.append(cv2.SOLVEPNP_IPPE)
    if world.shape[0] >= 6 and not coplanar:
        methods.append(cv2.SOLVEPNP_EPNP)
    for flag in methods:
        try:
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, eye, None, flags=flag)
        except cv2.error as exc:
            log.debug("solvePnPGeneric flag %s failed: %s", flag, exc)
            continue
        for r, t in zip(rvecs[:n], tvecs[:n], strict=False):
            if np.all(np.isfinite(r)) and np.all(np.isfinite(t)):
                cands.append((np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3)))
    return cands


class PoseSolution:
    """One pose hypothesis with its quality figures."""

    def __init__(self, intr: Intrinsics, world: np.ndarray, uv: np.ndarray, rvec: np.ndarray,
                 tvec: np.ndarray, inliers: np.ndarray) -> None:
        self.rvec = rvec
        self.tvec = tvec
        self.inliers = inliers
        self.errors = np.linalg.norm(project(intr, rvec, tvec, world) - uv, axis=1)
        self.rms = float(np.sqrt(np.mean(self.errors[inliers] ** 2))) if inliers.any() else math.inf
        R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
        cam = world @ R.T + tvec.reshape(1, 3)
        self.depth = cam[:, 2]
        self.in_front = bool(np.all(self.depth[inliers] > 0))
        # World up must point up in the image at the points' centroid (camera y is down).
        c = world[inliers].mean(axis=0)
        scale = max(float(np.linalg.norm(world[inliers] - c, axis=1).max()), 1e-3) * 0.1
        a = R @ c + tvec
        b = R @ (c + np.array([0.0, scale, 0.0])) + tvec
        if a[2] > 0 and b[2] > 0:
            dv = b[1] / b[2] - a[1] / a[2]
            du = b[0] / b[2] - a[0] / a[2]
            # Up projects within 90 deg of image-up; a camera looking straight down (|dv| tiny next to
            # |du|) is accepted rather than judged on noise.
            self.up_ok = bool(dv < 0 or abs(dv) < 1e-3 * max(abs(du), 1e-12))
        else:
            self.up_ok = False

    def consistent(self, rms_limit: float) -> bool:
        return self.in_front and self.up_ok and self.rms <= rms_limit


def solve_pose(intr: Intrinsics, world: np.ndarray, uv: np.ndarray, coplanar: bool, ransac_px: float
               ) -> PoseSolution | None:
    """The best pose from every start (PnP candidates, RANSAC with 6+ points), each refined by LM.

    Best: a consistent pose (in front, world up pointing up) first, then the most inliers, then the
    smallest RMS error. None when no start refines to a finite pose.
    """
    n = world.shape[0]
    xy = undistort_points(intr, uv)
    f = 0.5 * (intr.fx + intr.fy)
    starts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    all_in = np.ones(n, dtype=bool)
    for r, t in _initial_candidates(world, xy, coplanar):
        starts.append((r, t, all_in))
    if n >= RECOMMENDED_POINTS:
        try:
            ok, r, t, idx = cv2.solvePnPRansac(object_points(world), np.ascontiguousarray(xy.reshape(-1, 1, 2)),
                                               np.eye(3), None, iterationsCount=500,
                                               reprojectionError=ransac_px / f, confidence=0.999,
                                               flags=cv2.SOLVEPNP_SQPNP)
        except cv2.error as exc:
            log.debug("solvePnPRansac failed: %s", exc)
            ok = False
        if ok and idx is not None and len(idx) >= MIN_POINTS:
            mask = np.zeros(n, dtype=bool)
            mask[np.asarray(idx).ravel()] = True
            starts.append((np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3), mask))
    best: PoseSolution | None = None
    for r, t, mask in starts:
        try:
            r1, t1 = _refine(intr, world[mask], uv[mask], r, t)
            if n >= RECOMMENDED_POINTS:
                # Re-select inliers on the refined pose (pixel threshold, with distortion) and refine
                # again so the final pose uses every consistent point and no outlier.
                for _ in range(3):
                    err = np.linalg.norm(project(intr, r1, t1, world) - uv, axis=1)
                    new = err < ransac_px
                    if new.sum() < MIN_POINTS or np.array_equal(new, mask):
                        break
                    mask = new
                    r1, t1 = _refine(intr, world[mask], uv[mask], r1, t1)
        except cv2.error as exc:
            log.debug("LM refinement failed: %s", exc)
            continue
        if not (np.all(np.isfinite(r1)) and np.all(np.isfinite(t1))):
            continue
        sol = PoseSolution(intr, world, uv, r1, t1, mask.copy())
        key = (sol.in_front and sol.up_ok, int(mask.sum()), -sol.rms)
        if best is None or key > (best.in_front and best.up_ok, int(best.inliers.sum()), -best.rms):
            best = sol
    return best


def point_geometry(world: np.ndarray) -> tuple[float, float]:
    """(second / first singular value, RMS distance from the best plane in metres)."""
    c = world - world.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    ratio = float(s[1] / s[0]) if s[0] > 0 else 0.0
    plane_rms = float(s[2] / math.sqrt(world.shape[0])) if s.size > 2 else 0.0
    return ratio, plane_rms


def _hull_fraction(uv: np.ndarray, size: tuple[int, int]) -> float:
    hull = cv2.convexHull(np.ascontiguousarray(uv.astype(np.float32).reshape(-1, 1, 2)))
    return float(cv2.contourArea(hull)) / float(size[0] * size[1])


def solve_calibration(ci: CalibrationInput, *, ransac_threshold_px: float = DEFAULT_RANSAC_THRESHOLD_PX,
                      check_handedness: bool = True) -> CalibrationReport:
    """Solve the camera pose from the clicked points and judge its quality.

    Steps: undistort the clicks; initial SQPnP (+IPPE for coplanar points, EPnP, and RANSAC with 6 or
    more points); Levenberg-Marquardt refinement on the inliers in distorted pixels; handedness and
    cheirality checks; warnings for weak geometry; pose covariance from the LM Jacobian.

    Args:
        ci: the parsed calibration (``load_calibration``).
        ransac_threshold_px: a point farther than this from its reprojection is an outlier (6+ points).
        check_handedness: compare against the Z-mirrored point set and refuse a left-handed frame.

    Returns:
        The report; its pose maps the internal right-handed world frame (Z mirrored when
        ``ci.handedness == "left"``) to the camera.

    Raises:
        CalibrationError: collinear points, or no consistent pose (message says what to check).
        HandednessError: the points form a left-handed frame (message names the axis to flip).
    """
    intr = ci.intrinsics
    names = tuple(p.name for p in ci.points)
    user_world = np.array([p.world for p in ci.points], dtype=np.float64)
    uv = np.array([p.image for p in ci.points], dtype=np.float64)
    n = user_world.shape[0]
    if n < MIN_POINTS:
        raise fail(f"calibration has {n} point(s); at least {MIN_POINTS} are needed")
    world = from_user_frame(user_world, ci.handedness)

    ratio, plane_rms = point_geometry(world)
    if ratio < COLLINEAR_REFUSE_RATIO:
        raise fail("all calibration points lie on one line: the camera's rotation about that line cannot "
                   "be solved; add points off the line (the other lane line, the rim, a backboard corner)")
    coplanar = plane_rms < COPLANAR_RMS_M

    sol = solve_pose(intr, world, uv, coplanar, ransac_threshold_px)
    rms_limit = max(3.0 * RMS_WARN_PX, ransac_threshold_px)
    if check_handedness:
        _check_handedness(ci, intr, world, uv, coplanar, ransac_threshold_px, sol, rms_limit)
    sol = _accepted(sol, n, ci.image_size)
    warnings = _quality_warnings(sol, names, uv, ci.image_size, ratio, coplanar)

    cov = _pose_covariance(intr, world[sol.inliers], uv[sol.inliers], sol.rvec, sol.tvec)
    pose = CameraPose(intrinsics=intr, rvec=sol.rvec.copy(), tvec=sol.tvec.copy())
    return CalibrationReport(pose=pose, rms_px=sol.rms, point_errors_px=tuple(float(e) for e in sol.errors),
                             inliers=tuple(bool(b) for b in sol.inliers), warnings=tuple(warnings),
                             point_names=names, handedness=ci.handedness,
                             pose_covariance=cov, focal_sigma_rel=float(ci.focal_sigma_rel),
                             focal_source=ci.focal_source)


def _accepted(sol: PoseSolution | None, n: int, image_size: tuple[int, int]) -> PoseSolution:
    """The solution when it is a camera pose at all, else the CalibrationError that says what to check."""
    if sol is None or not math.isfinite(sol.rms):
        raise fail("the camera pose could not be solved: check that each point's world coordinates "
                   "belong to the pixel clicked for it")
    if not sol.in_front:
        raise fail("no pose puts all calibration points in front of the camera: check the world "
                   "coordinates (units are metres) and the clicked pixels")
    n_in = int(sol.inliers.sum())
    if n_in < max(MIN_POINTS, math.ceil(n / 2)):
        raise fail(f"only {n_in} of {n} calibration points agree on one camera pose: check the world "
                   f"coordinates (metres) and that each click belongs to its point")
    refuse_px = REFUSE_RMS_DIAGONAL_FRACTION * math.hypot(*image_size)
    if sol.rms > refuse_px:
        raise fail(f"the clicks fit no camera pose (reprojection error {sol.rms:.0f} px): check that each "
                   f"point's world coordinates (metres) belong to the pixel clicked for it and that the "
                   f"lens intrinsics are for this video")
    return sol


def _quality_warnings(sol: PoseSolution, names: tuple[str, ...], uv: np.ndarray, image_size: tuple[int, int],
                      ratio: float, coplanar: bool) -> list[str]:
    """The accepted solve's warnings: few, collinear or coplanar points, a small spread, errors, outliers."""
    n = uv.shape[0]
    warnings: list[str] = []
    if n < RECOMMENDED_POINTS:
        warnings.append(f"only {n} calibration points: with fewer than {RECOMMENDED_POINTS} one bad click "
                        f"cannot be detected; add points (10 or more, well spread, not all on the floor)")
    if ratio < COLLINEAR_WARN_RATIO:
        warnings.append("the calibration points are nearly collinear: the rotation about their line is "
                        "weakly determined; add points away from that line")
    if coplanar and n < COPLANAR_FEW_POINTS:
        warnings.append(f"all {n} calibration points lie in one plane and there are few of them: rotation "
                        f"errors of 0.1 to 0.45 deg are typical (about 0.76 deg of azimuth bias per 0.5 deg "
                        f"of roll); add points off the plane (rim, backboard corners, a pole)")
    frac = _hull_fraction(uv, image_size)
    if frac < HULL_WARN_FRACTION:
        warnings.append(f"the calibration points cover only {100 * frac:.1f}% of the image: spread them over "
                        f"the region where the ball flies and beyond")
    if sol.rms > RMS_WARN_PX:
        warnings.append(f"reprojection error {sol.rms:.2f} px is above {RMS_WARN_PX:g} px: a point's world "
                        f"coordinates or click is wrong, or the lens intrinsics do not match the video")
    for i in np.flatnonzero(~sol.inliers):
        warnings.append(f"point {names[i]!r} was rejected as an outlier ({sol.errors[i]:.1f} px off): check "
                        f"its world coordinates and its click")
    behind = np.flatnonzero(sol.depth <= 0)
    for i in behind:
        warnings.append(f"point {names[i]!r} is behind the camera in the solved pose")
    return warnings


def solve_with_focal_scale(ci: CalibrationInput, scale: float, report: CalibrationReport | None = None
                           ) -> CalibrationReport:
    """The calibration solved again with fx and fy multiplied by ``scale`` (all else kept).

    The clicked points pin the pose: with another focal length the camera moves (mostly along its
    axis), so a focal length's uncertainty is propagated by re-solving, not by scaling. With the
    nominal ``report`` the pose is refined from its pose on its inliers (Levenberg-Marquardt, a few
    milliseconds, the same inliers); without it the full solve runs (RANSAC, no handedness check).

    Args:
        ci: the parsed calibration.
        scale: focal length factor, e.g. 1.1 for +10 %.
        report: the nominal solve (``solve_calibration(ci)``), for the warm start.

    Returns:
        A CalibrationReport whose pose has the scaled intrinsics (pose covariance re-computed there).
    """
    intr = ci.intrinsics
    scaled = Intrinsics(intr.model, intr.fx * scale, intr.fy * scale, intr.cx, intr.cy, tuple(intr.dist),
                        tuple(intr.image_size))  # type: ignore[arg-type]
    ci2 = replace(ci, intrinsics=scaled)
    if report is None:
        return solve_calibration(ci2, check_handedness=False)
    world = from_user_frame(np.array([p.world for p in ci.points], dtype=np.float64), ci.handedness)
    uv = np.array([p.image for p in ci.points], dtype=np.float64)
    mask = np.asarray(report.inliers, dtype=bool)
    if mask.shape != (world.shape[0],) or int(mask.sum()) < MIN_POINTS:
        return solve_calibration(ci2, check_handedness=False)
    rvec, tvec = _refine(scaled, world[mask], uv[mask], np.asarray(report.pose.rvec, dtype=np.float64),
                         np.asarray(report.pose.tvec, dtype=np.float64))
    sol = PoseSolution(scaled, world, uv, rvec, tvec, mask)
    cov = _pose_covariance(scaled, world[mask], uv[mask], rvec, tvec)
    return replace(report, pose=CameraPose(intrinsics=scaled, rvec=rvec.copy(), tvec=tvec.copy()), rms_px=sol.rms,
                   point_errors_px=tuple(float(e) for e in sol.errors), pose_covariance=cov)


def _pose_covariance(intr: Intrinsics, world: np.ndarray, uv: np.ndarray, rvec: np.ndarray,
                     tvec: np.ndarray) -> np.ndarray | None:
    """float64 (6, 6) covariance of (rvec, tvec): s^2 (J^T J)^-1, s^2 the residual variance."""
    n = world.shape[0]
    dof = 2 * n - 6
    if dof <= 0:
        return None
    res = (project(intr, rvec, tvec, world) - uv).ravel()
    s2 = max(float(res @ res) / dof, MIN_CLICK_SIGMA_PX ** 2)
    jac = _pose_jacobian(intr, world, rvec, tvec)
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    return 0.5 * (cov + cov.T)


def _check_handedness(ci: CalibrationInput, intr: Intrinsics, world: np.ndarray, uv: np.ndarray,
                      coplanar: bool, ransac_px: float, sol: PoseSolution | None, rms_limit: float) -> None:
    """Refuse a point set whose frame is mirrored or whose Y points down (see docs/calibration.md).

    The points are solved as given and with each axis change that makes a wrong frame right; a
    variant wins when it is consistent (points in front, world up pointing up in the image, most
    points inliers, small error) and the points as given are not, or explain the clicks clearly
    worse. Coplanar points fit a mirrored frame as well as the true one (with the camera under the
    floor): there the up test decides.
    """
    n = world.shape[0]
    need = max(MIN_POINTS, math.ceil(0.75 * n))

    def consistent(s: PoseSolution | None) -> bool:
        return s is not None and s.consistent(rms_limit) and int(s.inliers.sum()) >= need

    if consistent(sol) and sol is not None and sol.rms <= RMS_WARN_PX:
        return
    original_ok = consistent(sol)
    variants = {
        "mirror_z": np.array([1.0, 1.0, -1.0]),
        "y_down": np.array([1.0, -1.0, -1.0]),
        "mirror_y": np.array([1.0, -1.0, 1.0]),
    }
    best_key: tuple[int, float] | None = None
    best_name = ""
    for name, flip in variants.items():
        alt = solve_pose(intr, world * flip, uv, coplanar, ransac_px)
        if not consistent(alt) or alt is None:
            continue
        if original_ok and sol is not None and not (alt.rms < 0.5 * sol.rms
                                                    and alt.inliers.sum() >= sol.inliers.sum()):
            continue
        key = (int(alt.inliers.sum()), -alt.rms)
        if best_key is None or key > best_key:
            best_key, best_name = key, name
    if not best_name:
        return  # nothing explains the points better: the caller's checks and warnings apply
    declared = "left-handed (handedness \"left\")" if ci.handedness == "left" else "right-handed"
    if best_name == "mirror_z":
        if ci.handedness == "left":
            raise HandednessError(
                "the calibration declares handedness \"left\" but its points form a right-handed frame: "
                "remove \"handedness\": \"left\"")
        raise HandednessError(
            "the calibration points form a LEFT-handed frame (like the study's X toward the board, Y up, "
            "Z away from the camera): negate every Z coordinate (Z toward the camera) so that X, Y, Z are "
            "right-handed with Y up, or declare \"handedness\": \"left\"")
    if best_name == "y_down":
        raise CalibrationError(
            f"the calibration's world Y axis points down in the image: Y must point up; negate every Y "
            f"and Z coordinate (a 180 deg turn about X keeps the frame {declared})")
    raise HandednessError(
        "the calibration's world Y axis points down and the frame is mirrored: negate every Y "
        "coordinate so that Y points up")


def report_to_dict(report: CalibrationReport) -> dict[str, Any]:
    """The calibration report as JSON-ready data (what the service returns).

    Keys: ``reprojection_error_px``; ``points`` [{name, error_px, inlier}]; ``camera_position_m`` (the
    user's frame); ``warnings``; plus ``handedness``, ``rvec``/``tvec`` (internal frame),
    ``rotation_sigma_deg``, ``camera_position_sigma_m`` (1-sigma from the pose covariance, or null;
    both with the intrinsics held fixed), ``focal_length_px`` (mean of fx, fy), ``focal_sigma_rel``
    (its relative 1-sigma) and ``focal_source`` (``preset``, ``given``, ``gyroflow``, ``estimated``).
    """
    cam = to_user_frame(report.pose.position_m, report.handedness)
    names = report.point_names or tuple(f"point {i + 1}" for i in range(len(report.point_errors_px)))
    out: dict[str, Any] = {
        "reprojection_error_px": float(report.rms_px),
        "points": [{"name": nm, "error_px": float(e), "inlier": bool(b)}
                   for nm, e, b in zip(names, report.point_errors_px, report.inliers, strict=False)],
        "camera_position_m": [float(v) for v in cam],
        "warnings": list(report.warnings),
        "handedness": report.handedness,
        "rvec": [float(v) for v in np.asarray(report.pose.rvec).ravel()],
        "tvec": [float(v) for v in np.asarray(report.pose.tvec).ravel()],
        "rotation_sigma_deg": None,
        "camera_position_sigma_m": None,
        "focal_length_px": float(0.5 * (report.pose.intrinsics.fx + report.pose.intrinsics.fy)),
        "focal_sigma_rel": float(getattr(report, "focal_sigma_rel", 0.0)),
        "focal_source": getattr(report, "focal_source", "unknown"),
    }
    cov = getattr(report, "pose_covariance", None)
    if cov is not None:
        rot_sigma, pos_sigma = pose_sigmas(report.pose, cov)
        out["rotation_sigma_deg"] = float(rot_sigma)
        out["camera_position_sigma_m"] = [float(v) for v in pos_sigma]
    return out


def pose_sigmas(pose: CameraPose, cov: np.ndarray) -> tuple[float, np.ndarray]:
    """1-sigma rotation (deg, RMS over the 3 axes) and camera-position sigmas (m, internal frame axes).

    Args:
        pose: the solved pose.
        cov: float64 (6, 6) covariance of (rvec, tvec).
    """
    cov = np.asarray(cov, dtype=np.float64)
    x0 = np.concatenate([np.asarray(pose.rvec, float).ravel(), np.asarray(pose.tvec, float).ravel()])

    def centre(x: np.ndarray) -> np.ndarray:
        R = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
        return -R.T @ x[3:]

    jac = np.zeros((3, 6))
    for k in range(6):
        h = 1e-7 * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        jac[:, k] = (centre(xp) - centre(xm)) / (2 * h)
    pos_cov = jac @ cov @ jac.T
    rot_sigma = math.degrees(math.sqrt(max(float(np.trace(cov[:3, :3])) / 3.0, 0.0)))
    return rot_sigma, np.sqrt(np.clip(np.diag(pos_cov), 0.0, None))


def pose_from_dict(d: Mapping[str, Any], intr: Intrinsics) -> CameraPose:
    """Rebuild a pose from ``report_to_dict``'s ``rvec``/``tvec`` (internal frame)."""
    rvec = np.array(parse_vector(d.get("rvec"), 3, "rvec"))
    tvec = np.array(parse_vector(d.get("tvec"), 3, "tvec"))
    return CameraPose(intrinsics=intr, rvec=rvec, tvec=tvec)
