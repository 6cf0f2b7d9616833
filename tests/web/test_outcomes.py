"""What a finished analysis came to, through the real app (create_app) on a migrated SQLite file.

No browser: the result's warnings read back into stage, frames, numbers and what to do; a job's error
naming the clip instead of the stored file (``/ui-api/jobs/{id}`` and the library); the icon; a shot
fitted by hand from clicked ball centres (``/ui-api/jobs/{id}/shots/manual``, the engine's re-fit
path, no video decoded), then re-fitted and listed like any shot.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.db import make_engine, make_session_factory, upgrade_head
from app.main import create_app
from app.models import Job, JobState, new_id
from app.services import overlay, views
from tests import factories

W, H, FPS = 320, 180, 30


@dataclass
class App:
    client: TestClient
    factory: Any
    video_id: str
    calibration_id: str

    def add_job(self, *, state: JobState = JobState.SUCCEEDED, result: dict[str, Any] | None = None,
                error: str | None = None) -> str:
        jid = new_id()
        with self.factory() as s, s.begin():
            s.add(Job(id=jid, video_id=self.video_id, calibration_id=self.calibration_id, state=state,
                      result=result, error=error, progress=1.0))
        return jid


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[App]:
    settings = Settings(data_dir=tmp_path / "data")
    upgrade_head(settings)
    with TestClient(create_app(settings)) as c:
        engine = make_engine(settings)
        factory = make_session_factory(engine)
        vid = factories.insert_video_row(factory, original_name="IMG_0042.MOV", width=W, height=H, fps=float(FPS),
                                         frame_count=60, duration_s=2.0)
        cal = factories.insert_calibration_row(factory, name="gym")
        yield App(c, factory, vid, cal)
        engine.dispose()


def _result(warnings: list[str], shots: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    return {"schema": "monoshot.result/1", "video": {"frame_count": 60, "duration_s": 2.0, "time_scale": 1.0},
            "calibration": {"reprojection_error_px": 0.41}, "shots": shots or [], "warnings": warnings}


@pytest.mark.parametrize(("warning", "stage", "frames", "short", "actions"), [
    ("flight at frames 12-40 is not a shot: implausible release speed 20.3 m/s", "shot decision", [12, 40],
     "frames 12-40: release speed 20.3 m/s, not a shot's", ["click", "recalibrate"]),
    ("flight at frames 3-9 is not a shot: it leaves at -12 deg (falling, not shot upward)", "shot decision", [3, 9],
     "frames 3-9: the ball leaves at -12 deg, falling", ["release", "click"]),
    ("flight at frames 5-30 is not a shot: the flight is not ballistic (fit residual 9.4 px)", "shot decision",
     [5, 30], "frames 5-30: not one free flight (residual 9.4 px)", ["click"]),
    ("flight at frames 50-70 is not a shot: it peaks at 2.10 m, 0.95 m below the rim (a dribble, a toss or a "
     "bounce, not a shot)", "shot decision", [50, 70], "frames 50-70: peaks 0.95 m below the rim",
     ["recalibrate", "click"]),
    ("flight at frames 8-20 is not a shot: the ball's direction changes by 140 deg at its start (a bounce, not a "
     "release)", "shot decision", [8, 20], "frames 8-20: starts like a bounce (turns 140 deg)", ["release", "click"]),
    ("flight at frame 44 skipped: too few observations after the release", "fit", [44, 44],
     "flight from frame 44: the fit failed", ["click"]),
    ("reprojection error 4.20 px is above 3 px: a point's world position or click is wrong", "calibration", None,
     "reprojection error 4.20 px is above 3 px: a point's world position or click is wrong", ["recalibrate"]),
    ("no shot found: check that the ball is visible and the camera is fixed", "tracking", None,
     "no flight of the ball was tracked", ["click"]),
], ids=["speed", "falling", "not-ballistic", "below-rim", "bounce", "fit-failed", "calibration", "no-flight"])
def test_each_engine_warning_reads_as_a_reason(warning: str, stage: str, frames: list[int] | None, short: str,
                                               actions: list[str]) -> None:
    (reason,) = views.no_shot_reasons([warning])
    assert (reason["stage"], reason["frames"], reason["short"], reason["actions"]) == (stage, frames, short, actions)
    assert reason["warning"] == warning and reason["text"]


def test_flights_come_first_and_no_flight_is_not_claimed_when_flights_were_judged() -> None:
    reasons = views.no_shot_reasons([
        "only 5 calibration points: with fewer than 8 one bad click moves the camera",
        "flight at frames 12-40 is not a shot: implausible release speed 20.3 m/s",
        "no shot found: check that the ball is visible and the camera is fixed",
        "fault injection: slept 0 s, engine skipped",
    ])
    assert [r["stage"] for r in reasons] == ["shot decision", "calibration"]


@pytest.mark.parametrize(("error", "expected"), [
    ("the video file of this job is missing from the data directory ({id}.mp4); upload the video again",
     "the video file of this job is missing from the data directory (“IMG_0042.MOV”); upload the video again"),
    ("cannot open /srv/data/videos/{id}.mov: not a video FFmpeg can read",
     "cannot open “IMG_0042.MOV”: not a video FFmpeg can read"),
    ("{id}.mp4: decoding failed at frame 12: bad data", "“IMG_0042.MOV”: decoding failed at frame 12: bad data"),
    ("the engine ran out of memory", "the engine ran out of memory"),
], ids=["missing-file", "full-path", "decode", "no-file-named"])
def test_a_failed_jobs_error_names_the_clip(app: App, error: str, expected: str) -> None:
    jid = app.add_job(state=JobState.FAILED, error=error.format(id=app.video_id))
    body = app.client.get(f"/ui-api/jobs/{jid}").json()
    assert body["error"] == expected and body["outcome"] is None
    assert f'<div class="error small">{expected}</div>' in app.client.get("/").text


def test_a_finished_job_without_a_shot_says_so_and_why(app: App) -> None:
    jid = app.add_job(result=_result(["flight at frames 12-40 is not a shot: implausible release speed 20.3 m/s",
                                      "no shot found: check that the ball is visible and the camera is fixed"]))
    body = app.client.get(f"/ui-api/jobs/{jid}").json()
    o = body["outcome"]
    assert o["n_shots"] == 0
    assert o["summary"] == "no shot found: frames 12-40: release speed 20.3 m/s, not a shot's"
    assert o["facts"] == {"frames": 60, "duration_s": 2.0, "flights": 1, "calibration_rms_px": 0.41, "found": 0,
                          "warnings": 2}
    assert [r["stage"] for r in o["reasons"]] == ["shot decision"]
    page = app.client.get("/").text
    assert "no shot found: frames 12-40: release speed 20.3 m/s, not a shot&#39;s" in page
    assert "review: why, and fit by hand" in page
    assert "Analysis done" not in page


def test_the_icon_is_served_and_linked(app: App) -> None:
    r = app.client.get("/favicon.ico")
    assert r.status_code == 200 and r.headers["content-type"].startswith("image/svg+xml") and "<svg" in r.text
    assert app.client.get("/static/favicon.svg").status_code == 200
    for url in ["/", "/sessions", "/calibrations/new"]:
        assert '<link rel="icon" href="/static/favicon.svg"' in app.client.get(url).text, url


def _clicks(n: int, *, release: int = 10, step: int = 3) -> list[dict[str, float]]:
    """Where the factories' camera sees a 7 m/s, 50 deg shot on a 320x180 clip, every ``step`` frames."""
    ci, report = overlay.solved(factories.make_calibration_doc(), (W, H))
    p0, e = np.array([-1.8, 2.0, -1.5]), math.radians(50.0)
    v0 = 7.0 * np.array([math.cos(e), math.sin(e), 0.0])
    out = []
    for k in range(n):
        t = step * k / FPS
        uv = overlay.project_world(report, ci.handedness, (p0 + v0 * t + [0, -4.905 * t * t, 0]).reshape(1, 3))[0]
        assert uv is not None
        out.append({"frame": release + step * k, "u": uv[0], "v": uv[1]})
    return out


def test_a_shot_fitted_by_hand_from_clicked_ball_centres(app: App) -> None:
    jid = app.add_job(result=_result(["no shot found: check that the ball is visible and the camera is fixed"]))
    url = f"/ui-api/jobs/{jid}/shots/manual"
    # Too few clicks, a frame outside the clip, a release that leaves too few clicks after it: refused.
    assert app.client.post(url, json={"clicks": _clicks(4)}).status_code == 422
    far = _clicks(5)
    far[-1]["frame"] = 60
    r = app.client.post(url, json={"clicks": far})
    assert r.status_code == 422 and "outside the clip" in r.json()["detail"]
    r = app.client.post(url, json={"clicks": _clicks(6), "release_frame": 22})
    assert r.status_code == 422 and "too few frames" in r.json()["detail"]
    # Six clicks from the release on: a new shot, version 1, close to the truth.
    r = app.client.post(url, json={"clicks": _clicks(6)})
    assert r.status_code == 201, r.text
    shot = r.json()
    assert (shot["index"], shot["version"], shot["release_frame"]) == (0, 1, 10)
    assert shot["speed_mps"] == pytest.approx(7.0, rel=0.1) and shot["elevation_deg"] == pytest.approx(50, abs=4)
    review = app.client.get(f"/ui-api/jobs/{jid}/review").json()
    (s,) = review["shots"]
    v1 = s["versions"][0]
    assert v1["numbers"]["release_method"] == "manual" and len(v1["observations"]) == 6
    assert all(o["clicked"] and o["source"] == "detected" and o["radius_px"] is None for o in v1["observations"])
    assert app.client.get(f"/ui-api/jobs/{jid}").json()["outcome"]["summary"] == "1 shot"
    # It is corrected like any shot (version 2), and a second shot by hand takes the next index.
    r = app.client.post(f"/ui-api/jobs/{jid}/shots/0/refit", json={"excluded_frames": [25]})
    assert r.status_code == 201 and r.json()["version"] == 2
    second = app.client.post(url, json={"clicks": [{**c, "frame": c["frame"] + 20} for c in _clicks(5)]})
    assert second.status_code == 201 and second.json()["index"] == 1
    listed = app.client.get(f"/api/shots?job_id={jid}").json()
    assert sorted((x["index"], x["version"]) for x in listed) == [(0, 2), (1, 1)]


def test_a_shot_by_hand_needs_a_finished_job(app: App) -> None:
    jid = app.add_job(state=JobState.RUNNING)
    assert app.client.post(f"/ui-api/jobs/{jid}/shots/manual", json={"clicks": _clicks(5)}).status_code == 409
    assert app.client.post(f"/ui-api/jobs/{new_id()}/shots/manual", json={"clicks": _clicks(5)}).status_code == 404
