"""Health checks (open even when a token is configured): liveness and readiness.

``healthz`` is liveness: it answers from the event loop, touching neither the database nor a worker
thread, so it stays fast whatever the load. ``readyz`` runs ``app.services.readiness`` in a thread of
its own (at most two at once) and answers 503 when the checks fail or take longer than
``readyz_timeout_s`` (docs/reliability.md, L1 and D1).
"""

from __future__ import annotations

import anyio
import anyio.to_thread
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from app.errors import ServiceUnavailable
from app.schemas import HealthOut, ReadyOut
from app.services.readiness import NotReady, Readiness

router = APIRouter(tags=["health"])

#: Readiness checks running at once (a stuck database must not collect threads, one per probe).
READYZ_THREADS = 2


@router.get("/healthz", response_model=HealthOut)
async def healthz() -> JSONResponse:
    """The process is up (no database access, no worker thread)."""
    return JSONResponse({"status": "ok"})


@router.get("/readyz", response_model=ReadyOut, responses={503: {"description": "not ready"}})
async def readyz(request: Request) -> JSONResponse:
    """Ready to serve: the database answers, its schema is at the newest migration, the file is sound
    (PRAGMA quick_check, cached) and every table reads."""
    readiness: Readiness = request.app.state.readiness
    state = request.app.state
    limiter = getattr(state, "readyz_limiter", None)
    if limiter is None:  # made inside the event loop that serves the requests
        limiter = state.readyz_limiter = anyio.CapacityLimiter(READYZ_THREADS)
    timeout_s = state.settings.readyz_timeout_s
    retry = {"Retry-After": "5"}
    try:
        with anyio.fail_after(timeout_s):
            report = await anyio.to_thread.run_sync(readiness.check, limiter=limiter, abandon_on_cancel=True)
    except TimeoutError:
        what = ("the integrity check (PRAGMA quick_check) is still running" if readiness.checking
                else "the database did not answer")
        raise ServiceUnavailable(f"{what} within {timeout_s:g} s", headers=retry, code="timeout") from None
    except NotReady as exc:
        raise ServiceUnavailable(exc.detail, headers=retry, **exc.extra) from exc
    return JSONResponse(ReadyOut.model_validate(report).model_dump(mode="json"))
