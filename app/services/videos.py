"""Video use cases: upload (stream, identify, probe, dedupe, store), list, tags, frames, delete.

The API process only *probes* a container and decodes *single* frames for review (docs/architecture.md, rule 3);
whole videos are decoded by the worker's child process.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import threading
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app import storage
from app.config import Settings
from app.db import read_transaction, write_transaction
from app.errors import Conflict, NotFound, Unprocessable
from app.models import Job, JobState, Video, new_id

log = logging.getLogger(__name__)

#: Without flock(2) (not POSIX), files in videos/ without a row are removed at start-up only once
#: older than this (a concurrent upload moves its file in a moment before committing its row).
#: With it, a live upload holds its file's owner lock until the row commits (app/storage.py).
ORPHAN_MIN_AGE_S = 600.0
MAX_PLAYER_CHARS = 200
MAX_NOTES_CHARS = 10_000
JPEG_QUALITY = 90
#: Frame decodes running at once in this process: a review page asking for many frames must not
#: take every core from the API (the decoder may have to run forward from a keyframe).
MAX_CONCURRENT_DECODES = 2
_decode_slots = threading.BoundedSemaphore(MAX_CONCURRENT_DECODES)


@dataclass(frozen=True)
class UploadOutcome:
    """The stored (or already existing) video and whether this request created it."""

    video: Video
    created: bool


# --------------------------------------------------------------------------------------------------
# Probe (engine adapter)
# --------------------------------------------------------------------------------------------------

def probe_video(path: Path, *, settings: Settings) -> Any:
    """Probe a container (no full decode) and enforce the service's limits.

    Returns:
        The engine's ``VideoInfo``.

    Raises:
        Unprocessable: not decodable, or over the frame size / duration / frame-rate limits.
    """
    from worker.pipeline.errors import VideoError, VideoLimitsExceeded
    from worker.pipeline.video.decode import probe

    try:
        info = probe(path, max_side_px=max(settings.max_video_width, settings.max_video_height),
                     max_duration_s=settings.max_duration_s, max_fps=settings.max_fps)
    except VideoLimitsExceeded as exc:
        raise Unprocessable(f"video refused: {exc}", code=exc.code) from exc
    except VideoError as exc:
        raise Unprocessable(f"not a decodable video: {exc}", code=exc.code) from exc
    fps = float(info.fps)
    problems = []
    if info.width > settings.max_video_width or info.height > settings.max_video_height:
        problems.append(f"frame size {info.width}x{info.height} exceeds "
                        f"{settings.max_video_width}x{settings.max_video_height}")
    if info.duration_s > settings.max_duration_s:
        problems.append(f"duration {info.duration_s:.0f} s exceeds {settings.max_duration_s:.0f} s")
    if fps > settings.max_fps:
        problems.append(f"frame rate {fps:.1f} fps exceeds {settings.max_fps:.0f} fps")
    if info.width <= 0 or info.height <= 0 or fps <= 0:
        problems.append("the container declares no frame size or frame rate")
    if problems:
        raise Unprocessable("video refused: " + "; ".join(problems), code="video_limits")
    return info


# --------------------------------------------------------------------------------------------------
# Upload
# --------------------------------------------------------------------------------------------------

async def upload_video(
    *,
    stream: AsyncIterator[bytes],
    content_type: str | None,
    settings: Settings,
    session_factory: sessionmaker[Session],
) -> UploadOutcome:
    """Receive, identify, probe, dedupe and store one uploaded video.

    Order: stream to ``tmp/`` (size limit, magic bytes) -> same SHA-256 already stored? return it ->
    move to ``videos/<id>.<ext>`` -> probe -> insert the row. Any failure removes the file.
    """
    received = await storage.receive_upload(stream, content_type=content_type, settings=settings)
    try:
        return await run_in_threadpool(_store_received, received, settings, session_factory)
    finally:
        # The owner lock goes last: until the row is committed or the file removed, a starting
        # process's cleanup must see the file as a live upload's (docs/reliability.md, U9).
        try:
            received.temp_path.unlink(missing_ok=True)
        finally:
            received.lock.release()


def _existing_by_sha(session: Session, sha256: str) -> Video | None:
    return session.scalar(select(Video).where(Video.sha256 == sha256))


def _store_received(received: storage.ReceivedUpload, settings: Settings,
                    factory: sessionmaker[Session]) -> UploadOutcome:
    with factory() as session:
        existing = _existing_by_sha(session, received.sha256)
        if existing is not None:
            return UploadOutcome(existing, created=False)
    video_id = new_id()
    stored_name = f"{video_id}.{received.container}"
    final = storage.video_path(settings, stored_name)
    os.replace(received.temp_path, final)
    keep = False
    try:
        info = probe_video(final, settings=settings)
        fps_frac = info.fps
        video = Video(
            id=video_id, sha256=received.sha256,
            original_name=storage.sanitize_display_name(received.filename), stored_name=stored_name,
            size_bytes=received.size_bytes, fps=float(fps_frac), fps_num=int(fps_frac.numerator),
            fps_den=int(fps_frac.denominator), frame_count=int(info.frame_count), width=int(info.width),
            height=int(info.height), duration_s=float(info.duration_s), codec=str(info.codec or ""),
            notes="",
        )
        with factory() as session:
            try:
                with write_transaction(session):
                    session.add(video)
            except IntegrityError:
                # The same bytes were stored by a concurrent upload between our check and insert.
                session.rollback()
                existing = _existing_by_sha(session, received.sha256)
                if existing is None:
                    raise
                return UploadOutcome(existing, created=False)
        keep = True
        log.info("video %s stored (%d bytes, %dx%d, %d frames)", video_id, received.size_bytes,
                 video.width, video.height, video.frame_count)
        return UploadOutcome(video, created=True)
    finally:
        if not keep:
            final.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------------
# Queries and tags
# --------------------------------------------------------------------------------------------------

def get_video(session: Session, *, video_id: str) -> Video:
    """The video or NotFound (malformed ids are simply unknown)."""
    video = find_video(session, video_id=video_id)
    if video is None:
        raise NotFound(f"no video {video_id!r}")
    return video


def find_video(session: Session, *, video_id: str) -> Video | None:
    """The video, or None when there is none with this id."""
    return session.get(Video, video_id) if storage.is_valid_id(video_id) else None


def list_videos(session: Session, *, player: str | None = None, limit: int = 100, offset: int = 0) -> Sequence[Video]:
    """Newest first."""
    stmt = select(Video).order_by(Video.created_at.desc(), Video.id)
    if player is not None:
        stmt = stmt.where(Video.player == player)
    return session.scalars(stmt.limit(limit).offset(offset)).all()


def _clean_text(value: str, limit: int, *, single_line: bool) -> str:
    import unicodedata

    keep_ws = "" if single_line else "\n\t"
    cleaned = "".join(ch for ch in value
                      if ch in keep_ws or unicodedata.category(ch) not in ("Cc", "Cf", "Co", "Cn"))
    cleaned = " ".join(cleaned.split()) if single_line else cleaned.strip()
    return cleaned[:limit]


def update_tags(session: Session, *, video_id: str, changes: dict[str, Any]) -> Video:
    """Set ``original_name`` (rename), ``player``, ``session_date`` and/or ``notes`` (keys present in
    ``changes`` only).

    Raises:
        NotFound: unknown video.
        Unprocessable: a blank name (or ``null``, or one of invisible characters only): a clip always
            has a name.
    """
    name = None
    if "original_name" in changes:
        raw = changes["original_name"]
        # A typed name, not a path: "Ann 12/3" stays one name (the upload rule keeps a path's last part).
        # Blankness is judged after cleaning: zero-width or format characters alone are no name either.
        name = storage.clean_display_name(raw.replace("/", "-").replace("\\", "-")) if isinstance(raw, str) else ""
        if not name:
            raise Unprocessable("original_name: a clip needs a name (not blank or invisible characters only)")
    with write_transaction(session):
        video = get_video(session, video_id=video_id)
        if name is not None:
            video.original_name = name
        if "player" in changes:
            player = changes["player"]
            video.player = _clean_text(player, MAX_PLAYER_CHARS, single_line=True) or None if player else None
        if "session_date" in changes:
            value = changes["session_date"]
            video.session_date = value if (value is None or isinstance(value, dt.date)) else dt.date.fromisoformat(value)
        if "notes" in changes:
            video.notes = _clean_text(changes["notes"] or "", MAX_NOTES_CHARS, single_line=False)
    return video


def set_tags(session: Session, *, video_id: str, player: str | None = None, session_date: str | None = None,
             notes: str | None = None) -> Video:
    """The library's tag form: ``None`` leaves a tag as it is, an empty (or blank) player or date clears
    it; ``session_date`` is ``YYYY-MM-DD``. Text is cleaned by ``update_tags`` like the REST route's.

    Raises:
        NotFound: unknown video (judged before the form's values).
        Unprocessable: a session date that is not ``YYYY-MM-DD``.
    """
    get_video(session, video_id=video_id)
    changes: dict[str, Any] = {}
    if player is not None:
        changes["player"] = player.strip() or None
    if session_date is not None:
        text = session_date.strip()
        try:
            changes["session_date"] = dt.date.fromisoformat(text) if text else None
        except ValueError as exc:
            raise Unprocessable("session date must be YYYY-MM-DD") from exc
    if notes is not None:
        changes["notes"] = notes
    return update_tags(session, video_id=video_id, changes=changes)


def delete_video(session: Session, *, video_id: str, settings: Settings) -> None:
    """Delete a video, its jobs, shots and cached frames; refused while a job on it is queued/running."""
    with write_transaction(session):
        video = get_video(session, video_id=video_id)
        active = session.scalar(
            select(func.count()).select_from(Job)
            .where(Job.video_id == video.id, Job.state.in_([JobState.QUEUED, JobState.RUNNING]))
        )
        if active:
            raise Conflict(f"video {video_id} has {active} queued or running job(s); cancel them first")
        stored_name = video.stored_name
        # Core delete: the database's ON DELETE CASCADE removes jobs, attempts and shots in one go.
        session.execute(delete(Video).where(Video.id == video.id))
    storage.video_path(settings, stored_name).unlink(missing_ok=True)
    cache = storage.frame_cache_dir(settings, video_id)
    if cache.is_dir():
        for entry in cache.iterdir():
            entry.unlink(missing_ok=True)
        cache.rmdir()


# --------------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FrameSource:
    """What decoding a frame needs from a video's row (read first, on a session closed before the decode)."""

    video_id: str
    stored_name: str
    frame_count: int


def frame_source(session: Session, *, video_id: str, index: int, settings: Settings) -> FrameSource:
    """The row facts for frame ``index`` of a video.

    Raises:
        NotFound: unknown video, or an index outside ``0 .. frame_count-1``.
    """
    video = get_video(session, video_id=video_id)
    if index < 0 or (video.frame_count >= 0 and index >= video.frame_count):
        raise NotFound(f"video {video_id} has frames 0..{video.frame_count - 1}; no frame {index}")
    return FrameSource(video.id, video.stored_name, video.frame_count)


def render_frame(source: FrameSource, *, index: int, settings: Settings) -> Path:
    """Path of the JPEG of frame ``index`` (0-based), decoded frame-accurately and cached on disk.
    No database access (the decode may take a while).

    Raises:
        NotFound: the video file vanished, or the frame is beyond the last one.
        Unprocessable: the frame cannot be decoded.
        OSError: the cache cannot be written (ENOSPC: HTTP 507, app/errors.py).
    """
    import cv2

    from worker.pipeline.errors import VideoError

    video_id = source.video_id
    cached = storage.frame_cache_path(settings, video_id, index)
    if cached.is_file():
        return cached
    path = storage.video_path(settings, source.stored_name)
    if not path.is_file():
        raise NotFound(f"the file of video {video_id} is missing")
    from worker.pipeline.video.decode import read_frame

    try:
        with _decode_slots:
            if cached.is_file():  # decoded by a request that held the slot before us
                return cached
            frame = read_frame(path, index)
    except VideoError as exc:
        if exc.code == "frame_out_of_range":
            raise NotFound(f"video {video_id} has no frame {index}") from exc
        raise Unprocessable(f"frame {index} of video {video_id} cannot be decoded: {exc}", code=exc.code) from exc
    ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), JPEG_QUALITY])
    if not ok:
        raise Unprocessable(f"frame {index} could not be encoded as JPEG")
    storage.atomic_write_bytes(cached, buf.tobytes())
    return cached


def frame_jpeg(session: Session, *, video_id: str, index: int, settings: Settings) -> Path:
    """``frame_source`` then ``render_frame``; the read transaction ends before the decode, so the
    session's connection goes back to the pool while the frame is decoded."""
    with read_transaction(session):
        source = frame_source(session, video_id=video_id, index=index, settings=settings)
    return render_frame(source, index=index, settings=settings)


# --------------------------------------------------------------------------------------------------
# Maintenance
# --------------------------------------------------------------------------------------------------

def cleanup_storage(*, settings: Settings, session_factory: sessionmaker[Session],
                    now: float | None = None, orphan_min_age_s: float = ORPHAN_MIN_AGE_S) -> int:
    """Remove what a crash left and no live process owns (docs/reliability.md, U8 and U9); returns the count.

    - partial uploads in ``tmp/`` whose owner lock nobody holds (``storage.remove_unowned_partials``);
    - files in ``videos/`` that no row references and whose owner lock nobody holds (an upload
      killed between moving its file in and committing its row). A file is removed only after its
      lock is taken AND a second look finds no row for it, so an upload that committed meanwhile
      keeps its file; a file a row references is never touched. Nothing is removed from
      ``videos/`` when the rows cannot be read.

    Each removal is logged with the file's name. ``now``, ``orphan_min_age_s``: only without
    flock(2), where an unreferenced file younger than that is kept.
    """
    now = time.time() if now is None else now
    removed = len(storage.remove_unowned_partials(settings, now=now))
    if not settings.videos_dir.is_dir():
        return removed
    with session_factory() as session:
        known = set(session.scalars(select(Video.stored_name)).all())
    for entry in sorted(settings.videos_dir.iterdir()):
        if entry.name in known or entry.is_symlink() or not entry.is_file():
            continue
        if not storage.OWNER_LOCKS and now - entry.stat().st_mtime <= orphan_min_age_s:
            continue
        lock = storage.take_unowned(entry)
        if lock is None:
            log.info("keeping %s: a live upload is storing it", entry.name)
            continue
        try:
            with session_factory() as session:
                if session.scalar(select(Video.id).where(Video.stored_name == entry.name)) is not None:
                    continue  # committed while we looked
            entry.unlink(missing_ok=True)
            log.info("removed orphan upload %s (no database row, no live owner)", entry.name)
            removed += 1
        finally:
            lock.release()
    return removed
