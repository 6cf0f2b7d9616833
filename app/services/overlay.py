"""Calibration geometry for the pages: the server-side projection of world points and polylines.

The calibration editor and the shot review draw court lines, axes, the rim and the fitted trajectory
over a frame; these are projected here with the solved camera (distortion included), so the browser
only draws pixels.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from worker.pipeline.camera.calibration_file import RIM_NAME, load_calibration
from worker.pipeline.camera.frames import Handedness, from_user_frame
from worker.pipeline.camera.projection import project_points
from worker.pipeline.camera.solve import solve_calibration

#: Segments of the overlay are subdivided to at most this length so distortion bends them, metres.
MAX_SEGMENT_M = 0.2
#: Overlay points whose normalised image radius exceeds the image corners' by this factor are dropped:
#: a distortion polynomial evaluated far outside the field of view can fold them back into the image.
FOV_MARGIN = 1.25
#: Inner radius of a regulation ring, metres (when no court template says otherwise).
RIM_RADIUS_M = 0.225


def solved(data: Any, video_size: tuple[int, int]) -> tuple[Any, Any]:
    """(CalibrationInput, CalibrationReport) of a stored calibration, cached by its JSON text.

    Raises:
        PipelineError: the engine cannot load or solve it.
    """
    return _solved(json.dumps(data, sort_keys=True), int(video_size[0]), int(video_size[1]))


@lru_cache(maxsize=64)
def _solved(calibration_json: str, video_w: int, video_h: int) -> tuple[Any, Any]:
    ci = load_calibration(json.loads(calibration_json), video_size=(video_w, video_h))
    return ci, solve_calibration(ci)


def _fov_limit(intr: Any) -> float:
    """Normalised radius of the farthest image corner (pinhole, distortion ignored) times a margin."""
    w, h = intr.image_size
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float)
    x = (corners[:, 0] - intr.cx) / intr.fx
    y = (corners[:, 1] - intr.cy) / intr.fy
    return float(np.max(np.hypot(x, y))) * FOV_MARGIN


def depth_m(report: Any, handedness: Handedness, world_m: np.ndarray) -> np.ndarray:
    """Camera-frame depth (Z) of user-frame world points, metres; float64 (N,)."""
    internal = from_user_frame(np.asarray(world_m, dtype=np.float64).reshape(-1, 3), handedness)
    return np.asarray(report.pose.to_camera(internal))[:, 2]


def project_world(report: Any, handedness: Handedness, world_m: np.ndarray) -> list[list[float] | None]:
    """Project user-frame world points to pixels; None for points behind the camera or far outside.

    Args:
        report: a CalibrationReport.
        handedness: the calibration's handedness (``left`` mirrors Z into the solver's frame).
        world_m: float64 (N, 3) metres in the user's frame.

    Returns:
        N entries, each ``[u, v]`` pixels or None.
    """
    world = np.asarray(world_m, dtype=np.float64).reshape(-1, 3)
    if world.shape[0] == 0:
        return []
    internal = from_user_frame(world, handedness)
    pose = report.pose
    cam = pose.to_camera(internal)
    uv = project_points(pose, internal)
    limit = _fov_limit(pose.intrinsics)
    out: list[list[float] | None] = []
    for (xc, yc, zc), (u, v) in zip(cam, uv, strict=True):
        if zc <= 0.05 or math.hypot(xc / zc, yc / zc) > limit or not (math.isfinite(u) and math.isfinite(v)):
            out.append(None)
        else:
            out.append([round(float(u), 2), round(float(v), 2)])
    return out


def _densify(line: Sequence[Sequence[float]]) -> np.ndarray:
    pts = [np.asarray(line[0], dtype=float)]
    for a, b in zip(line[:-1], line[1:], strict=True):
        a_, b_ = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(1, int(math.ceil(np.linalg.norm(b_ - a_) / MAX_SEGMENT_M)))
        for k in range(1, n + 1):
            pts.append(a_ + (b_ - a_) * k / n)
    return np.array(pts)


def project_polylines(report: Any, handedness: Handedness, lines: Iterable[Sequence[Sequence[float]]]
                      ) -> list[list[list[float]]]:
    """Project world polylines; each is split where it leaves the view. Returns pixel polylines."""
    out: list[list[list[float]]] = []
    for line in lines:
        if len(line) < 2:
            continue
        uv = project_world(report, handedness, _densify(line))
        run: list[list[float]] = []
        for p in uv:
            if p is None:
                if len(run) >= 2:
                    out.append(run)
                run = []
            else:
                run.append(p)
        if len(run) >= 2:
            out.append(run)
    return out


def _horizontal_circle(centre: Sequence[float], radius_m: float, n: int = 32) -> list[tuple[float, float, float]]:
    """A closed horizontal circle (n + 1 points, metres), angle from +X toward +Z."""
    cx, cy, cz = centre
    return [(cx + radius_m * math.cos(2 * math.pi * i / n), cy, cz + radius_m * math.sin(2 * math.pi * i / n))
            for i in range(n + 1)]


def overlay(report: Any, ci: Any, *, lines: Sequence[Sequence[Sequence[float]]] = (),
            rim_radius_m: float = RIM_RADIUS_M) -> dict[str, Any]:
    """The drawing the editor and the review page put over the frame (pixels).

    Args:
        report, ci: the solved calibration and its input.
        lines: world polylines of the court template (metres), none without a template.
        rim_radius_m: the ring drawn around a calibration point named like the rim.
    """
    hand = ci.handedness
    rim_centre = rim_from_points(ci.points)
    rim_lines = []
    if rim_centre is not None:
        rim_lines.append(_horizontal_circle(rim_centre, rim_radius_m, n=32))
    axes = {}
    for name, vec in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        axes[name] = project_polylines(report, hand, [[(0.0, 0.0, 0.0), vec]])
    return {"lines": project_polylines(report, hand, list(lines)),
            "rim": project_polylines(report, hand, rim_lines),
            "axes": axes}


def _name_and_world(p: Any) -> tuple[str, Any]:
    if hasattr(p, "name"):
        return p.name, p.world
    return p.get("name", ""), p.get("world")


def rim_from_points(points: Iterable[Any]) -> list[float] | None:
    """The world position of the first calibration point named like the rim (rim, hoop, basket)."""
    for p in points:
        name, world = _name_and_world(p)
        if RIM_NAME.search(name):
            return [float(v) for v in world]
    return None


def board_from_points(points: Iterable[Any]) -> list[list[float]] | None:
    """The backboard's corners among the calibration points (at least two), else None."""
    corners = {}
    for p in points:
        name, world = _name_and_world(p)
        if "backboard" in name.lower():
            corners[name.lower()] = [float(v) for v in world]
    if len(corners) < 2:
        return None
    return list(corners.values())
