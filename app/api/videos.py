"""Video routes: streamed upload, list, one, rename and tags, frame JPEGs, delete.

Database work goes through ``Db.run`` (app/api/deps.py): one short-lived session per request.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from pydantic import TypeAdapter
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from app import storage
from app.api.deps import DbDep, SettingsDep
from app.errors import problem
from app.schemas import VideoOut, VideoTagsIn
from app.services import videos as svc

router = APIRouter(tags=["videos"])
_VIDEOS = TypeAdapter(list[VideoOut])

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object", "required": ["file"],
            "properties": {"file": {"type": "string", "format": "binary"}},
        }}},
    }
}


@router.post(
    "/videos",
    status_code=201,
    response_model=VideoOut,
    openapi_extra=_UPLOAD_BODY,
    responses={200: {"description": "the same bytes were uploaded before: the existing video", "model": VideoOut},
               413: {"description": "over MONOSHOT_MAX_UPLOAD_BYTES"}, 415: {"description": "not a video container"},
               422: {"description": "not decodable or over the limits"}, 507: {"description": "disk full"}},
)
async def upload_video(request: Request, settings: SettingsDep) -> Response:
    """Upload a video as multipart field ``file``; streamed to disk, never held in memory.

    201 with the new video, or 200 with the existing one when the same bytes (SHA-256) were stored before.
    """
    # The declared size is judged before a single body byte is read (OWASP; docs/reliability.md, U1).
    if storage.content_length_exceeds(request.headers.get("content-length"), settings):
        err = storage.too_large_error(settings)
        return problem(413, err.detail, slug=err.slug, headers={"Connection": "close"}, **err.extra)
    try:
        outcome = await svc.upload_video(
            stream=request.stream(), content_type=request.headers.get("content-type"),
            settings=settings, session_factory=request.app.state.session_factory,
        )
    except ClientDisconnect:
        # The partial file is already gone (storage removes it on any error); nobody is listening.
        return Response(status_code=400)
    body = VideoOut.model_validate(outcome.video).model_dump(mode="json")
    return JSONResponse(body, status_code=201 if outcome.created else 200,
                        headers={"Location": f"/api/videos/{outcome.video.id}"})


@router.get("/videos", response_model=list[VideoOut])
async def list_videos(db: DbDep, player: str | None = None,
                      limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                      offset: Annotated[int, Query(ge=0)] = 0) -> Response:
    """Videos, newest first."""

    def work(session: Session) -> Response:
        rows = svc.list_videos(session, player=player, limit=limit, offset=offset)
        return Response(_VIDEOS.dump_json([VideoOut.model_validate(v) for v in rows]), media_type="application/json")

    return await db.run(work)


@router.get("/videos/{video_id}", response_model=VideoOut)
async def get_video(video_id: str, db: DbDep) -> VideoOut:
    return await db.run(lambda session: VideoOut.model_validate(svc.get_video(session, video_id=video_id)))


@router.patch("/videos/{video_id}", response_model=VideoOut)
async def patch_video(video_id: str, tags: VideoTagsIn, db: DbDep) -> VideoOut:
    """Rename (``original_name``) or set the coach's tags: ``player``, ``session_date`` (YYYY-MM-DD), ``notes``."""
    changes = tags.model_dump(exclude_unset=True)
    return await db.run(lambda session: VideoOut.model_validate(
        svc.update_tags(session, video_id=video_id, changes=changes)))


@router.delete("/videos/{video_id}", status_code=204)
async def delete_video(video_id: str, db: DbDep, settings: SettingsDep) -> Response:
    """Delete a video with its jobs, shots and cached frames (409 while a job on it is queued or running)."""
    await db.run(lambda session: svc.delete_video(session, video_id=video_id, settings=settings))
    return Response(status_code=204)


@router.get("/videos/{video_id}/frames/{n}.jpg", response_class=FileResponse,
            responses={200: {"content": {"image/jpeg": {}}}, 404: {"description": "no such frame"}})
async def get_frame(video_id: str, n: Annotated[int, Path(ge=0, le=10_000_000)], db: DbDep,
                    settings: SettingsDep) -> FileResponse:
    """Frame ``n`` (0-based) as JPEG, decoded frame-accurately and cached on disk."""
    # The row is read on a session of its own; the decode (slow) runs after it is closed, in the
    # default thread pool, so a page asking for many frames holds no database connection.
    video = await db.run(lambda session: svc.frame_source(session, video_id=video_id, index=n, settings=settings))
    path = await run_in_threadpool(svc.render_frame, video, index=n, settings=settings)
    # Frames of a stored video never change (a new upload gets a new id).
    return FileResponse(path, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=86400, immutable"})
