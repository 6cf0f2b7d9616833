"""A coach tidies the library in the browser: rename a clip, delete one after the page's confirmation
(Keep / Escape keep it), delete one whose analysis is queued and one whose analysis is running (both
cancelled first, then deleted), and double-click Delete on a clip whose one queued analysis is older
than a thousand finished ones (one dialog, one DELETE, no page error, the queued job found and
cancelled).

Real parts: clips rendered by ffmpeg and uploaded through the API, a real calibration solve, the API
under uvicorn and a real worker (``python -m worker``) whose jobs hold the ``running`` state with the
test-only ``_fault: sleep`` option (MONOSHOT_ENABLE_FAULT_INJECTION), heartbeat 1 s, Debian's chromium.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests import factories
from tests.web.web_helpers import CHROMIUM, CHROMIUM_ARGS, Server, screenshot, start_server

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(420)]


@dataclass
class Library:
    server: Server
    videos: dict[str, str]  # label -> video id
    calibration_id: str


def _upload(server: Server, path: Path) -> dict[str, Any]:
    body, ctype = factories.multipart_body(path.read_bytes(), filename=path.name)
    req = urllib.request.Request(server.base_url + "/api/videos", data=body, method="POST",
                                 headers={"Content-Type": ctype})
    with urllib.request.urlopen(req, timeout=60) as resp:
        assert resp.status == 201
        return json.loads(resp.read())


def _status(server: Server, path: str, method: str = "GET") -> int:
    req = urllib.request.Request(server.base_url + path, method=method)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def _wait_state(server: Server, job_id: str, state: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.get_json(f"/api/jobs/{job_id}")["state"] == state:
            return
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} never reached {state}:\n" + server.logs())


def _submit(library: Library, video_id: str, fault: str) -> dict[str, Any]:
    """Queue an analysis of ``video_id`` whose worker does ``fault`` (e.g. ``sleep:120``) instead of work."""
    status, job = library.server.post_json("/api/jobs", {"video_id": video_id, "calibration_id": library.calibration_id,
                                                         "options": {"_fault": fault}})
    assert status == 202, job
    return job


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Library]:
    tmp = tmp_path_factory.mktemp("tidy")
    server = start_server(tmp, extra_env={"MONOSHOT_ENABLE_FAULT_INJECTION": "1", "MONOSHOT_LEASE_SECONDS": "3",
                                          "MONOSHOT_HEARTBEAT_SECONDS": "1"})
    try:
        videos = {}
        for n, label in enumerate(("rename", "plain", "queued", "running", "double")):
            clip = factories.make_mp4(tmp / "clips" / f"IMG_{n:04d}.mp4", size=(64 + 16 * n, 64))
            videos[label] = _upload(server, clip)["id"]
        status, cal = server.post_json("/api/calibrations", factories.calibration_body("side camera"))
        assert status == 201, cal
        yield Library(server, videos, cal["id"])
    finally:
        server.stop()


@pytest.fixture()
def page(library: Library) -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(20_000)
        errors: list[str] = []
        dialogs: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.goto(library.server.base_url + "/")
        yield page
        browser.close()
    assert errors == [], errors
    assert dialogs == [], f"a browser dialog (alert/confirm) appeared or a name ran as script: {dialogs}"


def _row(page: Any, video_id: str) -> Any:
    return page.locator(f"#clip-rows tr[data-video-id='{video_id}']")


def test_rename_a_clip(library: Library, page: Any) -> None:
    vid = library.videos["rename"]
    row = _row(page, vid)
    assert row.locator(".clip-name").inner_text() == "IMG_0000.mp4"
    # Escape leaves the name as it was.
    row.locator("button.rename").click()
    row.locator("form.rename-form input[name=name]").fill("never saved")
    row.locator("form.rename-form input[name=name]").press("Escape")
    assert row.locator(".clip-name").inner_text() == "IMG_0000.mp4"
    assert library.server.get_json(f"/api/videos/{vid}")["original_name"] == "IMG_0000.mp4"
    # Enter saves; a hostile name is shown as text (an <img onerror> would raise a dialog).
    new_name = "Ann free throws <img src=x onerror=alert(3)>"
    row.locator("button.rename").click()
    row.locator("form.rename-form input[name=name]").fill(new_name)
    with page.expect_response(lambda r: r.url.endswith(f"/api/videos/{vid}") and r.request.method == "PATCH") as resp:
        row.locator("form.rename-form input[name=name]").press("Enter")
    assert resp.value.status == 200
    page.wait_for_function("([sel, name]) => document.querySelector(sel).textContent === name",
                           arg=[f"#clip-rows tr[data-video-id='{vid}'] .clip-name", new_name])
    assert library.server.get_json(f"/api/videos/{vid}")["original_name"] == new_name
    page.reload()
    assert _row(page, vid).locator(".clip-name").inner_text() == new_name
    # A blank name is refused in the page, the stored name stays.
    _row(page, vid).locator("button.rename").click()
    _row(page, vid).locator("form.rename-form input[name=name]").fill("   ")
    _row(page, vid).locator("form.rename-form button[type=submit]").click()
    page.wait_for_function("() => document.getElementById('toast').textContent.includes('needs a name')")
    assert library.server.get_json(f"/api/videos/{vid}")["original_name"] == new_name
    screenshot(page, "22-library-rename")


def test_delete_asks_first_then_deletes(library: Library, page: Any) -> None:
    vid = library.videos["plain"]
    row = _row(page, vid)
    dialog = page.locator("#delete-dialog")
    row.locator("button.delete-clip").click()
    dialog.wait_for(state="visible")
    assert page.locator("#delete-name").inner_text() == "IMG_0001.mp4"
    assert not page.locator("#delete-active").is_visible()  # no analysis to cancel
    screenshot(page, "23-library-delete-confirm")
    page.locator("#delete-keep").click()
    assert not dialog.is_visible() and row.count() == 1
    row.locator("button.delete-clip").click()
    dialog.wait_for(state="visible")
    page.keyboard.press("Escape")
    assert not dialog.is_visible() and row.count() == 1
    assert _status(library.server, f"/api/videos/{vid}") == 200
    row.locator("button.delete-clip").click()
    dialog.wait_for(state="visible")
    with page.expect_response(lambda r: r.url.endswith(f"/api/videos/{vid}") and r.request.method == "DELETE") as resp:
        page.locator("#delete-confirm").click()
    assert resp.value.status == 204
    row.wait_for(state="detached")
    assert _status(library.server, f"/api/videos/{vid}") == 404
    assert not any(library.server.data_dir.rglob(f"{vid}*")), "the clip's file is still on disk"
    page.reload()
    assert _row(page, vid).count() == 0
    assert _row(page, library.videos["rename"]).count() == 1  # the others stay


def test_delete_cancels_queued_and_running_analyses_first(library: Library, page: Any) -> None:
    server = library.server
    running_vid, queued_vid = library.videos["running"], library.videos["queued"]
    # One worker: the first job holds it (running), the second waits (queued).
    running = _submit(library, running_vid, "sleep:120")
    _wait_state(server, running["id"], "running")
    queued = _submit(library, queued_vid, "sleep:120")
    assert _status(server, f"/api/videos/{queued_vid}", "DELETE") == 409  # the API alone refuses
    page.reload()

    for vid, job in ((queued_vid, queued), (running_vid, running)):
        row = _row(page, vid)
        row.locator("button.delete-clip").click()
        page.locator("#delete-dialog").wait_for(state="visible")
        assert page.locator("#delete-active").is_visible(), "the dialog must say the analysis is cancelled first"
        if vid == running_vid:
            screenshot(page, "24-library-delete-running")
        t0 = time.monotonic()
        page.locator("#delete-confirm").click()
        row.wait_for(state="detached", timeout=60_000)
        took = time.monotonic() - t0
        assert _status(server, f"/api/videos/{vid}") == 404
        assert _status(server, f"/api/jobs/{job['id']}") == 404  # cascaded with the clip
        print(f"\n[figure] delete with a {('queued' if vid == queued_vid else 'running')} analysis: {took:.1f} s")
    # The worker is free again: a new analysis on the remaining clip starts.
    again = _submit(library, library.videos["rename"], "sleep:0")
    _wait_state(server, again["id"], "succeeded")


def test_double_click_on_delete_deletes_once(library: Library, page: Any) -> None:
    """Both clicks land before the first one's job listing returns: the second must neither open the
    dialog over itself (InvalidStateError) nor send a second DELETE. The clip's queued analysis is older
    than 1001 cancelled ones, so a page of the newest 1000 jobs would miss it (and DELETE answer 409)."""
    server = library.server
    vid, other = library.videos["double"], library.videos["rename"]
    # The one worker is held by a job on another clip, so the jobs below stay queued until cancelled.
    holder = _submit(library, other, "sleep:120")
    _wait_state(server, holder["id"], "running")
    queued = _submit(library, vid, "sleep:0")
    item = {"video_id": vid, "calibration_id": library.calibration_id, "options": {"_fault": "sleep:0"}}
    status, batch = server.post_json("/api/batches", {"items": [item] * 1001})
    assert status == 202, batch
    t0 = time.monotonic()
    for job_id in batch["job_ids"]:
        assert _status(server, f"/api/jobs/{job_id}/cancel", "POST") == 200
    print(f"\n[figure] 1001 cancels over HTTP: {time.monotonic() - t0:.1f} s")
    newest = server.get_json(f"/api/jobs?video_id={vid}&limit=1000")
    assert queued["id"] not in {j["id"] for j in newest}  # the old page of 1000 misses it
    page.reload()

    deletes: list[str] = []
    page.on("request", lambda r: deletes.append(r.url) if r.method == "DELETE" else None)
    row = _row(page, vid)
    row.locator("button.delete-clip").dblclick()
    page.locator("#delete-dialog").wait_for(state="visible")
    assert page.locator("#delete-active").is_visible(), "the queued analysis must be found"
    assert row.locator("button.delete-clip").is_disabled()
    with page.expect_response(lambda r: r.url.endswith(f"/api/videos/{vid}") and r.request.method == "DELETE") as resp:
        page.locator("#delete-confirm").click()
    assert resp.value.status == 204
    row.wait_for(state="detached", timeout=60_000)
    page.wait_for_timeout(500)  # a second DELETE, if any, would be sent by now
    assert deletes == [server.base_url + f"/api/videos/{vid}"], deletes
    assert not page.locator("#delete-dialog").is_visible()
    assert _status(server, f"/api/videos/{vid}") == 404
    assert _status(server, f"/api/jobs/{queued['id']}") == 404
    # Free the worker for whatever runs next.
    assert _status(server, f"/api/jobs/{holder['id']}/cancel", "POST") == 200
    _wait_state(server, holder["id"], "cancelled")
