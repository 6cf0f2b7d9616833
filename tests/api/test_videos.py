"""Uploads (U3, U4, U8, V3, V4, limits, dedupe), tags, frames and delete through the API (TestClient).

Clips are rendered by ffmpeg at test time; variants of one clip get a distinct trailing ``free`` box
(a valid ISO-BMFF box that decoders skip) so their SHA-256 differs without another encode.
"""

from __future__ import annotations

import os
import re
import struct
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests import factories
from tests.conftest import make_test_settings

STORED_RE = re.compile(r"^[0-9a-f]{32}\.(mp4|mov|mkv|avi)$")


def variant(mp4: bytes, tag: str) -> bytes:
    """The same video with a trailing ``free`` box carrying ``tag`` (distinct bytes, same content)."""
    payload = tag.encode()
    return mp4 + struct.pack(">I", 8 + len(payload)) + b"free" + payload


def upload(client: TestClient, content: bytes, filename: str = "clip.mp4", ctype: str = "video/mp4") -> Any:
    return client.post("/api/videos", files={"file": (filename, content, ctype)})


def stored_files(settings: Any) -> list[str]:
    return sorted(p.name for p in settings.videos_dir.iterdir())


def assert_nothing_left(settings: Any) -> None:
    assert list(settings.tmp_dir.iterdir()) == []
    assert stored_files(settings) == []


def test_upload_real_mp4_as_text_plain(client: TestClient, settings: Any, tiny_mp4: Path) -> None:
    r = upload(client, tiny_mp4.read_bytes(), "clip.mp4", "text/plain")
    assert r.status_code == 201, r.text
    v = r.json()
    assert (v["fps"], v["frame_count"], v["width"], v["height"]) == (30.0, 30, 64, 64)
    assert v["duration_s"] == pytest.approx(1.0, abs=0.05)
    import hashlib

    assert v["sha256"] == hashlib.sha256(tiny_mp4.read_bytes()).hexdigest()
    assert v["original_name"] == "clip.mp4"
    files = stored_files(settings)
    assert files == [f"{v['id']}.mp4"]
    assert (settings.videos_dir / files[0]).read_bytes() == tiny_mp4.read_bytes()
    assert list(settings.tmp_dir.iterdir()) == []
    assert client.get(f"/api/videos/{v['id']}").json() == v
    assert [x["id"] for x in client.get("/api/videos").json()] == [v["id"]]


def test_same_bytes_twice_dedupe(client: TestClient, settings: Any, tiny_mp4: Path) -> None:
    a = upload(client, tiny_mp4.read_bytes(), "a.mp4")
    b = upload(client, tiny_mp4.read_bytes(), "b.mp4")
    assert a.status_code == 201 and b.status_code == 200
    assert a.json()["id"] == b.json()["id"] and b.json()["original_name"] == "a.mp4"
    assert len(stored_files(settings)) == 1 and list(settings.tmp_dir.iterdir()) == []


@pytest.mark.parametrize("raw,expected", [
    ("../../etc/passwd", "passwd"),
    ("/etc/shadow", "shadow"),
    ("C:\\Users\\coach\\clip.mp4", "clip.mp4"),
    ("a\x00b\x01c.mp4", "abc.mp4"),
    ("\u202egnp.mp4", "gnp.mp4"),
    ("clip\u2066x\u2069.mp4", "clipx.mp4"),
    ("", "video"),
    ("..", "video"),
    ("<script>alert(1)</script>.mp4", "script>.mp4"),
], ids=["traversal", "absolute", "windows", "nul-control", "bidi-rlo", "bidi-isolate", "empty", "dotdot", "script"])
def test_hostile_filenames_u3(client: TestClient, settings: Any, tiny_mp4: Path, tmp_path: Path,
                              raw: str, expected: str) -> None:
    body, ctype = factories.multipart_body(variant(tiny_mp4.read_bytes(), raw), filename=raw)
    r = client.post("/api/videos", content=body, headers={"Content-Type": ctype})
    assert r.status_code == 201, r.text
    name = r.json()["original_name"]
    # "/" splits paths, so "<script>...</script>" keeps what follows the last slash; what remains is
    # escaped by the templates wherever a page shows it.
    assert name == expected
    assert not any(ord(ch) < 32 or 0x202A <= ord(ch) <= 0x202E or 0x2066 <= ord(ch) <= 0x2069 for ch in name)
    assert all(STORED_RE.match(f) for f in stored_files(settings))
    # Nothing was written outside the data dir (the test's tmp_path holds only it).
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_long_filename_capped(client: TestClient, tiny_mp4: Path) -> None:
    r = upload(client, tiny_mp4.read_bytes(), "x" * 1000 + ".mp4")
    name = r.json()["original_name"]
    assert r.status_code == 201 and len(name) <= 200 and name.endswith(".mp4")


@pytest.mark.parametrize("content,status,needle", [
    (b"", 422, "empty"),
    (bytes(np.random.default_rng(5).integers(0, 256, 4096, dtype=np.uint8)), 415, "not a recognised"),
    (b"#EXTM3U\n#EXT-X-VERSION:3\n#EXTINF:10,\nfile:///etc/passwd\n", 415, "playlist"),
    (b"\x89PNG\r\n\x1a\n" + b"\x00" * 200, 415, "png"),
    (b"\x00\x00\x00\x18ftypisom" + bytes(range(256)) * 8, 422, "decodable"),
], ids=["empty", "random", "hls", "png", "ftyp-garbage"])
def test_not_a_video_u4(client: TestClient, settings: Any, content: bytes, status: int, needle: str) -> None:
    r = upload(client, content, "clip.mp4")
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert needle in r.json()["detail"].lower()
    assert_nothing_left(settings)
    assert client.get("/api/videos").json() == []


def test_truncated_mp4_refused(client: TestClient, settings: Any, media_dir: Path) -> None:
    src = factories.make_video(media_dir / "plain.mp4", seconds=2, extra=("-movflags", "-faststart"))
    data = src.read_bytes()
    r = upload(client, data[: len(data) // 2])  # moov atom at the end is lost
    assert r.status_code == 422, r.text
    assert_nothing_left(settings)


@pytest.mark.parametrize("suffix,codec", [("mkv", "libx264"), ("webm", "libvpx-vp9"), ("avi", "mpeg4"), ("mov", "libx264")])
def test_other_containers(client: TestClient, media_dir: Path, suffix: str, codec: str) -> None:
    path = factories.make_video(media_dir / f"clip.{suffix}", codec=codec, seconds=0.5)
    r = upload(client, path.read_bytes(), f"clip.{suffix}", "application/octet-stream")
    assert r.status_code == 201, r.text
    assert r.json()["width"] == 64 and r.json()["frame_count"] in (14, 15, 16)


def test_240fps_slow_motion_accepted(client: TestClient, media_dir: Path) -> None:
    path = factories.make_video(media_dir / "slowmo.mp4", fps=240, seconds=0.5)
    r = upload(client, path.read_bytes())
    assert r.status_code == 201, r.text
    assert r.json()["fps"] == pytest.approx(240.0) and r.json()["frame_count"] == 120


def test_8192_declared_refused_v3(client: TestClient, settings: Any, media_dir: Path) -> None:
    path = factories.make_video(media_dir / "huge.mp4", source="color=c=black", size=(8192, 8192), seconds=1 / 30)
    r = upload(client, path.read_bytes())
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "video_limits" and "8192" in r.json()["detail"]
    assert_nothing_left(settings)


def test_one_hour_refused_v4(client: TestClient, settings: Any, media_dir: Path) -> None:
    path = factories.make_video(media_dir / "hour.mp4", source="color=c=black", fps=5, seconds=3600)
    t0 = time.perf_counter()
    r = upload(client, path.read_bytes())
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "video_limits" and "min" in r.json()["detail"]
    # Refused from the header: no decode of 18000 frames.
    assert time.perf_counter() - t0 < 5.0
    assert_nothing_left(settings)


def test_limits_from_settings(tmp_path: Path, migrated_db_template: Path, media_dir: Path) -> None:
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template, max_video_width=32, max_video_height=32)
    clip = factories.make_mp4(media_dir / "tiny-limits.mp4")
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        r = upload(c, clip.read_bytes())
    assert r.status_code == 422 and r.json()["code"] == "video_limits"


def test_size_limit_content_length_and_chunked(tmp_path: Path, migrated_db_template: Path, tiny_mp4: Path) -> None:
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template, max_upload_bytes=10_000)
    assert tiny_mp4.stat().st_size > 10_000
    body, ctype = factories.multipart_body(tiny_mp4.read_bytes() + b"\x00" * 100_000)
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        r = c.post("/api/videos", content=body, headers={"Content-Type": ctype})
        assert r.status_code == 413 and r.json()["limit_bytes"] == 10_000
        assert_nothing_left(s)

        def chunks() -> Any:
            for i in range(0, len(body), 4096):
                yield body[i:i + 4096]

        r = c.post("/api/videos", content=chunks(), headers={"Content-Type": ctype})
        assert r.status_code == 413, r.text
        assert_nothing_left(s)
        # Just under the limit of FILE bytes passes the size check (the body may be a little bigger).
        small = b"\x00\x00\x00\x18ftypisom" + b"\x00" * 9_000
        assert upload(c, small).status_code == 422  # size fine, content not decodable


def test_multipart_required(client: TestClient, tiny_mp4: Path) -> None:
    r = client.post("/api/videos", content=tiny_mp4.read_bytes(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 415
    r = client.post("/api/videos", files={"other": ("x.mp4", tiny_mp4.read_bytes(), "video/mp4")})
    assert r.status_code == 422 and "'file'" in r.json()["detail"]
    r = client.post("/api/videos", content=b"--x\r\nbroken", headers={"Content-Type": "multipart/form-data; boundary=x"})
    assert r.status_code in (400, 422)
    r = client.post("/api/videos", files=[("file", ("a.mp4", tiny_mp4.read_bytes(), "video/mp4")),
                                          ("file", ("b.mp4", tiny_mp4.read_bytes(), "video/mp4"))])
    assert r.status_code == 400 and "one video" in r.json()["detail"]
    assert client.get("/api/videos").json() == []


def test_frames_accurate_and_cached(client: TestClient, settings: Any, tiny_mp4: Path) -> None:
    vid = upload(client, tiny_mp4.read_bytes()).json()["id"]
    cap = cv2.VideoCapture(str(tiny_mp4))
    truth = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        truth.append(frame.astype(np.float32))
    cap.release()
    assert len(truth) == 30
    for n in (0, 7, 29):
        r = client.get(f"/api/videos/{vid}/frames/{n}.jpg")
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR).astype(np.float32)
        errs = [float(np.abs(img - t).mean()) for t in truth]
        assert int(np.argmin(errs)) == n, errs  # the right frame, not a neighbour
        assert (settings.cache_dir / "frames" / vid / f"{n}.jpg").is_file()
    again = client.get(f"/api/videos/{vid}/frames/7.jpg")
    assert again.content == (settings.cache_dir / "frames" / vid / "7.jpg").read_bytes()
    assert client.get(f"/api/videos/{vid}/frames/30.jpg").status_code == 404
    assert client.get(f"/api/videos/{vid}/frames/-1.jpg").status_code in (404, 422)
    assert client.get(f"/api/videos/{vid}/frames/abc.jpg").status_code == 422


@pytest.mark.parametrize("path", [
    "/api/videos/" + "0" * 32,
    "/api/videos/" + "0" * 32 + "/frames/0.jpg",
    "/api/videos/..%2F..%2Fetc%2Fpasswd/frames/0.jpg",
    "/api/videos/%2e%2e/frames/0.jpg",
    "/api/jobs/..%2Fx/result",
    "/api/jobs/" + "0" * 32 + "/shots.csv",
], ids=["video", "frame", "encoded-traversal", "dotdot", "job-traversal", "csv"])
def test_download_routes_unknown_s3(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code in (404, 422), r.status_code
    assert r.headers["content-type"].startswith("application/problem+json")


def test_tags_patch_and_script_name_s2(client: TestClient, tiny_mp4: Path) -> None:
    vid = upload(client, tiny_mp4.read_bytes(), "<b>x</b>.mp4").json()["id"]
    script = "<script>alert(1)</script>"
    r = client.patch(f"/api/videos/{vid}", json={"player": script + "\x07", "session_date": "2026-12-01",
                                                  "notes": "left wing\nfatigued"})
    assert r.status_code == 200, r.text
    v = r.json()
    assert v["player"] == script and v["session_date"] == "2026-12-01" and v["notes"] == "left wing\nfatigued"
    assert r.headers["content-type"] == "application/json"  # never sniffed as HTML
    assert "content-security-policy" in r.headers
    assert client.patch(f"/api/videos/{vid}", json={"notes": "only notes"}).json()["player"] == script
    assert client.patch(f"/api/videos/{vid}", json={"player": None}).json()["player"] is None
    assert client.patch(f"/api/videos/{vid}", json={"session_date": "yesterday"}).status_code == 422
    assert client.patch(f"/api/videos/{vid}", json={"colour": "red"}).status_code == 422
    client.patch(f"/api/videos/{vid}", json={"player": "Ann"})
    assert [x["id"] for x in client.get("/api/videos", params={"player": "Ann"}).json()] == [vid]
    assert client.get("/api/videos", params={"player": "Bob"}).json() == []


def test_rename(client: TestClient, tiny_mp4: Path) -> None:
    vid = upload(client, tiny_mp4.read_bytes(), "IMG_0042.mp4").json()["id"]
    r = client.patch(f"/api/videos/{vid}", json={"original_name": "  Ann 12/3 free throws\u202e.mp4 "})
    assert r.status_code == 200, r.text
    # Trimmed, the bidi override dropped, the slash kept as part of one name (not a path).
    assert r.json()["original_name"] == "Ann 12-3 free throws.mp4"
    assert client.get(f"/api/videos/{vid}").json()["original_name"] == "Ann 12-3 free throws.mp4"
    assert client.patch(f"/api/videos/{vid}", json={"player": "Ann"}).json()["original_name"] == \
        "Ann 12-3 free throws.mp4"  # other tags leave the name alone
    # Blank, or blank once the invisible characters are dropped (zero-width space/joiner, BOM, bidi marks).
    for blank in ("", "   ", " . ", None, "\u200b", "\u200b\u200d\ufeff", " \u202e\u2066 . \u200c"):
        r = client.patch(f"/api/videos/{vid}", json={"original_name": blank})
        assert r.status_code == 422, (blank, r.text)
        assert "name" in r.json()["detail"]
    assert client.get(f"/api/videos/{vid}").json()["original_name"] == "Ann 12-3 free throws.mp4"
    long = client.patch(f"/api/videos/{vid}", json={"original_name": "x" * 600 + ".mp4"}).json()["original_name"]
    assert long.endswith(".mp4") and len(long) <= 255
    assert client.patch("/api/videos/" + "0" * 32, json={"original_name": "a"}).status_code == 404


def test_delete(client: TestClient, settings: Any, tiny_mp4: Path, session_factory: Any) -> None:
    vid = upload(client, tiny_mp4.read_bytes()).json()["id"]
    client.get(f"/api/videos/{vid}/frames/3.jpg")
    cid = factories.insert_calibration_row(session_factory, video_id=vid)
    jid = client.post("/api/jobs", json={"video_id": vid, "calibration_id": cid}).json()["id"]
    r = client.delete(f"/api/videos/{vid}")
    assert r.status_code == 409 and "cancel" in r.json()["detail"]
    client.post(f"/api/jobs/{jid}/cancel")
    assert client.delete(f"/api/videos/{vid}").status_code == 204
    assert client.get(f"/api/videos/{vid}").status_code == 404
    assert client.get(f"/api/jobs/{jid}").status_code == 404  # cascaded
    assert stored_files(settings) == [] and not (settings.cache_dir / "frames" / vid).exists()
    # The calibration survives, detached from the video.
    assert client.get(f"/api/calibrations/{cid}").json()["video_id"] is None
    assert client.delete(f"/api/videos/{vid}").status_code == 404


def test_orphans_cleaned_at_start_u8(tmp_path: Path, migrated_db_template: Path, tiny_mp4: Path) -> None:
    """U8/U9: at start-up a stored file without a row and a partial upload that no live process owns
    are removed, however fresh; a file a row references is kept, however old; and files a live
    process holds (an upload of another API process, about to commit its row) are kept."""
    from app.main import create_app
    from tests.api.server_helpers import hold_owner_locks

    s = make_test_settings(tmp_path / "data", migrated_db_template)
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        vid = upload(c, tiny_mp4.read_bytes()).json()["id"]
    old = time.time() - 7200
    orphan = s.videos_dir / ("a" * 32 + ".mp4")
    orphan.write_bytes(b"x")
    stale = s.tmp_dir / "upload-deadbeef.part"
    stale.write_bytes(b"y")
    live = s.videos_dir / ("b" * 32 + ".mp4")  # moved in by a live upload that is about to commit its row
    live.write_bytes(b"z")
    live_part = s.tmp_dir / "upload-cafe.part"
    live_part.write_bytes(b"w")
    os.utime(s.videos_dir / f"{vid}.mp4", (old, old))
    with hold_owner_locks([live, live_part]):
        with TestClient(create_app(s), raise_server_exceptions=False) as c:
            assert c.get(f"/api/videos/{vid}").status_code == 200
        assert not orphan.exists() and not stale.exists()
        assert live.exists() and live_part.exists()
    assert (s.videos_dir / f"{vid}.mp4").exists()
