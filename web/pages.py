"""The coach's pages (server-rendered Jinja2) and the page-specific JSON endpoints under ``/ui-api``.

Pages (URLs fixed by the UI issue):

- ``/`` library: uploads (XMLHttpRequest with progress), analysis progress, calibrations, tags;
- ``/calibrations/new?video_id=ID`` and ``/calibrations/{id}``: the calibration editor;
- ``/jobs/{id}``: the shot review;
- ``/sessions`` and ``/sessions/{player_or_date}``: session summaries.

The pages call the REST API (``/api/...``) for what it offers and ``/ui-api/...`` below for what only
the pages need: a live calibration solve with the projected overlay, the review data with the
trajectory projected server-side, a coach's refit, tags, and the session CSV.

Security: templates autoescape (``.html``); user data reaches scripts only through ``|tojson`` inside
``<script type="application/json">``; the app sets a CSP without inline scripts (app/main.py).
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import logging
import math
import os
import re
import statistics
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.deps import get_session, require_token, token_matches
from app.db import write_transaction
from app.models import Calibration, Job, Shot, Video
from app.services.videos import update_tags
from web import court_templates

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent
templates = Jinja2Templates(directory=str(WEB_DIR / "templates"))

router = APIRouter(include_in_schema=False)
ui_api = APIRouter(prefix="/ui-api", dependencies=[Depends(require_token)])

SessionDep = Annotated[Session, Depends(get_session)]

_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
#: Ball radius used to draw the release marker when no observation gives one (size 7 ball), metres.
_BALL_RADIUS_M = 0.12
#: Segments of the overlay are subdivided to at most this length so distortion bends them, metres.
_MAX_SEGMENT_M = 0.2
#: Overlay points whose normalised image radius exceeds the image corners' by this factor are dropped:
#: a distortion polynomial evaluated far outside the field of view can fold them back into the image.
_FOV_MARGIN = 1.25
_RIM_NAME = re.compile(r"\b(rim|hoop|basket)\b", re.IGNORECASE)


def _problem(status: int, detail: str) -> JSONResponse:
    titles = {400: "Bad Request", 401: "Unauthorized", 404: "Not Found", 409: "Conflict", 422: "Unprocessable Content",
              501: "Not Implemented"}
    return JSONResponse({"type": "about:blank", "title": titles.get(status, "Error"), "status": status,
                         "detail": detail}, status_code=status, media_type="application/problem+json")


TOKEN_COOKIE = "monoshot_token"


def _cookie_ok(request: Request) -> bool:
    """True when no API token is configured, or the request carries it in the ``monoshot_token`` cookie.

    The pages' own API calls send the token as a bearer header (from localStorage); the cookie only
    lets the browser's plain navigations (pages, CSV download) through. It is SameSite=Strict, so
    another site cannot make the browser send it.
    """
    token = request.app.state.settings.api_token
    if token is None:
        return True
    given = request.cookies.get(TOKEN_COOKIE, "")
    return token_matches(f"Bearer {given}", token) if given else False


def _page(request: Request, name: str, context: dict[str, Any], status: int = 200) -> HTMLResponse:
    if not _cookie_ok(request):
        # Never render data without the token; the login page stores it (no data on it).
        return templates.TemplateResponse(request, "login.html", {"title": "Sign in"}, status_code=401)
    return templates.TemplateResponse(request, name, context, status_code=status)


def _not_found_page(request: Request, what: str) -> HTMLResponse:
    return _page(request, "not_found.html", {"title": "Not found", "what": what}, status=404)


# --------------------------------------------------------------------------------------------------
# data helpers


def _iso(value: dt.datetime | dt.date | None) -> str | None:
    return value.isoformat() if value is not None else None


def _video_dict(v: Video) -> dict[str, Any]:
    return {"id": v.id, "original_name": v.original_name, "fps": v.fps, "frame_count": v.frame_count,
            "width": v.width, "height": v.height, "duration_s": v.duration_s, "player": v.player,
            "session_date": _iso(v.session_date), "notes": v.notes, "created_at": _iso(v.created_at)}


def _job_dict(j: Job) -> dict[str, Any]:
    return {"id": j.id, "state": str(j.state), "progress": j.progress, "stage": j.stage,
            "video_id": j.video_id, "calibration_id": j.calibration_id, "error": j.error,
            "created_at": _iso(j.created_at), "finished_at": _iso(j.finished_at)}


def _calibration_dict(c: Calibration) -> dict[str, Any]:
    return {"id": c.id, "lineage_id": c.lineage_id, "version": c.version, "name": c.name,
            "video_id": c.video_id, "data": c.data, "reprojection_error_px": c.reprojection_error_px,
            "camera_position_m": c.camera_position, "point_errors": c.point_errors,
            "warnings": c.warnings, "created_at": _iso(c.created_at)}


def _latest_calibrations(session: Session) -> list[Calibration]:
    """The newest version of every calibration lineage, newest first."""
    rows = session.scalars(select(Calibration).order_by(Calibration.created_at.desc())).all()
    seen: set[str] = set()
    out = []
    for c in rows:
        if c.lineage_id in seen:
            continue
        seen.add(c.lineage_id)
        out.append(c)
    return out


def _latest_jobs_by_video(session: Session, video_ids: Sequence[str]) -> dict[str, Job]:
    out: dict[str, Job] = {}
    if not video_ids:
        return out
    rows = session.scalars(select(Job).where(Job.video_id.in_(list(video_ids)))
                           .order_by(Job.created_at.desc())).all()
    for j in rows:
        out.setdefault(j.video_id, j)
    return out


def _refit_dir(request: Request) -> Path:
    return Path(request.app.state.settings.data_dir) / "refits"


def _refit_path(request: Request, shot_id: str) -> Path:
    # Shot ids are server-made uuid4 hex; anything else must never become a path.
    if not re.fullmatch(r"[0-9a-f]{32}", shot_id):
        raise ValueError(f"not a shot id: {shot_id!r}")
    return _refit_dir(request) / f"{shot_id}.json"


def _write_json_atomic(path: Path, doc: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _shot_doc(request: Request, job: Job, row: Shot) -> dict[str, Any] | None:
    """The full shot dict (result schema) of one shot row: v1 from the job's result, refits from disk."""
    if row.version == 1 or row.parent_id is None:
        shots = (job.result or {}).get("shots") or []
        if 0 <= row.index < len(shots):
            return dict(shots[row.index])
        return None
    path = _refit_path(request, row.id)
    if not path.is_file():
        return None
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc


# --------------------------------------------------------------------------------------------------
# calibration geometry (server-side projection)


def _calib_modules() -> Any:
    from worker.pipeline import camera as calib

    return calib


@lru_cache(maxsize=64)
def _solved(calibration_json: str, video_w: int, video_h: int) -> tuple[Any, Any]:
    """(CalibrationInput, CalibrationReport) for a calibration JSON, cached by its text."""
    calib = _calib_modules()
    ci = calib.load_calibration(json.loads(calibration_json), video_size=(video_w, video_h))
    return ci, calib.solve_calibration(ci)


def _fov_limit(intr: Any) -> float:
    """Normalised radius of the farthest image corner (pinhole, distortion ignored) times a margin."""
    w, h = intr.image_size
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=float)
    x = (corners[:, 0] - intr.cx) / intr.fx
    y = (corners[:, 1] - intr.cy) / intr.fy
    return float(np.max(np.hypot(x, y))) * _FOV_MARGIN


def project_world(report: Any, handedness: str, world_m: np.ndarray) -> list[list[float] | None]:
    """Project user-frame world points to pixels; None for points behind the camera or far outside.

    Args:
        report: a CalibrationReport.
        handedness: the calibration's handedness (``left`` mirrors Z into the solver's frame).
        world_m: float64 (N, 3) metres in the user's frame.

    Returns:
        N entries, each ``[u, v]`` pixels or None.
    """
    calib = _calib_modules()
    world = np.asarray(world_m, dtype=np.float64).reshape(-1, 3)
    if world.shape[0] == 0:
        return []
    internal = calib.from_user_frame(world, handedness)
    pose = report.pose
    cam = pose.to_camera(internal)
    uv = calib.project_points(pose, internal)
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
        n = max(1, int(math.ceil(np.linalg.norm(b_ - a_) / _MAX_SEGMENT_M)))
        for k in range(1, n + 1):
            pts.append(a_ + (b_ - a_) * k / n)
    return np.array(pts)


def project_polylines(report: Any, handedness: str, lines: Iterable[Sequence[Sequence[float]]]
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


def _overlay(report: Any, ci: Any, template_id: str | None) -> dict[str, Any]:
    """The drawing the editor and the review page put over the frame (pixels)."""
    hand = ci.handedness
    tmpl = court_templates.TEMPLATES.get(template_id or "")
    lines: list[Sequence[Sequence[float]]] = list(tmpl.lines) if tmpl else []
    rim_centre = _rim_from_points(ci.points)
    rim_lines = []
    if rim_centre is not None:
        r = tmpl.rim_radius_m if tmpl else 0.225
        cx, cy, cz = rim_centre
        rim_lines.append(list(court_templates.horizontal_circle((cx, cy, cz), r, n=32)))
    axes = {}
    for name, vec in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
        axes[name] = project_polylines(report, hand, [[(0.0, 0.0, 0.0), vec]])
    return {"lines": project_polylines(report, hand, lines),
            "rim": project_polylines(report, hand, rim_lines),
            "axes": axes}


def _rim_from_points(points: Iterable[Any]) -> list[float] | None:
    for p in points:
        name = p.name if hasattr(p, "name") else p.get("name", "")
        if _RIM_NAME.search(name):
            w = p.world if hasattr(p, "world") else p.get("world")
            return [float(v) for v in w]
    return None


def _board_from_points(points: Iterable[Any]) -> list[list[float]] | None:
    corners = {}
    for p in points:
        name = (p.name if hasattr(p, "name") else p.get("name", "")).lower()
        if "backboard" in name:
            w = p.world if hasattr(p, "world") else p.get("world")
            corners[name] = [float(v) for v in w]
    if len(corners) < 2:
        return None
    return list(corners.values())


# --------------------------------------------------------------------------------------------------
# pages


def _presets_for(width: int | None, height: int | None) -> list[dict[str, Any]]:
    """Lens presets as typed intrinsics, scaled to the video when the aspect ratio matches."""
    from worker.pipeline.camera import lens_presets
    from worker.pipeline.errors import CalibrationError

    calib = _calib_modules()
    out = []
    for name in lens_presets.preset_names():
        intr = lens_presets.get_preset(name)
        scaled = False
        if width and height:
            try:
                new = calib.scale_intrinsics(intr, int(width), int(height))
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


@router.get("/", response_class=HTMLResponse)
def library_page(request: Request, session: SessionDep) -> HTMLResponse:
    """The library: clips, their latest job, uploads, calibrations, tags."""
    videos = session.scalars(select(Video).order_by(Video.created_at.desc()).limit(500)).all()
    jobs = _latest_jobs_by_video(session, [v.id for v in videos])
    calibrations = _latest_calibrations(session)
    rows = [{"video": _video_dict(v), "job": _job_dict(jobs[v.id]) if v.id in jobs else None} for v in videos]
    cal_list = [{"id": c.id, "name": c.name, "version": c.version,
                 "reprojection_error_px": c.reprojection_error_px, "video_id": c.video_id} for c in calibrations]
    return _page(request, "library.html", {
        "title": "Library", "rows": rows, "calibrations": cal_list,
        "page_data": {"calibrations": cal_list, "videos": [r["video"] for r in rows],
                      "jobs": {vid: _job_dict(j) for vid, j in jobs.items()}},
    })


def _editor(request: Request, session: SessionDep, video: Video | None, calibration: Calibration | None
            ) -> HTMLResponse:
    data = {
        "video": _video_dict(video) if video else None,
        "calibration": _calibration_dict(calibration) if calibration else None,
        "templates": court_templates.templates_json(),
        "presets": _presets_for(video.width if video else None, video.height if video else None),
    }
    title = f"Calibration {calibration.name}" if calibration else "New calibration"
    context: dict[str, Any] = {"title": title, "video": video, "calibration": calibration, "page_data": data}
    if video is None:
        # Nothing to click on: offer the clips to calibrate on and the saved calibrations instead.
        context["clips"] = session.scalars(select(Video).order_by(Video.created_at.desc()).limit(50)).all()
        context["saved"] = _latest_calibrations(session)
    return _page(request, "calibration.html", context)


@router.get("/calibrations/new", response_class=HTMLResponse)
def new_calibration_page(request: Request, session: SessionDep, video_id: str | None = None) -> HTMLResponse:
    """Calibration editor for a new calibration, on a frame of ``video_id``."""
    video = session.get(Video, video_id) if video_id else None
    if video_id and video is None:
        return _not_found_page(request, "video")
    return _editor(request, session, video, None)


@router.get("/calibrations/{calibration_id}", response_class=HTMLResponse)
def calibration_page(request: Request, session: SessionDep, calibration_id: str,
                     video_id: str | None = None) -> HTMLResponse:
    """Calibration editor on an existing calibration (saving creates a new version)."""
    cal = session.get(Calibration, calibration_id)
    if cal is None:
        return _not_found_page(request, "calibration")
    vid = video_id or cal.video_id
    video = session.get(Video, vid) if vid else None
    return _editor(request, session, video, cal)


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(request: Request, session: SessionDep, job_id: str) -> HTMLResponse:
    """Shot review of one job."""
    job = session.get(Job, job_id)
    if job is None:
        return _not_found_page(request, "job")
    video = session.get(Video, job.video_id)
    cal = session.get(Calibration, job.calibration_id)
    return _page(request, "review.html", {
        "title": f"Review {video.original_name if video else job.id}", "job": job, "video": video,
        "calibration": cal, "page_data": {"job_id": job.id, "video": _video_dict(video) if video else None},
    })


def _session_filter(key: str) -> tuple[str, Any]:
    if _DATE_RE.match(key):
        try:
            return "date", dt.date.fromisoformat(key)
        except ValueError:
            pass
    return "player", key


def _session_shots(request: Request, session: SessionDep, key: str) -> list[dict[str, Any]]:
    """Latest version of every shot of the latest succeeded job of each matching clip, in time order."""
    kind, value = _session_filter(key)
    q = select(Video)
    if kind == "date":
        q = q.where(Video.session_date == value)
    else:
        q = q.where(Video.player == value)
    videos = session.scalars(q.order_by(Video.created_at)).all()
    if kind == "date":
        # Clips without a session date count on the day they were uploaded (UTC).
        undated = session.scalars(select(Video).where(Video.session_date.is_(None))).all()
        videos = list(videos) + [v for v in undated if v.created_at.date() == value]
        videos.sort(key=lambda v: v.created_at)
    out: list[dict[str, Any]] = []
    for v in videos:
        job = session.scalars(select(Job).where(Job.video_id == v.id, Job.state == "succeeded")
                              .order_by(Job.finished_at.desc())).first()
        if job is None:
            continue
        rows = session.scalars(select(Shot).where(Shot.job_id == job.id)
                               .order_by(Shot.index, Shot.version.desc())).all()
        latest: dict[int, Shot] = {}
        for r in rows:
            latest.setdefault(r.index, r)
        for idx in sorted(latest):
            r = latest[idx]
            if r.excluded:
                continue
            entry = r.entry_angle_deg
            if entry is None:
                # The engine reports the entry angle inside the shot's "rim" object; older rows lack it.
                doc = _shot_doc(request, job, r) or {}
                entry = (doc.get("rim") or {}).get("entry_angle_deg", doc.get("entry_angle_deg"))
            out.append({
                "shot_id": r.id, "job_id": job.id, "video_id": v.id, "clip": v.original_name,
                "player": v.player, "session_date": _iso(v.session_date), "index": r.index,
                "version": r.version, "release_frame": r.release_frame, "release_time_s": r.release_time_s,
                "release_x_m": r.release_x_m, "release_y_m": r.release_y_m, "release_z_m": r.release_z_m,
                "release_height_m": r.release_height_m, "speed_mps": r.speed_mps,
                "speed_unc_mps": r.speed_unc_mps, "elevation_deg": r.elevation_deg,
                "elevation_unc_deg": r.elevation_unc_deg, "azimuth_deg": r.azimuth_deg,
                "azimuth_unc_deg": r.azimuth_unc_deg, "entry_angle_deg": entry,
                "apex_height_m": r.apex_height_m, "rmse_px": r.rmse_px, "method": r.method,
            })
    for n, s in enumerate(out, start=1):
        s["n"] = n
    return out


_STAT_FIELDS = (("speed_mps", "Release speed", "m/s"), ("elevation_deg", "Elevation", "deg"),
                ("azimuth_deg", "Azimuth", "deg"), ("release_height_m", "Release height", "m"),
                ("entry_angle_deg", "Entry angle", "deg"), ("apex_height_m", "Apex height", "m"))


def _session_stats(shots: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    stats = []
    for key, label, unit in _STAT_FIELDS:
        vals = [float(s[key]) for s in shots if s.get(key) is not None and math.isfinite(float(s[key]))]
        stats.append({"key": key, "label": label, "unit": unit, "n": len(vals),
                      "mean": statistics.fmean(vals) if vals else None,
                      "sd": statistics.stdev(vals) if len(vals) >= 2 else None,
                      "min": min(vals) if vals else None, "max": max(vals) if vals else None})
    return stats


@router.get("/sessions", response_class=HTMLResponse)
def sessions_index(request: Request, session: SessionDep) -> HTMLResponse:
    """Players and days that have clips."""
    videos = session.scalars(select(Video)).all()
    players = sorted({v.player for v in videos if v.player})
    days = sorted({(v.session_date or v.created_at.date()).isoformat() for v in videos}, reverse=True)
    return _page(request, "sessions.html", {"title": "Sessions", "players": players, "days": days})


@router.get("/sessions/{key:path}", response_class=HTMLResponse)
def session_page(request: Request, session: SessionDep, key: str) -> HTMLResponse:
    """All shots of a player (``/sessions/NAME``) or of a day (``/sessions/YYYY-MM-DD``)."""
    shots = _session_shots(request, session, key)
    kind, _ = _session_filter(key)
    return _page(request, "session.html", {
        "title": f"Session {key}", "key": key, "kind": kind, "shots": shots, "stats": _session_stats(shots),
        "page_data": {"key": key, "shots": shots},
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
    from worker.pipeline.errors import PipelineError

    calib = _calib_modules()
    doc = body.model_dump(exclude={"template_id"})
    try:
        ci = calib.load_calibration(doc)
        report = calib.solve_calibration(ci)
    except PipelineError as exc:
        return JSONResponse({"ok": False, "error": str(exc), "code": getattr(exc, "code", None)},
                            status_code=422)
    rep = calib.report_to_dict(report)
    world = np.array([p.world for p in ci.points], dtype=float)
    projected = project_world(report, ci.handedness, world)
    for p, uv in zip(rep["points"], projected, strict=True):
        p["projected"] = uv
    rep["ok"] = True
    rep["overlay"] = _overlay(report, ci, body.template_id)
    return JSONResponse(rep)


class GyroflowRequest(BaseModel):
    profile: dict[str, Any]
    width: int | None = None
    height: int | None = None


@ui_api.post("/lens/gyroflow")
def gyroflow(body: GyroflowRequest) -> JSONResponse:
    """Convert a Gyroflow lens profile to the engine's intrinsics, scaled to the video size."""
    from worker.pipeline.camera.focal import GYROFLOW_FOCAL_SIGMA_REL
    from worker.pipeline.errors import PipelineError

    calib = _calib_modules()
    size = (body.width, body.height) if body.width and body.height else None
    try:
        intr = calib.load_gyroflow_profile(body.profile, video_size=size)
    except PipelineError as exc:
        return _problem(422, str(exc))
    return JSONResponse({"model": intr.model, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                         "dist": list(intr.dist), "image_size": list(intr.image_size),
                         "fx_sigma_rel": GYROFLOW_FOCAL_SIGMA_REL, "fx_source": "gyroflow",
                         "name": str(body.profile.get("name") or body.profile.get("camera_brand") or "")})


def _shot_view(request: Request, job: Job, row: Shot, doc: Mapping[str, Any], report: Any, ci: Any,
               fx: float) -> dict[str, Any]:
    """Everything the review page draws for one shot version (its figures from the engine's one reader)."""
    from worker.pipeline.result import read as result_read

    n = result_read.shot_numbers(doc, row.index)
    flight = result_read.trajectory(doc, row.index)
    world = flight.position_m
    uv = project_world(report, ci.handedness, world)
    traj_uv = [{"frame": f, "uv": q} for f, q in zip(flight.frames, uv, strict=True)]
    obs = list(doc.get("observations") or [])
    rel_frame = n.release_frame
    marker = None
    if n.release_position_m is not None:
        pos = np.asarray(n.release_position_m, dtype=float).reshape(1, 3)
        ruv = project_world(report, ci.handedness, pos)[0]
        depth = float(report.pose.to_camera(_calib_modules().from_user_frame(pos, ci.handedness))[0, 2])
        radius = fx * _BALL_RADIUS_M / depth if depth > 0 else None
        marker = {"frame": rel_frame, "fitted_uv": ruv, "fitted_radius_px": radius}
        for o in obs:
            if o.get("frame") == rel_frame:
                marker["observed_uv"] = [o["u"], o["v"]]
                marker["observed_radius_px"] = o.get("radius_px")
                break
    correction = doc.get("correction") or {}
    return {
        "shot_id": row.id, "version": row.version, "parent_id": row.parent_id, "index": row.index,
        "created_at": _iso(row.created_at), "excluded": row.excluded,
        "numbers": {
            "release_frame": rel_frame, "release_time_s": n.release_time_s,
            "release_position_m": None if n.release_position_m is None else list(n.release_position_m),
            "release_height_m": n.release_height_m,
            "speed_mps": n.speed_mps, "elevation_deg": n.elevation_deg, "azimuth_deg": n.azimuth_deg,
            "entry_angle_deg": n.entry_angle_deg, "apex_height_m": n.apex_height_m,
            "uncertainty": doc.get("uncertainty") or {},
            "fit": doc.get("fit") or {}, "release_confidence": n.release_confidence,
            "release_method": n.release_method,
        },
        "observations": obs,
        # The shooting wrist when pose ran: [{frame, u, v, conf}] (absent from results without pose).
        "wrist": [w for w in (doc.get("wrist") or []) if isinstance(w, Mapping) and {"frame", "u", "v"} <= set(w)],
        "excluded_frames": sorted(int(f) for f in (correction.get("excluded_frames") or [])
                                  ) or sorted(int(o["frame"]) for o in obs if o.get("excluded")),
        "trajectory_world": world.round(4).tolist(),
        "trajectory_uv": traj_uv,
        "release_marker": marker,
        "warnings": list(doc.get("warnings") or []),
        "correction": correction or None,
    }


@ui_api.get("/jobs/{job_id}/review")
def review_data(request: Request, session: SessionDep, job_id: str) -> JSONResponse:
    """The review page's data: job, video, every shot with its versions, overlays projected to pixels."""
    from worker.pipeline.errors import PipelineError

    job = session.get(Job, job_id)
    if job is None:
        return _problem(404, "no such job")
    video = session.get(Video, job.video_id)
    cal = session.get(Calibration, job.calibration_id)
    out: dict[str, Any] = {"job": _job_dict(job), "video": _video_dict(video) if video else None,
                           "calibration": {"id": cal.id, "name": cal.name, "version": cal.version,
                                           "reprojection_error_px": cal.reprojection_error_px} if cal else None,
                           "shots": [], "warnings": [], "rim": None, "board": None}
    if str(job.state) != "succeeded" or job.result is None or video is None or cal is None:
        return JSONResponse(out)
    out["warnings"] = list(job.result.get("warnings") or [])
    try:
        ci, report = _solved(json.dumps(cal.data, sort_keys=True), video.width, video.height)
    except PipelineError as exc:
        out["warnings"].append(f"calibration cannot be solved for the overlay: {exc}")
        return JSONResponse(out)
    fx = float(report.pose.intrinsics.fx)
    rows = session.scalars(select(Shot).where(Shot.job_id == job.id).order_by(Shot.index, Shot.version)).all()
    by_index: dict[int, list[Shot]] = {}
    for r in rows:
        by_index.setdefault(r.index, []).append(r)
    for idx in sorted(by_index):
        versions = []
        for r in by_index[idx]:
            doc = _shot_doc(request, job, r)
            if doc is None:
                continue
            versions.append(_shot_view(request, job, r, doc, report, ci, fx))
        if versions:
            out["shots"].append({"index": idx, "versions": versions})
    rim = _rim_from_points(ci.points)
    out["rim"] = {"center_m": rim, "radius_m": 0.225} if rim else None
    out["board"] = _board_from_points(ci.points)
    out["overlay"] = _overlay(report, ci, None)
    return JSONResponse(out)


class RefitRequest(BaseModel):
    """A coach's correction of one shot version."""

    version: int | None = None
    release_frame: int | None = None
    excluded_frames: list[int] = Field(default_factory=list)


@ui_api.post("/jobs/{job_id}/shots/{index}/refit")
def refit(request: Request, session: SessionDep, job_id: str, index: int, body: RefitRequest) -> JSONResponse:
    """Re-fit a shot with a moved release frame and/or excluded detections: a NEW version is stored.

    The original (and every earlier version) is kept. The new version's full shot document is stored
    under ``data_dir/refits/<shot_id>.json`` and its headline numbers as a ``shots`` row with
    ``version`` + 1 and ``parent_id`` set.
    """
    from worker.pipeline.errors import PipelineError
    from worker.results import RESULT_SCHEMA, ResultFormatError, shot_rows

    try:
        from worker.pipeline.analyze import refit_shot
    except ImportError:
        return _problem(501, "the engine has no refit_shot yet")
    job = session.get(Job, job_id)
    if job is None:
        return _problem(404, "no such job")
    if str(job.state) != "succeeded" or job.result is None:
        return _problem(409, "the job has no result to correct")
    video = session.get(Video, job.video_id)
    cal = session.get(Calibration, job.calibration_id)
    if video is None or cal is None:
        return _problem(409, "the job's video or calibration is gone")
    rows = session.scalars(select(Shot).where(Shot.job_id == job.id, Shot.index == index)
                           .order_by(Shot.version)).all()
    if not rows:
        return _problem(404, "no such shot")
    base = next((r for r in rows if r.version == body.version), rows[-1]) if body.version else rows[-1]
    shot = _shot_doc(request, job, base)
    if shot is None:
        return _problem(409, "the shot's stored document is missing")
    options = dict(job.options or {})
    # A release frame the coach set on the base version stays set unless the coach moves it again.
    release_frame = body.release_frame
    if release_frame is None:
        release_frame = (shot.get("correction") or {}).get("release_frame")
    try:
        new = refit_shot(shot, cal.data, {k: v for k, v in options.items() if not k.startswith("_")},
                         release_frame=release_frame, excluded_frames=body.excluded_frames,
                         video_size=(video.width, video.height))
        new["index"] = index
        row_dict = shot_rows({"schema": RESULT_SCHEMA, "shots": [new]}, job_id=job.id,
                             video_id=job.video_id, calibration_id=job.calibration_id)[0]
    except PipelineError as exc:
        return _problem(422, str(exc))
    except ResultFormatError as exc:
        return _problem(422, f"the re-fit did not give a usable shot: {exc}")
    row_dict.update(index=index, version=max(r.version for r in rows) + 1, parent_id=base.id)
    new["refit"] = {"parent_version": base.version, "release_frame": release_frame,
                    "excluded_frames": sorted(set(body.excluded_frames))}
    # A shot the coach left out of session summaries stays out after a correction.
    row_dict["excluded"] = bool(rows[-1].excluded)
    row = Shot(**row_dict)
    # The document goes to disk before the row commits: a row without its document would be
    # unviewable, while a document without a row is only an orphan file. The write transaction
    # begins IMMEDIATE so a busy database waits for its lock instead of failing at once.
    with write_transaction(session):
        session.add(row)
        session.flush()
        _write_json_atomic(_refit_path(request, row.id), new)
    log.info("job %s shot %d: refit version %d (release %s, excluded %s)", job.id, index, row.version,
             release_frame, body.excluded_frames)
    return JSONResponse({"shot_id": row.id, "version": row.version, "parent_id": row.parent_id,
                         "speed_mps": row.speed_mps, "elevation_deg": row.elevation_deg,
                         "azimuth_deg": row.azimuth_deg}, status_code=201)


class TagsRequest(BaseModel):
    """A coach's tags for a clip. Empty strings clear a tag."""

    player: str | None = Field(default=None, max_length=200)
    session_date: str | None = None
    notes: str | None = Field(default=None, max_length=10_000)


@ui_api.post("/videos/{video_id}/tags")
def set_tags(session: SessionDep, video_id: str, body: TagsRequest) -> JSONResponse:
    """Set player, session date and notes of a clip."""
    if session.get(Video, video_id) is None:
        return _problem(404, "no such video")
    changes: dict[str, Any] = {}
    if body.player is not None:
        changes["player"] = body.player.strip() or None
    if body.session_date is not None:
        text = body.session_date.strip()
        try:
            changes["session_date"] = dt.date.fromisoformat(text) if text else None
        except ValueError:
            return _problem(422, "session date must be YYYY-MM-DD")
    if body.notes is not None:
        changes["notes"] = body.notes
    # The service sanitises the text (control and bidi characters, length) like the REST route.
    video = update_tags(session, video_id=video_id, changes=changes)
    return JSONResponse(_video_dict(video))


@ui_api.post("/shots/{shot_id}/excluded")
def set_shot_excluded(session: SessionDep, shot_id: str, excluded: bool = True) -> JSONResponse:
    """Leave a shot out of session summaries (or put it back)."""
    if session.get(Shot, shot_id) is None:
        return _problem(404, "no such shot")
    with write_transaction(session):
        row = session.get(Shot, shot_id)
        if row is not None:
            row.excluded = bool(excluded)
    if row is None:  # deleted by another request in between
        return _problem(404, "no such shot")
    return JSONResponse({"shot_id": row.id, "excluded": row.excluded})


CSV_COLUMNS = ("n", "player", "session_date", "clip", "video_id", "job_id", "index", "version",
               "release_frame", "release_time_s", "release_x_m", "release_y_m", "release_z_m",
               "release_height_m", "speed_mps", "speed_unc_mps", "elevation_deg", "elevation_unc_deg",
               "azimuth_deg", "azimuth_unc_deg", "entry_angle_deg", "apex_height_m", "rmse_px", "method")


def _csv_cell(value: Any) -> Any:
    # Spreadsheets execute cells starting with = + - @ (CSV injection): a clip or player name may.
    if isinstance(value, str) and value[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + value
    return "" if value is None else value


@router.get("/ui-api/sessions/{key:path}.csv")
def session_csv(request: Request, session: SessionDep, key: str) -> Response:
    """The session's shots as CSV (one row per shot, latest version; SI units in the column names).

    A plain link downloads it, so besides the bearer header the token cookie is accepted here.
    """
    token = request.app.state.settings.api_token
    if token is not None and not (_cookie_ok(request)
                                  or token_matches(request.headers.get("authorization"), token)):
        return _problem(401, "missing or wrong token")
    shots = _session_shots(request, session, key)
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(CSV_COLUMNS)
    for s in shots:
        writer.writerow([_csv_cell(s.get(c)) for c in CSV_COLUMNS])
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("_") or "session"
    return Response(buf.getvalue(), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="monoshot-{safe}.csv"'})


router.include_router(ui_api)

