"""The coach's pages (server-rendered Jinja2) and the page-specific JSON endpoints under ``/ui-api``.

Pages (URLs fixed by the UI issue):

- ``/`` library: uploads (XMLHttpRequest with progress), analysis progress, calibrations, tags;
- ``/calibrations/new?video_id=ID`` and ``/calibrations/{id}``: the calibration editor;
- ``/jobs/{id}``: the shot review;
- ``/sessions`` and ``/sessions/{player_or_date}``: session summaries.

The pages call the REST API (``/api/...``) for what it offers and ``/ui-api/...`` below for what only
the pages need: a live calibration solve with the projected overlay, the review data with the
trajectory projected server-side, a coach's refit, tags, and the session CSV.

This module only routes and renders: every read and write goes through ``app.services`` with the
API's dependencies (``app.api.deps``), and errors are the API's problem documents (``app.errors``).

Security: templates autoescape (``.html``); user data reaches scripts only through ``|tojson`` inside
``<script type="application/json">``; the app sets a CSP without inline scripts (app/factory.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import SessionDep, SettingsDep, cookie_token_ok, require_token, require_token_or_cookie
from app.errors import NotFound, Unprocessable
from app.models import Calibration, Video
from app.services import calibrations, jobs, sessions, shots, videos, views
from web import court_templates

WEB_DIR = Path(__file__).resolve().parent
templates = Jinja2Templates(directory=str(WEB_DIR / "templates"))

router = APIRouter(include_in_schema=False)
ui_api = APIRouter(prefix="/ui-api", dependencies=[Depends(require_token)])

#: Clips the library lists (newest first), and the clips the editor offers without one.
LIBRARY_CLIPS = 500
EDITOR_CLIPS = 50


def _page(request: Request, name: str, context: dict[str, Any], status: int = 200) -> HTMLResponse:
    if not cookie_token_ok(request):
        # Never render data without the token; the login page stores it (no data on it).
        return templates.TemplateResponse(request, "login.html", {"title": "Sign in"}, status_code=401)
    return templates.TemplateResponse(request, name, context, status_code=status)


def _not_found_page(request: Request, what: str) -> HTMLResponse:
    return _page(request, "not_found.html", {"title": "Not found", "what": what}, status=404)


# --------------------------------------------------------------------------------------------------
# pages


@router.get("/", response_class=HTMLResponse)
def library_page(request: Request, session: SessionDep) -> HTMLResponse:
    """The library: clips, their latest job, uploads, calibrations, tags."""
    clips = videos.list_videos(session, limit=LIBRARY_CLIPS)
    latest = jobs.latest_jobs_by_video(session, [v.id for v in clips])
    outcomes = views.outcomes(session, list(latest.values()))
    job_views = {v.id: {**views.job(latest[v.id], v), "outcome": outcomes.get(latest[v.id].id)}
                 for v in clips if v.id in latest}
    rows = [{"video": views.video(v), "job": job_views.get(v.id)} for v in clips]
    cal_list = [views.calibration_brief(c) for c in calibrations.list_calibrations(session, limit=None)]
    return _page(request, "library.html", {
        "title": "Library", "rows": rows, "calibrations": cal_list,
        "page_data": {"calibrations": cal_list, "videos": [r["video"] for r in rows], "jobs": job_views,
                      "library_clips": LIBRARY_CLIPS},
    })


def _editor(request: Request, session: SessionDep, video: Video | None, calibration: Calibration | None
            ) -> HTMLResponse:
    data = {
        "video": views.video(video) if video else None,
        "calibration": views.calibration(calibration) if calibration else None,
        "templates": court_templates.templates_json(),
        "presets": calibrations.lens_presets_for(video.width if video else None, video.height if video else None),
    }
    title = f"Calibration {calibration.name}" if calibration else "New calibration"
    context: dict[str, Any] = {"title": title, "video": video, "calibration": calibration, "page_data": data}
    if video is None:
        # Nothing to click on: offer the clips to calibrate on and the saved calibrations instead.
        context["clips"] = videos.list_videos(session, limit=EDITOR_CLIPS)
        context["saved"] = calibrations.list_calibrations(session, limit=None)
    return _page(request, "calibration.html", context)


@router.get("/calibrations/new", response_class=HTMLResponse)
def new_calibration_page(request: Request, session: SessionDep, video_id: str | None = None) -> HTMLResponse:
    """Calibration editor for a new calibration, on a frame of ``video_id``."""
    video = videos.find_video(session, video_id=video_id) if video_id else None
    if video_id and video is None:
        return _not_found_page(request, "video")
    return _editor(request, session, video, None)


@router.get("/calibrations/{calibration_id}", response_class=HTMLResponse)
def calibration_page(request: Request, session: SessionDep, calibration_id: str,
                     video_id: str | None = None) -> HTMLResponse:
    """Calibration editor on an existing calibration (saving creates a new version)."""
    try:
        cal = calibrations.get_calibration(session, calibration_id=calibration_id)
    except NotFound:
        return _not_found_page(request, "calibration")
    vid = video_id or cal.video_id
    video = videos.find_video(session, video_id=vid) if vid else None
    return _editor(request, session, video, cal)


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(request: Request, session: SessionDep, job_id: str) -> HTMLResponse:
    """Shot review of one job."""
    try:
        job, video, cal = shots.job_with_refs(session, job_id=job_id)
    except NotFound:
        return _not_found_page(request, "job")
    return _page(request, "review.html", {
        "title": f"Review {video.original_name if video else job.id}", "job": job, "video": video,
        "calibration": cal, "page_data": {"job_id": job.id, "video": views.video(video) if video else None,
                                           "calibration_id": cal.id if cal else None},
    })


@router.get("/favicon.ico", include_in_schema=False)
def favicon() -> FileResponse:
    """The icon (the pages link ``/static/favicon.svg``; this answers browsers and tools that ask here)."""
    return FileResponse(WEB_DIR / "static" / "favicon.svg", media_type="image/svg+xml",
                        headers={"Cache-Control": "public, max-age=86400"})


@router.get("/sessions", response_class=HTMLResponse)
def sessions_index(request: Request, session: SessionDep) -> HTMLResponse:
    """Players and days that have clips."""
    players, days = sessions.index(session)
    return _page(request, "sessions.html", {"title": "Sessions", "players": players, "days": days})


@router.get("/sessions/{key:path}", response_class=HTMLResponse)
def session_page(request: Request, session: SessionDep, settings: SettingsDep, key: str) -> HTMLResponse:
    """All shots of a player (``/sessions/NAME``) or of a day (``/sessions/YYYY-MM-DD``)."""
    shot_list = sessions.session_shots(session, key=key, settings=settings)
    kind, _ = sessions.session_filter(key)
    return _page(request, "session.html", {
        "title": f"Session {key}", "key": key, "kind": kind, "shots": shot_list,
        "stats": sessions.session_stats(shot_list), "page_data": {"key": key, "shots": shot_list},
    })


# --------------------------------------------------------------------------------------------------
# /ui-api


class SolveRequest(BaseModel):
    """The engine's calibration JSON plus the template used for the overlay."""

    image_size: list[int] = Field(min_length=2, max_length=2)
    intrinsics: dict[str, Any]
    points: list[dict[str, Any]]
    handedness: str = "right"
    template_id: str | None = None


@ui_api.post("/calibrations/solve")
def solve(body: SolveRequest) -> JSONResponse:
    """Solve a calibration being edited; per-point errors, RMS, warnings and the overlay in pixels.

    Returns 200 ``{"ok": true, ...}`` or 422 ``{"ok": false, "error": message}`` for a calibration the
    engine refuses (too few points, collinear, left-handed, ...): the editor shows the message.
    """
    tmpl = court_templates.TEMPLATES.get(body.template_id or "")
    try:
        rep = calibrations.solve_for_editor(
            body.model_dump(exclude={"template_id"}), lines=list(tmpl.lines) if tmpl else [],
            **({"rim_radius_m": tmpl.rim_radius_m} if tmpl else {}))
    except Unprocessable as exc:
        return JSONResponse({"ok": False, "error": exc.detail, "code": exc.extra.get("code")}, status_code=422)
    return JSONResponse(rep)


class GyroflowRequest(BaseModel):
    profile: dict[str, Any]
    width: int | None = None
    height: int | None = None


@ui_api.post("/lens/gyroflow")
def gyroflow(body: GyroflowRequest) -> JSONResponse:
    """Convert a Gyroflow lens profile to the engine's intrinsics, scaled to the video size."""
    return JSONResponse(calibrations.lens_from_gyroflow(body.profile, width=body.width, height=body.height))


@ui_api.get("/jobs/{job_id}/review")
def review_data(session: SessionDep, settings: SettingsDep, job_id: str) -> JSONResponse:
    """The review page's data: job, video, every shot with its versions, overlays projected to pixels."""
    return JSONResponse(shots.review(session, job_id=job_id, settings=settings))


@ui_api.get("/jobs/{job_id}")
def job_status(session: SessionDep, job_id: str) -> JSONResponse:
    """The job as the pages show it: state, progress, the error naming the clip (not the stored file),
    and once it succeeded its ``outcome`` (shot count; without a shot, why: ``views.outcome``)."""
    job, video, _cal = shots.job_with_refs(session, job_id=job_id)
    out = views.job(job, video)
    out["outcome"] = views.outcomes(session, [job]).get(job.id)
    return JSONResponse(out)


class RefitRequest(BaseModel):
    """A coach's correction of one shot version."""

    version: int | None = None
    release_frame: int | None = None
    excluded_frames: list[int] = Field(default_factory=list)


@ui_api.post("/jobs/{job_id}/shots/{index}/refit")
def refit(session: SessionDep, settings: SettingsDep, job_id: str, index: int, body: RefitRequest) -> JSONResponse:
    """Re-fit a shot with a moved release frame and/or excluded detections: a NEW version is stored."""
    row = shots.refit(session, job_id=job_id, index=index, settings=settings, version=body.version,
                      release_frame=body.release_frame, excluded_frames=body.excluded_frames)
    return JSONResponse({"shot_id": row.id, "version": row.version, "parent_id": row.parent_id,
                         "speed_mps": row.speed_mps, "elevation_deg": row.elevation_deg,
                         "azimuth_deg": row.azimuth_deg}, status_code=201)


class BallClick(BaseModel):
    """The ball's centre as the coach clicked it in one frame (pixels of the clip), its radius when dragged."""

    model_config = ConfigDict(allow_inf_nan=False)

    frame: int = Field(ge=0)
    u: float = Field(ge=-1e5, le=1e5)
    v: float = Field(ge=-1e5, le=1e5)
    radius_px: float | None = Field(default=None, gt=0, le=1e4)


class ManualShotRequest(BaseModel):
    """A shot fitted by hand: the clicked ball centres and the release frame (default the first click)."""

    clicks: list[BallClick] = Field(min_length=shots.MIN_CLICKS, max_length=2000)
    release_frame: int | None = Field(default=None, ge=0)


@ui_api.post("/jobs/{job_id}/shots/manual")
def manual_shot(session: SessionDep, settings: SettingsDep, job_id: str, body: ManualShotRequest) -> JSONResponse:
    """Fit a shot from the ball centres the coach clicked (a new shot, version 1; ``shots.fit_by_hand``)."""
    row = shots.fit_by_hand(session, job_id=job_id, settings=settings,
                            clicks=[c.model_dump() for c in body.clicks], release_frame=body.release_frame)
    return JSONResponse({"shot_id": row.id, "index": row.index, "version": row.version,
                         "release_frame": row.release_frame, "speed_mps": row.speed_mps,
                         "elevation_deg": row.elevation_deg, "azimuth_deg": row.azimuth_deg}, status_code=201)


class TagsRequest(BaseModel):
    """A coach's tags for a clip. Empty strings clear a tag."""

    player: str | None = Field(default=None, max_length=200)
    session_date: str | None = None
    notes: str | None = Field(default=None, max_length=10_000)


@ui_api.post("/videos/{video_id}/tags")
def set_tags(session: SessionDep, video_id: str, body: TagsRequest) -> JSONResponse:
    """Set player, session date and notes of a clip."""
    video = videos.set_tags(session, video_id=video_id, player=body.player, session_date=body.session_date,
                            notes=body.notes)
    return JSONResponse(views.video(video))


@ui_api.post("/shots/{shot_id}/excluded")
def set_shot_excluded(session: SessionDep, shot_id: str, excluded: bool = True) -> JSONResponse:
    """Leave a shot out of session summaries (or put it back)."""
    row = shots.set_excluded(session, shot_id=shot_id, excluded=excluded)
    return JSONResponse({"shot_id": row.id, "excluded": row.excluded})


@router.get("/ui-api/sessions/{key:path}.csv", dependencies=[Depends(require_token_or_cookie)])
def session_csv(session: SessionDep, settings: SettingsDep, key: str) -> Response:
    """The session's shots as CSV (one row per shot, latest version; SI units in the column names).

    A plain link downloads it, so besides the bearer header the token cookie is accepted here.
    """
    text, filename = sessions.session_csv(session, key=key, settings=settings)
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


router.include_router(ui_api)
