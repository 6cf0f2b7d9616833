"""The lens: intrinsics from a Gyroflow profile, a preset or typed-in numbers, and scaled to a video.

``scale_intrinsics`` moves a lens to another resolution of the same aspect ratio (OpenCV's pixel-centre
convention); ``load_gyroflow_profile`` imports a Gyroflow profile (OpenCV fisheye);
``parse_intrinsics`` reads a calibration's ``intrinsics`` (docs/calibration.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from worker.pipeline.camera import lens_presets
from worker.pipeline.camera.parse import fail, parse_number, parse_size, parse_vector, read_source
from worker.pipeline.types import Intrinsics

# Relative aspect-ratio difference tolerated when scaling a calibration to another resolution.
_ASPECT_TOL = 2e-3
# ...and when fitting a lens PRESET to a video: phones and editors pad or crop a few rows to a
# macroblock multiple (960x544, 640x368 for 16:9) or letterbox; a preset is only known to +-10 % anyway,
# so such a frame takes the preset scaled by its width about the frame's centre.
_PRESET_ASPECT_TOL = 0.03


def aspect_matches(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether sizes a and b (width, height) have the same aspect ratio (within _ASPECT_TOL)."""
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
    if not aspect_matches((width, height), intr.image_size):
        raise fail(
            f"the lens calibration is for {intr.image_size[0]}x{intr.image_size[1]} but the video is "
            f"{width}x{height}: the aspect ratios differ, so the frame is cropped, not scaled; calibrate "
            f"the lens in the video's own mode")
    sx = width / intr.image_size[0]
    sy = height / intr.image_size[1]
    return Intrinsics(intr.model, intr.fx * sx, intr.fy * sy, (intr.cx + 0.5) * sx - 0.5,
                      (intr.cy + 0.5) * sy - 0.5, tuple(intr.dist), (int(width), int(height)))


def fit_preset(intr: Intrinsics, width: int, height: int) -> Intrinsics:
    """A lens preset on a video of ``width`` x ``height`` pixels.

    A phone records portrait by turning the sensor: a landscape preset on a portrait frame is the same
    lens turned by 90 deg (focal lengths and principal point swapped; radial distortion does not
    change, a preset with tangential terms is not turned). A frame within ``_PRESET_ASPECT_TOL`` of the
    preset's aspect (a few rows padded or cropped to a codec's block size) takes the preset scaled by
    the width about the frame's centre. Anything else is refused as by ``scale_intrinsics``.
    """
    w0, h0 = intr.image_size
    dist = tuple(intr.dist)
    if (height > width) != (h0 > w0) and all(abs(d) == 0.0 for d in dist[2:4]):
        intr = Intrinsics(intr.model, intr.fy, intr.fx, intr.cy, intr.cx, dist, (h0, w0))
        w0, h0 = h0, w0
    if aspect_matches((width, height), (w0, h0)) or abs(width / height - w0 / h0) > _PRESET_ASPECT_TOL * (w0 / h0):
        return scale_intrinsics(intr, width, height)
    s = width / w0
    return Intrinsics(intr.model, intr.fx * s, intr.fy * s, (intr.cx + 0.5) * s - 0.5,
                      (intr.cy + 0.5 - 0.5 * h0) * s + 0.5 * height - 0.5, dist, (int(width), int(height)))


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
    doc, _ = read_source(src)
    return _gyroflow_intrinsics(doc, video_size)


def _gyroflow_intrinsics(doc: Mapping[str, Any], target: tuple[int, int] | None) -> Intrinsics:
    fp = doc.get("fisheye_params")
    if not isinstance(fp, Mapping):
        raise fail("Gyroflow profile has no fisheye_params object")
    model = doc.get("distortion_model")
    if model not in (None, "", "opencv_fisheye"):
        raise fail(f"Gyroflow profile uses distortion_model {model!r}; only OpenCV fisheye profiles "
                   f"(distortion_model absent or 'opencv_fisheye') can be imported")
    for key in ("input_horizontal_stretch", "input_vertical_stretch"):
        if key in doc and doc[key] not in (None, 0, 1, 1.0):
            raise fail(f"Gyroflow profile has {key} {doc[key]!r} (anamorphic); not supported")
    if "calib_dimension" not in doc:
        raise fail("Gyroflow profile has no calib_dimension {w, h}")
    size = parse_size(doc["calib_dimension"], "calib_dimension")
    km = fp.get("camera_matrix")
    if not isinstance(km, (list, tuple)) or len(km) != 3:
        raise fail("Gyroflow fisheye_params.camera_matrix must be a 3x3 list")
    rows = [parse_vector(r, 3, f"camera_matrix[{i}]") for i, r in enumerate(km)]
    dist = parse_vector(fp.get("distortion_coeffs"), 4, "fisheye_params.distortion_coeffs")
    fx, fy, cx, cy = rows[0][0], rows[1][1], rows[0][2], rows[1][2]
    if fx <= 0 or fy <= 0:
        raise fail("Gyroflow camera_matrix has a non-positive focal length")
    intr = Intrinsics("fisheye", fx, fy, cx, cy, dist, size)
    return scale_intrinsics(intr, *target) if target is not None else intr


def parse_intrinsics(value: Any, image_size: tuple[int, int] | None, base: Path | None) -> Intrinsics:
    """A calibration's ``intrinsics`` (engine object, Gyroflow profile or reference, preset) at image_size."""
    if isinstance(value, str):
        value = {"preset": value} if not value.lower().endswith(".json") else {"gyroflow": value}
    if not isinstance(value, Mapping):
        raise fail("intrinsics must be an object {model, fx, fy, cx, cy, dist}, a Gyroflow profile "
                   "or {\"preset\": NAME}")
    if "fisheye_params" in value:
        return _gyroflow_intrinsics(value, image_size)
    if "gyroflow" in value:
        ref = value["gyroflow"]
        if isinstance(ref, str) and base is not None and not Path(ref).is_absolute():
            ref = str(base / ref)
        doc, _ = read_source(ref)
        return _gyroflow_intrinsics(doc, image_size)
    if "preset" in value:
        intr = lens_presets.get_preset(str(value["preset"]))
        return fit_preset(intr, *image_size) if image_size is not None else intr
    model = value.get("model", "pinhole")
    if model not in ("pinhole", "fisheye"):
        raise fail(f"intrinsics.model must be 'pinhole' or 'fisheye', got {model!r}")
    fx = parse_number(value.get("fx"), "intrinsics.fx")
    fy = parse_number(value.get("fy", fx), "intrinsics.fy")
    if fx <= 0 or fy <= 0:
        raise fail("intrinsics fx and fy must be positive (pixels)")
    if image_size is None:
        if "image_size" in value:
            image_size = parse_size(value["image_size"], "intrinsics.image_size")
        else:
            raise fail("calibration needs image_size [width, height] in pixels")
    cx = parse_number(value.get("cx", (image_size[0] - 1) / 2), "intrinsics.cx")
    cy = parse_number(value.get("cy", (image_size[1] - 1) / 2), "intrinsics.cy")
    raw = value.get("dist", [])
    if raw is None:
        raw = []
    if not isinstance(raw, (list, tuple)):
        raise fail(f"intrinsics.dist must be a list of numbers, got {raw!r}")
    dist = tuple(parse_number(d, f"intrinsics.dist[{i}]") for i, d in enumerate(raw))
    if model == "fisheye":
        if len(dist) == 0:
            dist = (0.0, 0.0, 0.0, 0.0)
        if len(dist) != 4:
            raise fail(f"fisheye intrinsics need exactly 4 distortion coefficients k1..k4, got {len(dist)}")
    else:
        if len(dist) == 0:
            dist = (0.0, 0.0, 0.0, 0.0, 0.0)
        if len(dist) not in (4, 5, 8):
            raise fail(f"pinhole intrinsics need 4, 5 or 8 distortion coefficients "
                       f"(k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(dist)}")
    intr_size = image_size
    if "image_size" in value:
        intr_size = parse_size(value["image_size"], "intrinsics.image_size")
    intr = Intrinsics(model, fx, fy, cx, cy, dist, intr_size)
    return scale_intrinsics(intr, *image_size) if intr_size != image_size else intr
