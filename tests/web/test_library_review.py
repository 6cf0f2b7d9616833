"""What a coach came for, in the browser: a new upload joins the library without a reload (this page's
and another's), a finished analysis without a shot says so and why, the review of that clip shows the
engine's numbers and reasons (not "[object ...]") and fits a shot from the ball clicked in 6 frames,
the release frame is judged at 2x and 4x with the overlays off (the canvas holds the frame's own
pixels), every page has its icon and logs no error or failed request, and a failed analysis names the
clip, not the file the server stored it under.

Real parts: clips made by ffmpeg (``testsrc``, 320x180, 30 fps: no ball, so the engine finds no shot),
uploaded through the page and the API, a calibration solved by the API, the API under uvicorn and a
real worker running the engine, Debian's chromium. The clicks are the pixels where the calibration's
camera sees a 7 m/s, 50 deg shot (projected by the same code the server uses).
"""

from __future__ import annotations

import json
import math
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests import factories
from tests.web.web_helpers import CHROMIUM, CHROMIUM_ARGS, Server, screenshot, start_server

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(300)]

W, H, FPS = 320, 180, 30
#: The hand-clicked shot: released at frame 10 at 7 m/s, 50 deg, clicked every 3rd frame.
RELEASE_FRAME, CLICK_STEP, N_CLICKS = 10, 3, 6
SPEED_MPS, ELEVATION_DEG = 7.0, 50.0


@dataclass
class Lib:
    server: Server
    clips: dict[str, Path]
    calibration_id: str
    calibration_doc: dict[str, Any]
    browser: Any
    state: dict[str, Any] = field(default_factory=dict)

    def need(self, key: str) -> Any:
        assert key in self.state, f"an earlier test of this module failed: {key!r} missing"
        return self.state[key]


def _upload(server: Server, path: Path) -> dict[str, Any]:
    body, ctype = factories.multipart_body(path.read_bytes(), filename=path.name)
    req = urllib.request.Request(server.base_url + "/api/videos", data=body, method="POST",
                                 headers={"Content-Type": ctype})
    with urllib.request.urlopen(req, timeout=60) as resp:
        assert resp.status == 201
        return dict(json.loads(resp.read()))


def _wait_job(server: Server, job_id: str, timeout_s: float = 120) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = server.get_json(f"/api/jobs/{job_id}")
        if job["state"] in ("succeeded", "failed", "dead", "cancelled"):
            return dict(job)
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish:\n" + server.logs())


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lib]:
    from playwright.sync_api import sync_playwright

    tmp = tmp_path_factory.mktemp("libreview")
    clips = {
        "page": factories.make_video(tmp / "clips" / "IMG_0100.mp4", seconds=2, size=(W, H), fps=FPS),
        "api": factories.make_video(tmp / "clips" / "IMG_0101.mp4", seconds=1, size=(W, H), fps=FPS),
        "broken": factories.make_video(tmp / "clips" / "IMG_0102.mp4", seconds=1.5, size=(W, H), fps=FPS),
    }
    server = start_server(tmp)
    try:
        cal_body = factories.calibration_body("gym baseline")
        status, cal = server.post_json("/api/calibrations", cal_body)
        assert status == 201, cal
        doc = {k: cal_body[k] for k in ("image_size", "intrinsics", "points")}
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            yield Lib(server, clips, cal["id"], doc, browser)
            browser.close()
    finally:
        server.stop()


@dataclass
class Watched:
    """A page with everything that went wrong on it: console errors, HTTP errors, script errors."""

    page: Any
    problems: list[str]

    def assert_clean(self) -> None:
        assert self.problems == [], self.problems


@pytest.fixture()
def watched(lib: Lib) -> Iterator[Watched]:
    context = lib.browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.set_default_timeout(20_000)
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"script error: {e}"))
    page.on("response", lambda r: problems.append(f"HTTP {r.status} {r.url}") if r.status >= 400 else None)
    page.on("dialog", lambda d: (problems.append(f"dialog: {d.message}"), d.dismiss()))
    yield Watched(page, problems)
    context.close()


def _row(page: Any, video_id: str) -> Any:
    return page.locator(f"#clip-rows tr[data-video-id='{video_id}']")


def test_1_new_uploads_join_the_library_without_a_reload(lib: Lib, watched: Watched) -> None:
    page = watched.page
    page.goto(lib.server.base_url + "/")
    page.evaluate("() => { window.__sameDocument = true; }")
    # Uploaded on this page: its row is in the clips table at once.
    page.set_input_files("#file-input", str(lib.clips["page"]))
    page.wait_for_selector("#upload-list li.upload[data-video-id]")
    vid = page.locator("#upload-list li.upload").first.get_attribute("data-video-id")
    assert vid
    row = _row(page, vid)
    row.wait_for()
    assert row.locator(".clip-name").inner_text() == "IMG_0100.mp4"
    assert "320x180, 30.00 fps, 2.0 s" in row.locator(".clip-meta").inner_text()
    assert page.locator("#no-clips").count() == 0
    # Uploaded elsewhere (another tab, the API): it joins the table within a few seconds.
    other = _upload(lib.server, lib.clips["api"])
    _row(page, other["id"]).wait_for(timeout=15_000)
    assert _row(page, other["id"]).locator(".clip-name").inner_text() == "IMG_0101.mp4"
    assert page.locator("#clip-rows tr[data-video-id]").first.get_attribute("data-video-id") == other["id"]
    assert page.evaluate("() => window.__sameDocument === true"), "the page reloaded"
    # The joined row works like a rendered one: rename it.
    r2 = _row(page, other["id"])
    r2.locator("button.rename").click()
    r2.locator("form.rename-form input[name=name]").fill("IMG_0101 renamed.mp4")
    r2.locator("form.rename-form input[name=name]").press("Enter")
    page.wait_for_function("id => document.querySelector(`#clip-rows tr[data-video-id='${id}'] .clip-name`)"
                           ".textContent === 'IMG_0101 renamed.mp4'", arg=other["id"])
    lib.state["video_id"] = vid
    watched.assert_clean()


def test_2_a_finished_analysis_without_a_shot_says_so_and_why(lib: Lib, watched: Watched) -> None:
    page = watched.page
    vid = lib.need("video_id")
    page.goto(lib.server.base_url + "/")
    row = _row(page, vid)
    row.locator("select.cal-select").select_option(lib.calibration_id)
    row.locator("button.start").click()
    page.wait_for_function(
        "id => ['succeeded','failed','dead'].includes(document.querySelector("
        "`#clip-rows tr[data-video-id='${id}'] .job-status`).dataset.state)", arg=vid, timeout=120_000, polling=200)
    status = row.locator(".job-status")
    assert status.get_attribute("data-state") == "succeeded", status.inner_text() + lib.server.logs()
    text = status.locator(".state").inner_text()
    assert text.startswith("no shot found: "), text
    assert "no flight of the ball was tracked" in text, text
    assert "done" not in text.lower()
    toast = page.locator("#toast").inner_text()
    assert "IMG_0100.mp4" in toast and "no shot found" in toast and "Analysis done." not in toast, toast
    job_id = status.get_attribute("data-job-id")
    # After a reload the server-rendered row says the same.
    page.reload()
    assert _row(page, vid).locator(".job-status .state").inner_text().startswith("no shot found: ")
    lib.state["job_id"] = job_id
    screenshot(page, "30-library-no-shot")
    watched.assert_clean()


def _shot_pixels(lib: Lib) -> list[tuple[int, float, float]]:
    """(frame, u, v) where the calibration's camera sees the ball of a 7 m/s, 50 deg shot."""
    from app.services import overlay

    ci, report = overlay.solved(lib.calibration_doc, (W, H))
    p0 = np.array([-1.8, 2.0, -1.5])
    e = math.radians(ELEVATION_DEG)
    v0 = SPEED_MPS * np.array([math.cos(e), math.sin(e), 0.0])
    out = []
    for k in range(N_CLICKS):
        frame = RELEASE_FRAME + CLICK_STEP * k
        t = (frame - RELEASE_FRAME) / FPS
        world = (p0 + v0 * t + 0.5 * np.array([0.0, -9.81, 0.0]) * t * t).reshape(1, 3)
        uv = overlay.project_world(report, ci.handedness, world)[0]
        assert uv is not None and 0 <= uv[0] < W and 0 <= uv[1] < H
        out.append((frame, float(uv[0]), float(uv[1])))
    return out


def _frame(page: Any) -> int:
    return int(page.locator("#review-canvas").get_attribute("data-frame") or -1)


def test_3_no_shot_review_shows_the_numbers_and_fits_a_shot_by_hand(lib: Lib, watched: Watched) -> None:
    page = watched.page
    job_id = lib.need("job_id")
    page.goto(lib.server.base_url + f"/jobs/{job_id}")
    page.wait_for_selector("#review-canvas[data-ready='1']")
    assert page.locator("#no-shot").is_visible()
    side = page.locator(".side-col").inner_text()
    assert "[object" not in side, side
    assert page.locator("#num-frames").inner_text() == "60 (2.00 s)"
    assert page.locator("#num-flights").inner_text() == "0"
    assert page.locator("#num-calibration").inner_text().endswith(" px")
    reasons = page.locator("#no-shot-reasons tbody tr")
    assert reasons.count() >= 1
    assert reasons.first.locator("th").inner_text() == "tracking"
    assert "IMG_0100.mp4" in page.locator("#no-shot-summary").inner_text()
    assert page.locator("#fix-panel").is_hidden(), "a Re-fit with no shot to re-fit"
    screenshot(page, "31-review-no-shot")

    # "Click the ball" arms the marking; each click steps on by the chosen frames.
    reasons.first.locator("button[data-action=click]").click()
    assert page.locator("#mark-toggle").get_attribute("aria-pressed") == "true"
    page.select_option("#mark-step", str(CLICK_STEP))
    page.locator("#scrubber").fill(str(RELEASE_FRAME))
    assert _frame(page) == RELEASE_FRAME
    canvas = page.locator("#review-canvas")
    for frame, u, v in _shot_pixels(lib):
        assert _frame(page) == frame
        box = canvas.bounding_box()
        assert box is not None
        page.mouse.click(box["x"] + (u + 0.5) * box["width"] / W, box["y"] + (v + 0.5) * box["height"] / H)
    assert page.locator("#clicks tbody tr").count() == N_CLICKS
    first = page.locator("#clicks tbody tr").first.locator("td").nth(1).inner_text()
    assert first == f"{_shot_pixels(lib)[0][1]:.1f}, {_shot_pixels(lib)[0][2]:.1f}"
    assert page.locator("#manual-release").inner_text().startswith(f"frame {RELEASE_FRAME}")
    fit = page.locator("#manual-fit")
    assert fit.is_enabled() and f"from {N_CLICKS} clicks" in fit.inner_text()
    fit.click()
    page.wait_for_function("() => document.getElementById('manual-status').textContent.includes('fitted by hand')",
                           timeout=60_000)
    speed = float(page.locator("#num-speed").inner_text().split()[0])
    elevation = float(page.locator("#num-elevation").inner_text().split()[0])
    assert speed == pytest.approx(SPEED_MPS, rel=0.15) and elevation == pytest.approx(ELEVATION_DEG, abs=6)
    assert page.locator("#no-shot").is_hidden() and page.locator("#fix-panel").is_visible()
    assert f"fitted by hand from {N_CLICKS} clicked" in page.locator("#version-note").inner_text()
    assert _frame(page) == RELEASE_FRAME
    shots = lib.server.get_json(f"/api/shots?job_id={job_id}")
    assert len(shots) == 1 and shots[0]["release_frame"] == RELEASE_FRAME
    screenshot(page, "32-review-fit-by-hand")
    lib.state["release_frame"] = RELEASE_FRAME
    watched.assert_clean()


_COMPARE_JS = """
async ([videoId, n]) => {
  const c = document.getElementById('review-canvas');
  const [x0, y0, z] = c.dataset.view.split(',').map(Number);
  const blob = await (await fetch(`/api/videos/${videoId}/frames/${n}.jpg`)).blob();
  const bmp = await createImageBitmap(blob);
  const off = new OffscreenCanvas(bmp.width, bmp.height);
  const o = off.getContext('2d');
  o.drawImage(bmp, 0, 0);
  const src = o.getImageData(0, 0, bmp.width, bmp.height).data;
  const dst = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let n_px = 0, differ = 0;
  // every image pixel in the view, read at the middle of its block on the canvas
  for (let k = Math.ceil(y0); k < Math.floor(y0 + c.height / z); k++) {
    for (let m = Math.ceil(x0); m < Math.floor(x0 + c.width / z); m++) {
      const i = Math.round((m + 0.5 - x0) * z - 0.5), j = Math.round((k + 0.5 - y0) * z - 0.5);
      const a = (k * bmp.width + m) * 4, b = (j * c.width + i) * 4;
      n_px++;
      if (Math.abs(src[a] - dst[b]) > 3 || Math.abs(src[a + 1] - dst[b + 1]) > 3 || Math.abs(src[a + 2] - dst[b + 2]) > 3) differ++;
    }
  }
  return { n_px, differ, x0, y0, z, w: bmp.width, h: bmp.height };
}
"""


def test_4_the_release_frame_at_2x_and_4x_with_overlays_off(lib: Lib, watched: Watched) -> None:
    page = watched.page
    job_id, vid, release = lib.need("job_id"), lib.need("video_id"), lib.need("release_frame")
    page.goto(lib.server.base_url + f"/jobs/{job_id}")
    page.wait_for_selector("#review-canvas[data-ready='1']")
    page.click("#goto-release")
    canvas = page.locator("#review-canvas")
    page.wait_for_function(f"() => document.getElementById('review-canvas').dataset.shownFrame === '{release}'")
    for zoom in (2, 4):
        page.select_option("#zoom", str(zoom))
        page.locator("#overlays").set_checked(True)
        assert canvas.get_attribute("data-zoom") == str(zoom) and canvas.get_attribute("data-overlays") == "on"
        on = page.evaluate(_COMPARE_JS, [vid, release])
        assert on["differ"] > 0, "overlays on: nothing drawn over the frame"
        page.locator("#overlays").set_checked(False)
        assert canvas.get_attribute("data-overlays") == "off" and _frame(page) == release
        off = page.evaluate(_COMPARE_JS, [vid, release])
        # the view is W/zoom x H/zoom image pixels, each a zoom x zoom block holding the frame's own pixel
        assert off["z"] == zoom and off["n_px"] >= (W // zoom - 2) * (H // zoom - 2), off
        assert off["differ"] == 0, off
        screenshot(page, f"33-review-release-{zoom}x")
    # Keyboard: Z cycles the zoom back to 1x, O brings the overlays back.
    canvas.focus()
    page.keyboard.press("z")
    assert canvas.get_attribute("data-zoom") == "1"
    page.keyboard.press("o")
    assert canvas.get_attribute("data-overlays") == "on"
    watched.assert_clean()


def test_5_every_page_has_its_icon_and_logs_no_error(lib: Lib, watched: Watched) -> None:
    page = watched.page
    vid, job_id = lib.need("video_id"), lib.need("job_id")
    pages = ["/", "/sessions", "/calibrations/new", f"/calibrations/new?video_id={vid}",
             f"/calibrations/{lib.calibration_id}?video_id={vid}", f"/jobs/{job_id}", "/sessions/nobody"]
    for path in pages:
        watched.problems.clear()
        page.goto(lib.server.base_url + path)
        page.wait_for_load_state("networkidle")
        icon = page.evaluate("""async () => {
            const link = document.querySelector('link[rel=icon]');
            const out = [];
            for (const url of [link && link.href, '/favicon.ico']) {
              if (!url) { out.push(null); continue; }
              const r = await fetch(url);
              out.push([r.status, r.headers.get('content-type'), (await r.text()).includes('<svg')]);
            }
            return out;
        }""")
        assert icon[0] == [200, "image/svg+xml", True], (path, icon)
        assert icon[1] == [200, "image/svg+xml", True], (path, icon)
        assert watched.problems == [], (path, watched.problems)


def test_6_a_failed_analysis_names_the_clip(lib: Lib, watched: Watched) -> None:
    page = watched.page
    video = _upload(lib.server, lib.clips["broken"])
    stored = list((lib.server.data_dir / "videos").glob(f"{video['id']}.*"))
    assert len(stored) == 1
    stored[0].unlink()  # the stored file is gone: the engine's message names it
    status, job = lib.server.post_json("/api/jobs", {"video_id": video["id"], "calibration_id": lib.calibration_id})
    assert status == 202, job
    final = _wait_job(lib.server, job["id"])
    assert final["state"] in ("failed", "dead") and stored[0].name in (final["error"] or ""), final
    page.goto(lib.server.base_url + "/")
    error = _row(page, video["id"]).locator(".job-status .error").inner_text()
    assert "IMG_0102.mp4" in error and video["id"] not in error, error
    page.goto(lib.server.base_url + f"/jobs/{job['id']}")
    page.wait_for_selector("#review-canvas[data-ready='1']")
    shown = page.locator("#job-error").inner_text()
    assert "IMG_0102.mp4" in shown and video["id"] not in shown, shown
    assert page.locator("#manual-panel").is_hidden()
    screenshot(page, "34-review-failed-names-clip")
