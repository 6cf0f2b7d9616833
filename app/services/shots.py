"""Shot use cases of the review page: every version of a job's shots with its overlay, a coach's
re-fit (a new version), and leaving a shot out of session summaries.

Version 1 of a shot is in its job's result document; a re-fitted version's full shot document is kept
in ``data_dir/refits/<shot_id>.json`` (``storage.refit_path``) and its headline numbers in a ``shots``
row with ``version`` + 1 and ``parent_id``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app import storage
from app.config import Settings
from app.db import write_transaction
from app.errors import Conflict, NotFound, NotImplementedYet, Unprocessable
from app.models import Calibration, Job, JobState, Shot, Video
from app.services import overlay, views
from worker.pipeline.errors import PipelineError
from worker.pipeline.types import BALL_RADIUS_M

log = logging.getLogger(__name__)



def _refs(session: Session, job: Job) -> tuple[Video | None, Calibration | None]:
    return session.get(Video, job.video_id), session.get(Calibration, job.calibration_id)


def job_with_refs(session: Session, *, job_id: str) -> tuple[Job, Video | None, Calibration | None]:
    """The job with its video and calibration (None where gone).

    Raises:
        NotFound: no such job.
    """
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound("no such job")
    return (job, *_refs(session, job))


def shot_doc(settings: Settings, job: Job, row: Shot) -> dict[str, Any] | None:
    """The full shot dict (result schema) of one shot row: v1 from the job's result, refits from disk."""
    if row.version == 1 or row.parent_id is None:
        shots = (job.result or {}).get("shots") or []
        if 0 <= row.index < len(shots):
            return dict(shots[row.index])
        # else a shot the coach fitted by hand (fit_by_hand): in no result, on disk like a re-fit
    path = storage.refit_path(settings, row.id)
    if not path.is_file():
        return None
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc


def _shot_view(row: Shot, doc: Mapping[str, Any], report: Any, ci: Any, fx: float) -> dict[str, Any]:
    """Everything the review page draws for one shot version (its figures from the engine's one reader)."""
    from worker.pipeline.result import read as result_read

    n = result_read.shot_numbers(doc, row.index)
    flight = result_read.trajectory(doc, row.index)
    world = flight.position_m
    uv = overlay.project_world(report, ci.handedness, world)
    traj_uv = [{"frame": f, "uv": q} for f, q in zip(flight.frames, uv, strict=True)]
    obs = list(doc.get("observations") or [])
    rel_frame = n.release_frame
    marker = None
    if n.release_position_m is not None:
        pos = np.asarray(n.release_position_m, dtype=float).reshape(1, 3)
        ruv = overlay.project_world(report, ci.handedness, pos)[0]
        depth = float(overlay.depth_m(report, ci.handedness, pos)[0])
        radius = fx * BALL_RADIUS_M / depth if depth > 0 else None
        marker = {"frame": rel_frame, "fitted_uv": ruv, "fitted_radius_px": radius}
        for o in obs:
            if o.get("frame") == rel_frame:
                marker["observed_uv"] = [o["u"], o["v"]]
                marker["observed_radius_px"] = o.get("radius_px")
                break
    correction = doc.get("correction") or {}
    return {
        "shot_id": row.id, "version": row.version, "parent_id": row.parent_id, "index": row.index,
        "created_at": views.iso(row.created_at), "excluded": row.excluded,
        "numbers": {
            "release_frame": rel_frame, "release_time_s": n.release_time_s,
            "release_position_m": None if n.release_position_m is None else list(n.release_position_m),
            "release_height_m": n.release_height_m,
            "speed_mps": n.speed_mps, "elevation_deg": n.elevation_deg, "azimuth_deg": n.azimuth_deg,
            "entry_angle_deg": n.entry_angle_deg, "apex_height_m": n.apex_height_m,
            "uncertainty": doc.get("uncertainty") or {},
            "fit": doc.get("fit") or {}, "release_confidence": n.release_confidence,
            "release_method": n.release_method,
            # make or miss and the rim-plane figures (docs/result-format.md), None where unknown
            "outcome": doc.get("outcome"), "rim": doc.get("rim"),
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


def review(session: Session, *, job_id: str, settings: Settings) -> dict[str, Any]:
    """The review page's data: job, video, every shot with its versions, overlays projected to pixels.

    Raises:
        NotFound: no such job.
    """
    job, video, cal = job_with_refs(session, job_id=job_id)
    out: dict[str, Any] = {"job": views.job(job), "video": views.video(video) if video else None,
                           "calibration": {"id": cal.id, "name": cal.name, "version": cal.version,
                                           "reprojection_error_px": cal.reprojection_error_px} if cal else None,
                           "shots": [], "warnings": [], "rim": None, "board": None}
    if str(job.state) != "succeeded" or job.result is None or video is None or cal is None:
        return out
    out["warnings"] = list(job.result.get("warnings") or [])
    try:
        ci, report = overlay.solved(cal.data, (video.width, video.height))
    except PipelineError as exc:
        out["warnings"].append(f"calibration cannot be solved for the overlay: {exc}")
        return out
    fx = float(report.pose.intrinsics.fx)
    rows = session.scalars(select(Shot).where(Shot.job_id == job.id).order_by(Shot.index, Shot.version)).all()
    by_index: dict[int, list[Shot]] = {}
    for r in rows:
        by_index.setdefault(r.index, []).append(r)
    for idx in sorted(by_index):
        versions = []
        for r in by_index[idx]:
            doc = shot_doc(settings, job, r)
            if doc is None:
                continue
            versions.append(_shot_view(r, doc, report, ci, fx))
        if versions:
            out["shots"].append({"index": idx, "versions": versions})
    rim = overlay.rim_from_points(ci.points)
    out["rim"] = {"center_m": rim, "radius_m": overlay.RIM_RADIUS_M} if rim else None
    out["board"] = overlay.board_from_points(ci.points)
    out["overlay"] = overlay.overlay(report, ci)
    return out


def _fit_refs(session: Session, job_id: str, no_result: str) -> tuple[Any, Any, Any]:
    """(job, video, calibration) of a job whose shots a coach corrects or adds to; ``no_result``: the
    Conflict's words when the job has no result."""
    job, video, cal = job_with_refs(session, job_id=job_id)
    if str(job.state) != JobState.SUCCEEDED or job.result is None:
        raise Conflict(no_result)
    if video is None or cal is None:
        raise Conflict("the job's video or calibration is gone")
    return job, video, cal


def _engine_fit(job: Any, video: Any, cal: Any, shot: Mapping[str, Any], what: str, **kw: Any
                ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The engine's ``refit_shot`` on ``shot`` with the job's options (``kw``: release_frame,
    excluded_frames): (the new shot document, its shots-table row). ``what`` names the input in the
    error when the engine's answer is no usable shot.

    Raises:
        Unprocessable: the engine refuses it, or its answer is no usable shot.
        NotImplementedYet: the engine has no ``refit_shot``.
    """
    from worker.results import RESULT_SCHEMA, ResultFormatError, shot_rows

    try:
        from worker.pipeline.analyze import refit_shot
    except ImportError as exc:
        raise NotImplementedYet("the engine has no refit_shot yet") from exc
    options = {k: v for k, v in dict(job.options or {}).items() if not k.startswith("_")}
    try:
        new = refit_shot(shot, cal.data, options, video_size=(video.width, video.height), **kw)
        if "index" in shot:
            new["index"] = shot["index"]
        row_dict = shot_rows({"schema": RESULT_SCHEMA, "shots": [new]}, job_id=job.id,
                             video_id=job.video_id, calibration_id=job.calibration_id)[0]
    except PipelineError as exc:
        raise Unprocessable(str(exc)) from exc
    except ResultFormatError as exc:
        raise Unprocessable(f"{what} did not give a usable shot: {exc}") from exc
    return new, row_dict


def refit(session: Session, *, job_id: str, index: int, settings: Settings, version: int | None = None,
          release_frame: int | None = None, excluded_frames: Sequence[int] = ()) -> Shot:
    """Re-fit a shot with a moved release frame and/or excluded detections: a NEW version is stored.

    The original (and every earlier version) is kept. ``version``: the version to correct (default the
    newest). A release frame the coach set on that version stays set unless given again.

    Raises:
        NotFound: no such job or shot.
        Conflict: the job has no result, its video or calibration is gone, or the document is missing.
        Unprocessable: the engine refuses the correction.
        NotImplementedYet: the engine has no ``refit_shot``.
    """
    job, video, cal = _fit_refs(session, job_id, "the job has no result to correct")
    rows = session.scalars(select(Shot).where(Shot.job_id == job.id, Shot.index == index)
                           .order_by(Shot.version)).all()
    if not rows:
        raise NotFound("no such shot")
    base = next((r for r in rows if r.version == version), rows[-1]) if version else rows[-1]
    shot = shot_doc(settings, job, base)
    if shot is None:
        raise Conflict("the shot's stored document is missing")
    if release_frame is None:
        release_frame = (shot.get("correction") or {}).get("release_frame")
    new, row_dict = _engine_fit(job, video, cal, {**shot, "index": index}, "the re-fit",
                                release_frame=release_frame, excluded_frames=excluded_frames)
    row_dict.update(index=index, version=max(r.version for r in rows) + 1, parent_id=base.id)
    new["refit"] = {"parent_version": base.version, "release_frame": release_frame,
                    "excluded_frames": sorted(set(excluded_frames))}
    # A shot the coach left out of session summaries stays out after a correction.
    row_dict["excluded"] = bool(rows[-1].excluded)
    row = Shot(**row_dict)
    # The document goes to disk before the row commits: a row without its document would be
    # unviewable, while a document without a row is only an orphan file. The write transaction
    # begins IMMEDIATE so a busy database waits for its lock instead of failing at once.
    with write_transaction(session):
        session.add(row)
        session.flush()
        storage.atomic_write_bytes(storage.refit_path(settings, row.id), json.dumps(new).encode("utf-8"),
                                   fsync=True)
    log.info("job %s shot %d: refit version %d (release %s, excluded %s)", job.id, index, row.version,
             release_frame, list(excluded_frames))
    return row


#: Fewest frames in which a coach clicks the ball for a fit by hand (the fit needs 4 from the release on).
MIN_CLICKS = 5


def fit_by_hand(session: Session, *, job_id: str, settings: Settings, clicks: Sequence[Mapping[str, Any]],
                release_frame: int | None = None) -> Shot:
    """A shot the engine did not find, fitted from the ball centres a coach clicked: a NEW shot (version 1).

    The clicks go through the coach's re-fit path (``refit_shot`` on a shot whose observations are the
    clicks, no video decoding); the document is kept like a re-fit's (``storage.refit_path``) and its
    observations carry ``clicked: true``.

    Args:
        clicks: ``{frame, u, v, radius_px (optional)}`` in pixels of the clip; one per frame (a later
            click on the same frame replaces an earlier one).
        release_frame: the coach's release frame (default: the first clicked frame).

    Raises:
        NotFound: no such job.
        Conflict: the job has no result, or its video or calibration is gone.
        Unprocessable: fewer than ``MIN_CLICKS`` frames, or the engine refuses the fit.
        NotImplementedYet: the engine has no ``refit_shot``.
    """
    job, video, cal = _fit_refs(session, job_id, "the job has no result to add a shot to")
    by_frame: dict[int, Mapping[str, Any]] = {}
    for c in clicks:
        frame = int(c["frame"])
        if frame < 0 or 0 < video.frame_count <= frame:
            raise Unprocessable(f"frame {frame} is outside the clip (frames 0 to {video.frame_count - 1})")
        by_frame[frame] = c
    if len(by_frame) < MIN_CLICKS:
        raise Unprocessable(f"click the ball in at least {MIN_CLICKS} frames ({len(by_frame)} so far)")
    # the result's time base: time_s = frame / fps * time_scale (docs/result-format.md)
    scale = float(((job.result.get("video") or {}).get("time_scale")) or 1.0)
    frame_s = video.fps_den / video.fps_num * scale
    obs = [{"frame": f, "time_s": round(f * frame_s, 6), "u": float(c["u"]), "v": float(c["v"]),
            "radius_px": None if c.get("radius_px") is None else float(c["radius_px"]),
            "source": "detected", "clicked": True} for f, c in sorted(by_frame.items())]
    release = min(by_frame) if release_frame is None else int(release_frame)
    new, row_dict = _engine_fit(job, video, cal, {"observations": obs}, "the clicks", release_frame=release)
    new["fitted_by_hand"] = {"clicks": len(obs), "release_frame": release}
    with write_transaction(session):
        taken = session.scalar(select(func.max(Shot.index)).where(Shot.job_id == job.id))
        index = max(-1 if taken is None else int(taken), len(job.result.get("shots") or []) - 1) + 1
        new["index"] = index
        row_dict.update(index=index, version=1, parent_id=None)
        row = Shot(**row_dict)
        session.add(row)
        session.flush()
        storage.atomic_write_bytes(storage.refit_path(settings, row.id), json.dumps(new).encode("utf-8"),
                                   fsync=True)
    log.info("job %s: shot %d fitted by hand from %d clicks (release %d)", job.id, index, len(obs), release)
    return row


def set_excluded(session: Session, *, shot_id: str, excluded: bool) -> Shot:
    """Leave a shot version out of session summaries (or put it back).

    Raises:
        NotFound: no such shot (also when it is deleted meanwhile).
    """
    if session.get(Shot, shot_id) is None:
        raise NotFound("no such shot")
    with write_transaction(session):
        row = session.get(Shot, shot_id)
        if row is not None:
            row.excluded = bool(excluded)
    if row is None:  # deleted by another request in between
        raise NotFound("no such shot")
    return row
