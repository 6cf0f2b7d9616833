"""Session summaries: every shot of a player or of a day, their consistency, and the session CSV.

A session key is a player's name or a day ``YYYY-MM-DD``. Each clip counts with the latest version of
every shot of its latest succeeded analysis; clips without a session date count on the day they were
uploaded (UTC); shots the coach excluded are left out.
"""

from __future__ import annotations

import datetime as dt
import math
import re
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.config import Settings
from app.models import Shot, Video
from app.services import csv_export, jobs, shots, views

_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")

CSV_COLUMNS = ("n", "player", "session_date", "clip", "video_id", "job_id", "index", "version",
               "release_frame", "release_time_s", "release_x_m", "release_y_m", "release_z_m",
               "release_height_m", "speed_mps", "speed_unc_mps", "elevation_deg", "elevation_unc_deg",
               "azimuth_deg", "azimuth_unc_deg", "entry_angle_deg", "apex_height_m", "rmse_px", "method")

STAT_FIELDS = (("speed_mps", "Release speed", "m/s"), ("elevation_deg", "Elevation", "deg"),
               ("azimuth_deg", "Azimuth", "deg"), ("release_height_m", "Release height", "m"),
               ("entry_angle_deg", "Entry angle", "deg"), ("apex_height_m", "Apex height", "m"))


def session_filter(key: str) -> tuple[str, Any]:
    """``("date", date)`` for a ``YYYY-MM-DD`` key that is a real day, else ``("player", key)``."""
    if _DATE_RE.match(key):
        try:
            return "date", dt.date.fromisoformat(key)
        except ValueError:
            pass
    return "player", key


def index(session: Session) -> tuple[list[str], list[str]]:
    """(players, days) that have clips: players sorted, days (``YYYY-MM-DD``) newest first."""
    videos = session.scalars(select(Video)).all()
    players = sorted({v.player for v in videos if v.player})
    days = sorted({(v.session_date or v.created_at.date()).isoformat() for v in videos}, reverse=True)
    return players, days


def session_shots(session: Session, *, key: str, settings: Settings) -> list[dict[str, Any]]:
    """Latest version of every shot of the latest succeeded job of each matching clip, in time order,
    numbered from 1 (``n``)."""
    kind, value = session_filter(key)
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
        job = jobs.latest_succeeded_job(session, video_id=v.id)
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
                doc = shots.shot_doc(settings, job, r) or {}
                entry = (doc.get("rim") or {}).get("entry_angle_deg", doc.get("entry_angle_deg"))
            out.append({
                "shot_id": r.id, "job_id": job.id, "video_id": v.id, "clip": v.original_name,
                "player": v.player, "session_date": views.iso(v.session_date), "index": r.index,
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


def session_stats(session_shots: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """n, mean, SD (n >= 2), min and max of each parameter in ``STAT_FIELDS`` over finite values."""
    stats = []
    for key, label, unit in STAT_FIELDS:
        vals = [float(s[key]) for s in session_shots if s.get(key) is not None and math.isfinite(float(s[key]))]
        stats.append({"key": key, "label": label, "unit": unit, "n": len(vals),
                      "mean": statistics.fmean(vals) if vals else None,
                      "sd": statistics.stdev(vals) if len(vals) >= 2 else None,
                      "min": min(vals) if vals else None, "max": max(vals) if vals else None})
    return stats


def session_csv(session: Session, *, key: str, settings: Settings) -> tuple[str, str]:
    """(CSV text, download file name) of the session's shots: one row per shot, SI units in the names."""
    text = csv_export.csv_text(CSV_COLUMNS, session_shots(session, key=key, settings=settings))
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("_") or "session"
    return text, f"monoshot-{safe}.csv"
