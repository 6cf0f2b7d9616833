"""The API docs (/docs Swagger UI, /redoc) work with no network: every asset comes from the server itself.

A real server (``monoshot serve``) and Debian's chromium; every request to a host other than the
server's 127.0.0.1 is aborted by Playwright and recorded, so a CDN reference would both fail the
page and be listed.
"""

from __future__ import annotations

import urllib.parse
from collections.abc import Iterator
from typing import Any

import pytest

from tests.web.web_helpers import CHROMIUM, CHROMIUM_ARGS, Server, screenshot, start_server

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = start_server(tmp_path_factory.mktemp("docs"), with_worker=False)
    try:
        yield srv
    finally:
        srv.stop()


def _open_offline(server: Server, path: str, ready: str, shot: str) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    host = urllib.parse.urlsplit(server.base_url).netloc
    seen: list[str] = []
    blocked: list[str] = []
    console: list[str] = []
    errors: list[str] = []

    def route(r: Any) -> None:
        url = r.request.url
        seen.append(url)
        if urllib.parse.urlsplit(url).netloc == host:
            r.continue_()
        else:
            blocked.append(url)
            r.abort()

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 800})
            context.route("**/*", route)
            page = context.new_page()
            page.set_default_timeout(30_000)
            page.on("console", lambda m: console.append(f"{m.type}: {m.text}"))
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server.base_url + path)
            page.wait_for_selector(ready)
            out = {"page_text": page.inner_text("body"), "html": page.content()}
            screenshot(page, shot)
        finally:
            browser.close()
    out.update(seen=seen, blocked=blocked, console=console, errors=errors)
    return out


def test_swagger_ui_renders_the_operations_offline(server: Server) -> None:
    got = _open_offline(server, "/docs", "#swagger-ui .opblock", "20-api-docs-offline")
    assert got["blocked"] == [], f"the docs page asked for outside hosts: {got['blocked']}"
    assert got["errors"] == [], got["errors"]
    # The operations list came from /openapi.json and was rendered by the local bundle.
    for op in ("/api/videos", "/api/jobs", "/api/batches"):
        assert op in got["page_text"], op
    assert any(u.endswith("/openapi.json") for u in got["seen"])
    assert any("/docs-assets/swagger-ui-bundle.js" in u for u in got["seen"])
    # The bootstrap script ran under the CSP (by its hash), so no script was refused.
    refused = [c for c in got["console"] if "Content Security Policy" in c and "script" in c]
    assert refused == [], refused
    assert "cdn.jsdelivr.net" not in got["html"] and "fastapi.tiangolo.com" not in got["html"]


def test_redoc_renders_offline(server: Server) -> None:
    got = _open_offline(server, "/redoc", "[data-section-id]", "21-api-redoc-offline")
    assert got["blocked"] == [], f"the ReDoc page asked for outside hosts: {got['blocked']}"
    assert got["errors"] == [], got["errors"]
    assert "/api/videos" in got["page_text"] or "videos" in got["page_text"].lower()
    assert "fonts.googleapis.com" not in got["html"] and "cdn.jsdelivr.net" not in got["html"]


def _directives(csp: str) -> dict[str, str]:
    return {d.split()[0]: d for d in (x.strip() for x in csp.split(";")) if d}


def test_docs_pages_and_assets_have_a_strict_csp(server: Server) -> None:
    import urllib.request

    for path in ("/docs", "/redoc", "/docs-assets/swagger-ui-bundle.js"):
        with urllib.request.urlopen(server.base_url + path, timeout=10) as resp:
            csp = resp.headers["Content-Security-Policy"]
            body = resp.read().decode("utf-8", errors="replace")
        d = _directives(csp)
        assert d["default-src"] == "default-src 'self'", (path, csp)
        # No page may run a script that is not a file of ours or the one hashed bootstrap.
        assert "'unsafe-inline'" not in d["script-src"] and "'unsafe-eval'" not in d["script-src"], (path, csp)
        assert "https:" not in csp and "http:" not in csp and "//" not in csp, (path, csp)
        if path == "/docs":
            assert d["script-src"].startswith("script-src 'self' 'sha256-")
            assert "'unsafe-inline'" not in csp
        if path != "/docs-assets/swagger-ui-bundle.js":
            assert "https://" not in body and "http://" not in body, f"an absolute URL is left on {path}"
