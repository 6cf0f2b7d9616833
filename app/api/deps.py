"""FastAPI dependencies shared by the routers and the pages (``web.pages``): settings, sessions, auth.

The dependencies that do no I/O are ``async def`` so FastAPI runs them on the event loop instead of
taking a worker thread for each (a thread per dependency per request adds up under load).

``Db`` is how the API's routes reach the database: ``await db.run(fn)`` runs ``fn(session)`` in a
worker thread on a session of its own, closed in that same thread before the route goes on, so a
request holds one connection, only while its service call runs, and never while it waits for
anything else (a thread, the response's serialisation, the client). At most
``settings.db_max_connections`` units of work run at once (a capacity limiter), so a thread never
waits in the connection pool: the waiting happens on the event loop, where it costs nothing and
blocks nobody. docs/reliability.md, L1, tells what happened before.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Iterator
from typing import Annotated, TypeVar

import anyio
import anyio.to_thread
from fastapi import Depends, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.errors import Unauthorized

T = TypeVar("T")


async def get_app_settings(request: Request) -> Settings:
    """The Settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


async def get_engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


class Db:
    """Runs units of work on short-lived sessions in worker threads (one connection each)."""

    def __init__(self, factory: sessionmaker[Session], max_concurrent: int) -> None:
        self.factory = factory
        self.max_concurrent = max_concurrent
        self._limiter: anyio.CapacityLimiter | None = None

    @property
    def limiter(self) -> anyio.CapacityLimiter:
        # Made on first use, inside the event loop that serves the requests.
        if self._limiter is None:
            self._limiter = anyio.CapacityLimiter(self.max_concurrent)
        return self._limiter

    async def run(self, fn: Callable[[Session], T]) -> T:
        """``fn(session)`` in a worker thread; the session is closed (its connection back in the pool)
        before this returns. ``fn`` must turn rows into plain values or schemas itself: nothing may
        lazy-load from them afterwards."""

        def work() -> T:
            with self.factory() as session:
                return fn(session)

        return await anyio.to_thread.run_sync(work, limiter=self.limiter)


async def get_db(request: Request) -> Db:
    db: Db = request.app.state.db
    return db


def get_session(request: Request) -> Iterator[Session]:
    """A session for one request (the pages); services open their own ``with session.begin():``.

    The API's routes use ``Db`` instead: this session lives until after the response is sent."""
    session: Session = request.app.state.session_factory()
    try:
        yield session
    finally:
        session.close()


def token_matches(header_value: str | None, token: str) -> bool:
    """Constant-time check of an ``Authorization: Bearer <token>`` header value."""
    if not header_value:
        return False
    scheme, _, given = header_value.partition(" ")
    if scheme.lower() != "bearer":
        return False
    # compare_digest on bytes: constant time in the length of the secret, no early exit on mismatch.
    return hmac.compare_digest(given.strip().encode("utf-8"), token.encode("utf-8"))


async def require_token(request: Request) -> None:
    """Refuse the request unless it carries the configured bearer token (when one is configured)."""
    token = request.app.state.settings.api_token
    if token is None:
        return
    if not token_matches(request.headers.get("authorization"), token):
        # Never echo or log what was sent: it may be a real token for something else.
        raise Unauthorized("missing or wrong bearer token", headers={"WWW-Authenticate": 'Bearer realm="monoshot"'})


#: The cookie the sign-in page sets (SameSite=Strict): it lets page loads and the CSV download through.
TOKEN_COOKIE = "monoshot_token"


def cookie_token_ok(request: Request) -> bool:
    """True when no API token is configured, or the request carries it in the ``monoshot_token`` cookie.

    The pages' own API calls send the token as a bearer header (from localStorage); the cookie only
    lets the browser's plain navigations (pages, CSV download) through. It is SameSite=Strict, so
    another site cannot make the browser send it. JSON endpoints never accept it.
    """
    token = request.app.state.settings.api_token
    if token is None:
        return True
    given = request.cookies.get(TOKEN_COOKIE, "")
    return token_matches(f"Bearer {given}", token) if given else False


async def require_token_or_cookie(request: Request) -> None:
    """``require_token`` that also accepts the cookie: only for downloads a plain link opens."""
    token = request.app.state.settings.api_token
    if token is None or cookie_token_ok(request) or token_matches(request.headers.get("authorization"), token):
        return
    raise Unauthorized("missing or wrong token")


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
EngineDep = Annotated[Engine, Depends(get_engine)]
DbDep = Annotated[Db, Depends(get_db)]
