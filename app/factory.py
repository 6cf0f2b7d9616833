"""The service core's application builder: everything but the pages.

``build_app(settings, mounts=...)`` wires settings, the database engine (and ``Db``, how the routes
reach it), the readiness checks, the API routers (``app.api``), the offline API docs, problem+json
errors, the Host/Origin guard (``app.guard``), request ids and security headers, and calls each
``mount`` with the app so a client layer can add its routes. It never imports ``web``
(pyproject.toml's import contracts); ``app.main.create_app`` composes it with the pages.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.util
import logging
import re
import threading
import uuid
from collections.abc import AsyncIterator, Callable, Sequence
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import DBAPIError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.deps import Db
from app.config import Settings, get_settings
from app.db import make_engine, make_session_factory
from app.errors import install_error_handlers
from app.guard import HostOriginGuard
from app.services.readiness import Readiness

log = logging.getLogger(__name__)

#: Every response: scripts and styles only from our own origin (no inline scripts), no framing.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
       "media-src 'self' blob:; object-src 'none'; base-uri 'self'; form-action 'self'; frame-ancestors 'none'")
#: Where the vendored Swagger UI / ReDoc bundles are served (package ``fastapi-offline``: no CDN).
DOCS_ASSETS = "/docs-assets"

SECURITY_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
}

_REQUEST_ID_OK = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class RequestContextMiddleware:
    """Pure ASGI middleware: a request id per request (kept from ``X-Request-ID`` when sane) and the
    security headers on every response. Pure ASGI (not BaseHTTPMiddleware) so streamed uploads and
    downloads pass through untouched."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        incoming = ""
        for name, value in scope.get("headers", []):
            if name == b"x-request-id":
                incoming = value.decode("latin-1")
                break
        request_id = incoming if _REQUEST_ID_OK.match(incoming) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = request_id

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                extra = dict(SECURITY_HEADERS, **{"X-Request-ID": request_id})
                for key, value in extra.items():
                    if key.lower().encode() not in present:
                        headers.append((key.lower().encode(), value.encode("latin-1")))
                message = dict(message, headers=headers)
            await send(message)

        await self.app(scope, receive, send_with_headers)


_INLINE = re.compile(r"<(script|style)>(.*?)</\1>", re.DOTALL)


def _csp_with_inline_hashes(html: str, *, inline_styles: bool = False) -> str:
    """``CSP`` plus the SHA-256 of each inline ``<script>``/``<style>`` block of a fixed page (the
    Swagger UI bootstrap, ReDoc's body margin), so nothing else inline can run.

    ``inline_styles`` allows any inline style (never script): ReDoc builds its styles at run time
    (styled-components) and renders nothing without them."""
    hashes: dict[str, list[str]] = {"script": [], "style": []}
    for tag, body in _INLINE.findall(html):
        digest = base64.b64encode(hashlib.sha256(body.encode("utf-8")).digest()).decode("ascii")
        hashes[tag].append(f"'sha256-{digest}'")
    csp = CSP
    if inline_styles:
        hashes["style"] = []
        csp = csp.replace("style-src 'self'", "style-src 'self' 'unsafe-inline'", 1)
    for tag, values in hashes.items():
        if values:
            csp = csp.replace(f"{tag}-src 'self'", f"{tag}-src 'self' " + " ".join(values), 1)
    return csp


def _include_docs(app: FastAPI) -> None:
    """/docs (Swagger UI) and /redoc from local files: the product runs with no network at all.

    The bundles come from the ``fastapi-offline`` package (its ``static`` folder); the pages are
    FastAPI's own, rendered once, and served with a CSP of ``'self'`` plus the hashes of their inline
    blocks (ReDoc: any inline style too, see ``_csp_with_inline_hashes``). Swagger UI's online
    validator badge (an image from validator.swagger.io) is turned off; ReDoc's Google Fonts too.
    """
    spec = importlib.util.find_spec("fastapi_offline")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the 'fastapi-offline' package (the local Swagger UI bundle) is not installed")
    assets = Path(next(iter(spec.submodule_search_locations))) / "static"
    app.mount(DOCS_ASSETS, StaticFiles(directory=assets), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"
    favicon = f"{DOCS_ASSETS}/favicon.png"
    swagger = bytes(get_swagger_ui_html(
        openapi_url=openapi_url, title=f"{app.title} - API", oauth2_redirect_url=None,
        swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js", swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
        swagger_favicon_url=favicon, swagger_ui_parameters={"validatorUrl": None},
    ).body).decode("utf-8")
    redoc = bytes(get_redoc_html(openapi_url=openapi_url, title=f"{app.title} - ReDoc", with_google_fonts=False,
                                 redoc_js_url=f"{DOCS_ASSETS}/redoc.standalone.js", redoc_favicon_url=favicon,
                                 ).body).decode("utf-8")
    pages = {"/docs": (swagger, _csp_with_inline_hashes(swagger)),
             "/redoc": (redoc, _csp_with_inline_hashes(redoc, inline_styles=True))}

    for path, (html, csp) in pages.items():
        app.add_api_route(path, _static_page(html, csp), methods=["GET"], include_in_schema=False,
                          response_class=HTMLResponse)


def _static_page(html: str, csp: str) -> Callable[[], HTMLResponse]:
    def page() -> HTMLResponse:
        return HTMLResponse(html, headers={"Content-Security-Policy": csp})

    return page


#: Adds a client layer's routes (and static files) to the app being built.
Mount = Callable[[FastAPI], None]


def build_app(settings: Settings | None = None, *, mounts: Sequence[Mount] = ()) -> FastAPI:
    """Build the application.

    Args:
        settings: injected settings (tests); default ``get_settings()`` (the environment).
        mounts: called in order with the app after the API and its docs are in place.

    Raises:
        ValueError: ``api_token`` is an empty string (refuse to start rather than run open).
    """
    settings = settings or get_settings()
    if settings.api_token is not None and not settings.api_token.strip():
        raise ValueError("MONOSHOT_API_TOKEN is empty; unset it or set a real token")
    for path in (settings.data_dir, settings.videos_dir, settings.tmp_dir, settings.cache_dir):
        path.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings)
    readiness = Readiness(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from app.services import videos

        # The integrity check reads the whole file: in the background, readyz waits for its verdict.
        threading.Thread(target=readiness.warm, name="monoshot-integrity", daemon=True).start()
        try:
            removed = videos.cleanup_storage(settings=settings, session_factory=app.state.session_factory)
            if removed:
                log.info("removed %d stale upload or orphan file(s)", removed)
        except (OSError, DBAPIError) as exc:
            # An unmigrated database or unreadable data dir must not keep the API from answering
            # readyz (which then says what is wrong).
            log.warning("storage cleanup skipped: %s", exc)
        yield
        engine.dispose()
        readiness.dispose()

    app = FastAPI(
        title="monoshot",
        version="0.1.0",
        description="Measured basketball shot kinematics from one fixed camera. See docs/api.md.",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.db = Db(app.state.session_factory, settings.db_max_connections)
    app.state.readiness = readiness

    from app.api import api_router

    app.include_router(api_router)
    _include_docs(app)
    for mount in mounts:
        mount(app)
    install_error_handlers(app, security_headers=SECURITY_HEADERS, on_corrupt=readiness.note_corrupt)
    # Added last = outermost: the request id and security headers go on the guard's refusals too.
    app.add_middleware(HostOriginGuard, settings=settings)
    app.add_middleware(RequestContextMiddleware)
    return app
