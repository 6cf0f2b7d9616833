"""Rows as the pages' script data: JSON-ready dicts (ISO dates) of videos, jobs and calibrations.

The pages render these into ``<script type="application/json">`` and the review data; the REST API
has its own pydantic schemas (``app.schemas``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from app.models import Calibration, Job, Video


def iso(value: dt.datetime | dt.date | None) -> str | None:
    return value.isoformat() if value is not None else None


def video(v: Video) -> dict[str, Any]:
    return {"id": v.id, "original_name": v.original_name, "fps": v.fps, "frame_count": v.frame_count,
            "width": v.width, "height": v.height, "duration_s": v.duration_s, "player": v.player,
            "session_date": iso(v.session_date), "notes": v.notes, "created_at": iso(v.created_at)}


def job(j: Job) -> dict[str, Any]:
    return {"id": j.id, "state": str(j.state), "progress": j.progress, "stage": j.stage,
            "video_id": j.video_id, "calibration_id": j.calibration_id, "error": j.error,
            "created_at": iso(j.created_at), "finished_at": iso(j.finished_at)}


def calibration(c: Calibration) -> dict[str, Any]:
    return {"id": c.id, "lineage_id": c.lineage_id, "version": c.version, "name": c.name,
            "video_id": c.video_id, "data": c.data, "reprojection_error_px": c.reprojection_error_px,
            "camera_position_m": c.camera_position, "point_errors": c.point_errors,
            "warnings": c.warnings, "created_at": iso(c.created_at)}


def calibration_brief(c: Calibration) -> dict[str, Any]:
    """The library's and the review's short form: id, name, version, RMS (and the clip it was made on)."""
    return {"id": c.id, "name": c.name, "version": c.version,
            "reprojection_error_px": c.reprojection_error_px, "video_id": c.video_id}
