"""Hostile requests, enumerated from the app's own routes so that a new route cannot slip by.

S5: a foreign ``Host`` (DNS rebinding) is refused with 421. S6: every state-changing route refuses a
cross-origin request (foreign ``Origin``, ``Sec-Fetch-Site: cross-site``, ``Origin: null``) with 403;
same-origin requests (the pages) pass. S3: every route that accepts a calibration refuses file
references (``/etc/passwd``, a FIFO, ``/dev/zero``, a real profile file) without opening them,
against a real server under a memory limit. S7: a request uvicorn cannot parse (a bad Content-Length)
gets a problem document. docs/reliability.md has the table.
"""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from tests import factories
from tests.api.server_helpers import Server, read_response_head, run_server, server_env
from tests.conftest import make_test_settings

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
SOME_ID = "0123456789abcdef0123456789abcdef"
_PARAM = re.compile(r"\{([^}:]+)(:[^}]*)?\}")


def _walk(routes: Any) -> Iterator[tuple[str, set[str] | None]]:
    from starlette.routing import Route

    for route in routes:
        if hasattr(route, "effective_route_contexts"):
            # FastAPI resolves an included router's routes lazily (its own objects, full paths).
            for ctx in route.effective_route_contexts():
                yield ctx.path, getattr(ctx.original_route, "methods", None)
        elif isinstance(route, Route):
            yield route.path, route.methods
        # Mounts (StaticFiles: /static, /docs-assets) answer GET and HEAD only.


def routes_of(app: Any, methods: set[str]) -> list[tuple[str, str]]:
    """(method, path template) of every route of the app with one of ``methods``."""
    found = set()
    for path, route_methods in _walk(app.routes):
        for method in (route_methods or set()) & methods:
            found.add((method, path))
    return sorted(found)


def fill(path: str, **ids: str) -> str:
    """A request path for a route template: named ids where given, a well-formed unknown id elsewhere."""
    return _PARAM.sub(lambda m: ids.get(m.group(1), "0" if m.group(1) in ("n", "index") else SOME_ID), path)


@pytest.fixture
def full_app(settings: Any) -> Any:
    from app.main import create_app

    return create_app(settings)


def test_the_enumeration_sees_the_api_and_the_pages(full_app: Any) -> None:
    """The route list the tests below walk is the app's, pages included (not a list kept by hand)."""
    unsafe = routes_of(full_app, UNSAFE)
    for expected in [("POST", "/api/videos"), ("DELETE", "/api/videos/{video_id}"), ("PATCH", "/api/videos/{video_id}"),
                     ("PUT", "/api/calibrations/{calibration_id}"), ("POST", "/api/jobs"),
                     ("POST", "/api/batches"), ("POST", "/ui-api/calibrations/solve")]:
        assert expected in unsafe, expected
    assert len(unsafe) >= 12


# --------------------------------------------------------------------------------------------------
# S6: Origin


@pytest.mark.parametrize("headers", [
    {"Origin": "https://evil.example"},
    {"Origin": "http://127.0.0.1:8000.evil.example"},
    {"Origin": "null"},
    {"Sec-Fetch-Site": "cross-site"},
    {"Sec-Fetch-Site": "same-site", "Origin": "http://sub.testserver"},
    {"Origin": "https://evil.example", "Sec-Fetch-Site": "cross-site"},
], ids=["foreign-origin", "lookalike-origin", "null-origin", "fetch-cross-site", "fetch-same-site",
        "both"])
def test_s6_every_state_changing_route_refuses_cross_origin(full_app: Any, headers: dict[str, str]) -> None:
    with TestClient(full_app, raise_server_exceptions=False) as client:
        for method, path in routes_of(full_app, UNSAFE):
            r = client.request(method, fill(path), headers=headers, json={})
            assert r.status_code == 403, (method, path, r.status_code, r.text[:200])
            assert r.headers["content-type"].startswith("application/problem+json")
            assert r.json()["type"].endswith("/cross-origin")
            assert r.headers["x-request-id"] and "default-src 'self'" in r.headers["content-security-policy"]
        # The check is the middleware's, before routing: a path no route has is refused the same way.
        assert client.post("/no/such/route", headers=headers).status_code == 403


@pytest.mark.parametrize("headers", [
    {"Origin": "http://testserver", "Sec-Fetch-Site": "same-origin"},
    {"Origin": "http://testserver"},
    {"Sec-Fetch-Site": "same-origin"},
    {"Sec-Fetch-Site": "none"},
    {},
], ids=["page-fetch", "origin-only", "fetch-site-only", "user-typed", "not-a-browser"])
def test_s6_same_origin_and_non_browser_requests_pass(full_app: Any, headers: dict[str, str]) -> None:
    with TestClient(full_app, raise_server_exceptions=False) as client:
        for method, path in routes_of(full_app, UNSAFE):
            r = client.request(method, fill(path), headers=headers, json={})
            assert r.status_code not in (403, 421), (method, path, r.status_code, r.text[:200])
        # And a real change goes through, as the pages make it.
        r = client.post("/api/calibrations", json=factories.calibration_body(), headers=headers)
        assert r.status_code == 201, r.text


def test_s6_allowed_origins_from_the_settings(tmp_path: Path, migrated_db_template: Path) -> None:
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template,
                           allowed_origins="https://coach.example, http://10.0.0.5:8080")
    with TestClient(create_app(s), raise_server_exceptions=False) as client:
        for origin, want in [("https://coach.example", 201), ("http://10.0.0.5:8080", 201),
                             ("https://coach.example.evil", 403), ("http://coach.example", 403)]:
            r = client.post("/api/calibrations", json=factories.calibration_body(),
                            headers={"Origin": origin, "Sec-Fetch-Site": "cross-site"})
            assert r.status_code == want, (origin, r.text)


# --------------------------------------------------------------------------------------------------
# S5: Host


@pytest.mark.parametrize(("host", "want"), [
    ("evil.example", 421), ("127.0.0.1.nip.io:8000", 421), ("localhost.evil.example", 421), ("evil.example:80", 421),
    ("user@127.0.0.1", 421), ("[::1]x", 421),
    ("localhost:8000", 200), ("127.0.0.1:8000", 200), ("[::1]:8000", 200), ("LOCALHOST", 200), ("localhost.", 200),
], ids=lambda v: str(v))
def test_s5_host_header_checked(client: TestClient, host: str, want: int) -> None:
    for path in ["/api/videos", "/", "/docs"]:
        r = client.get(path, headers={"Host": host})
        assert r.status_code == want, (host, path, r.status_code)
        if want == 421:
            assert r.json()["type"].endswith("/unknown-host") and "MONOSHOT_ALLOWED_HOSTS" in r.json()["detail"]
    # Liveness and readiness answer whatever the Host (an orchestrator probes them by address).
    assert client.get("/api/healthz", headers={"Host": host}).status_code == 200


def test_s5_allowed_hosts_from_the_settings(tmp_path: Path, migrated_db_template: Path) -> None:
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template, allowed_hosts="monoshot.gym.lan,10.0.0.5")
    with TestClient(create_app(s), raise_server_exceptions=False) as client:
        assert client.get("/api/videos", headers={"Host": "monoshot.gym.lan:8000"}).status_code == 200
        assert client.get("/api/videos", headers={"Host": "10.0.0.5"}).status_code == 200
        assert client.get("/api/videos", headers={"Host": "other.gym.lan"}).status_code == 421
    s = make_test_settings(tmp_path / "data2", migrated_db_template, allowed_hosts="*")
    with TestClient(create_app(s), raise_server_exceptions=False) as client:
        assert client.get("/api/videos", headers={"Host": "anything.example"}).status_code == 200


# --------------------------------------------------------------------------------------------------
# A real server (module-wide): S5 over a socket, S3 calibration file references, S7 framing


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, migrated_db_template: Path) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("hostile") / "data"
    data.mkdir()
    shutil.copyfile(migrated_db_template, data / "monoshot.db")
    # A memory limit: were /dev/zero ever read, the server fails (500) instead of eating the machine.
    prefix = ["prlimit", f"--as={3 * 1024 ** 3}"] if shutil.which("prlimit") else []
    with run_server(server_env(data), prefix=prefix) as srv:
        yield srv


def test_s5_over_a_real_socket(server: Server) -> None:
    """The Host a browser sends after DNS rebinding is refused; the server's own address is accepted."""
    r = httpx.get(server.url + "/api/videos", headers={"Host": f"rebind.evil.example:{server.port}"})
    assert r.status_code == 421
    assert httpx.get(server.url + "/api/videos").status_code == 200  # Host: 127.0.0.1:<port>


def _gyroflow_profile() -> dict[str, Any]:
    return {"name": "sentinel", "calib_dimension": {"w": 1920, "h": 1080},
            "fisheye_params": {"camera_matrix": [[1728.0, 0, 959.5], [0, 1728.0, 539.5], [0, 0, 1]],
                               "distortion_coeffs": [0.0, 0.0, 0.0, 0.0]}}


@pytest.fixture
def hostile_files(tmp_path: Path) -> Iterator[dict[str, Path]]:
    fifo = tmp_path / "lens-fifo.json"
    os.mkfifo(fifo)
    plain_fifo = tmp_path / "lens-fifo"
    os.mkfifo(plain_fifo)
    sentinel = tmp_path / "sentinel-profile.json"  # a VALID profile: accepted only if the server read it
    sentinel.write_text(json.dumps(_gyroflow_profile()))
    yield {"fifo": fifo, "plain_fifo": plain_fifo, "sentinel": sentinel}


def _unblock(fifo: Path) -> None:
    """If the server opened the FIFO for reading, give it an end of file (so the test can fail, not hang)."""
    try:
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    except OSError:
        return  # no reader: nobody opened it
    os.close(fd)


ENGINE_READ_MESSAGES = ("not valid JSON", "cannot read calibration file", "calibration file not found")


def test_s3_every_route_that_takes_a_calibration_refuses_file_references(
        server: Server, hostile_files: dict[str, Path], full_app: Any) -> None:
    """S3: the routes that accept a calibration (found by sending a valid one to every state-changing
    route) refuse /etc/passwd, a FIFO, /dev/zero and a real profile file, in ``intrinsics``,
    ``lens_profile`` and ``profile``, with a 4xx and without opening them."""
    fifo, plain_fifo, sentinel = hostile_files["fifo"], hostile_files["plain_fifo"], hostile_files["sentinel"]
    valid = dict(factories.calibration_body(), profile=_gyroflow_profile())
    with httpx.Client(base_url=server.url, timeout=20) as c:
        cal_id = c.post("/api/calibrations", json=factories.calibration_body()).raise_for_status().json()["id"]
        routes = [(m, fill(p, calibration_id=cal_id)) for m, p in routes_of(full_app, UNSAFE)]
        accepting = {(m, p) for m, p in routes if c.request(m, p, json=valid).status_code < 300}
        for known in [("POST", "/api/calibrations"), ("POST", "/api/calibrations/solve"),
                      ("PUT", f"/api/calibrations/{cal_id}"), ("POST", "/ui-api/calibrations/solve"),
                      ("POST", "/ui-api/lens/gyroflow")]:
            assert known in accepting, known
        refs: list[Any] = []
        # FIFOs first: a server that opened one blocks, is unblocked and the test fails before
        # /dev/zero could ever be read.
        for path in (fifo, plain_fifo, "/etc/passwd", "/dev/zero", sentinel, "../../etc/passwd"):
            refs += [{"gyroflow": str(path)}, str(path)]
        refs += [{"gyroflow": ["/etc/passwd"]}, {"gyroflow": 7}]
        for ref in refs:
            body = copy.deepcopy(valid)
            body.update(intrinsics=ref, lens_profile=ref, profile=ref)
            for method, path in routes:
                timer = threading.Timer(10.0, lambda: (_unblock(fifo), _unblock(plain_fifo)))
                timer.start()
                try:
                    r = c.request(method, path, json=body)
                finally:
                    timer.cancel()
                assert 400 <= r.status_code < 500, (method, path, ref, r.status_code, r.text[:300])
                assert not any(msg in r.text for msg in ENGINE_READ_MESSAGES), (method, path, ref, r.text[:300])
                names_a_file = isinstance(ref, dict) or str(ref).endswith(".json")
                if (method, path) in accepting and names_a_file and "/lens/" not in path:
                    # The service's own refusal (app/services/calibrations.py), naming the reference
                    # (a problem's detail; the editor's solve answers {"ok": false, "error"}).
                    # A body whose shape is refused first (a string where an object is due) is fine too.
                    doc = r.json()
                    message = str(doc.get("detail") or doc.get("error"))
                    refused = "file" in message or str(doc.get("type", "")).endswith("/validation")
                    assert r.status_code == 422 and refused, (method, path, ref, r.text[:300])
    assert "Traceback" not in server.log, server.log[-3000:]


# --------------------------------------------------------------------------------------------------
# S7: requests uvicorn refuses before the app


@pytest.mark.parametrize("head", [
    b"POST /api/videos HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: abc\r\n\r\n",
    b"POST /api/videos HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -5\r\n\r\n",
    b"POST /api/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 2\r\nContent-Length: 3\r\n\r\n{}",
    b"GET /api/videos HTTP/1.1\r\nHost: 127.0.0.1\r\nno colon here\r\n\r\n",
], ids=["non-numeric", "negative", "two-lengths", "bad-header"])
def test_s7_unparseable_requests_get_a_problem_document(server: Server, head: bytes) -> None:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    try:
        sock.sendall(head)
        status, headers, body = read_response_head(sock)
    finally:
        sock.close()
    assert status == 400
    assert headers["content-type"] == "application/problem+json"
    doc = json.loads(body)
    assert doc["status"] == 400 and doc["title"] == "Bad Request" and "parsed" in doc["detail"]
    assert headers["x-content-type-options"] == "nosniff" and headers["connection"] == "close"
