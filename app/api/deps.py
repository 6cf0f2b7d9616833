"""FastAPI dependencies shared by the routers and the pages (``web.pages``): settings, sessions, auth."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import Unauthorized


def get_app_settings(request: Request) -> Settings:
    """The Settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


def get_engine(request: Request) -> Engine:
    engine: Engine = request.app.state.engine
    return engine


def get_session(request: Request) -> Iterator[Session]:
    """A session for one request; services open their own ``with session.begin():``."""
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


def require_token(request: Request) -> None:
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


def require_token_or_cookie(request: Request) -> None:
    """``require_token`` that also accepts the cookie: only for downloads a plain link opens."""
    token = request.app.state.settings.api_token
    if token is None or cookie_token_ok(request) or token_matches(request.headers.get("authorization"), token):
        return
    raise Unauthorized("missing or wrong token")


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
EngineDep = Annotated[Engine, Depends(get_engine)]
