"""Job, batch and shot use cases. Every job state change goes through ``app.queue`` (docs/architecture.md, rule 4)."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import queue, storage
from app.config import Settings
from app.db import write_transaction
from app.errors import Conflict, NotFound, Unprocessable
from app.models import Batch, Calibration, Job, JobAttempt, JobState, Shot, Video, new_id
from app.services import csv_export
from worker.pipeline.options import OptionError, config_from_options

log = logging.getLogger(__name__)

MAX_IDEMPOTENCY_KEY_CHARS = 200
#: SQLite's default host-parameter limit is 32766; stay well below it in IN (...) lists.
_IN_CHUNK = 900


def _check_refs(session: Session, video_ids: Iterable[str], calibration_ids: Iterable[str]) -> None:
    """One query per table: every referenced id exists, else 422 naming the first unknown ones."""
    for model, ids, what in ((Video, set(video_ids), "video"), (Calibration, set(calibration_ids), "calibration")):
        found: set[str] = set()
        ordered = sorted(i for i in ids if storage.is_valid_id(i))
        for start in range(0, len(ordered), _IN_CHUNK):
            chunk = ordered[start:start + _IN_CHUNK]
            found.update(session.scalars(select(model.id).where(model.id.in_(chunk))).all())
        missing = sorted(ids - found)
        if missing:
            shown = ", ".join(repr(m) for m in missing[:5])
            more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
            raise Unprocessable(f"unknown {what} id(s): {shown}{more}", missing=missing[:100])


def _check_options(options: Mapping[str, Any], settings: Settings, *, item: int | None = None) -> dict[str, Any]:
    """The options as stored, after the engine's own rules (``worker.pipeline.options``) accepted them:
    a typo or a wrong type is a 422 now, not a failed job later. ``item``: the batch index, named in
    the message."""
    where = "" if item is None else f"items[{item}]: "
    extra: dict[str, Any] = {} if item is None else {"item": item}
    opts = dict(options)
    if "_fault" in opts and not settings.enable_fault_injection:
        raise Unprocessable(f"{where}option '_fault' is for tests only (MONOSHOT_ENABLE_FAULT_INJECTION)",
                            code="bad_option", option="_fault", **extra)
    try:
        config_from_options(opts)
    except OptionError as exc:
        raise Unprocessable(f"{where}{exc}", code=exc.code, option=exc.option, known=exc.known, **extra) from exc
    for option in MODEL_OPTIONS:
        if opts.get(option) is not None:
            opts[option] = _service_model(option, opts[option], settings, where=where, extra=extra)
    return opts


#: Job options that name a model file, and the names each accepts besides a file (pose.open_estimator).
MODEL_OPTIONS: dict[str, tuple[str, ...]] = {"ball_model": (), "pose_model": ("blazepose",), "release_model": ()}


def _service_model(option: str, value: str, settings: Settings, *, where: str, extra: dict[str, Any]) -> str:
    """A model option from an API client -> what the worker opens: a known name as it is, or the
    resolved path of a file inside one of ``settings.model_dirs`` (a bare file name, or a path that
    resolves inside such a folder: no ``..``, no symlink out). Anything else is the same 422 whether
    or not the file exists elsewhere on the server (the service is no oracle for its file system);
    the CLI, run by the machine's own user, takes any path."""
    names = MODEL_OPTIONS[option]
    if value in names:
        return value
    given = Path(value)
    if value and ".." not in given.parts and "\x00" not in value:
        for folder in settings.model_dirs:
            try:
                base = folder.resolve()
                candidate = (given if given.is_absolute() else base / given).resolve()
                if candidate.is_relative_to(base) and candidate.is_file():
                    return str(candidate)
            except (OSError, ValueError, RuntimeError):
                continue
    known = " or ".join(repr(n) for n in names)
    allowed = (known + " or " if known else "") + "the name of a model file in the service's models folder"
    shown = value if len(value) <= 40 else value[:37] + "..."
    raise Unprocessable(f"{where}option '{option}' must be {allowed} (MONOSHOT_MODELS_DIR), not {shown!r}",
                        code="bad_option", option=option, known=list(names), **extra)


def submit_job(session: Session, *, video_id: str, calibration_id: str, options: Mapping[str, Any],
               settings: Settings, idempotency_key: str | None = None) -> Job:
    """Queue one job. The same Idempotency-Key returns the same job, unchanged (docs/reliability.md, Q9).

    Raises:
        Unprocessable: unknown video/calibration, a bad key, an option the engine refuses (unknown,
            wrong type, out of range; the body names it in ``option`` with the ``known`` ones), a model
            option that is no known name or file of the models folder, or test-only options.
        Conflict: the Idempotency-Key was used for a different request.
    """
    if idempotency_key is not None and not (0 < len(idempotency_key) <= MAX_IDEMPOTENCY_KEY_CHARS):
        raise Unprocessable(f"Idempotency-Key must be 1..{MAX_IDEMPOTENCY_KEY_CHARS} characters")
    opts = _check_options(options, settings)
    with write_transaction(session):
        _check_refs(session, [video_id], [calibration_id])
        job = queue.enqueue(session, video_id=video_id, calibration_id=calibration_id, options=opts,
                            idempotency_key=idempotency_key, max_attempts=settings.max_attempts)
        if idempotency_key is not None and (job.video_id, job.calibration_id, dict(job.options or {})) != (
                video_id, calibration_id, opts):
            raise Conflict("this Idempotency-Key was already used for a different job request")
    return job


def submit_batch(session: Session, *, items: Sequence[Mapping[str, Any]], settings: Settings) -> tuple[Batch, list[str]]:
    """Queue many jobs in one transaction: ids validated with one query per table, one bulk insert.

    All or nothing, as for unknown ids: one item with a bad option is a 422 naming it (``item``, its
    index) and nothing is queued."""
    rows = []
    # The items of a batch mostly share their options: check each set once (model paths resolved).
    accepted: dict[str, dict[str, Any]] = {}
    for n, it in enumerate(items):
        options = dict(it.get("options") or {})
        key = json.dumps(options, sort_keys=True, default=repr)
        if key not in accepted:
            accepted[key] = _check_options(options, settings, item=n)
        options = dict(accepted[key])
        rows.append({"video_id": it["video_id"], "calibration_id": it["calibration_id"], "options": options})
    with write_transaction(session):
        _check_refs(session, (r["video_id"] for r in rows), (r["calibration_id"] for r in rows))
        batch = Batch(id=new_id(), item_count=len(rows))
        session.add(batch)
        session.flush()
        job_ids = queue.enqueue_many(session, rows, batch_id=batch.id, max_attempts=settings.max_attempts)
    log.info("batch %s: %d jobs queued", batch.id, len(job_ids))
    return batch, job_ids


def get_job(session: Session, *, job_id: str) -> Job:
    job = session.get(Job, job_id) if storage.is_valid_id(job_id) else None
    if job is None:
        raise NotFound(f"no job {job_id!r}")
    return job


def job_status(session: Session, *, job_id: str) -> Job:
    """``get_job`` without the bulky ``result`` column: what a status poll reads (docs/reliability.md, L1).
    Reading ``result`` from the row afterwards loads it (on an open session only)."""
    from sqlalchemy.orm import defer

    job = session.get(Job, job_id, options=[defer(Job.result)]) if storage.is_valid_id(job_id) else None
    if job is None:
        raise NotFound(f"no job {job_id!r}")
    return job


def job_attempts(session: Session, *, job_id: str) -> Sequence[JobAttempt]:
    return session.scalars(select(JobAttempt).where(JobAttempt.job_id == job_id).order_by(JobAttempt.number)).all()


def list_jobs(session: Session, *, state: JobState | None = None, video_id: str | None = None,
              batch_id: str | None = None, limit: int = 100, offset: int = 0) -> Sequence[Job]:
    """Newest first. The bulky ``result`` column is not loaded."""
    from sqlalchemy.orm import defer

    stmt = select(Job).options(defer(Job.result))
    if state is not None:
        stmt = stmt.where(Job.state == state)
    if video_id is not None:
        stmt = stmt.where(Job.video_id == video_id)
    if batch_id is not None:
        stmt = stmt.where(Job.batch_id == batch_id)
    return session.scalars(stmt.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset)).all()


def cancel_job(session: Session, *, job_id: str) -> Job:
    """Cancel (queued: at once; running: its worker stops at the next heartbeat)."""
    with write_transaction(session):
        get_job(session, job_id=job_id)
        queue.cancel(session, job_id)
    session.expire_all()
    return get_job(session, job_id=job_id)


def retry_job(session: Session, *, job_id: str) -> Job:
    """Queue a failed, dead or cancelled job again."""
    with write_transaction(session):
        get_job(session, job_id=job_id)
        queue.retry(session, job_id)
    session.expire_all()
    return get_job(session, job_id=job_id)


def job_result(session: Session, *, job_id: str) -> dict[str, Any]:
    """The ``monoshot.result/1`` document of a succeeded job (409 while it has none)."""
    job = get_job(session, job_id=job_id)
    if job.state != JobState.SUCCEEDED or job.result is None:
        raise Conflict(f"job {job_id} is {job.state.value}; a result exists once it has succeeded",
                       state=job.state.value)
    return dict(job.result)


def get_batch(session: Session, *, batch_id: str) -> dict[str, Any]:
    """The batch with a count of its jobs per state (one GROUP BY)."""
    batch = session.get(Batch, batch_id) if storage.is_valid_id(batch_id) else None
    if batch is None:
        raise NotFound(f"no batch {batch_id!r}")
    counts = {s.value: 0 for s in JobState}
    for state, n in session.execute(select(Job.state, func.count()).where(Job.batch_id == batch.id)
                                    .group_by(Job.state)).all():
        counts[JobState(state).value] = int(n)
    job_ids = list(session.scalars(select(Job.id).where(Job.batch_id == batch.id)
                                   .order_by(Job.created_at, Job.id)).all())
    terminal = sum(counts[s.value] for s in JobState if s.terminal)
    return {"id": batch.id, "created_at": batch.created_at, "item_count": batch.item_count, "counts": counts,
            "done": terminal == len(job_ids), "job_ids": job_ids}


# --------------------------------------------------------------------------------------------------
# Shots
# --------------------------------------------------------------------------------------------------

def _latest_shots():  # type: ignore[no-untyped-def]
    # The newest version of each (job, index): a coach's refit supersedes the engine's row.
    latest = (select(Shot.job_id, Shot.index, func.max(Shot.version).label("v"))
              .group_by(Shot.job_id, Shot.index).subquery())
    return select(Shot).join(latest, (Shot.job_id == latest.c.job_id) & (Shot.index == latest.c.index)
                             & (Shot.version == latest.c.v))


def list_shots(session: Session, *, job_id: str | None = None, video_id: str | None = None,
               calibration_id: str | None = None, player: str | None = None, include_excluded: bool = True,
               limit: int = 1000, offset: int = 0) -> Sequence[Shot]:
    """Shots across jobs (newest version of each), ordered by video, job and index."""
    stmt = _latest_shots()
    if job_id is not None:
        stmt = stmt.where(Shot.job_id == job_id)
    if video_id is not None:
        stmt = stmt.where(Shot.video_id == video_id)
    if calibration_id is not None:
        stmt = stmt.where(Shot.calibration_id == calibration_id)
    if player is not None:
        stmt = stmt.join(Video, Video.id == Shot.video_id).where(Video.player == player)
    if not include_excluded:
        stmt = stmt.where(Shot.excluded.is_(False))
    stmt = stmt.order_by(Shot.created_at, Shot.job_id, Shot.index).limit(limit).offset(offset)
    return session.scalars(stmt).all()


CSV_COLUMNS = (
    "shot_index", "version", "release_frame", "release_time_s", "release_x_m", "release_y_m", "release_z_m",
    "release_height_m", "speed_mps", "speed_unc_mps", "elevation_deg", "elevation_unc_deg", "azimuth_deg",
    "azimuth_unc_deg", "entry_angle_deg", "apex_height_m", "rmse_px", "method", "excluded",
    "outcome", "outcome_kind", "rim_depth_m", "rim_left_right_m",
)
#: columns read from the shot's entry in the job's result document, not from the shots table
_FROM_RESULT = {"outcome", "outcome_kind", "rim_depth_m", "rim_left_right_m"}


def shots_csv(session: Session, *, job_id: str) -> str:
    """One row per shot of a job (release time, position, height, speed, angles, uncertainties)."""
    job = get_job(session, job_id=job_id)
    if job.state != JobState.SUCCEEDED:
        raise Conflict(f"job {job_id} is {job.state.value}; shots exist once it has succeeded", state=job.state.value)
    # make or miss and the rim-plane figures come from the result document (by shot index: a
    # coach's re-fit keeps the outcome the video showed)
    by_index = {d.get("index", k): d for k, d in enumerate((job.result or {}).get("shots") or []) if isinstance(d, dict)}
    rows = []
    for shot in list_shots(session, job_id=job.id):
        values = {c: getattr(shot, c) for c in CSV_COLUMNS if c != "shot_index" and c not in _FROM_RESULT}
        values["shot_index"] = shot.index
        doc = by_index.get(shot.index) or {}
        oc, rim = doc.get("outcome") or {}, doc.get("rim") or {}
        values.update(outcome=oc.get("result"), outcome_kind=oc.get("kind"), rim_depth_m=rim.get("depth_m"),
                      rim_left_right_m=rim.get("left_right_m"))
        rows.append(values)
    return csv_export.csv_text(CSV_COLUMNS, rows, lineterminator="\n")


def latest_jobs_by_video(session: Session, video_ids: Sequence[str]) -> dict[str, Job]:
    """The newest job of each of these videos (videos without one are absent); ``result`` not loaded."""
    from sqlalchemy.orm import defer

    out: dict[str, Job] = {}
    ids = list(video_ids)
    for start in range(0, len(ids), _IN_CHUNK):
        rows = session.scalars(select(Job).options(defer(Job.result))
                               .where(Job.video_id.in_(ids[start:start + _IN_CHUNK]))
                               .order_by(Job.created_at.desc())).all()
        for j in rows:
            out.setdefault(j.video_id, j)
    return out


def latest_succeeded_job(session: Session, *, video_id: str) -> Job | None:
    """The video's most recently finished succeeded job, if any."""
    return session.scalars(select(Job).where(Job.video_id == video_id, Job.state == JobState.SUCCEEDED)
                           .order_by(Job.finished_at.desc())).first()
