"""Adds the pages to the application: the page router (``web.pages``) and ``/static``."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from web import pages

STATIC_DIR = pages.WEB_DIR / "static"


def mount_web(app: FastAPI) -> None:
    """Include the pages and ``/ui-api`` and serve ``web/static`` under ``/static``."""
    app.include_router(pages.router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
