"""Health checks, auth (S1), problem documents and internal errors (S4), security headers (S2)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import make_test_settings

TOKEN = "s3cret-token-for-tests-0123456789"


@pytest.fixture
def token_client(tmp_path: Path, migrated_db_template: Path) -> Any:
    from app.main import create_app

    settings = make_test_settings(tmp_path / "data", migrated_db_template, api_token=TOKEN)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def test_healthz_and_readyz(client: TestClient) -> None:
    r = client.get("/api/healthz")
    assert r.status_code == 200 and r.json() == {"status": "ok"}
    r = client.get("/api/readyz")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ready" and body["revision"] == body["head"] and body["head"]


def test_readyz_503_when_not_migrated(tmp_path: Path) -> None:
    from app.config import Settings
    from app.main import create_app

    settings = Settings(data_dir=tmp_path / "data")  # an empty, never migrated SQLite file
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        r = c.get("/api/readyz")
    assert r.status_code == 503
    assert r.headers["content-type"].startswith("application/problem+json")
    assert "monoshot migrate" in r.json()["detail"]


@pytest.mark.parametrize("headers", [
    {},
    {"Authorization": "Bearer wrong"},
    {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": f"Bearer {TOKEN}x"},
    {"Authorization": "Bearer "},
], ids=["missing", "wrong", "basic-scheme", "longer", "empty"])
def test_token_required(token_client: TestClient, headers: dict[str, str]) -> None:
    for method, path in [("GET", "/api/videos"), ("GET", "/api/jobs"), ("POST", "/api/jobs"),
                         ("GET", "/api/calibrations"), ("GET", "/api/videos/abc/frames/0.jpg")]:
        r = token_client.request(method, path, headers=headers)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["www-authenticate"].startswith("Bearer")
        body = r.json()
        assert body["status"] == 401 and body["title"] == "Unauthorized" and "type" in body
        assert TOKEN not in r.text


def test_token_accepted_and_health_open(token_client: TestClient, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    assert token_client.get("/api/healthz").status_code == 200
    assert token_client.get("/api/readyz").status_code == 200
    r = token_client.get("/api/videos", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and r.json() == []
    r = token_client.get("/api/videos", headers={"Authorization": f"bearer {TOKEN}"})
    assert r.status_code == 200
    token_client.get("/api/videos", headers={"Authorization": "Bearer nope"})
    assert TOKEN not in caplog.text


@pytest.mark.parametrize("token", ["", "   "], ids=["empty", "blank"])
def test_refuses_to_start_with_empty_token(tmp_path: Path, token: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from pydantic import ValidationError

    from app.config import Settings

    with pytest.raises(ValidationError, match="MONOSHOT_API_TOKEN"):
        Settings(data_dir=tmp_path, api_token=token)
    monkeypatch.setenv("MONOSHOT_API_TOKEN", token)
    with pytest.raises(ValidationError):
        Settings(data_dir=tmp_path)
    # A Settings object built around validation must still not start an open app.
    from app.main import create_app

    with pytest.raises(ValueError, match="empty"):
        create_app(Settings.model_construct(**{**Settings(data_dir=tmp_path).model_dump(), "api_token": token}))


def test_problem_documents(client: TestClient) -> None:
    r = client.get("/api/jobs/" + "0" * 32)
    assert r.status_code == 404
    assert r.headers["content-type"].startswith("application/problem+json")
    assert set(r.json()) >= {"type", "title", "status", "detail"}
    r = client.get("/api/no-such-route")
    assert r.status_code == 404 and r.json()["status"] == 404
    r = client.post("/api/jobs", json={"video_id": 5})
    assert r.status_code == 422 and r.json()["status"] == 422 and r.json()["errors"]
    r = client.delete("/api/healthz")
    assert r.status_code == 405 and r.json()["title"] == "Method Not Allowed"


def test_internal_error_has_request_id_and_no_traceback(app: Any, client: TestClient,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    @app.get("/api/_boom")
    def boom() -> None:
        raise RuntimeError("secret internal detail xyzzy")

    caplog.set_level(logging.ERROR)
    r = client.get("/api/_boom")
    assert r.status_code == 500
    body = r.json()
    assert body["status"] == 500 and body["request_id"] and r.headers["x-request-id"] == body["request_id"]
    assert "xyzzy" not in r.text and "Traceback" not in r.text and "RuntimeError" not in r.text
    assert "content-security-policy" in r.headers
    # The log has the traceback, findable by the request id.
    assert body["request_id"] in caplog.text and "xyzzy" in caplog.text


def test_security_headers_everywhere(client: TestClient) -> None:
    for path in ["/api/healthz", "/api/videos", "/api/nope", "/openapi.json"]:
        r = client.get(path)
        csp = r.headers["content-security-policy"]
        assert "default-src 'self'" in csp and "'unsafe-inline'" not in csp
        assert r.headers["x-content-type-options"] == "nosniff"
        assert r.headers["x-request-id"]


def test_request_id_kept_when_sane(client: TestClient) -> None:
    assert client.get("/api/healthz", headers={"X-Request-ID": "abc-123"}).headers["x-request-id"] == "abc-123"
    rid = client.get("/api/healthz", headers={"X-Request-ID": "<script>"}).headers["x-request-id"]
    assert rid != "<script>" and len(rid) == 32


def test_openapi_lists_the_contract(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    for p in ["/api/videos", "/api/videos/{video_id}", "/api/videos/{video_id}/frames/{n}.jpg", "/api/calibrations",
              "/api/calibrations/{calibration_id}", "/api/jobs", "/api/jobs/{job_id}", "/api/jobs/{job_id}/cancel",
              "/api/jobs/{job_id}/retry", "/api/jobs/{job_id}/result", "/api/jobs/{job_id}/shots.csv", "/api/shots",
              "/api/batches", "/api/batches/{batch_id}", "/api/healthz", "/api/readyz"]:
        assert p in paths, p
    assert client.get("/docs").status_code == 200


def test_docs_pages_are_local_with_a_strict_csp(client: TestClient) -> None:
    """/docs and /redoc name no outside URL; their bundles come from /docs-assets; no inline script
    runs but the hashed bootstrap (the browser check is tests/web/test_docs_offline.py)."""
    import base64
    import hashlib
    import re

    for path, bundle in (("/docs", "/docs-assets/swagger-ui-bundle.js"), ("/redoc", "/docs-assets/redoc.standalone.js")):
        r = client.get(path)
        assert r.status_code == 200
        assert "http://" not in r.text and "https://" not in r.text, path
        assert f'src="{bundle}"' in r.text
        assert client.get(bundle).status_code == 200
        csp = {d.split()[0]: d for d in (x.strip() for x in r.headers["content-security-policy"].split(";")) if d}
        assert "'unsafe-inline'" not in csp["script-src"] and "http" not in r.headers["content-security-policy"]
        for script in re.findall(r"<script>(.*?)</script>", r.text, re.DOTALL):
            digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
            assert f"'sha256-{digest}'" in csp["script-src"], path
    assert client.get("/docs-assets/swagger-ui.css").status_code == 200
