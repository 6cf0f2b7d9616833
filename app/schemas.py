"""Request and response bodies of the REST API (pydantic v2). Field names are part of the contract."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.models import JobState


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class VideoOut(_Out):
    """A stored video. ``original_name`` is the sanitised client filename (metadata only)."""

    id: str
    original_name: str
    sha256: str
    size_bytes: int
    fps: float
    fps_num: int
    fps_den: int
    frame_count: int
    width: int
    height: int
    duration_s: float
    codec: str
    player: str | None
    session_date: dt.date | None
    notes: str
    created_at: dt.datetime


class VideoTagsIn(BaseModel):
    """Tags a coach sets; omitted fields are left alone, ``null`` clears. ``original_name`` renames the
    clip (its display name; sanitised like an upload's file name, never ``null`` or blank)."""

    model_config = ConfigDict(extra="forbid")

    original_name: str | None = Field(default=None, min_length=1, max_length=1000)
    player: str | None = Field(default=None, max_length=200)
    session_date: dt.date | None = None
    notes: str | None = Field(default=None, max_length=10_000)


class PointErrorOut(BaseModel):
    name: str
    error_px: float | None


class CalibrationOut(_Out):
    """One calibration version and its solve report."""

    id: str
    lineage_id: str
    name: str
    version: int
    video_id: str | None
    reprojection_error_px: float
    points: list[PointErrorOut]
    camera_position_m: list[float]
    warnings: list[str]
    created_at: dt.datetime


class CalibrationDetailOut(CalibrationOut):
    """A calibration version with the engine calibration JSON it was solved from."""

    data: dict[str, Any]


class SolveOut(BaseModel):
    """A solve without saving (the calibration editor re-solves on every click)."""

    reprojection_error_px: float
    points: list[PointErrorOut]
    camera_position_m: list[float]
    warnings: list[str]
    report: dict[str, Any] = Field(default_factory=dict, description="the engine's full report")
    overlay: dict[str, Any] | None = Field(default=None, description="projected court geometry in pixels")


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    video_id: str = Field(min_length=1, max_length=64)
    calibration_id: str = Field(min_length=1, max_length=64)
    options: dict[str, Any] = Field(default_factory=dict)


class JobCreatedOut(BaseModel):
    id: str
    state: JobState


class JobOut(_Out):
    id: str
    state: JobState
    progress: float
    stage: str
    attempts: int
    max_attempts: int
    error: str | None
    error_code: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    video_id: str
    calibration_id: str
    batch_id: str | None
    options: dict[str, Any]


class AttemptOut(_Out):
    number: int
    worker_id: str | None
    started_at: dt.datetime
    finished_at: dt.datetime | None
    outcome: str | None
    error: str | None
    error_code: str | None
    exit_signal: int | None


class JobDetailOut(JobOut):
    attempt_log: list[AttemptOut] = Field(default_factory=list, description="every attempt, oldest first")


class BatchIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    items: list[JobIn] = Field(min_length=1, max_length=5000)


class BatchCreatedOut(BaseModel):
    id: str
    job_ids: list[str]


class BatchOut(BaseModel):
    id: str
    created_at: dt.datetime
    item_count: int
    counts: dict[str, int] = Field(description="jobs per state (every state present, zeros included)")
    done: bool = Field(description="every job is in a terminal state")
    job_ids: list[str]


class ShotOut(_Out):
    id: str
    job_id: str
    video_id: str
    calibration_id: str
    index: int
    version: int
    parent_id: str | None
    release_frame: int | None
    release_time_s: float | None
    release_x_m: float | None
    release_y_m: float | None
    release_z_m: float | None
    release_height_m: float | None
    speed_mps: float | None
    elevation_deg: float | None
    azimuth_deg: float | None
    speed_unc_mps: float | None
    elevation_unc_deg: float | None
    azimuth_unc_deg: float | None
    entry_angle_deg: float | None
    apex_height_m: float | None
    rmse_px: float | None
    method: str
    excluded: bool
    created_at: dt.datetime


class HealthOut(BaseModel):
    status: str


class ReadyOut(BaseModel):
    status: str
    database: str
    revision: str | None
    head: str | None
