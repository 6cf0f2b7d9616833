"""The composition root: the service core (``app.factory``) with the pages (``web``).

This is the one module of ``app`` that imports ``web`` (pyproject.toml's import contracts allow
``app.main -> web.mount`` and nothing else), with a plain import; nothing in ``app`` or ``web``
imports this module, so there is no import cycle. Everything that serves HTTP builds its app here:
``monoshot serve``, ``uvicorn --factory app.main:app_factory`` and the tests.
"""

from __future__ import annotations

from fastapi import FastAPI

from app.config import Settings
from app.factory import build_app
from web.mount import mount_web


def create_app(settings: Settings | None = None) -> FastAPI:
    """The whole application: the API and its docs, the pages and their static files.

    Args:
        settings: injected settings (tests); default ``get_settings()`` (the environment).

    Raises:
        ValueError: ``api_token`` is an empty string (refuse to start rather than run open).
    """
    return build_app(settings, mounts=(mount_web,))


def app_factory() -> FastAPI:
    """Entry for ``uvicorn --factory app.main:app_factory`` (settings from the environment)."""
    return create_app()
