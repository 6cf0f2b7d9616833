"""Service errors and their HTTP mapping (one table), rendered as RFC 9457 problem documents.

Services raise ``AppError`` subclasses (or let the queue's / SQLAlchemy's typed errors through);
``install_error_handlers`` turns every one of them into ``application/problem+json``
``{"type", "title", "status", "detail"}``. Unexpected exceptions become a 500 with a ``request_id``
(to find the traceback in the server log) and never a traceback in the response.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Callable, Mapping
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DatabaseError, DBAPIError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import queue

log = logging.getLogger(__name__)

PROBLEM_TYPE_BASE = "https://monoshot.invalid/problems/"
PROBLEM_MEDIA_TYPE = "application/problem+json"
#: Seconds a client should wait before retrying when the database is busy (503).
BUSY_RETRY_AFTER_S = 2


class AppError(Exception):
    """An error a client can cause or must handle; ``status`` comes from ``ERROR_STATUS``."""

    slug = "error"

    def __init__(self, detail: str, *, headers: Mapping[str, str] | None = None, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.headers = dict(headers or {})
        self.extra = extra


class BadRequest(AppError):
    slug = "bad-request"


class Unauthorized(AppError):
    slug = "unauthorized"


class NotFound(AppError):
    slug = "not-found"


class Conflict(AppError):
    slug = "conflict"


class PayloadTooLarge(AppError):
    slug = "payload-too-large"


class UnsupportedMediaType(AppError):
    slug = "unsupported-media-type"


class Unprocessable(AppError):
    slug = "unprocessable"


class NotImplementedYet(AppError):
    """The engine lacks a function this use case needs (an older engine)."""

    slug = "not-implemented"


class ServiceUnavailable(AppError):
    slug = "service-unavailable"


class InsufficientStorage(AppError):
    slug = "insufficient-storage"


class ClientGone(Exception):
    """The client disconnected mid-request; there is nobody to answer."""


#: THE table: exception type -> HTTP status. Looked up along the MRO, most specific first.
ERROR_STATUS: dict[type[BaseException], int] = {
    BadRequest: 400,
    Unauthorized: 401,
    NotFound: 404,
    queue.JobNotFound: 404,
    Conflict: 409,
    queue.InvalidTransition: 409,
    PayloadTooLarge: 413,
    UnsupportedMediaType: 415,
    Unprocessable: 422,
    RequestValidationError: 422,
    NotImplementedYet: 501,
    ServiceUnavailable: 503,
    OperationalError: 503,
    PoolTimeout: 503,
    InsufficientStorage: 507,
}

#: errno values that mean "no space" (a full disk, a quota, a file-size limit): 507.
NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
#: What a database error means for the client, by ``database_error_kind``: status and problem slug.
DB_ERROR_STATUS = {"busy": (503, "database-busy"), "full": (507, "database-full"),
                   "corrupt": (503, "database-corrupt"), "unavailable": (503, "database-unavailable")}


def database_error_kind(exc: BaseException) -> str | None:
    """What a database error says about the database, from SQLite's result code or the driver's text.

    Returns:
        ``"busy"`` (locked past the busy timeout, or every pooled connection in use), ``"full"``
        ("database or disk is full", ENOSPC), ``"corrupt"`` ("database disk image is malformed",
        "file is not a database"), ``"unavailable"`` (any other operational error: unreachable,
        unreadable) or ``None``: not the database's state but a bug (an IntegrityError, bad SQL).
    """
    if isinstance(exc, PoolTimeout):
        return "busy"
    if not isinstance(exc, DBAPIError):
        return None
    orig = exc.orig
    name = str(getattr(orig, "sqlite_errorname", "") or "")
    text = str(orig if orig is not None else exc).lower()
    if (name.startswith("SQLITE_FULL") or "database or disk is full" in text or "no space left" in text
            or "53100" in (getattr(orig, "sqlstate", None), getattr(orig, "pgcode", None))):  # PostgreSQL disk_full
        return "full"
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")) or "malformed" in text or "not a database" in text:
        return "corrupt"
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "locked" in text or "busy" in text:
        return "busy"
    if isinstance(exc, OperationalError):
        return "unavailable"
    return None


def database_error_detail(kind: str, exc: BaseException) -> str:
    """A client's sentence for a database error of ``kind`` (the driver's message, never SQL or paths)."""
    cause = str(getattr(exc, "orig", None) or type(exc).__name__)
    if kind == "busy":
        return "the database is busy; retry shortly"
    if kind == "full":
        return f"the database could not be written: the disk is full ({cause}); free space and retry"
    if kind == "corrupt":
        return (f"the database file is damaged ({cause}); the service cannot use it until it is restored "
                "from a backup (docs/deploy.md)")
    return "the database is unavailable"


def status_for(exc: BaseException) -> int:
    """HTTP status for an exception (500 when it is not in ``ERROR_STATUS``)."""
    kind = database_error_kind(exc)
    if kind is not None:
        return DB_ERROR_STATUS[kind][0]
    if isinstance(exc, OSError) and exc.errno in NO_SPACE_ERRNOS:
        return 507
    for cls in type(exc).__mro__:
        if cls in ERROR_STATUS:
            return ERROR_STATUS[cls]
    return 500


def problem(status: int, detail: str, *, slug: str | None = None, headers: Mapping[str, str] | None = None,
            **extra: Any) -> JSONResponse:
    """A problem+json response."""
    title = HTTPStatus(status).phrase if status in HTTPStatus._value2member_map_ else "Error"
    body: dict[str, Any] = {
        "type": PROBLEM_TYPE_BASE + (slug or title.lower().replace(" ", "-")),
        "title": title,
        "status": status,
        "detail": detail,
    }
    body.update(extra)
    return JSONResponse(body, status_code=status, headers=dict(headers or {}), media_type=PROBLEM_MEDIA_TYPE)


def _request_id(request: Request) -> str:
    return str(getattr(request.state, "request_id", "") or "")


def is_database_busy(exc: OperationalError) -> bool:
    """True for SQLite's "database is locked"/"busy" (the busy timeout ran out)."""
    text = str(exc.orig if exc.orig is not None else exc).lower()
    return "locked" in text or "busy" in text


def install_error_handlers(app: FastAPI, *, security_headers: Mapping[str, str],
                           on_corrupt: Callable[[str], None] | None = None) -> None:
    """Register the handlers that turn every error into a problem document.

    Args:
        app: the application.
        security_headers: headers (CSP, ...) added to 500 answers, which bypass the middleware.
        on_corrupt: called with the detail when a request finds the database file damaged (readyz
            then answers 503 at once instead of at its next integrity check).
    """

    async def app_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, AppError)
        return problem(status_for(exc), exc.detail, slug=exc.slug, headers=exc.headers, **exc.extra)

    async def queue_error(request: Request, exc: Exception) -> JSONResponse:
        return problem(status_for(exc), str(exc))

    async def http_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
        return problem(exc.status_code, detail, headers=exc.headers)

    async def validation_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        errors = [
            {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(p) for p in first["loc"] if p != "body")
        detail = f"{where}: {first['msg']}" if where else str(first["msg"])
        return problem(422, detail, slug="validation", errors=errors)

    async def db_error(request: Request, exc: Exception) -> JSONResponse:
        kind = database_error_kind(exc)
        if kind is None:  # an IntegrityError or bad SQL: a bug, for the 500 handler (and a traceback)
            raise exc
        status, slug = DB_ERROR_STATUS[kind]
        detail = database_error_detail(kind, exc)
        if kind == "busy":
            log.warning("request %s: database busy: %s", _request_id(request), getattr(exc, "orig", exc))
        else:
            log.error("request %s: database %s", _request_id(request), kind, exc_info=exc)
        if kind == "corrupt" and on_corrupt is not None:
            on_corrupt(detail)
        # A full disk or a damaged file needs a person, not a retry in 2 s.
        headers = {"Retry-After": str(BUSY_RETRY_AFTER_S)} if kind in ("busy", "unavailable") else {}
        return problem(status, detail, slug=slug, headers=headers)

    async def os_error(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, OSError)
        if exc.errno not in NO_SPACE_ERRNOS:  # any other OSError is a bug: the 500 handler's
            raise exc
        log.error("request %s: out of disk space on %s %s: %s", _request_id(request), request.method,
                  request.url.path, exc)
        # strerror only: the path in str(exc) is the server's business.
        return problem(507, f"the server ran out of disk space ({exc.strerror or 'no space left'}); "
                            "free space and retry", slug="insufficient-storage")

    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        rid = _request_id(request)
        log.error("request %s: internal error on %s %s", rid, request.method, request.url.path, exc_info=exc)
        headers = dict(security_headers)
        headers["X-Request-ID"] = rid
        return problem(500, "internal server error; quote the request_id when reporting it",
                       slug="internal", headers=headers, request_id=rid)

    app.add_exception_handler(AppError, app_error)
    app.add_exception_handler(queue.JobNotFound, queue_error)
    app.add_exception_handler(queue.InvalidTransition, queue_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(DatabaseError, db_error)
    app.add_exception_handler(PoolTimeout, db_error)
    app.add_exception_handler(OSError, os_error)
    app.add_exception_handler(Exception, internal_error)
