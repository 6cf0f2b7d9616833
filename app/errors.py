"""Service errors and their HTTP mapping (one table), rendered as RFC 9457 problem documents.

Services raise ``AppError`` subclasses (or let the queue's / SQLAlchemy's typed errors through);
``install_error_handlers`` turns every one of them into ``application/problem+json``
``{"type", "title", "status", "detail"}``. Unexpected exceptions become a 500 with a ``request_id``
(to find the traceback in the server log) and never a traceback in the response.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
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
    InsufficientStorage: 507,
}


def status_for(exc: BaseException) -> int:
    """HTTP status for an exception (500 when it is not in ``ERROR_STATUS``)."""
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


def install_error_handlers(app: FastAPI, *, security_headers: Mapping[str, str]) -> None:
    """Register the handlers that turn every error into a problem document.

    Args:
        app: the application.
        security_headers: headers (CSP, ...) added to 500 answers, which bypass the middleware.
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
        assert isinstance(exc, OperationalError)
        if is_database_busy(exc):
            log.warning("request %s: database busy: %s", _request_id(request), exc.orig)
            return problem(503, "the database is busy; retry shortly", slug="database-busy",
                           headers={"Retry-After": str(BUSY_RETRY_AFTER_S)})
        log.error("request %s: database error", _request_id(request), exc_info=exc)
        return problem(503, "the database is unavailable", slug="database-unavailable",
                       headers={"Retry-After": str(BUSY_RETRY_AFTER_S)})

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
    app.add_exception_handler(OperationalError, db_error)
    app.add_exception_handler(Exception, internal_error)
