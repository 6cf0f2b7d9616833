"""Pages and /ui-api endpoints through the real app (create_app) on a migrated SQLite file.

No browser: server-rendered escaping, the CSP-friendly templates, the live calibration solve with its
projected overlay against a known camera, Gyroflow import, tags, session CSV (formula-safe).
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.db import make_engine, make_session_factory, upgrade_head
from app.main import create_app
from app.models import Video, new_id
from web import court_templates as ct

HOSTILE = "<script>alert(1)</script>"
TEMPLATES_DIR = Path(__file__).resolve().parents[2] / "web" / "templates"
JS_DIR = Path(__file__).resolve().parents[2] / "web" / "static" / "js"


@pytest.fixture()
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path / "data")
    upgrade_head(settings)
    with TestClient(create_app(settings)) as c:
        yield c


def _add_video(client: TestClient, name: str, player: str | None = None, width: int = 640, height: int = 360) -> str:
    settings = client.app.state.settings  # type: ignore[attr-defined]
    engine = make_engine(settings)
    factory = make_session_factory(engine)
    vid = new_id()
    with factory() as s, s.begin():
        s.add(Video(id=vid, sha256=vid * 2, original_name=name, stored_name=f"{vid}.mp4", size_bytes=1, fps=60.0,
                    fps_num=60, fps_den=1, frame_count=120, width=width, height=height, duration_s=2.0,
                    player=player, session_date=dt.date(2026, 12, 13)))
    engine.dispose()
    return vid


def _camera() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A side-view camera 8.5 m from the lane, as (K, rvec, tvec)."""
    K = np.array([[560.0, 0, 319.5], [0, 560.0, 179.5], [0, 0, 1]])
    C = np.array([1.8, 1.6, 8.5])
    target = np.array([2.6, 1.9, 0.0])
    z = (target - C) / np.linalg.norm(target - C)
    x = np.cross([0.0, -1.0, 0.0], z)  # OpenCV camera: x right, y down, z forward (x = y cross z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return K, cv2.Rodrigues(R)[0].ravel(), -R @ C


def _clicks(template: ct.CourtTemplate) -> tuple[list[dict], np.ndarray, np.ndarray, np.ndarray]:
    K, rvec, tvec = _camera()
    world = np.array([p.world_m for p in template.points])
    uv = cv2.projectPoints(world, rvec, tvec, K, None)[0].reshape(-1, 2)
    pts = [{"name": p.name, "world": list(p.world_m), "image": [float(a), float(b)]}
           for p, (a, b) in zip(template.points, uv, strict=True) if 0 <= a < 640 and 0 <= b < 360]
    return pts, K, rvec, tvec


def test_solve_returns_errors_and_overlay_on_the_true_lines(client: TestClient) -> None:
    pts, K, rvec, tvec = _clicks(ct.NBA)
    assert len(pts) >= 8
    body = {"image_size": [640, 360], "template_id": "nba", "points": pts,
            "intrinsics": {"model": "pinhole", "fx": 560.0, "fy": 560.0, "cx": 319.5, "cy": 179.5, "dist": [0] * 5}}
    r = client.post("/ui-api/calibrations/solve", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["ok"] and doc["reprojection_error_px"] < 1e-3
    assert doc["camera_position_m"] == pytest.approx([1.8, 1.6, 8.5], abs=1e-3)
    assert [p["name"] for p in doc["points"]] == [p["name"] for p in pts]
    assert all(p["projected"] == pytest.approx(q["image"], abs=0.01) for p, q in zip(doc["points"], pts, strict=True))
    # The overlay's X axis starts at the projected origin and ends at the projected (1, 0, 0).
    ends = cv2.projectPoints(np.array([[0.0, 0, 0], [1.0, 0, 0]]), rvec, tvec, K, None)[0].reshape(-1, 2)
    (axis,) = doc["overlay"]["axes"]["x"]
    assert axis[0] == pytest.approx(list(ends[0]), abs=0.01) and axis[-1] == pytest.approx(list(ends[1]), abs=0.01)
    assert len(doc["overlay"]["lines"]) >= 4 and doc["overlay"]["rim"]
    # Every overlay vertex is where the true camera sees some point of the court lines: check the lane.
    lane = cv2.projectPoints(np.array(ct.NBA.lines[1]), rvec, tvec, K, None)[0].reshape(-1, 2)
    flat = np.array([q for line in doc["overlay"]["lines"] for q in line])
    for corner in lane:
        if 0 <= corner[0] < 640 and 0 <= corner[1] < 360:
            assert np.min(np.linalg.norm(flat - corner, axis=1)) < 0.05


def test_solve_a_bad_click_shows_as_that_points_error(client: TestClient) -> None:
    pts, *_ = _clicks(ct.NBA)
    pts[0]["image"][0] += 25.0
    body = {"image_size": [640, 360], "points": pts,
            "intrinsics": {"model": "pinhole", "fx": 560.0, "fy": 560.0, "cx": 319.5, "cy": 179.5, "dist": [0] * 5}}
    doc = client.post("/ui-api/calibrations/solve", json=body).json()
    errors = {p["name"]: p["error_px"] for p in doc["points"]}
    assert max(errors, key=errors.__getitem__) == pts[0]["name"]
    assert errors[pts[0]["name"]] > 20
    assert any(pts[0]["name"] in w for w in doc["warnings"])


@pytest.mark.parametrize(("points", "message"), [
    (3, "at least 4"),
    (0, "at least 4"),
], ids=["three-points", "none"])
def test_solve_refusals_are_422_with_the_engines_message(client: TestClient, points: int, message: str) -> None:
    pts, *_ = _clicks(ct.NBA)
    body = {"image_size": [640, 360], "points": pts[:points],
            "intrinsics": {"model": "pinhole", "fx": 560.0, "fy": 560.0, "cx": 319.5, "cy": 179.5, "dist": [0] * 5}}
    r = client.post("/ui-api/calibrations/solve", json=body)
    assert r.status_code == 422
    assert r.json()["ok"] is False and message in r.json()["error"]


def test_a_preset_carries_its_focal_tolerance_into_the_solve(client: TestClient) -> None:
    """A phone preset's focal length is known to about 10 %: the numbers the page fills in say so, and a
    solve with them reports it (typed numbers without it are 'given', a tighter 2 %)."""
    from app.services.calibrations import lens_presets_for as _presets_for
    from worker.pipeline.camera import lens_presets

    presets = {p["id"]: p for p in _presets_for(640, 360)}
    phone = next(name for name in presets if name.startswith("phone"))
    intr = presets[phone]["intrinsics"]
    assert intr["fx_source"] == "preset" and intr["fx_sigma_rel"] == lens_presets.focal_sigma_rel(phone)
    pts, *_ = _clicks(ct.NBA)
    sigmas = {}
    for label, intrinsics in (("preset", intr), ("typed", {k: v for k, v in intr.items()
                                                            if k not in ("fx_sigma_rel", "fx_source")})):
        body = {"image_size": [640, 360], "points": pts, "intrinsics": intrinsics}
        doc = client.post("/ui-api/calibrations/solve", json=body).json()
        assert doc["ok"], doc
        sigmas[label] = (doc["focal_sigma_rel"], doc["focal_source"])
    assert sigmas["preset"] == (pytest.approx(lens_presets.focal_sigma_rel(phone)), "preset")
    assert sigmas["typed"][1] == "given" and sigmas["typed"][0] < sigmas["preset"][0]


def test_gyroflow_profile_import_scales_to_the_clip(client: TestClient) -> None:
    profile = {"name": "HERO7 Wide 4:3", "calib_dimension": {"w": 4000, "h": 3000},
               "fisheye_params": {"camera_matrix": [[1800.0, 0, 2000.0], [0, 1800.0, 1500.0], [0, 0, 1]],
                                  "distortion_coeffs": [0.05, -0.01, 0.002, 0.0]}}
    r = client.post("/ui-api/lens/gyroflow", json={"profile": profile, "width": 1600, "height": 1200})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["model"] == "fisheye" and doc["image_size"] == [1600, 1200]
    assert doc["fx"] == pytest.approx(720.0)
    assert doc["fx_source"] == "gyroflow" and 0 < doc["fx_sigma_rel"] <= 0.02
    bad = client.post("/ui-api/lens/gyroflow", json={"profile": profile, "width": 1920, "height": 1080})
    assert bad.status_code == 422 and "aspect" in bad.json()["detail"]


def test_hostile_names_are_escaped_in_server_rendered_pages(client: TestClient) -> None:
    vid = _add_video(client, name="<img src=x onerror=alert(2)>.mp4", player=HOSTILE)
    for url in ["/", "/sessions", f"/sessions/{HOSTILE}", f"/calibrations/new?video_id={vid}"]:
        r = client.get(url)
        assert r.status_code == 200, url
        assert "<script>alert(1)" not in r.text and "<img src=x" not in r.text, url
        assert "default-src 'self'" in r.headers["content-security-policy"]
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in client.get("/").text
    # In the page data for scripts, markup characters are JSON-escaped too.
    editor = client.get(f"/calibrations/new?video_id={vid}").text
    m = re.search(r'<script type="application/json" id="page-data">(.*?)</script>', editor, re.S)
    assert m and "<" not in m.group(1)


def test_templates_and_modules_have_no_inline_script_or_handlers() -> None:
    for path in TEMPLATES_DIR.glob("*.html"):
        text = path.read_text()
        for tag in re.findall(r"<script\b[^>]*>", text):
            assert 'type="application/json"' in tag or ('src="/static/js/' in tag and 'type="module"' in tag), (path, tag)
        assert not re.search(r"\son[a-z]+\s*=", text), f"inline event handler in {path.name}"
        assert "|safe" not in text, f"|safe in {path.name}"
        assert "style=" not in text, f"inline style in {path.name} (CSP style-src 'self')"
    for path in JS_DIR.rglob("*.js"):  # the entries and pages/*.js
        assert "innerHTML" not in path.read_text(), f"{path.name} writes HTML (use textContent)"


def test_tags_and_session_csv_are_formula_safe(client: TestClient) -> None:
    vid = _add_video(client, name="clip.mp4")
    r = client.post(f"/ui-api/videos/{vid}/tags", json={"player": "=HYPERLINK(\"x\")", "session_date": "2026-12-14"})
    assert r.status_code == 200 and r.json()["session_date"] == "2026-12-14"
    assert client.post(f"/ui-api/videos/{vid}/tags", json={"session_date": "14/12/2026"}).status_code == 422
    assert client.post(f"/ui-api/videos/{new_id()}/tags", json={"player": "x"}).status_code == 404
    text = client.get("/ui-api/sessions/=HYPERLINK(\"x\").csv").text
    header = next(csv.reader(io.StringIO(text)))
    assert "speed_mps" in header and "release_height_m" in header
    # No shots analysed yet: a header-only CSV, and the page says so.
    assert len(list(csv.reader(io.StringIO(text)))) == 1
    assert "No analysed shots" in client.get("/sessions/2026-12-14").text


def test_unknown_ids_are_404_pages(client: TestClient) -> None:
    for url in [f"/jobs/{new_id()}", f"/calibrations/{new_id()}", f"/calibrations/new?video_id={new_id()}"]:
        r = client.get(url)
        assert r.status_code == 404 and "Not found" in r.text
    assert client.get(f"/ui-api/jobs/{new_id()}/review").status_code == 404
    assert client.post(f"/ui-api/jobs/{new_id()}/shots/0/refit", json={}).status_code == 404


def test_with_an_api_token_pages_need_it(tmp_path: Path) -> None:
    token = "s3cret-token-for-tests"
    settings = Settings(data_dir=tmp_path / "data", api_token=token)
    upgrade_head(settings)
    with TestClient(create_app(settings)) as c:
        vid = _add_video(c, name="private.mp4", player="Alex")
        for url in ["/", "/sessions", "/sessions/Alex", f"/calibrations/new?video_id={vid}"]:
            r = c.get(url)
            assert r.status_code == 401 and "Sign in" in r.text, url
            assert "private.mp4" not in r.text and "Alex" not in r.text, url
        assert c.get("/ui-api/sessions/Alex.csv").status_code == 401
        assert c.post("/ui-api/calibrations/solve", json={}).status_code == 401
        c.cookies.set("monoshot_token", "wrong")
        assert c.get("/").status_code == 401
        c.cookies.set("monoshot_token", token)
        r = c.get("/")
        assert r.status_code == 200 and "private.mp4" in r.text
        assert c.get("/ui-api/sessions/Alex.csv").status_code == 200
        # The cookie does not open the JSON endpoints: those need the bearer header.
        assert c.post(f"/ui-api/videos/{vid}/tags", json={"player": "B"}).status_code == 401
        ok = c.post(f"/ui-api/videos/{vid}/tags", json={"player": "B"}, headers={"Authorization": f"Bearer {token}"})
        assert ok.status_code == 200
