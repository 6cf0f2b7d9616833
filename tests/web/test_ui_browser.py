"""Browser tests of the coach's pages against a real server and worker (Debian's chromium).

One flow through the product, in order: upload two clips through the library's file input (one with
a hostile name) and watch upload progress reach done; build a calibration in the editor by clicking
the scene's known points on the canvas (pixel positions from the rendered calibration.json), see the
RMS error and the overlay, drag and delete a point, save it; start the analysis from the library and
watch it reach ``succeeded``; review the shot (keyboard stepping, play, move the release frame, re-fit
into version 2 with changed numbers); the session page and its CSV; a hostile player name shown
escaped on every page. Screenshots go to artifacts/screenshots/.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import re
import shutil
import subprocess
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.web.web_helpers import (
    CHROMIUM,
    CHROMIUM_ARGS,
    HOSTILE,
    Server,
    render_clip,
    screenshot,
    start_server,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(900)]

HOSTILE_FILE = "<img src=x onerror=alert(2)>.mp4"


@dataclass
class Flow:
    server: Server
    render: Path
    page: Any
    dialogs: list[str]
    errors: list[str]
    state: dict[str, Any] = field(default_factory=dict)

    def url(self, path: str) -> str:
        return self.server.base_url + path

    def need(self, key: str) -> Any:
        assert key in self.state, f"an earlier step of the flow failed: {key!r} missing"
        return self.state[key]


@pytest.fixture(scope="module")
def flow(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flow]:
    from playwright.sync_api import sync_playwright

    tmp = tmp_path_factory.mktemp("webui")
    render = render_clip(tmp)
    # A second clip with other bytes (so upload dedupe does not merge it) and a hostile file name.
    hostile = tmp / "upload" / HOSTILE_FILE
    hostile.parent.mkdir()
    subprocess.run(["ffmpeg", "-loglevel", "error", "-y", "-i", str(render / "clip.mp4"), "-c", "copy",
                    "-metadata", "title=second", str(hostile)], check=True, timeout=60)
    shutil.copy(render / "clip.mp4", tmp / "upload" / "free-throw.mp4")
    server = start_server(tmp)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
            page = context.new_page()
            page.set_default_timeout(20_000)
            dialogs: list[str] = []
            errors: list[str] = []
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
            page.on("pageerror", lambda e: errors.append(str(e)))
            f = Flow(server, render, page, dialogs, errors)
            f.state["upload_dir"] = tmp / "upload"
            yield f
            browser.close()
    finally:
        server.stop()


def _no_script_ran(flow: Flow) -> None:
    assert flow.dialogs == [], f"a hostile name ran as script: {flow.dialogs}"
    assert flow.errors == [], f"JavaScript errors on the page: {flow.errors}"


def test_1_library_upload_progress(flow: Flow) -> None:
    page = flow.page
    page.goto(flow.url("/"))
    up = flow.state["upload_dir"]
    page.set_input_files("#file-input", [str(up / "free-throw.mp4"), str(up / HOSTILE_FILE)])
    items = page.locator("#upload-list li.upload")
    assert items.count() == 2
    page.wait_for_function("() => document.querySelectorAll('#upload-list .ustate.done').length === 2", timeout=60_000)
    for i in range(2):
        assert items.nth(i).locator("progress").evaluate("p => p.value") == 1.0
    ids = [items.nth(i).get_attribute("data-video-id") for i in range(2)]
    assert all(ids) and ids[0] != ids[1]
    flow.state["video_id"], flow.state["hostile_video_id"] = ids
    videos = {v["id"]: v for v in flow.server.get_json("/api/videos")} if isinstance(
        flow.server.get_json("/api/videos"), list) else {v["id"]: v for v in flow.server.get_json("/api/videos")["items"]}
    flow.state["hostile_name"] = videos[ids[1]]["original_name"]
    # The file name is shown as text, never markup.
    assert HOSTILE_FILE in items.nth(1).locator(".fname").inner_text()

    # Drag and drop works too: the same bytes again are recognised as already in the library.
    data = list((up / "free-throw.mp4").read_bytes())
    dt_handle = page.evaluate_handle(
        "bytes => { const dt = new DataTransfer();"
        " dt.items.add(new File([new Uint8Array(bytes)], 'again.mp4', {type: 'video/mp4'})); return dt; }", data)
    page.dispatch_event("#dropzone", "drop", {"dataTransfer": dt_handle})
    page.wait_for_function("() => document.querySelectorAll('#upload-list .ustate.done').length === 3", timeout=60_000)
    assert items.nth(2).get_attribute("data-video-id") == ids[0]
    assert "already in the library" in items.nth(2).locator(".ustate").inner_text()
    screenshot(page, "01-library-upload")
    _no_script_ran(flow)


def _canvas_xy(box: dict[str, float], u: float, v: float, w: int, h: int) -> tuple[float, float]:
    # OpenCV pixel convention: integer coordinates at pixel centres, so the centre of pixel u is u + 0.5.
    return box["x"] + (u + 0.5) * box["width"] / w, box["y"] + (v + 0.5) * box["height"] / h


def _canvas_box(canvas: Any) -> dict[str, float]:
    # Clicking a row of the point list may scroll the page: bring the frame back into view first.
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    assert box is not None
    return box


def _rms(page: Any) -> float:
    text = page.locator("#rms-out").inner_text()
    m = re.match(r"([0-9.]+) px", text)
    assert m, text
    return float(m.group(1))


def test_2_calibration_editor_by_clicking(flow: Flow) -> None:
    page = flow.page
    video_id = flow.need("video_id")
    calib = json.loads((flow.render / "calibration.json").read_text())
    w, h = calib["image_size"]
    page.goto(flow.url(f"/calibrations/new?video_id={video_id}"))
    page.wait_for_selector("#frame-canvas[data-loaded='1']")
    page.select_option("#template-select", "nba")
    intr = calib["intrinsics"]
    page.select_option("#intrinsics select[name=model]", intr["model"])
    for k in ("fx", "fy", "cx", "cy"):
        page.fill(f"#intrinsics input[name={k}]", str(intr[k]))
    page.fill("#intrinsics input[name=dist]", ", ".join(str(d) for d in intr["dist"]))
    assert "Place at least 4 points" in page.locator("#solve-status").inner_text()

    canvas = page.locator("#frame-canvas")
    for p in calib["points"]:
        page.locator(f"#points-table tr[data-name=\"{p['name']}\"] button.pick").click()
        box = _canvas_box(canvas)
        page.mouse.click(*_canvas_xy(box, p["image"][0], p["image"][1], w, h))
        page.wait_for_function("name => document.querySelector(`#points-table tr[data-name=\"${name}\"]`)"
                               ".classList.contains('placed')", arg=p["name"], timeout=5000)
    n = len(calib["points"])
    try:
        page.wait_for_function(f"() => document.getElementById('solve-status').textContent.includes('Solved with {n} points')")
    finally:
        screenshot(page, "02-calibration-editor")
    rms_ui = _rms(page)
    status, ref = flow.server.post_json("/ui-api/calibrations/solve", {**calib, "template_id": "nba"})
    assert status == 200, ref
    # Clicks land within a fraction of a pixel of the scene's positions: the same solve.
    assert rms_ui == pytest.approx(ref["reprojection_error_px"], abs=0.3)
    assert rms_ui < 1.5
    assert int(canvas.get_attribute("data-overlay-lines") or 0) > 3, "no court overlay drawn"
    errs = page.locator("#points-table td.err").all_inner_texts()
    assert sum(1 for e in errs if e.endswith("px")) == n
    screenshot(page, "02-calibration-editor")

    # Drag the rim centre 14 image px to the right: the RMS and that point's error grow; delete and
    # re-click it: the solve is back.
    rim = next(p for p in calib["points"] if p["name"] == "rim centre")
    page.locator("#points-table tr[data-name=\"FT line left end\"] button.pick").click()  # arm a placed point
    box = _canvas_box(canvas)
    x0, y0 = _canvas_xy(box, rim["image"][0], rim["image"][1], w, h)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + 14 * box["width"] / w, y0, steps=4)
    page.mouse.up()
    # The solver's RANSAC rejects the moved point: its own error shows it, flagged as an outlier, and
    # a warning names it (the RMS is over the inliers, so it barely moves).
    page.wait_for_function("() => parseFloat(document.querySelector('#points-table tr[data-name=\"rim centre\"] td.err')"
                           ".textContent) > 5")
    rim_row = page.locator("#points-table tr[data-name=\"rim centre\"]")
    assert "outlier" in (rim_row.get_attribute("class") or "")
    assert "rim centre" in page.locator("#warnings").inner_text()
    screenshot(page, "03-calibration-bad-point")
    page.locator("#points-table tr[data-name=\"rim centre\"] button.delete").click()
    page.wait_for_function(f"() => document.getElementById('solve-status').textContent.includes('Solved with {n - 1} points')")
    page.locator("#points-table tr[data-name=\"rim centre\"] button.pick").click()
    box = _canvas_box(canvas)
    page.mouse.click(*_canvas_xy(box, rim["image"][0], rim["image"][1], w, h))
    page.wait_for_function(f"() => document.getElementById('solve-status').textContent.includes('Solved with {n} points')")
    assert _rms(page) == pytest.approx(rms_ui, abs=0.05)

    page.fill("#cal-name", "gym left tripod")
    page.click("#save-btn")
    page.wait_for_url(re.compile(r".*/calibrations/[0-9a-f]{32}\?video_id=.*"))
    cal_id = re.search(r"/calibrations/([0-9a-f]{32})", page.url).group(1)  # type: ignore[union-attr]
    saved = flow.server.get_json(f"/api/calibrations/{cal_id}")
    assert saved["name"] == "gym left tripod"
    assert saved["reprojection_error_px"] == pytest.approx(rms_ui, abs=0.05)
    # The saved calibration reopens with its points placed and solved.
    page.wait_for_function(f"() => document.getElementById('solve-status').textContent.includes('Solved with {n} points')")
    flow.state["calibration_id"] = cal_id
    assert page.locator("#analyse-btn").is_visible()
    _no_script_ran(flow)


def test_3_library_analysis_progress_and_tags(flow: Flow) -> None:
    page = flow.page
    video_id, cal_id = flow.need("video_id"), flow.need("calibration_id")
    page.goto(flow.url("/"))
    row = page.locator(f"#clip-rows tr[data-video-id='{video_id}']")
    row.locator("select.cal-select").select_option(cal_id)
    row.locator("button.start").click()
    status = row.locator(".job-status")
    seen: set[str] = set()
    page.wait_for_function(
        "vid => { const s = document.querySelector(`#clip-rows tr[data-video-id='${vid}'] .job-status`);"
        " return s && ['succeeded','failed','dead','cancelled'].includes(s.dataset.state); }",
        arg=video_id, timeout=400_000, polling=250)
    seen.add(status.get_attribute("data-state") or "")
    assert status.get_attribute("data-state") == "succeeded", status.inner_text() + flow.server.logs()
    assert status.locator("progress").evaluate("p => p.value") == 1.0
    job_id = status.get_attribute("data-job-id")
    assert job_id
    result = flow.server.get_json(f"/api/jobs/{job_id}/result")
    assert result["shots"], f"the engine found no shot in the rendered clip: {result['warnings']}"
    flow.state["job_id"] = job_id

    # Tag both clips with a hostile player name and today's session date.
    today = dt.datetime.now(dt.UTC).date().isoformat()
    for vid in (video_id, flow.need("hostile_video_id")):
        form = page.locator(f"form.tags[data-video-id='{vid}']")
        form.locator("input[name=player]").fill(HOSTILE)
        form.locator("input[name=session_date]").fill(today)
        with page.expect_response(lambda r: "/tags" in r.url) as resp:
            form.locator("button[type=submit]").click()
        assert resp.value.status == 200
    flow.state["today"] = today
    page.reload()
    assert HOSTILE in page.locator(f"#clip-rows tr[data-video-id='{video_id}'] input[name=player]").input_value()
    screenshot(page, "04-library-analysed")
    _no_script_ran(flow)


def _frame(page: Any) -> int:
    return int(page.locator("#review-canvas").get_attribute("data-frame") or -1)


def test_4_review_keyboard_and_refit(flow: Flow) -> None:
    page = flow.page
    job_id = flow.need("job_id")
    truths = json.loads((flow.render / "shots.json").read_text())["shots"]
    page.goto(flow.url(f"/jobs/{job_id}"))
    try:
        page.wait_for_selector("#review-canvas[data-ready='1']", timeout=60_000)
    except Exception as exc:  # noqa: BLE001 - re-raised with what the page said
        raise AssertionError(f"review page not ready: errors {flow.errors}, toast "
                             f"{page.locator('#toast').inner_text()!r}\n{flow.server.logs()[-3000:]}") from exc
    # Take the first shot the engine found and match it to the rendered shot with the nearest release
    # (this is a UI test: the engine's accuracy has its own tests; only check it is the same flight).
    page.select_option("#shot-select", "0")
    page.click("#goto-release")
    release = _frame(page)
    truth = min(truths, key=lambda t: abs(t["release_frame"] - release))
    assert abs(release - truth["release_frame"]) <= 8, (release, [t["release_frame"] for t in truths])
    speed = float(page.locator("#num-speed").inner_text().split()[0])
    assert speed == pytest.approx(truth["speed_mps"], rel=0.25)
    # make or miss as the result says it, in words (unknown says why)
    outcome = page.locator("#num-outcome").inner_text()
    assert outcome.split()[0].rstrip(":") in ("make", "miss", "unknown") and ":" in outcome, outcome
    page.locator("#review-canvas").focus()
    page.keyboard.press("ArrowRight")
    assert _frame(page) == release + 1
    page.keyboard.press("Shift+ArrowRight")
    assert _frame(page) == release + 11
    page.keyboard.press("Shift+ArrowLeft")
    page.keyboard.press("ArrowLeft")
    assert _frame(page) == release
    assert page.locator("#frame-label").inner_text().startswith(str(release))
    # Play at 1/4 speed for a moment: frames advance.
    page.select_option("#rate", "0.25")
    page.locator("#review-canvas").focus()
    page.keyboard.press(" ")
    page.wait_for_function(f"() => parseInt(document.getElementById('review-canvas').dataset.frame) > {release + 2}", timeout=5000)
    page.keyboard.press(" ")
    page.click("#goto-release")
    screenshot(page, "05-review-release")

    before = {k: page.locator(f"#num-{k}").inner_text() for k in ("speed", "elevation", "release")}
    page.locator("#review-canvas").focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("r")
    assert page.locator("#pending-release").inner_text() == str(release + 2)
    page.click("#refit")
    page.wait_for_function("() => document.getElementById('refit-status').textContent.startsWith('Version 2 stored')", timeout=60_000)
    after = {k: page.locator(f"#num-{k}").inner_text() for k in ("speed", "elevation", "release")}
    assert after["release"].startswith(str(release + 2)), after
    assert after["speed"] != before["speed"] or after["elevation"] != before["elevation"], (before, after)
    assert page.locator("#version-select option").count() == 2
    assert "re-fit" in page.locator("#version-note").inner_text()
    # The original is kept: version 1 still shows the old numbers.
    page.select_option("#version-select", "0")
    assert page.locator("#num-speed").inner_text() == before["speed"]
    page.select_option("#version-select", "1")
    screenshot(page, "06-review-refit")

    # Exclude one detection of the flight and re-fit again: version 3, based on version 2.
    obs_frame = _frame(page) + 8
    page.locator("#review-canvas").focus()
    for _ in range(8):
        page.keyboard.press("ArrowRight")
    assert _frame(page) == obs_frame
    page.keyboard.press("x")
    assert page.locator("#pending-excluded").inner_text() == str(obs_frame)
    assert page.locator("#toggle-exclude").get_attribute("aria-pressed") == "true"
    page.click("#refit")
    page.wait_for_function("() => document.getElementById('refit-status').textContent.startsWith('Version 3 stored')", timeout=60_000)
    assert f"excluded {obs_frame}" in page.locator("#version-note").inner_text()
    assert page.locator("#num-release").inner_text().startswith(str(release + 2)), "v3 keeps v2's release frame"
    assert page.locator("#version-select option").count() == 3
    flow.state["refit_speed"] = page.locator("#num-speed").inner_text()
    flow.state["refit_version"] = "3"
    # The hostile player name is in the page as text.
    assert HOSTILE in page.locator("main").inner_text()
    _no_script_ran(flow)


def test_5_session_page_and_csv(flow: Flow) -> None:
    page = flow.page
    flow.need("job_id")
    key = urllib.parse.quote(HOSTILE, safe="")
    page.goto(flow.url(f"/sessions/{key}"))
    assert page.locator("#session-key").inner_text() == HOSTILE
    rows = page.locator("#shots-table tbody tr")
    assert rows.count() >= 1
    assert page.locator("#scatter circle").count() == rows.count()
    assert page.locator("#trend-speed circle").count() == rows.count()
    assert page.locator("#trend-elevation circle").count() == rows.count()
    assert page.locator("#stats tbody tr").first.inner_text().startswith("Release speed")
    # The newest re-fitted version is the one summarised.
    assert "v" + flow.need("refit_version") in page.locator("#shots-table").inner_text()
    screenshot(page, "07-session")
    with page.expect_download() as dl:
        page.click("#csv-link")
    path = dl.value.path()
    text = Path(path).read_text(encoding="utf-8")
    table = list(csv.DictReader(io.StringIO(text)))
    assert len(table) == rows.count()
    assert {"speed_mps", "elevation_deg", "release_height_m", "speed_unc_mps"} <= set(table[0])
    assert all(r["player"] == HOSTILE for r in table)  # a CSV cell, not markup; no formula prefix needed
    refit_speed = float(flow.state["refit_speed"].split()[0])
    assert any(r["version"] == flow.need("refit_version") and abs(float(r["speed_mps"]) - refit_speed) < 0.006
               for r in table)
    # The day's page lists the same shots.
    n_shots = rows.count()
    page.goto(flow.url(f"/sessions/{flow.need('today')}"))
    assert page.locator("#shots-table tbody tr").count() == n_shots
    # Leaving the shot out on the review page removes it from the summary; ticking it back restores it.
    for excluded, expect in ((True, n_shots - 1), (False, n_shots)):
        page.goto(flow.url(f"/jobs/{flow.need('job_id')}"))
        page.wait_for_selector("#review-canvas[data-ready='1']", timeout=60_000)
        with page.expect_response(lambda r: "/excluded" in r.url):
            page.locator("#shot-excluded").set_checked(excluded)
        page.goto(flow.url(f"/sessions/{key}"))
        assert page.locator("#shots-table tbody tr").count() == expect
    _no_script_ran(flow)


def test_6_hostile_names_escaped_on_every_page(flow: Flow) -> None:
    page = flow.page
    hostile_video = flow.need("hostile_video_id")
    name = flow.need("hostile_name")
    pages = ["/", "/sessions", f"/sessions/{urllib.parse.quote(HOSTILE, safe='')}",
             f"/calibrations/new?video_id={hostile_video}", f"/jobs/{flow.need('job_id')}",
             f"/calibrations/{flow.need('calibration_id')}?video_id={hostile_video}"]
    for path in pages:
        page.goto(flow.url(path))
        page.wait_for_load_state("networkidle")
        html = page.content()
        text = page.locator("body").inner_text()
        assert "<script>alert(1)</script>" not in html.replace("&lt;", "<") or HOSTILE in text, path
        assert "<script>alert(1)" not in html, f"{path}: the hostile player name is raw markup"
        assert "<img src=x" not in html, f"{path}: the hostile clip name is raw markup"
        if path in ("/", "/sessions") or path.startswith("/sessions/") or path.startswith("/jobs/"):
            assert HOSTILE in text, f"{path}: the player name is not shown"
        if path == "/" or path.startswith("/calibrations/new"):
            assert name in text, f"{path}: the clip name {name!r} is not shown"
    screenshot(page, "08-calibration-hostile-clip")
    _no_script_ran(flow)


def test_7_tablet_layout(flow: Flow) -> None:
    """A 10-inch tablet in portrait (800x1280 CSS px): no sideways scrolling, the frame stays usable."""
    page = flow.page
    page.set_viewport_size({"width": 800, "height": 1280})
    try:
        for path, shot in ((f"/jobs/{flow.need('job_id')}", "09-review-tablet"), ("/", "10-library-tablet"),
                           (f"/calibrations/{flow.need('calibration_id')}?video_id={flow.need('video_id')}",
                            "11-calibration-tablet")):
            page.goto(flow.url(path))
            page.wait_for_load_state("networkidle")
            overflow = page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 1, f"{path} scrolls sideways by {overflow} px on a tablet"
            box = page.locator("canvas").first.bounding_box() if page.locator("canvas").count() else None
            if box is not None:
                assert box["width"] >= 700, f"{path}: the frame is only {box['width']} px wide on a tablet"
            screenshot(page, shot)
    finally:
        page.set_viewport_size({"width": 1280, "height": 800})
    _no_script_ran(flow)
