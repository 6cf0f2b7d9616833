"""Camera calibration: parse the calibration file, solve the camera pose, project and unproject.

Frames and conventions are in docs/coordinates.md; the file format, the Gyroflow import, handedness
and the meaning of every warning are in docs/calibration.md.

- World frame: right-handed, metres, Y up. A file may declare ``"handedness": "left"`` (the reference
  study's frame: X toward the board, Y up, Z away from the camera): its points are mirrored in Z
  (``z -> -z``) before solving, so the solved ``CameraPose`` maps the INTERNAL right-handed frame
  (user frame with Z negated) to the camera. Every 3D result must be mirrored back with
  ``to_user_frame`` before it is shown (positions and velocities: negate Z; azimuth
  ``atan2(Vz, Vx)``: negate). ``CalibrationInput.points`` stay in the user's frame.
- Camera frame: OpenCV's (x right, y down, z forward). ``X_cam = R X_world + t``.
- Pixels: OpenCV's (u right, v down, integer coordinates at pixel centres).

Solving follows PHYSICS.md (Calibration): an initial SQPnP (or RANSAC with 6 or more points) solution
is always refined by Levenberg-Marquardt on the inliers in distorted pixel space, since EPnP alone
on 4 to 6 points is 10 to 20 times worse.
"""

from __future__ import annotations

import functools
import json
import logging
import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from scipy.optimize import least_squares

from worker.pipeline.camera import lens_presets
from worker.pipeline.errors import CalibrationError, HandednessError
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationPoint,
    CalibrationReport,
    CameraPose,
    Intrinsics,
)

log = logging.getLogger(__name__)

Handedness = Literal["right", "left"]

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
# Relative aspect-ratio difference tolerated when scaling a calibration to another resolution.
_ASPECT_TOL = 2e-3
_LM_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_MIRROR_Z = np.array([1.0, 1.0, -1.0])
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


# --------------------------------------------------------------------------------------------------
# frames


def to_user_frame(xyz: np.ndarray, handedness: Handedness) -> np.ndarray:
    """Map internal (right-handed) world vectors to the user's frame: negate Z when ``left``.

    The mirror is its own inverse, so the same function maps user to internal (``from_user_frame``).

    Args:
        xyz: float64 (..., 3) positions (metres) or velocities (m/s).
        handedness: the calibration's ``handedness``.

    Returns:
        float64 (..., 3), a new array.
    """
    arr = np.array(xyz, dtype=np.float64, copy=True)
    if handedness == "left":
        arr[..., 2] *= -1.0
    return arr


from_user_frame = to_user_frame


# --------------------------------------------------------------------------------------------------
# loading


def _fail(msg: str) -> CalibrationError:
    return CalibrationError(msg)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(f"{what} must be a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise _fail(f"{what} must be a finite number, got {value!r}")
    return out


def _vector(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise _fail(f"{what} must be a list of {n} numbers, got {value!r}")
    return tuple(_number(v, f"{what}[{i}]") for i, v in enumerate(value))


def _size(value: Any, what: str) -> tuple[int, int]:
    if isinstance(value, Mapping) and "w" in value and "h" in value:
        value = [value["w"], value["h"]]
    w, h = _vector(value, 2, what)
    if w != int(w) or h != int(h) or w < 1 or h < 1:
        raise _fail(f"{what} must be two positive whole numbers [width, height] in pixels, got {value!r}")
    return int(w), int(h)


def _read_source(src: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], Path | None]:
    """The JSON object and the directory relative paths inside it refer to."""
    if isinstance(src, Mapping):
        return dict(src), None
    if isinstance(src, str) and src.lstrip().startswith("{"):
        text, base = src, None
    else:
        path = Path(src)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise _fail(f"calibration file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise _fail(f"cannot read calibration file {path}: {exc}") from None
        base = path.parent
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _fail(f"calibration is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") \
            from None
    if not isinstance(doc, dict):
        raise _fail("calibration must be a JSON object with image_size, intrinsics and points")
    return doc, base


def _aspect_matches(a: tuple[int, int], b: tuple[int, int]) -> bool:
    return abs(a[0] / a[1] - b[0] / b[1]) <= _ASPECT_TOL * (b[0] / b[1])


def scale_intrinsics(intr: Intrinsics, width: int, height: int) -> Intrinsics:
    """The same lens at another resolution with the same aspect ratio.

    Uses OpenCV's pixel-centre convention: a pixel coordinate maps as ``u' = (u + 0.5) s - 0.5``,
    so ``cx' = (cx + 0.5) sx - 0.5``; focal lengths scale by ``sx``, ``sy``; distortion coefficients
    act on normalised coordinates and do not change.

    Raises:
        CalibrationError: the aspect ratios differ (a crop, not a scale: the offset is unknown).
    """
    if (int(width), int(height)) == tuple(intr.image_size):
        return intr
    if not _aspect_matches((width, height), intr.image_size):
        raise _fail(
            f"the lens calibration is for {intr.image_size[0]}x{intr.image_size[1]} but the video is "
            f"{width}x{height}: the aspect ratios differ, so the frame is cropped, not scaled; calibrate "
            f"the lens in the video's own mode")
    sx = width / intr.image_size[0]
    sy = height / intr.image_size[1]
    return Intrinsics(intr.model, intr.fx * sx, intr.fy * sy, (intr.cx + 0.5) * sx - 0.5,
                      (intr.cy + 0.5) * sy - 0.5, tuple(intr.dist), (int(width), int(height)))


def load_gyroflow_profile(src: str | Path | Mapping[str, Any], video_size: tuple[int, int] | None = None
                          ) -> Intrinsics:
    """Import a Gyroflow lens profile as OpenCV fisheye intrinsics.

    Reads ``calib_dimension`` {w, h}, ``fisheye_params.camera_matrix`` (3x3) and
    ``fisheye_params.distortion_coeffs`` (k1..k4). Profiles with another ``distortion_model`` than
    OpenCV's fisheye, or with an input stretch, are refused (we would silently mis-project).

    Args:
        src: the profile (path, JSON text or dict).
        video_size: (width, height) of the video; the intrinsics are scaled to it when the aspect ratio
            matches and refused otherwise.

    Raises:
        CalibrationError: malformed profile or incompatible video size.
    """
    doc, _ = _read_source(src)
    return _gyroflow_intrinsics(doc, video_size)


def _gyroflow_intrinsics(doc: Mapping[str, Any], target: tuple[int, int] | None) -> Intrinsics:
    fp = doc.get("fisheye_params")
    if not isinstance(fp, Mapping):
        raise _fail("Gyroflow profile has no fisheye_params object")
    model = doc.get("distortion_model")
    if model not in (None, "", "opencv_fisheye"):
        raise _fail(f"Gyroflow profile uses distortion_model {model!r}; only OpenCV fisheye profiles "
                    f"(distortion_model absent or 'opencv_fisheye') can be imported")
    for key in ("input_horizontal_stretch", "input_vertical_stretch"):
        if key in doc and doc[key] not in (None, 0, 1, 1.0):
            raise _fail(f"Gyroflow profile has {key} {doc[key]!r} (anamorphic); not supported")
    if "calib_dimension" not in doc:
        raise _fail("Gyroflow profile has no calib_dimension {w, h}")
    size = _size(doc["calib_dimension"], "calib_dimension")
    km = fp.get("camera_matrix")
    if not isinstance(km, (list, tuple)) or len(km) != 3:
        raise _fail("Gyroflow fisheye_params.camera_matrix must be a 3x3 list")
    rows = [_vector(r, 3, f"camera_matrix[{i}]") for i, r in enumerate(km)]
    dist = _vector(fp.get("distortion_coeffs"), 4, "fisheye_params.distortion_coeffs")
    fx, fy, cx, cy = rows[0][0], rows[1][1], rows[0][2], rows[1][2]
    if fx <= 0 or fy <= 0:
        raise _fail("Gyroflow camera_matrix has a non-positive focal length")
    intr = Intrinsics("fisheye", fx, fy, cx, cy, dist, size)
    return scale_intrinsics(intr, *target) if target is not None else intr


def _parse_intrinsics(value: Any, image_size: tuple[int, int] | None, base: Path | None) -> Intrinsics:
    if isinstance(value, str):
        value = {"preset": value} if not value.lower().endswith(".json") else {"gyroflow": value}
    if not isinstance(value, Mapping):
        raise _fail("intrinsics must be an object {model, fx, fy, cx, cy, dist}, a Gyroflow profile "
                    "or {\"preset\": NAME}")
    if "fisheye_params" in value:
        return _gyroflow_intrinsics(value, image_size)
    if "gyroflow" in value:
        ref = value["gyroflow"]
        if isinstance(ref, str) and base is not None and not Path(ref).is_absolute():
            ref = str(base / ref)
        doc, _ = _read_source(ref)
        return _gyroflow_intrinsics(doc, image_size)
    if "preset" in value:
        intr = lens_presets.get_preset(str(value["preset"]))
        return scale_intrinsics(intr, *image_size) if image_size is not None else intr
    model = value.get("model", "pinhole")
    if model not in ("pinhole", "fisheye"):
        raise _fail(f"intrinsics.model must be 'pinhole' or 'fisheye', got {model!r}")
    fx = _number(value.get("fx"), "intrinsics.fx")
    fy = _number(value.get("fy", fx), "intrinsics.fy")
    if fx <= 0 or fy <= 0:
        raise _fail("intrinsics fx and fy must be positive (pixels)")
    if image_size is None:
        if "image_size" in value:
            image_size = _size(value["image_size"], "intrinsics.image_size")
        else:
            raise _fail("calibration needs image_size [width, height] in pixels")
    cx = _number(value.get("cx", (image_size[0] - 1) / 2), "intrinsics.cx")
    cy = _number(value.get("cy", (image_size[1] - 1) / 2), "intrinsics.cy")
    raw = value.get("dist", [])
    if raw is None:
        raw = []
    if not isinstance(raw, (list, tuple)):
        raise _fail(f"intrinsics.dist must be a list of numbers, got {raw!r}")
    dist = tuple(_number(d, f"intrinsics.dist[{i}]") for i, d in enumerate(raw))
    if model == "fisheye":
        if len(dist) == 0:
            dist = (0.0, 0.0, 0.0, 0.0)
        if len(dist) != 4:
            raise _fail(f"fisheye intrinsics need exactly 4 distortion coefficients k1..k4, got {len(dist)}")
    else:
        if len(dist) == 0:
            dist = (0.0, 0.0, 0.0, 0.0, 0.0)
        if len(dist) not in (4, 5, 8):
            raise _fail(f"pinhole intrinsics need 4, 5 or 8 distortion coefficients "
                        f"(k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(dist)}")
    intr_size = image_size
    if "image_size" in value:
        intr_size = _size(value["image_size"], "intrinsics.image_size")
    intr = Intrinsics(model, fx, fy, cx, cy, dist, intr_size)
    return scale_intrinsics(intr, *image_size) if intr_size != image_size else intr


def _parse_points(raw: Any, image_size: tuple[int, int]) -> tuple[CalibrationPoint, ...]:
    if not isinstance(raw, (list, tuple)):
        raise _fail("calibration needs a list 'points' of {name, world: [x, y, z], image: [u, v]}")
    points: list[CalibrationPoint] = []
    for i, p in enumerate(raw):
        label = f"point {i + 1}"
        if not isinstance(p, Mapping):
            raise _fail(f"{label} must be an object {{name, world, image}}, got {p!r}")
        name = p.get("name", label)
        if not isinstance(name, str) or not name.strip():
            name = label
        label = f"point {i + 1} ({name!r})"
        if "world" not in p or "image" not in p:
            raise _fail(f"{label} needs both 'world' [x, y, z] (metres) and 'image' [u, v] (pixels)")
        world = _vector(p["world"], 3, f"{label} world")
        image = _vector(p["image"], 2, f"{label} image")
        w, h = image_size
        if not (-0.5 <= image[0] <= w - 0.5 and -0.5 <= image[1] <= h - 0.5):
            raise _fail(f"{label} image position ({image[0]:g}, {image[1]:g}) is outside the "
                        f"{w}x{h} image")
        points.append(CalibrationPoint(name, (world[0], world[1], world[2]), (image[0], image[1])))
    for i in range(len(points)):
        for j in range(i):
            a, b = points[i], points[j]
            if np.linalg.norm(np.subtract(a.world, b.world)) < 1e-6:
                raise _fail(f"points {b.name!r} and {a.name!r} have the same world position "
                            f"{list(a.world)}: remove the duplicate")
            if np.linalg.norm(np.subtract(a.image, b.image)) < 1e-3:
                raise _fail(f"points {b.name!r} and {a.name!r} were clicked at the same pixel "
                            f"{list(a.image)}: remove the duplicate")
    if len(points) < MIN_POINTS:
        raise _fail(f"calibration has {len(points)} point(s); at least {MIN_POINTS} are needed "
                    f"({RECOMMENDED_POINTS} or more, not all on the floor, are recommended)")
    return tuple(points)


def load_calibration(src: str | Path | Mapping[str, Any], video_size: tuple[int, int] | None = None
                     ) -> CalibrationInput:
    """Parse a calibration file (the engine JSON format of docs/calibration.md).

    Unknown keys are ignored. ``intrinsics`` may be the engine object (pinhole or fisheye), a Gyroflow
    lens profile (inline, or ``{"gyroflow": "profile.json"}`` relative to the file), or
    ``{"preset": NAME}`` (see ``lens_presets``). A top-level ``lens_profile`` (Gyroflow, inline or a
    path) may stand in for ``intrinsics``.

    Args:
        src: a path, JSON text (a string starting with ``{``) or an already parsed dict.
        video_size: (width, height) of the video after rotation. When it differs from ``image_size``
            and the aspect ratio matches, intrinsics and clicked points are scaled to it; otherwise the
            file is refused.

    Returns:
        The parsed input, points in the user's frame, image coordinates in ``video_size`` pixels.

    Raises:
        CalibrationError: malformed file, fewer than 4 points, duplicates, NaN, points outside the
            image, mismatching video size (the message says which and how to fix it).
    """
    doc, base = _read_source(src)
    if "fisheye_params" in doc and "points" not in doc:
        raise _fail("this is a Gyroflow lens profile (intrinsics only); use it as the calibration's "
                    "'intrinsics' and add the clicked 'points'")
    handedness = doc.get("handedness", "right")
    if not isinstance(handedness, str) or handedness.lower() not in ("right", "left"):
        raise _fail(f"handedness must be 'right' or 'left', got {handedness!r}")
    handedness = handedness.lower()

    image_size = _size(doc["image_size"], "image_size") if "image_size" in doc else None
    intr_src = doc.get("intrinsics", doc.get("lens_profile"))
    if intr_src is None:
        raise _fail("calibration needs 'intrinsics' {model, fx, fy, cx, cy, dist} (or a Gyroflow "
                    "'lens_profile' or {\"preset\": NAME})")
    if isinstance(intr_src, str) and intr_src.lower().endswith(".json"):
        intr_src = {"gyroflow": intr_src}
    intr = _parse_intrinsics(intr_src, image_size, base)
    if image_size is None:
        image_size = tuple(intr.image_size)  # type: ignore[assignment]
    assert image_size is not None
    points = _parse_points(doc.get("points"), image_size)

    if video_size is not None:
        vw, vh = int(video_size[0]), int(video_size[1])
        if (vw, vh) != image_size:
            if not _aspect_matches((vw, vh), image_size):
                raise _fail(
                    f"the calibration was made on a {image_size[0]}x{image_size[1]} image but the video "
                    f"is {vw}x{vh}: the aspect ratios differ (rotated or cropped video?); click the "
                    f"points on a frame of this video")
            sx, sy = vw / image_size[0], vh / image_size[1]
            intr = scale_intrinsics(intr, vw, vh)
            points = tuple(CalibrationPoint(p.name, p.world, ((p.image[0] + 0.5) * sx - 0.5,
                                                              (p.image[1] + 0.5) * sy - 0.5))
                           for p in points)
            log.info("calibration scaled from %dx%d to the video's %dx%d", *image_size, vw, vh)
            image_size = (vw, vh)
    focal_sigma, focal_source = _focal_prior(intr_src)
    if isinstance(intr_src, Mapping) and intr_src.get("estimate_focal", False) is not False:
        if intr_src["estimate_focal"] is not True:
            raise _fail("intrinsics.estimate_focal must be true or false")
        intr, est_sigma = _estimate_focal(intr, points, handedness)  # type: ignore[arg-type]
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
    readout = doc.get("rolling_shutter_readout_s", 0.0)
    if isinstance(readout, bool) or not isinstance(readout, int | float) or not 0.0 <= float(readout) < 0.1:
        raise _fail("rolling_shutter_readout_s must be a number of seconds in [0, 0.1) (first to last "
                    "row; 0 for a global shutter)")
    return CalibrationInput(image_size=image_size, intrinsics=intr, points=points,
                            handedness=handedness,  # type: ignore[arg-type]
                            rolling_shutter_readout_s=float(readout), focal_sigma_rel=focal_sigma,
                            focal_source=focal_source)


def _focal_prior(intr_src: Any) -> tuple[float, str]:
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
            raise _fail(f"intrinsics.fx_source must be one of {', '.join(FOCAL_SOURCES)}, got "
                        f"{intr_src['fx_source']!r}")
        source = str(intr_src["fx_source"])
    if intr_src.get("fx_sigma_rel") is not None:
        sigma = _number(intr_src["fx_sigma_rel"], "intrinsics.fx_sigma_rel")
        if not 0.0 <= sigma < 0.5:
            raise _fail(f"intrinsics.fx_sigma_rel is the focal length's relative 1-sigma (0.02 = 2 %), in "
                        f"[0, 0.5); got {sigma!r}")
    return float(sigma), source


def estimate_focal(intr: Intrinsics, points: tuple[CalibrationPoint, ...], handedness: Handedness = "right"
                   ) -> Intrinsics:
    """The intrinsics with the focal length fitted to the points (see ``_estimate_focal``)."""
    return _estimate_focal(intr, points, handedness)[0]


def _estimate_focal(intr: Intrinsics, points: tuple[CalibrationPoint, ...], handedness: Handedness = "right"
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
    _, plane_rms = _geometry(world)
    if n < RECOMMENDED_POINTS or plane_rms < COPLANAR_RMS_M:
        raise _fail(f"estimating the focal length needs {RECOMMENDED_POINTS} or more points that are not "
                    f"all in one plane (add the rim, backboard corners or marks at known heights), or give "
                    f"fx/fy from a lens calibration")
    sol = _solve_pose(intr, world, uv, False, DEFAULT_RANSAC_THRESHOLD_PX)
    if sol is None or not sol.consistent(_FOCAL_START_RMS_PX):
        log.info("focal length not estimated: the points do not yet fit a right-handed pose")
        return intr, None
    w_in, uv_in = world[sol.inliers], uv[sol.inliers]

    def with_scale(scale: float) -> Intrinsics:
        return Intrinsics(intr.model, intr.fx * scale, intr.fy * scale, intr.cx, intr.cy, tuple(intr.dist),
                          tuple(intr.image_size))  # type: ignore[arg-type]

    def residual(x: np.ndarray) -> np.ndarray:
        return (_project(with_scale(math.exp(x[6])), x[:3], x[3:6], w_in) - uv_in).ravel()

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
        raise _fail(f"the focal length cannot be estimated from these points (scale {scale:.2f} +/- "
                    f"{100 * sigma_rel:.0f} %): add points spread in depth and height, or give fx/fy from a "
                    f"lens calibration")
    log.info("focal length estimated from %d points: fx %.1f -> %.1f px (+/- %.1f %%)", len(w_in), intr.fx,
             intr.fx * scale, 100 * sigma_rel)
    return with_scale(scale), sigma_rel


def calibration_to_dict(ci: CalibrationInput) -> dict[str, Any]:
    """The engine JSON of a parsed calibration (round-trips through ``load_calibration``)."""
    intr = ci.intrinsics
    out: dict[str, Any] = {
        "image_size": [int(ci.image_size[0]), int(ci.image_size[1])],
        "intrinsics": {"model": intr.model, "fx": float(intr.fx), "fy": float(intr.fy),
                       "cx": float(intr.cx), "cy": float(intr.cy), "dist": [float(d) for d in intr.dist],
                       "fx_sigma_rel": float(ci.focal_sigma_rel), "fx_source": ci.focal_source},
        "points": [{"name": p.name, "world": [float(v) for v in p.world], "image": [float(v) for v in p.image]}
                   for p in ci.points],
    }
    if ci.handedness != "right":
        out["handedness"] = ci.handedness
    if ci.rolling_shutter_readout_s:
        out["rolling_shutter_readout_s"] = float(ci.rolling_shutter_readout_s)
    return out


# --------------------------------------------------------------------------------------------------
# projection


def _obj(world: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(world, dtype=np.float64).reshape(-1, 1, 3))


def _project(intr: Intrinsics, rvec: np.ndarray, tvec: np.ndarray, world: np.ndarray) -> np.ndarray:
    pts = _obj(world)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    r = np.asarray(rvec, dtype=np.float64).reshape(3, 1)
    t = np.asarray(tvec, dtype=np.float64).reshape(3, 1)
    if intr.model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(pts, r, t, intr.K, intr.dist_array)
    else:
        uv, _ = cv2.projectPoints(pts, r, t, intr.K, intr.dist_array)
    return uv.reshape(-1, 2)


def project_points(pose: CameraPose, world_m: np.ndarray) -> np.ndarray:
    """Project world points to distorted pixels.

    Args:
        pose: the solved camera (internal right-handed world frame).
        world_m: float64 (N, 3) world points, metres (internal frame: mirror a left-handed user's
            points with ``from_user_frame`` first).

    Returns:
        float64 (N, 2) pixels (u, v). Points behind the camera are projected through the centre too
        (mirrored); check depth with ``pose.to_camera`` when it matters.
    """
    return _project(pose.intrinsics, pose.rvec, pose.tvec, world_m)


def undistort_points(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Remove the lens distortion: distorted pixels -> normalised pinhole coordinates.

    Args:
        intr: the lens.
        uv: float64 (N, 2) pixels.

    Returns:
        float64 (N, 2) ``(x, y) = (X_cam / Z_cam, Y_cam / Z_cam)`` of the ray through each pixel.
        Iterates to convergence (OpenCV's default of 5 iterations leaves errors at the corners).
    """
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if intr.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, intr.K, intr.dist_array, criteria=_UNDISTORT_CRITERIA)
    else:
        out = cv2.undistortPoints(pts, intr.K, intr.dist_array, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


@functools.lru_cache(maxsize=2)
def _pixel_rays_cached(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xy = undistort_points(intr, np.stack([uu.ravel(), vv.ravel()], axis=1))
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    out = rays.reshape(height, width, 3)
    out.setflags(write=False)
    return out


def pixel_rays(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    """Unit viewing rays in the camera frame for every pixel centre.

    Args:
        intr: the lens (scaled to width x height when its image_size differs, same aspect ratio).
        width, height: image size in pixels.

    Returns:
        float64 (H, W, 3) read-only unit vectors (x right, y down, z forward). Cached: the same
        array is returned for the same arguments, so do not modify it.
    """
    intr = scale_intrinsics(intr, int(width), int(height))
    # A hashable key even when a caller built the Intrinsics with lists.
    key = Intrinsics(intr.model, float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy),
                     tuple(float(d) for d in intr.dist), (int(width), int(height)))
    return _pixel_rays_cached(key, int(width), int(height))


# --------------------------------------------------------------------------------------------------
# solving


def _refine(intr: Intrinsics, world: np.ndarray, uv: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the distorted pixel residuals (pinhole: OpenCV; fisheye: scipy)."""
    r0 = np.asarray(rvec, dtype=np.float64).reshape(3, 1).copy()
    t0 = np.asarray(tvec, dtype=np.float64).reshape(3, 1).copy()
    if intr.model == "pinhole":
        r, t = cv2.solvePnPRefineLM(_obj(world), np.ascontiguousarray(uv.reshape(-1, 1, 2)), intr.K,
                                    intr.dist_array, r0, t0, criteria=_LM_CRITERIA)
        return r.reshape(3), t.reshape(3)

    def residual(x: np.ndarray) -> np.ndarray:
        return (_project(intr, x[:3], x[3:], world) - uv).ravel()

    x0 = np.concatenate([r0.ravel(), t0.ravel()])
    method = "lm" if uv.size >= 6 else "trf"
    sol = least_squares(residual, x0, method=method, xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
    return sol.x[:3].copy(), sol.x[3:].copy()


def _pose_jacobian(intr: Intrinsics, world: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """float64 (2N, 6) d(u, v) / d(rvec, tvec)."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3, 1)
    t = np.asarray(tvec, dtype=np.float64).reshape(3, 1)
    if intr.model == "pinhole":
        _, jac = cv2.projectPoints(_obj(world), r, t, intr.K, intr.dist_array)
        return np.asarray(jac)[:, :6]
    # cv2.fisheye's jacobian columns are documented only loosely; central differences are exact enough.
    x = np.concatenate([r.ravel(), t.ravel()])
    jac = np.zeros((2 * world.shape[0], 6))
    for k in range(6):
        h = 1e-7 * max(1.0, abs(x[k]))
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        jac[:, k] = (_project(intr, xp[:3], xp[3:], world) - _project(intr, xm[:3], xm[3:], world)).ravel() / (2 * h)
    return jac


def _initial_candidates(world: np.ndarray, xy: np.ndarray, coplanar: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Initial poses from undistorted normalised points (identity camera matrix)."""
    eye = np.eye(3)
    obj = _obj(world)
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


class _Solution:
    """One pose hypothesis with its quality figures."""

    def __init__(self, intr: Intrinsics, world: np.ndarray, uv: np.ndarray, rvec: np.ndarray,
                 tvec: np.ndarray, inliers: np.ndarray) -> None:
        self.rvec = rvec
        self.tvec = tvec
        self.inliers = inliers
        self.errors = np.linalg.norm(_project(intr, rvec, tvec, world) - uv, axis=1)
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


def _solve_pose(intr: Intrinsics, world: np.ndarray, uv: np.ndarray, coplanar: bool, ransac_px: float
                ) -> _Solution | None:
    n = world.shape[0]
    xy = undistort_points(intr, uv)
    f = 0.5 * (intr.fx + intr.fy)
    starts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    all_in = np.ones(n, dtype=bool)
    for r, t in _initial_candidates(world, xy, coplanar):
        starts.append((r, t, all_in))
    if n >= RECOMMENDED_POINTS:
        try:
            ok, r, t, idx = cv2.solvePnPRansac(_obj(world), np.ascontiguousarray(xy.reshape(-1, 1, 2)),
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
    best: _Solution | None = None
    for r, t, mask in starts:
        try:
            r1, t1 = _refine(intr, world[mask], uv[mask], r, t)
            if n >= RECOMMENDED_POINTS:
                # Re-select inliers on the refined pose (pixel threshold, with distortion) and refine
                # again so the final pose uses every consistent point and no outlier.
                for _ in range(3):
                    err = np.linalg.norm(_project(intr, r1, t1, world) - uv, axis=1)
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
        sol = _Solution(intr, world, uv, r1, t1, mask.copy())
        key = (sol.in_front and sol.up_ok, int(mask.sum()), -sol.rms)
        if best is None or key > (best.in_front and best.up_ok, int(best.inliers.sum()), -best.rms):
            best = sol
    return best


def _geometry(world: np.ndarray) -> tuple[float, float]:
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
        raise _fail(f"calibration has {n} point(s); at least {MIN_POINTS} are needed")
    world = from_user_frame(user_world, ci.handedness)

    ratio, plane_rms = _geometry(world)
    if ratio < COLLINEAR_REFUSE_RATIO:
        raise _fail("all calibration points lie on one line: the camera's rotation about that line cannot "
                    "be solved; add points off the line (the other lane line, the rim, a backboard corner)")
    coplanar = plane_rms < COPLANAR_RMS_M

    sol = _solve_pose(intr, world, uv, coplanar, ransac_threshold_px)
    rms_limit = max(3.0 * RMS_WARN_PX, ransac_threshold_px)
    if check_handedness:
        _check_handedness(ci, intr, world, uv, coplanar, ransac_threshold_px, sol, rms_limit)
    if sol is None or not math.isfinite(sol.rms):
        raise _fail("the camera pose could not be solved: check that each point's world coordinates "
                    "belong to the pixel clicked for it")
    if not sol.in_front:
        raise _fail("no pose puts all calibration points in front of the camera: check the world "
                    "coordinates (units are metres) and the clicked pixels")
    n_in = int(sol.inliers.sum())
    if n_in < max(MIN_POINTS, math.ceil(n / 2)):
        raise _fail(f"only {n_in} of {n} calibration points agree on one camera pose: check the world "
                    f"coordinates (metres) and that each click belongs to its point")
    refuse_px = REFUSE_RMS_DIAGONAL_FRACTION * math.hypot(*ci.image_size)
    if sol.rms > refuse_px:
        raise _fail(f"the clicks fit no camera pose (reprojection error {sol.rms:.0f} px): check that each "
                    f"point's world coordinates (metres) belong to the pixel clicked for it and that the "
                    f"lens intrinsics are for this video")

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
    frac = _hull_fraction(uv, ci.image_size)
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

    cov = _pose_covariance(intr, world[sol.inliers], uv[sol.inliers], sol.rvec, sol.tvec)
    pose = CameraPose(intrinsics=intr, rvec=sol.rvec.copy(), tvec=sol.tvec.copy())
    return CalibrationReport(pose=pose, rms_px=sol.rms, point_errors_px=tuple(float(e) for e in sol.errors),
                             inliers=tuple(bool(b) for b in sol.inliers), warnings=tuple(warnings),
                             point_names=names, handedness=ci.handedness,
                             pose_covariance=cov, focal_sigma_rel=float(ci.focal_sigma_rel),
                             focal_source=ci.focal_source)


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
    sol = _Solution(scaled, world, uv, rvec, tvec, mask)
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
    res = (_project(intr, rvec, tvec, world) - uv).ravel()
    s2 = max(float(res @ res) / dof, MIN_CLICK_SIGMA_PX ** 2)
    jac = _pose_jacobian(intr, world, rvec, tvec)
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    return 0.5 * (cov + cov.T)


def _check_handedness(ci: CalibrationInput, intr: Intrinsics, world: np.ndarray, uv: np.ndarray,
                      coplanar: bool, ransac_px: float, sol: _Solution | None, rms_limit: float) -> None:
    """Refuse a point set whose frame is mirrored or whose Y points down (see docs/calibration.md).

    The points are solved as given and with each axis change that makes a wrong frame right; a
    variant wins when it is consistent (points in front, world up pointing up in the image, most
    points inliers, small error) and the points as given are not, or explain the clicks clearly
    worse. Coplanar points fit a mirrored frame as well as the true one (with the camera under the
    floor): there the up test decides.
    """
    n = world.shape[0]
    need = max(MIN_POINTS, math.ceil(0.75 * n))

    def consistent(s: _Solution | None) -> bool:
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
        alt = _solve_pose(intr, world * flip, uv, coplanar, ransac_px)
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
    rvec = np.array(_vector(d.get("rvec"), 3, "rvec"))
    tvec = np.array(_vector(d.get("tvec"), 3, "tvec"))
    return CameraPose(intrinsics=intr, rvec=rvec, tvec=tvec)


__all__ = [
    "calibration_to_dict", "estimate_focal", "from_user_frame", "load_calibration", "load_gyroflow_profile", "pixel_rays",
    "pose_from_dict", "pose_sigmas", "project_points", "report_to_dict", "scale_intrinsics",
    "solve_calibration", "solve_with_focal_scale", "to_user_frame", "undistort_points",
]
