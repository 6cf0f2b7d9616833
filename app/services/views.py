"""Rows as the pages' script data: JSON-ready dicts (ISO dates) of videos, jobs and calibrations, and
what a finished analysis came to in a coach's words.

The pages render these into ``<script type="application/json">`` and the review data; the REST API
has its own pydantic schemas (``app.schemas``).

- ``job(j, video)``: a job with its error naming the clip (the coach's file name), never the file the
  server stored it under (``videos/<id>.<ext>``, which the engine's messages name);
- ``outcomes(session, jobs)``: per succeeded job, how many shots it has and, for one without a shot,
  why: the result's warnings (docs/result-format.md) read back into stage, frames, the engine's
  numbers and what the coach can do (``no_shot_reasons``).
"""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Calibration, Job, JobState, Shot, Video


def iso(value: dt.datetime | dt.date | None) -> str | None:
    return value.isoformat() if value is not None else None


def video(v: Video) -> dict[str, Any]:
    return {"id": v.id, "original_name": v.original_name, "fps": v.fps, "frame_count": v.frame_count,
            "width": v.width, "height": v.height, "duration_s": v.duration_s, "player": v.player,
            "session_date": iso(v.session_date), "notes": v.notes, "created_at": iso(v.created_at)}


def clip_error(error: str | None, v: Video | None) -> str | None:
    """The job's error with the stored file (``/data/videos/<id>.mp4`` or ``<id>.mp4``) named as the clip.

    The engine only knows the file it was given, the server's own name for the upload; a coach knows
    the clip by its file name (``original_name``).
    """
    if not error or v is None:
        return error
    name = f"“{v.original_name}”"
    stems = {s for s in (v.stored_name.rsplit(".", 1)[0] if v.stored_name else "", v.id) if s}
    for stem in sorted(stems, key=len, reverse=True):
        # an optional directory before it, an optional extension after it
        error = re.sub(rf"(?:[^\s'\"()]*/)?{re.escape(stem)}(?:\.[A-Za-z0-9]{{1,5}})?", lambda _m: name, error)
    return error


def job(j: Job, v: Video | None = None) -> dict[str, Any]:
    """A job as the pages show it; with ``v`` (its video) the error names the clip (``clip_error``)."""
    return {"id": j.id, "state": str(j.state), "progress": j.progress, "stage": j.stage,
            "video_id": j.video_id, "calibration_id": j.calibration_id, "error": clip_error(j.error, v),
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


# --------------------------------------------------------------------------------------------------
# what a finished analysis came to

#: What the coach can do about a reason (the review page turns each into a button or a link).
RECALIBRATE, RELEASE, CLICK = "recalibrate", "release", "click"

# The engine's warnings (worker/pipeline/analyze.py, shots/decide.py, camera/solve.py): their wording
# is the contract read here; a warning none of these match is shown as the engine wrote it.
_NOT_A_SHOT = re.compile(r"^flight at frames (\d+)-(\d+) is not a shot: (.+)$", re.S)
_SKIPPED = re.compile(r"^flight at frame (\d+) skipped: (.+)$", re.S)
_FIXED_DEPTH = re.compile(r"^flight at frame (\d+): fixed-depth fit failed: (.+)$", re.S)
_NO_SHOT = re.compile(r"^no shot found\b")
_CALIBRATION = re.compile(r"calibration points?|reprojection error|^point .+ (rejected|behind the camera)")

#: For each reason a flight is not a shot (shots/decide.py), by its wording: a short form, plain words
#: with what to do, and the actions.
_DECISIONS: tuple[tuple[re.Pattern[str], str, str, tuple[str, ...]], ...] = (
    (re.compile(r"implausible release speed ([-\d.]+) m/s"), "release speed {0} m/s, not a shot's",
     "the fitted release speed is {0} m/s, outside the 1.5-16 m/s a shot has: a track that jumps between "
     "objects or a calibration far off gives such speeds. Step to the flight and click the ball to fit it "
     "by hand; if a fit by hand is as far off, re-calibrate.", (CLICK, RECALIBRATE)),
    (re.compile(r"leaves at ([-\d.]+) deg"), "the ball leaves at {0} deg, falling",
     "the ball leaves at {0} deg, falling rather than shot upward: often a ball dropping off the rim or the "
     "board. If this was a shot, its release is earlier: set the release frame and click the ball.",
     (RELEASE, CLICK)),
    (re.compile(r"not ballistic \(fit residual ([-\d.]+) px\)"), "not one free flight (residual {0} px)",
     "the track does not follow one free flight (fit residual {0} px, a flight fits within 6 px): the "
     "tracker mixed the ball with something else. Click the ball in a few frames to fit it by hand.",
     (CLICK,)),
    (re.compile(r"peaks at ([-\d.]+) m, ([-\d.]+) m below the rim"), "peaks {1} m below the rim",
     "the ball peaks at {0} m, {1} m below the rim: a dribble, a toss or a bounce. If this was a shot, the "
     "calibration's heights are off (check the rim point): re-calibrate.", (RECALIBRATE, CLICK)),
    (re.compile(r"direction changes by ([-\d.]+) deg"), "starts like a bounce (turns {0} deg)",
     "the ball's direction changes by {0} deg where the flight starts, so the engine took the start for a "
     "bounce. If the ball left the hand there, set the release frame and click the ball.", (RELEASE, CLICK)),
    (re.compile(r"did not converge"), "the fit did not converge",
     "the 3D fit did not converge on this track. Click the ball in a few frames to fit it by hand.", (CLICK,)),
)
_STAGE_ORDER = {"shot decision": 0, "fit": 0, "tracking": 1, "calibration": 2}


def _decision(reason: str) -> tuple[str, str, list[str]]:
    for pattern, short, words, actions in _DECISIONS:
        m = pattern.search(reason)
        if m:
            return short.format(*m.groups()), words.format(*m.groups()), list(actions)
    return reason, f"{reason}. If this was a shot, click the ball in a few frames to fit it by hand.", [CLICK]


def no_shot_reasons(warnings: Iterable[str]) -> list[dict[str, Any]]:
    """The result's warnings as reasons: ``{stage, frames, short, text, actions, warning}``, flights first.

    ``stage``: ``shot decision`` (a flight was fitted and judged not a shot), ``fit`` (its fit failed),
    ``tracking`` (the engine's "no shot found" when no flight was seen at all) or ``calibration``;
    ``frames``: the flight's first and last frame, or None; ``short``: a few words with the engine's
    numbers; ``text``: plain words with the numbers and what to do; ``actions``: of ``RECALIBRATE``,
    ``RELEASE``, ``CLICK``; ``warning``: the engine's wording.
    """
    out: list[dict[str, Any]] = []
    warnings = [str(w) for w in warnings]
    flights = sum(1 for w in warnings if _NOT_A_SHOT.match(w) or _SKIPPED.match(w) or _FIXED_DEPTH.match(w))
    for w in warnings:
        if m := _NOT_A_SHOT.match(w):
            a, b = int(m.group(1)), int(m.group(2))
            short, text, actions = _decision(m.group(3).strip())
            out.append({"stage": "shot decision", "frames": [a, b], "short": f"frames {a}-{b}: {short}",
                        "text": f"Flight at frames {a}-{b}: {text}", "actions": actions, "warning": w})
        elif m := (_SKIPPED.match(w) or _FIXED_DEPTH.match(w)):
            a = int(m.group(1))
            out.append({"stage": "fit", "frames": [a, a], "short": f"flight from frame {a}: the fit failed",
                        "text": f"Flight from frame {a}: the fit failed ({m.group(2)}). Click the ball in a few "
                                "frames to fit it by hand.", "actions": [CLICK], "warning": w})
        elif _CALIBRATION.search(w):
            out.append({"stage": "calibration", "frames": None, "short": w,
                        "text": f"Calibration: {w}. A weak calibration moves every 3D figure: re-calibrate.",
                        "actions": [RECALIBRATE], "warning": w})
        elif _NO_SHOT.match(w) and not flights:
            out.append({"stage": "tracking", "frames": None, "short": "no flight of the ball was tracked",
                        "text": "The tracker followed the ball through the air in no part of the clip: there "
                                "was no candidate flight to fit. Check that the ball is in view and the camera "
                                "does not move, or click the ball in 5 or more frames of its flight to fit the "
                                "shot by hand.", "actions": [CLICK], "warning": w})
    return sorted(out, key=lambda r: _STAGE_ORDER[r["stage"]])


def outcome(result: Mapping[str, Any] | None, n_shots: int) -> dict[str, Any]:
    """What a succeeded job came to: ``{n_shots, summary, facts, reasons}`` (reasons only without a shot).

    ``n_shots`` counts the job's shots (those the engine found and those fitted by hand); ``facts`` are
    the numbers behind the summary: frames analysed, the candidate flights judged, the calibration's RMS.
    """
    doc = result or {}
    warnings = [str(w) for w in doc.get("warnings") or []]
    reasons = no_shot_reasons(warnings) if n_shots == 0 else []
    vid = doc.get("video") or {}
    cal = doc.get("calibration") or {}
    flights = sum(1 for r in reasons if r["frames"] is not None)
    facts = {"frames": vid.get("frame_count"), "duration_s": vid.get("duration_s"), "flights": flights,
             "calibration_rms_px": cal.get("reprojection_error_px"),
             "found": len(doc.get("shots") or []), "warnings": len(warnings)}
    if n_shots:
        summary = f"{n_shots} shot{'s' if n_shots != 1 else ''}"
    elif reasons:
        more = f" (and {len(reasons) - 1} more)" if len(reasons) > 1 else ""
        summary = f"no shot found: {reasons[0]['short']}{more}"
    else:
        summary = "no shot found" + (f": {warnings[-1]}" if warnings else "")
    return {"n_shots": n_shots, "summary": summary, "facts": facts, "reasons": reasons}


def outcomes(session: Session, jobs: Sequence[Job]) -> dict[str, dict[str, Any]]:
    """``outcome`` of each succeeded job of ``jobs`` (by id): one count query, and the result document
    read only for the jobs without a shot (the library loads its jobs without their results)."""
    done = [j.id for j in jobs if j.state == JobState.SUCCEEDED]
    if not done:
        return {}
    counts: dict[str, int] = {}
    for start in range(0, len(done), 500):
        chunk = done[start:start + 500]
        for job_id, n in session.execute(select(Shot.job_id, func.count(func.distinct(Shot.index)))
                                         .where(Shot.job_id.in_(chunk)).group_by(Shot.job_id)):
            counts[job_id] = int(n)
    empty = [i for i in done if not counts.get(i)]
    results: dict[str, Any] = {}
    for start in range(0, len(empty), 500):
        for job_id, result in session.execute(select(Job.id, Job.result).where(Job.id.in_(empty[start:start + 500]))):
            results[job_id] = result
    return {i: outcome(results.get(i), counts.get(i, 0)) for i in done}
