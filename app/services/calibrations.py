"""Calibration use cases: solve with the engine, store versions, list; the editor's live solve with
its overlay, lens presets and Gyroflow import.

A calibration is stored as one row per version; ``PUT`` adds a row with the same ``lineage_id`` and
``version + 1``, so jobs keep pointing at the exact version they used.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app import storage
from app.db import write_transaction
from app.errors import NotFound, Unprocessable
from app.models import Calibration, Video, new_id
from app.services import overlay
from worker.pipeline.camera import lens_presets
from worker.pipeline.camera.calibration_file import load_calibration
from worker.pipeline.camera.focal import GYROFLOW_FOCAL_SIGMA_REL
from worker.pipeline.camera.frames import from_user_frame
from worker.pipeline.camera.intrinsics import fit_preset, load_gyroflow_profile
from worker.pipeline.camera.projection import project_points
from worker.pipeline.camera.solve import report_to_dict, solve_calibration
from worker.pipeline.errors import CalibrationError, PipelineError

log = logging.getLogger(__name__)

#: Keys of the request body that belong to the service, not to the engine's calibration JSON.
SERVICE_KEYS = ("name", "video_id")


def _refuse_file_references(doc: Mapping[str, Any]) -> None:
    # The engine's loader follows file references (a Gyroflow profile path) relative to a calibration
    # FILE. Over HTTP that would let a client make the server open any path (docs/reliability.md, S3), so only
    # inline data and named presets are accepted here.
    # Every route that takes a calibration goes through here (tests/api/test_hostile_requests.py
    # enumerates them from the app): a path, a FIFO or /dev/zero is refused before anything opens it.
    for key in ("intrinsics", "lens_profile"):
        value = doc.get(key)
        if isinstance(value, str) and value.lower().endswith(".json"):
            raise Unprocessable(f"'{key}' names a file; over the API inline the lens profile instead")
        if isinstance(value, Mapping) and "gyroflow" in value and not isinstance(value["gyroflow"], Mapping):
            # A string is a file reference; anything else but an inline profile object is no profile.
            raise Unprocessable(f"'{key}.gyroflow' names a file (or is no profile); over the API inline "
                                "the Gyroflow profile instead")


def split_body(body: Mapping[str, Any]) -> tuple[str | None, str | None, dict[str, Any]]:
    """(name, video_id, engine calibration JSON) from a request body."""
    name = body.get("name")
    video_id = body.get("video_id")
    if name is not None and not isinstance(name, str):
        raise Unprocessable("'name' must be a string")
    if video_id is not None and not isinstance(video_id, str):
        raise Unprocessable("'video_id' must be a string")
    data = {k: v for k, v in body.items() if k not in SERVICE_KEYS}
    return name, video_id, data


def _video_size(session: Session, video_id: str | None) -> tuple[int, int] | None:
    if video_id is None:
        return None
    video = session.get(Video, video_id) if storage.is_valid_id(video_id) else None
    if video is None:
        raise Unprocessable(f"no video {video_id!r}")
    return (video.width, video.height)


def _load_and_solve(data: Mapping[str, Any], *, video_size: tuple[int, int] | None = None) -> tuple[Any, Any]:
    """(CalibrationInput, CalibrationReport) of an engine calibration JSON from a client.

    Raises:
        Unprocessable: a file reference, or the engine's error (message and ``code`` passed through).
    """
    _refuse_file_references(data)
    try:
        ci = load_calibration(dict(data), video_size=video_size)
        return ci, solve_calibration(ci)
    except PipelineError as exc:
        raise Unprocessable(str(exc), code=exc.code) from exc


def solve(data: Mapping[str, Any], *, video_size: tuple[int, int] | None = None,
          with_overlay: bool = False) -> dict[str, Any]:
    """Solve an engine calibration JSON; returns ``report_to_dict`` (+ ``overlay`` when asked).

    ``overlay`` (cheap: one projection) is ``{"points": [{"name", "image", "projected"}]}`` in pixels
    of the (possibly rescaled) image, for the calibration editor.

    Raises:
        Unprocessable: the engine's CalibrationError (message passed through) or a file reference.
    """
    ci, report = _load_and_solve(data, video_size=video_size)
    out = report_to_dict(report)
    out["image_size"] = [int(ci.image_size[0]), int(ci.image_size[1])]
    if with_overlay:
        world = np.array([p.world for p in ci.points], dtype=np.float64).reshape(-1, 3)
        # Points are in the user's frame; the pose is in the engine's internal right-handed frame.
        internal = from_user_frame(world, ci.handedness)
        uv = project_points(report.pose, internal) if len(world) else np.zeros((0, 2))
        out["overlay"] = {"points": [
            {"name": p.name, "image": [float(p.image[0]), float(p.image[1])],
             "projected": [float(uv[i, 0]), float(uv[i, 1])]}
            for i, p in enumerate(ci.points)
        ]}
    return out


def solve_for_editor(data: Mapping[str, Any], *, lines: Sequence[Sequence[Sequence[float]]] = (),
                     rim_radius_m: float = overlay.RIM_RADIUS_M) -> dict[str, Any]:
    """The calibration editor's live solve: ``report_to_dict`` with each point's ``projected`` pixel
    position, ``ok: true`` and the ``overlay`` (court ``lines``, rim, axes) in pixels.

    Raises:
        Unprocessable: as ``solve`` (too few points, collinear, left-handed, a file reference, ...).
    """
    ci, report = _load_and_solve(data)
    rep = report_to_dict(report)
    world = np.array([p.world for p in ci.points], dtype=float)
    projected = overlay.project_world(report, ci.handedness, world)
    for p, uv in zip(rep["points"], projected, strict=True):
        p["projected"] = uv
    rep["ok"] = True
    rep["overlay"] = overlay.overlay(report, ci, lines=lines, rim_radius_m=rim_radius_m)
    return rep


def _intrinsics_dict(intr: Any) -> dict[str, Any]:
    return {"model": intr.model, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
            "dist": list(intr.dist), "image_size": list(intr.image_size)}


def lens_presets_for(width: int | None, height: int | None) -> list[dict[str, Any]]:
    """Lens presets as typed intrinsics, fitted to the video (``intrinsics.fit_preset``: scaled, turned for
    a portrait frame, or scaled by the width for a frame a few rows off the preset's aspect)."""
    out = []
    for name in lens_presets.preset_names():
        intr = lens_presets.get_preset(name)
        scaled = False
        if width and height:
            try:
                new = fit_preset(intr, int(width), int(height))
                scaled = new.image_size != intr.image_size
                intr = new
            except CalibrationError:
                pass
        out.append({"id": name, "label": lens_presets.DESCRIPTIONS.get(name, name), "scaled": scaled,
                    "intrinsics": {"model": intr.model, "fx": round(intr.fx, 3), "fy": round(intr.fy, 3),
                                   "cx": round(intr.cx, 3), "cy": round(intr.cy, 3), "dist": list(intr.dist),
                                   "image_size": list(intr.image_size),
                                   # how well a preset knows the focal length (the shot's sigma uses it)
                                   "fx_sigma_rel": lens_presets.focal_sigma_rel(name), "fx_source": "preset"}})
    return out


def lens_from_gyroflow(profile: Mapping[str, Any], *, width: int | None = None,
                       height: int | None = None) -> dict[str, Any]:
    """A Gyroflow lens profile (inline JSON) as the engine's intrinsics, scaled to the video size.

    Raises:
        Unprocessable: the engine refuses the profile (its message; e.g. another aspect ratio).
    """
    size = (width, height) if width and height else None
    try:
        intr = load_gyroflow_profile(dict(profile), video_size=size)
    except PipelineError as exc:
        raise Unprocessable(str(exc)) from exc
    return {**_intrinsics_dict(intr), "fx_sigma_rel": GYROFLOW_FOCAL_SIGMA_REL, "fx_source": "gyroflow",
            "name": str(profile.get("name") or profile.get("camera_brand") or "")}


def _row_from_report(*, name: str, video_id: str | None, data: dict[str, Any], report: Mapping[str, Any],
                     lineage_id: str, version: int) -> Calibration:
    return Calibration(
        id=new_id(), lineage_id=lineage_id, version=version, name=name, video_id=video_id, data=data,
        reprojection_error_px=float(report["reprojection_error_px"]),
        camera_position=[float(v) for v in report["camera_position_m"]],
        point_errors=[{"name": str(p["name"]), "error_px": float(p["error_px"])} for p in report["points"]],
        warnings=[str(w) for w in report.get("warnings", [])],
    )


def _insert(session: Session, row: Calibration) -> None:
    try:
        with write_transaction(session):
            session.add(row)
    except IntegrityError as exc:  # the video was deleted while we solved
        raise Unprocessable(f"no video {row.video_id!r}") from exc


def create_calibration(session: Session, *, body: Mapping[str, Any]) -> Calibration:
    """Solve and store version 1 of a new calibration."""
    name, video_id, data = split_body(body)
    if not name or not name.strip():
        raise Unprocessable("'name' is required")
    # Solve outside the write transaction: the write lock is held only for the insert.
    with session.begin():
        size = _video_size(session, video_id)
    report = solve(data, video_size=size)
    row = _row_from_report(name=name.strip()[:200], video_id=video_id, data=data, report=report,
                           lineage_id=new_id(), version=1)
    _insert(session, row)
    log.info("calibration %s v1 stored (%.2f px)", row.id, row.reprojection_error_px)
    return row


def new_version(session: Session, *, calibration_id: str, body: Mapping[str, Any]) -> Calibration:
    """Solve ``body`` and store it as the next version of ``calibration_id``'s lineage.

    ``name`` and ``video_id`` default to the previous version's.
    """
    name, video_id, data = split_body(body)
    with session.begin():
        base = get_calibration(session, calibration_id=calibration_id)
        if "video_id" not in body:
            video_id = base.video_id
        size = _video_size(session, video_id)
    report = solve(data, video_size=size)
    with write_transaction(session):
        # The version number is taken under the write lock, so two PUTs cannot both get N+1.
        latest = session.scalar(select(func.max(Calibration.version))
                                .where(Calibration.lineage_id == base.lineage_id)) or base.version
        row = _row_from_report(name=(name or base.name).strip()[:200], video_id=video_id, data=data,
                               report=report, lineage_id=base.lineage_id, version=latest + 1)
        session.add(row)
    log.info("calibration %s: version %d of lineage %s", row.id, row.version, row.lineage_id)
    return row


def get_calibration(session: Session, *, calibration_id: str) -> Calibration:
    row = session.get(Calibration, calibration_id) if storage.is_valid_id(calibration_id) else None
    if row is None:
        raise NotFound(f"no calibration {calibration_id!r}")
    return row


def list_calibrations(session: Session, *, video_id: str | None = None, all_versions: bool = False,
                      limit: int | None = 100, offset: int = 0) -> Sequence[Calibration]:
    """Newest first; by default only the latest version of each lineage (``limit`` None: all)."""
    stmt = select(Calibration)
    if not all_versions:
        latest = (select(Calibration.lineage_id, func.max(Calibration.version).label("v"))
                  .group_by(Calibration.lineage_id).subquery())
        stmt = stmt.join(latest, (Calibration.lineage_id == latest.c.lineage_id) & (Calibration.version == latest.c.v))
    if video_id is not None:
        stmt = stmt.where(Calibration.video_id == video_id)
    stmt = stmt.order_by(Calibration.created_at.desc(), Calibration.id).limit(limit).offset(offset)
    return session.scalars(stmt).all()


def to_out(row: Calibration) -> dict[str, Any]:
    """The API shape of a stored calibration version."""
    return {
        "id": row.id, "lineage_id": row.lineage_id, "name": row.name, "version": row.version,
        "video_id": row.video_id, "reprojection_error_px": row.reprojection_error_px,
        "points": list(row.point_errors), "camera_position_m": list(row.camera_position),
        "warnings": list(row.warnings), "created_at": row.created_at,
    }
