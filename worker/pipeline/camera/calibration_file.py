"""The calibration file: parse it (engine JSON, Gyroflow, presets, scaled to the video) and write it.

Frames and conventions are in docs/coordinates.md; the file format, the Gyroflow import, handedness
and the meaning of every warning are in docs/calibration.md. ``CalibrationInput.points`` stay in the
user's frame (:mod:`camera.frames` maps them to the internal one).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from worker.pipeline.camera.focal import resolve_focal
from worker.pipeline.camera.intrinsics import aspect_matches, parse_intrinsics, scale_intrinsics
from worker.pipeline.camera.parse import fail, parse_size, parse_vector, read_source
from worker.pipeline.camera.solve import MIN_POINTS, RECOMMENDED_POINTS
from worker.pipeline.types import CalibrationInput, CalibrationPoint, Intrinsics

log = logging.getLogger(__name__)

#: A calibration point whose name matches this is the rim centre (rim, hoop, basket; docs/calibration.md).
RIM_NAME = re.compile(r"\b(rim|hoop|basket)\b", re.IGNORECASE)


def _parse_points(raw: Any, image_size: tuple[int, int]) -> tuple[CalibrationPoint, ...]:
    if not isinstance(raw, (list, tuple)):
        raise fail("calibration needs a list 'points' of {name, world: [x, y, z], image: [u, v]}")
    points: list[CalibrationPoint] = []
    for i, p in enumerate(raw):
        label = f"point {i + 1}"
        if not isinstance(p, Mapping):
            raise fail(f"{label} must be an object {{name, world, image}}, got {p!r}")
        name = p.get("name", label)
        if not isinstance(name, str) or not name.strip():
            name = label
        label = f"point {i + 1} ({name!r})"
        if "world" not in p or "image" not in p:
            raise fail(f"{label} needs both 'world' [x, y, z] (metres) and 'image' [u, v] (pixels)")
        world = parse_vector(p["world"], 3, f"{label} world")
        image = parse_vector(p["image"], 2, f"{label} image")
        w, h = image_size
        if not (-0.5 <= image[0] <= w - 0.5 and -0.5 <= image[1] <= h - 0.5):
            raise fail(f"{label} image position ({image[0]:g}, {image[1]:g}) is outside the "
                       f"{w}x{h} image")
        points.append(CalibrationPoint(name, (world[0], world[1], world[2]), (image[0], image[1])))
    for i in range(len(points)):
        for j in range(i):
            a, b = points[i], points[j]
            if np.linalg.norm(np.subtract(a.world, b.world)) < 1e-6:
                raise fail(f"points {b.name!r} and {a.name!r} have the same world position "
                           f"{list(a.world)}: remove the duplicate")
            if np.linalg.norm(np.subtract(a.image, b.image)) < 1e-3:
                raise fail(f"points {b.name!r} and {a.name!r} were clicked at the same pixel "
                           f"{list(a.image)}: remove the duplicate")
    if len(points) < MIN_POINTS:
        raise fail(f"calibration has {len(points)} point(s); at least {MIN_POINTS} are needed "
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
    doc, base = read_source(src)
    if "fisheye_params" in doc and "points" not in doc:
        raise fail("this is a Gyroflow lens profile (intrinsics only); use it as the calibration's "
                   "'intrinsics' and add the clicked 'points'")
    handedness = doc.get("handedness", "right")
    if not isinstance(handedness, str) or handedness.lower() not in ("right", "left"):
        raise fail(f"handedness must be 'right' or 'left', got {handedness!r}")
    handedness = handedness.lower()

    image_size = parse_size(doc["image_size"], "image_size") if "image_size" in doc else None
    intr_src = doc.get("intrinsics", doc.get("lens_profile"))
    if intr_src is None:
        raise fail("calibration needs 'intrinsics' {model, fx, fy, cx, cy, dist} (or a Gyroflow "
                   "'lens_profile' or {\"preset\": NAME})")
    if isinstance(intr_src, str) and intr_src.lower().endswith(".json"):
        intr_src = {"gyroflow": intr_src}
    intr = parse_intrinsics(intr_src, image_size, base)
    if image_size is None:
        image_size = tuple(intr.image_size)  # type: ignore[assignment]
    assert image_size is not None
    points = _parse_points(doc.get("points"), image_size)
    if video_size is not None:
        intr, points, image_size = _scale_to_video(intr, points, image_size, video_size)
    intr, focal_sigma, focal_source = resolve_focal(intr_src, intr, points, handedness)  # type: ignore[arg-type]
    readout = _readout_s(doc)
    return CalibrationInput(image_size=image_size, intrinsics=intr, points=points,
                            handedness=handedness,  # type: ignore[arg-type]
                            rolling_shutter_readout_s=float(readout), focal_sigma_rel=focal_sigma,
                            focal_source=focal_source)


def _scale_to_video(intr: Intrinsics, points: tuple[CalibrationPoint, ...], image_size: tuple[int, int],
                    video_size: tuple[int, int]) -> tuple[Intrinsics, tuple[CalibrationPoint, ...], tuple[int, int]]:
    """Intrinsics, clicked points and image size scaled to the video (same aspect ratio, else refused)."""
    vw, vh = int(video_size[0]), int(video_size[1])
    if (vw, vh) != image_size:
        if not aspect_matches((vw, vh), image_size):
            raise fail(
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
    return intr, points, image_size


def _readout_s(doc: Mapping[str, Any]) -> float:
    """The file's rolling-shutter readout (s, first to last row; 0 for a global shutter), checked."""
    readout = doc.get("rolling_shutter_readout_s", 0.0)
    if isinstance(readout, bool) or not isinstance(readout, int | float) or not 0.0 <= float(readout) < 0.1:
        raise fail("rolling_shutter_readout_s must be a number of seconds in [0, 0.1) (first to last "
                   "row; 0 for a global shutter)")
    return float(readout)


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
