"""Job, batch and shot routes (thin: parse -> service -> schema).

Each route is ``async`` and runs its service call through ``Db.run`` (app/api/deps.py): one
short-lived session per request, closed before the answer is serialised and sent.
"""

from __future__ import annotations

from typing import Annotated, TypeVar

from fastapi import APIRouter, Header, Query
from fastapi.responses import JSONResponse, Response
from pydantic import TypeAdapter
from sqlalchemy.orm import Session

from app.api.deps import DbDep, SettingsDep
from app.models import JobState
from app.schemas import (
    BatchCreatedOut,
    BatchIn,
    BatchOut,
    JobCreatedOut,
    JobDetailOut,
    JobIn,
    JobOut,
    ShotOut,
)
from app.services import jobs as svc

router = APIRouter(tags=["jobs"])
T = TypeVar("T")

_JOBS = TypeAdapter(list[JobOut])
_SHOTS = TypeAdapter(list[ShotOut])


def json_list(adapter: TypeAdapter[T], items: T) -> Response:
    """A JSON array answer serialised in the calling worker thread (long lists off the event loop)."""
    return Response(adapter.dump_json(items), media_type="application/json")


@router.post("/jobs", status_code=202, response_model=JobCreatedOut)
async def create_job(body: JobIn, db: DbDep, settings: SettingsDep,
                     idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None) -> JSONResponse:
    """Queue an analysis. A retried request with the same ``Idempotency-Key`` returns the same job."""

    def work(session: Session) -> tuple[str, str]:
        job = svc.submit_job(session, video_id=body.video_id, calibration_id=body.calibration_id,
                             options=body.options, settings=settings, idempotency_key=idempotency_key)
        return job.id, job.state.value

    job_id, state = await db.run(work)
    return JSONResponse({"id": job_id, "state": state}, status_code=202, headers={"Location": f"/api/jobs/{job_id}"})


@router.get("/jobs", response_model=list[JobOut])
async def list_jobs(db: DbDep, state: JobState | None = None, video_id: str | None = None,
                    batch_id: str | None = None, limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                    offset: Annotated[int, Query(ge=0)] = 0) -> Response:
    """Jobs, newest first, filtered by state, video or batch."""

    def work(session: Session) -> Response:
        rows = svc.list_jobs(session, state=state, video_id=video_id, batch_id=batch_id, limit=limit, offset=offset)
        return json_list(_JOBS, [JobOut.model_validate(j) for j in rows])

    return await db.run(work)


@router.get("/jobs/{job_id}", response_model=JobDetailOut)
async def get_job(job_id: str, db: DbDep) -> JobDetailOut:
    """State, progress (0..1) and stage, attempts, error; with every attempt in ``attempt_log``."""

    def work(session: Session) -> JobDetailOut:
        job = svc.job_status(session, job_id=job_id)
        out = JobOut.model_validate(job).model_dump()
        out["attempt_log"] = list(svc.job_attempts(session, job_id=job.id))
        return JobDetailOut.model_validate(out)

    return await db.run(work)


@router.post("/jobs/{job_id}/cancel", response_model=JobOut)
async def cancel_job(job_id: str, db: DbDep) -> JobOut:
    """Cancel: queued jobs at once; running ones when their worker next heartbeats (409 once finished)."""
    return await db.run(lambda session: JobOut.model_validate(svc.cancel_job(session, job_id=job_id)))


@router.post("/jobs/{job_id}/retry", response_model=JobOut)
async def retry_job(job_id: str, db: DbDep) -> JobOut:
    """Queue a failed, dead or cancelled job again with a fresh attempt budget."""
    return await db.run(lambda session: JobOut.model_validate(svc.retry_job(session, job_id=job_id)))


@router.get("/jobs/{job_id}/result", responses={409: {"description": "the job has not succeeded"}})
async def job_result(job_id: str, db: DbDep) -> Response:
    """The engine's ``monoshot.result/1`` document."""
    # Rendered in the worker thread: a result document can be large.
    return await db.run(lambda session: JSONResponse(svc.job_result(session, job_id=job_id)))


@router.get("/jobs/{job_id}/shots.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}})
async def job_shots_csv(job_id: str, db: DbDep) -> Response:
    """One row per shot: release time, position, height, speed, angles and their uncertainties."""
    text = await db.run(lambda session: svc.shots_csv(session, job_id=job_id))
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="shots-{job_id}.csv"'})


@router.get("/shots", response_model=list[ShotOut])
async def list_shots(db: DbDep, video_id: str | None = None, calibration_id: str | None = None,
                     player: str | None = None, job_id: str | None = None,
                     limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
                     offset: Annotated[int, Query(ge=0)] = 0) -> Response:
    """Shots across jobs (newest version of each), filtered by video, calibration, player or job."""

    def work(session: Session) -> Response:
        rows = svc.list_shots(session, video_id=video_id, calibration_id=calibration_id, player=player,
                              job_id=job_id, limit=limit, offset=offset)
        return json_list(_SHOTS, [ShotOut.model_validate(s) for s in rows])

    return await db.run(work)


@router.post("/batches", status_code=202, response_model=BatchCreatedOut)
async def create_batch(body: BatchIn, db: DbDep, settings: SettingsDep) -> JSONResponse:
    """Queue many analyses in one request (one transaction, one bulk insert)."""
    items = [i.model_dump() for i in body.items]

    def work(session: Session) -> tuple[str, list[str]]:
        batch, job_ids = svc.submit_batch(session, items=items, settings=settings)
        return batch.id, job_ids

    batch_id, job_ids = await db.run(work)
    return JSONResponse({"id": batch_id, "job_ids": job_ids}, status_code=202,
                        headers={"Location": f"/api/batches/{batch_id}"})


@router.get("/batches/{batch_id}", response_model=BatchOut)
async def get_batch(batch_id: str, db: DbDep) -> BatchOut:
    """The batch with its job count per state."""
    return await db.run(lambda session: BatchOut.model_validate(svc.get_batch(session, batch_id=batch_id)))
