"""Every path under ``settings.data_dir``, streamed uploads and atomic writes.

Layout::

    data_dir/
      monoshot.db            SQLite (default database_url)
      videos/<id>.<ext>      uploads under server-chosen names (never the client's)
      tmp/upload-*.part      partial uploads (same filesystem as videos/, so the final rename is atomic)
                             held under an flock(2) by their process until the row commits
      cache/frames/<video_id>/<n>.jpg   decoded review frames (derived, may be deleted at any time)

Uploads follow OWASP's file-upload guidance: the size limit is enforced before and while the body is
read, the content is identified by its bytes (not the client's name or type), and the multipart body
is parsed as a stream straight to a temporary file with a running SHA-256, so memory stays bounded
whatever the size.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import re
import time
import unicodedata
import uuid
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import anyio.to_thread
from python_multipart.multipart import MultipartParseError, MultipartParser, parse_options_header

from app.config import Settings
from app.errors import (
    BadRequest,
    InsufficientStorage,
    PayloadTooLarge,
    Unprocessable,
    UnsupportedMediaType,
)

log = logging.getLogger(__name__)

#: Multipart framing around the file (boundaries, part headers, small fields) allowed on top of
#: ``max_upload_bytes`` when judging a Content-Length.
MULTIPART_SLACK_BYTES = 64 * 1024
#: Bytes kept from the start of the file for the magic-bytes check.
HEAD_BYTES = 64
MAX_DISPLAY_NAME_CHARS = 200
#: Without flock(2) (not POSIX) a partial upload is taken for a crash's leftover once older than this
#: (an upload in progress keeps touching its file, so its mtime stays fresh).
STALE_TMP_S = 3600.0
_NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: start-up cleanup falls back to file ages
    fcntl = None  # type: ignore[assignment]
#: Whether ownership of upload files is known from locks (else from their age).
OWNER_LOCKS = fcntl is not None
_ID_RE = re.compile(r"^[0-9a-f]{32}$")


# --------------------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------------------

def is_valid_id(value: str) -> bool:
    """True for our row ids (32 lowercase hex); anything else never reaches the filesystem."""
    return bool(_ID_RE.match(value))


def _inside(base: Path, path: Path) -> Path:
    # Defence in depth: even our own names must resolve inside data_dir.
    resolved = path.resolve()
    if not resolved.is_relative_to(base.resolve()):
        raise ValueError(f"path {path} escapes {base}")
    return resolved


def video_path(settings: Settings, stored_name: str) -> Path:
    """Absolute path of a stored video."""
    return _inside(settings.videos_dir, settings.videos_dir / stored_name)


def frame_cache_path(settings: Settings, video_id: str, index: int) -> Path:
    """Cached JPEG of one frame."""
    if not is_valid_id(video_id) or index < 0:
        raise ValueError("bad video id or frame index")
    return _inside(settings.cache_dir, settings.cache_dir / "frames" / video_id / f"{index}.jpg")


def frame_cache_dir(settings: Settings, video_id: str) -> Path:
    if not is_valid_id(video_id):
        raise ValueError("bad video id")
    return _inside(settings.cache_dir, settings.cache_dir / "frames" / video_id)


def refit_path(settings: Settings, shot_id: str) -> Path:
    """The full shot document of a coach's re-fit (versions > 1), ``data_dir/refits/<shot_id>.json``."""
    # Shot ids are server-made uuid4 hex; anything else must never become a path.
    if not is_valid_id(shot_id):
        raise ValueError(f"not a shot id: {shot_id!r}")
    return _inside(settings.data_dir, settings.data_dir / "refits" / f"{shot_id}.json")


def ensure_dirs(settings: Settings) -> None:
    for path in (settings.data_dir, settings.videos_dir, settings.tmp_dir, settings.cache_dir):
        path.mkdir(parents=True, exist_ok=True)


def atomic_write_bytes(path: Path, data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` to ``path`` so readers see the old file or the whole new one, never a part.

    ``fsync``: flush the bytes to disk before the rename (a document a database row will point at).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------------
# Ownership of upload files (docs/reliability.md, U9)
# --------------------------------------------------------------------------------------------------
#
# An upload's file, from its first byte in tmp/ until its row is committed (or the file removed),
# is held under an exclusive flock(2) by the process receiving it. The kernel drops the lock when
# that process dies, however it dies (kill -9 included), so at start-up a file nobody holds is a
# crash's leftover, whatever its age, and a file someone holds belongs to a live upload (another
# API process on the same data dir), whatever its age. The lock is on its own descriptor (closing
# the write handle keeps it) and follows the inode through the rename into videos/.


class OwnerLock:
    """An exclusive flock(2) held on a file by this process; ``release`` drops it (idempotent)."""

    def __init__(self, fd: int | None) -> None:
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)  # closing the descriptor drops its lock


def _lock_fd(path: Path) -> int | None:
    """A read descriptor of ``path`` holding an exclusive lock, or ``None`` when another process holds one."""
    assert fcntl is not None
    # O_NONBLOCK: a FIFO in place of a file must not hang the opener; O_NOFOLLOW: no symbolic links.
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def create_owned(next_path: Callable[[], Path]) -> tuple[Path, BinaryIO, OwnerLock]:
    """Create a new file (``next_path()``, exclusively) with its owner lock already held.

    Between creating a file and locking it a starting process's cleanup could take the file for a
    leftover; then it is locked by that cleanup or already unlinked, and a fresh name is tried.

    Returns:
        (path, binary write handle, the lock). Close the handle when written; release the lock
        only once a row references the file or the file is removed.
    """
    for _ in range(5):
        path = next_path()
        fh = open(path, "xb")  # noqa: SIM115 (returned to the caller)
        if fcntl is None:
            return path, fh, OwnerLock(None)
        try:
            fd = _lock_fd(path)
        except OSError:
            fh.close()
            raise
        if fd is not None and os.fstat(fd).st_nlink > 0:
            return path, fh, OwnerLock(fd)
        if fd is not None:
            os.close(fd)
        fh.close()
    raise OSError(errno.EAGAIN, "could not create an upload file that stays ours")


def take_unowned(path: Path) -> OwnerLock | None:
    """The lock of a regular file no live process holds (the caller may remove it), else ``None``.

    Without flock(2) every file is taken: callers decide by age then."""
    if fcntl is None:
        return OwnerLock(None)
    try:
        fd = _lock_fd(path)
    except (FileNotFoundError, IsADirectoryError):
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # a symbolic link: never ours
            return None
        raise
    return OwnerLock(fd) if fd is not None else None


def remove_unowned_partials(settings: Settings, *, now: float | None = None, max_age_s: float = STALE_TMP_S) -> list[str]:
    """Delete the partial uploads (``tmp/upload-*.part``) that no live process owns: what a crash
    (kill -9, power loss) left behind. Each removal is logged; returns the names removed.

    ``now``, ``max_age_s``: only without flock(2), where a partial upload older than that is taken
    for a leftover."""
    now = time.time() if now is None else now
    removed: list[str] = []
    if not settings.tmp_dir.is_dir():
        return removed
    for entry in sorted(settings.tmp_dir.iterdir()):
        if not entry.name.startswith("upload-") or entry.is_symlink() or not entry.is_file():
            continue
        if not OWNER_LOCKS and now - entry.stat().st_mtime <= max_age_s:
            continue
        lock = take_unowned(entry)
        if lock is None:
            log.info("keeping partial upload %s: a live process is receiving it", entry.name)
            continue
        try:
            entry.unlink(missing_ok=True)
            log.info("removed partial upload %s (left by a process that is gone)", entry.name)
            removed.append(entry.name)
        finally:
            lock.release()
    return removed


# --------------------------------------------------------------------------------------------------
# Names and content identification
# --------------------------------------------------------------------------------------------------

def sanitize_display_name(raw: str | None) -> str:
    """A safe display name from a client's filename.

    Keeps only the last path component (``/`` and ``\\`` both separate), drops NUL, control, format
    (bidi overrides, zero-width) and other invisible characters, normalises to NFC, trims whitespace
    and dots at the ends and caps the length (keeping the extension). Empty -> ``"video"``. The result
    is metadata only; it never names a file on disk, and it is still escaped wherever it is shown.
    """
    return clean_display_name(raw) or "video"


def clean_display_name(raw: str | None) -> str:
    """``sanitize_display_name`` without the fallback: ``""`` when nothing visible is left (a name of
    zero-width or format characters only), so a rename can refuse it."""
    if not raw:
        return ""
    name = unicodedata.normalize("NFC", raw)
    name = re.split(r"[/\\]", name)[-1]
    # Cc: control (NUL, newlines, ESC); Cf: format (RLO/LRO bidi overrides, ZWJ, BOM); Co/Cn: private/unassigned.
    name = "".join(ch for ch in name if unicodedata.category(ch) not in ("Cc", "Cf", "Co", "Cn", "Zl", "Zp"))
    name = " ".join(name.split())
    name = name.strip(" .")
    if len(name) > MAX_DISPLAY_NAME_CHARS:
        stem, dot, ext = name.rpartition(".")
        if dot and 0 < len(ext) <= 8:
            name = stem[: MAX_DISPLAY_NAME_CHARS - len(ext) - 1].rstrip(" .") + "." + ext
        else:
            name = name[:MAX_DISPLAY_NAME_CHARS].rstrip(" .")
    return name


_QUICKTIME_ATOMS = {b"ftyp", b"moov", b"mdat", b"wide", b"free", b"skip", b"pnot"}


def sniff_container(head: bytes) -> str:
    """Identify a video container from the first bytes of a file.

    Args:
        head: the first ``HEAD_BYTES`` (or all, if shorter) bytes.

    Returns:
        A file extension for the stored name: ``"mp4"`` (MP4/MOV/3GP ISO-BMFF), ``"mov"``
        (QuickTime without ftyp), ``"mkv"`` (Matroska/WebM EBML) or ``"avi"``.

    Raises:
        Unprocessable: empty file.
        UnsupportedMediaType: anything else (with what it looks like when we know).
    """
    if not head:
        raise Unprocessable("the file is empty")
    if len(head) >= 8 and head[4:8] == b"ftyp":
        brand = head[8:12]
        return "mov" if brand == b"qt  " else "mp4"
    if len(head) >= 8 and head[4:8] in _QUICKTIME_ATOMS:
        return "mov"
    if head.startswith(b"\x1a\x45\xdf\xa3"):
        return "mkv"
    if head.startswith(b"RIFF") and head[8:12] == b"AVI ":
        return "avi"
    stripped = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if stripped.startswith(b"#EXTM3U") or stripped.startswith(b"#EXT"):
        raise UnsupportedMediaType("an HLS/M3U playlist is not a video file; upload the video itself")
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        raise UnsupportedMediaType("a PNG image is not a video; upload MP4, MOV, MKV/WebM or AVI")
    if head.startswith(b"\xff\xd8\xff"):
        raise UnsupportedMediaType("a JPEG image is not a video; upload MP4, MOV, MKV/WebM or AVI")
    if head.startswith(b"GIF8"):
        raise UnsupportedMediaType("a GIF image is not supported; upload MP4, MOV, MKV/WebM or AVI")
    raise UnsupportedMediaType("not a recognised video container (expected MP4/MOV, Matroska/WebM or AVI)")


# --------------------------------------------------------------------------------------------------
# Streaming multipart upload
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReceivedUpload:
    """A fully received upload, still in its temporary file.

    Attributes:
        temp_path: the temporary file inside ``data_dir/tmp`` (the caller moves or removes it).
        size_bytes: file size.
        sha256: hex digest of the content.
        filename: the client's filename, raw (sanitise before use).
        container: the extension chosen by ``sniff_container``.
        lock: the file's owner lock (``create_owned``); the caller releases it once a row references
            the file or the file is removed.
    """

    temp_path: Path
    size_bytes: int
    sha256: str
    filename: str | None
    container: str
    lock: OwnerLock = field(default_factory=lambda: OwnerLock(None))


def content_length_exceeds(header: str | None, settings: Settings) -> bool:
    """True when a declared Content-Length already exceeds the limit (check BEFORE reading a byte)."""
    if header is None:
        return False
    try:
        declared = int(header)
    except ValueError as exc:
        raise BadRequest("Content-Length is not a number") from exc
    return declared > settings.max_upload_bytes + MULTIPART_SLACK_BYTES


def too_large_error(settings: Settings) -> PayloadTooLarge:
    return PayloadTooLarge(
        f"the upload exceeds the limit of {settings.max_upload_bytes} bytes (MONOSHOT_MAX_UPLOAD_BYTES)",
        limit_bytes=settings.max_upload_bytes,
    )


class _FileSink:
    """Receives multipart callbacks; writes the ``file`` part to disk with a running SHA-256."""

    MAX_PARTS = 16
    MAX_FIELD_BYTES = 64 * 1024

    def __init__(self, settings: Settings, field_name: str) -> None:
        self.settings = settings
        self.field_name = field_name
        self.path = self._new_path()
        self.fh: object | None = None
        self.lock = OwnerLock(None)
        self.sha = hashlib.sha256()
        self.size = 0
        self.head = b""
        self.container: str | None = None
        self.filename: str | None = None
        self.found = False
        self.parts = 0
        self.field_bytes = 0
        self._header_field = b""
        self._header_value = b""
        self._headers: dict[bytes, bytes] = {}
        self._in_file = False

    def _new_path(self) -> Path:
        return self.settings.tmp_dir / f"upload-{uuid.uuid4().hex}.part"

    # python-multipart callbacks (data[start:end] is valid only during the call)
    def on_part_begin(self) -> None:
        self.parts += 1
        if self.parts > self.MAX_PARTS:
            raise BadRequest("too many multipart parts")
        self._headers = {}
        self._in_file = False

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._header_field.strip().lower()] = self._header_value.strip()
        self._header_field = b""
        self._header_value = b""

    def on_headers_finished(self) -> None:
        _, params = parse_options_header(self._headers.get(b"content-disposition", b""))
        name = params.get(b"name", b"").decode("utf-8", "replace")
        if name == self.field_name and self.found:
            raise BadRequest(f"send one video per upload (the field '{self.field_name}' came twice)")
        if name == self.field_name:
            self.found = True
            self._in_file = True
            raw = params.get(b"filename")
            self.filename = raw.decode("utf-8", "replace") if raw is not None else None
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self.path, self.fh, self.lock = create_owned(self._new_path)
            except OSError as exc:
                raise _disk_error(exc) from exc

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        n = end - start
        if not self._in_file:
            self.field_bytes += n
            if self.field_bytes > self.MAX_FIELD_BYTES:
                raise PayloadTooLarge("multipart fields other than 'file' are too large")
            return
        self.size += n
        if self.size > self.settings.max_upload_bytes:
            raise too_large_error(self.settings)
        chunk = data[start:end]
        if len(self.head) < HEAD_BYTES:
            self.head += chunk[: HEAD_BYTES - len(self.head)]
            if len(self.head) >= 16 and self.container is None:
                # Reject non-videos after 16 bytes instead of after the whole body.
                self.container = sniff_container(self.head)
        self.sha.update(chunk)
        self._write(chunk)

    def on_part_end(self) -> None:
        if self._in_file:
            self._in_file = False
            if self.container is None:
                self.container = sniff_container(self.head)

    def _write(self, chunk: bytes) -> None:
        assert self.fh is not None
        try:
            self.fh.write(chunk)  # type: ignore[attr-defined]
        except OSError as exc:
            raise _disk_error(exc) from exc

    def finish(self) -> None:
        """Flush and fsync (so a crash after the row commit cannot lose the video's bytes)."""
        if self.fh is None:
            return
        try:
            self.fh.flush()  # type: ignore[attr-defined]
            os.fsync(self.fh.fileno())  # type: ignore[attr-defined]
        except OSError as exc:
            raise _disk_error(exc) from exc
        finally:
            self.close()

    def close(self) -> None:
        if self.fh is not None:
            fh, self.fh = self.fh, None
            try:
                fh.close()  # type: ignore[attr-defined]
            except OSError:
                # Closing flushes the buffer; on a full disk that fails too and the file is discarded anyway.
                log.warning("closing a partial upload failed (disk full?)")

    def discard(self) -> None:
        self.close()
        try:
            self.path.unlink(missing_ok=True)
        finally:
            self.lock.release()


def _disk_error(exc: OSError) -> Exception:
    if exc.errno in _NO_SPACE_ERRNOS:
        return InsufficientStorage("the server ran out of disk space while storing the upload; "
                                   "nothing was kept, free space and try again")
    return exc


async def receive_upload(
    stream: AsyncIterator[bytes],
    *,
    content_type: str | None,
    settings: Settings,
    field_name: str = "file",
) -> ReceivedUpload:
    """Parse a ``multipart/form-data`` body from ``stream`` straight into a temporary file.

    Memory stays bounded by one network chunk plus the parser's small buffers, whatever the size.
    On any error (too large, not a video, disk full, client gone, malformed multipart) the partial
    file is removed before the exception propagates.

    Args:
        stream: the raw request body chunks (``request.stream()``).
        content_type: the request's Content-Type header.
        settings: for the size limit and the temporary directory.
        field_name: the multipart field holding the file.

    Raises:
        UnsupportedMediaType: the body is not multipart/form-data, or the file is not a video.
        PayloadTooLarge: more than ``max_upload_bytes`` of file data.
        Unprocessable: no ``file`` field, or an empty file.
        InsufficientStorage: the disk filled up (ENOSPC/EDQUOT/EFBIG).
        BadRequest: malformed multipart.
    """
    ctype, params = parse_options_header(content_type or "")
    if ctype != b"multipart/form-data":
        raise UnsupportedMediaType("send the video as multipart/form-data in the field 'file'")
    boundary = params.get(b"boundary")
    if not boundary:
        raise BadRequest("multipart/form-data without a boundary")
    sink = _FileSink(settings, field_name)
    callbacks = {
        "on_part_begin": sink.on_part_begin,
        "on_header_field": sink.on_header_field,
        "on_header_value": sink.on_header_value,
        "on_header_end": sink.on_header_end,
        "on_headers_finished": sink.on_headers_finished,
        "on_part_data": sink.on_part_data,
        "on_part_end": sink.on_part_end,
    }
    parser = MultipartParser(boundary, callbacks, max_header_count=16)  # type: ignore[arg-type]
    body_bytes = 0
    try:
        async for chunk in stream:
            body_bytes += len(chunk)
            if body_bytes > settings.max_upload_bytes + MULTIPART_SLACK_BYTES:
                raise too_large_error(settings)
            try:
                parser.write(chunk)
            except MultipartParseError as exc:
                raise BadRequest(f"malformed multipart body: {exc}") from exc
        try:
            parser.finalize()
        except MultipartParseError as exc:
            raise BadRequest(f"malformed multipart body: {exc}") from exc
        if not sink.found:
            raise Unprocessable(f"the multipart field '{field_name}' is missing")
        if sink.container is None:
            sink.container = sniff_container(sink.head)
        # fsync of a multi-GiB file can take seconds: not on the event loop.
        await anyio.to_thread.run_sync(sink.finish)
    except BaseException:
        # Too large, not a video, disk full, client disconnect, cancellation: keep nothing.
        sink.discard()
        raise
    return ReceivedUpload(sink.path, sink.size, sink.sha.hexdigest(), sink.filename, sink.container, sink.lock)
