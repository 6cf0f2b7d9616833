"""A damaged database file (D1, D2) and a full disk (D3), on real SQLite files and real filesystems.

D1: the file's header zeroed. D2: garbage written over pages in the middle of a table (the header
intact, so a cheap read passes). In both readyz answers 503 naming the damage (PRAGMA quick_check at
start-up), every route answers a 503 problem document instead of a 500, and ``monoshot migrate
--check`` exits 2 with one line. D3: SQLite's "database or disk is full" (from its max_page_count
limit, and from a real ENOSPC on a tiny tmpfs where one can be mounted) and a frame that cannot be
cached for want of space answer 507 with the cause. docs/reliability.md has the table.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, insert

from tests import factories
from tests.conftest import make_test_settings

REPO = Path(__file__).resolve().parents[2]
CLI = "import sys; from worker.cli import main; sys.exit(main(sys.argv[1:]))"


def migrate(args: list[str], db: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MONOSHOT_")}
    env.update(MONOSHOT_DATA_DIR=str(db.parent), MONOSHOT_DATABASE_URL=f"sqlite:///{db}")
    return subprocess.run([sys.executable, "-c", CLI, "migrate", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)


def _fill_videos(settings: Any, n: int) -> None:
    """``n`` video rows in one statement, then the WAL folded into the main file (still in WAL mode,
    as the service keeps it)."""
    from app.db import make_engine
    from app.models import Video

    engine = make_engine(settings)
    try:
        rows = [dict(id=uuid.uuid4().hex, sha256=uuid.uuid4().hex * 2, original_name=f"clip {i}.mp4" + " x" * 40,
                     stored_name=f"{i}.mp4", size_bytes=1000, fps=30.0, fps_num=30, fps_den=1, frame_count=30,
                     width=64, height=64, duration_s=1.0, codec="h264", notes="n" * 200) for i in range(n)]
        with engine.begin() as conn:
            conn.execute(insert(Video), rows)
    finally:
        engine.dispose()
    con = sqlite3.connect(settings.database_url.removeprefix("sqlite:///"))
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()


def _leaf_pages(db: Path, table: str) -> list[int]:
    con = sqlite3.connect(db)
    try:
        try:
            pages = [int(r[0]) for r in con.execute(
                "SELECT pageno FROM dbstat WHERE name = ? AND pagetype = 'leaf' ORDER BY pageno", (table,))]
        except sqlite3.OperationalError:  # no dbstat in this SQLite: the middle third of the file
            count = int(con.execute("PRAGMA page_count").fetchone()[0])
            pages = list(range(count // 3, 2 * count // 3))
    finally:
        con.close()
    return pages


@pytest.fixture(params=["D1-zeroed-header", "D2-garbage-in-the-middle"])
def damaged(request: pytest.FixtureRequest, tmp_path: Path, migrated_db_template: Path) -> Any:
    settings = make_test_settings(tmp_path / str(request.param)[:2], migrated_db_template)
    db = Path(settings.database_url.removeprefix("sqlite:///"))
    _fill_videos(settings, 2000)
    rng = np.random.default_rng(7)
    with open(db, "r+b") as fh:
        if request.param.startswith("D1"):
            fh.write(b"\x00" * 100)  # the 100-byte SQLite header
        else:
            leaves = _leaf_pages(db, "videos")
            assert len(leaves) > 20
            for page in leaves[2::3]:  # every third leaf of the table: any listing meets one
                fh.seek((page - 1) * 4096 + 8)
                fh.write(rng.integers(0, 256, 4096 - 8, dtype=np.uint8).tobytes())
    return settings


def test_d1_d2_damaged_file_readyz_503_routes_503_never_500(damaged: Any) -> None:
    from app.main import create_app

    with TestClient(create_app(damaged), raise_server_exceptions=False) as client:
        # Before any page met the damage: the start-up integrity check found it.
        r = client.get("/api/readyz")
        assert r.status_code == 503, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["code"] == "database_corrupt" and "damaged" in body["detail"], body
        header_gone = damaged.data_dir.name == "D1"
        # D2 damaged the videos table only: what reads it fails; with D1 nothing can be read.
        paths = ["/api/videos?limit=1000", "/"] + (["/api/jobs", "/api/calibrations"] if header_gone else [])
        for path in paths:
            r = client.get(path)
            assert r.status_code == 503, (path, r.status_code, r.text[:300])
            assert r.json()["type"].endswith("/database-corrupt") and "damaged" in r.json()["detail"]
            assert "Traceback" not in r.text
        if header_gone:
            r = client.post("/api/calibrations", json=factories.calibration_body())
            assert r.status_code == 503 and r.json()["type"].endswith("/database-corrupt")
        assert client.get("/api/healthz").status_code == 200  # liveness: the process is fine
        assert client.get("/api/readyz").status_code == 503


def test_d1_d2_migrate_check_exits_2_with_one_line(damaged: Any) -> None:
    db = Path(damaged.database_url.removeprefix("sqlite:///"))
    before = db.read_bytes()
    for args in (["--check"], []):
        proc = migrate(args, db)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "damaged" in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert db.read_bytes() == before  # nothing was migrated into a damaged file


def test_d2_damage_a_request_meets_turns_readyz_503_at_once(tmp_path: Path, migrated_db_template: Path) -> None:
    """The file damaged while the service runs (after its start-up check passed): the first request
    that reads a damaged page gets 503 and readyz says so at once, not at its next integrity check."""
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template)
    _fill_videos(s, 2000)
    db = Path(s.database_url.removeprefix("sqlite:///"))
    app = create_app(s)
    with TestClient(app, raise_server_exceptions=False) as client:
        assert client.get("/api/readyz").status_code == 200
        with open(db, "r+b") as fh:
            for page in _leaf_pages(db, "videos")[2::3]:
                fh.seek((page - 1) * 4096 + 8)
                fh.write(b"\xff" * (4096 - 8))
        app.state.engine.dispose()  # no connection keeps the sound pages cached
        assert client.get("/api/readyz").status_code == 200  # the cached verdict: still sound
        r = client.get("/api/videos?limit=1000")
        assert r.status_code == 503 and r.json()["type"].endswith("/database-corrupt"), r.text
        r = client.get("/api/readyz")
        assert r.status_code == 503 and r.json()["code"] == "database_corrupt", r.text


def test_readyz_reads_every_table_and_its_cause(tmp_path: Path, migrated_db_template: Path) -> None:
    """A sound file: readyz 200; a table gone (schema damaged by hand): 503 naming the table."""
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template)
    with TestClient(create_app(s), raise_server_exceptions=False) as client:
        assert client.get("/api/readyz").status_code == 200
        con = sqlite3.connect(s.database_url.removeprefix("sqlite:///"))
        con.execute("PRAGMA foreign_keys=OFF")
        con.execute("DROP TABLE shots")
        con.commit()
        con.close()
        r = client.get("/api/readyz")
        assert r.status_code == 503 and "table shots unreadable" in r.json()["detail"], r.text


# --------------------------------------------------------------------------------------------------
# D3: a full disk


def test_d3_database_full_is_507_with_the_cause(tmp_path: Path, migrated_db_template: Path) -> None:
    """SQLite's own limit on the file's pages (max_page_count) gives a real "database or disk is full":
    507 naming it, not a 503 "database unavailable"; reads keep working, and writes too once there is room."""
    from app.main import create_app

    s = make_test_settings(tmp_path / "data", migrated_db_template)
    app = create_app(s)
    vid = factories.insert_video_row(app.state.session_factory)
    cid = factories.insert_calibration_row(app.state.session_factory)
    limit: dict[str, int | None] = {"pages": None}

    @event.listens_for(app.state.engine, "connect")
    def _cap(dbapi_conn: Any, _record: Any) -> None:
        if limit["pages"] is not None:
            dbapi_conn.execute(f"PRAGMA max_page_count = {limit['pages']}")

    con = sqlite3.connect(s.database_url.removeprefix("sqlite:///"))
    limit["pages"] = int(con.execute("PRAGMA page_count").fetchone()[0]) + 1
    con.close()
    app.state.engine.dispose()  # every connection from now on carries the cap
    body = {"items": [{"video_id": vid, "calibration_id": cid, "options": {"method": "reprojection"}}] * 500}
    with TestClient(app, raise_server_exceptions=False) as client:
        r = client.post("/api/batches", json=body)
        assert r.status_code == 507, r.text
        doc = r.json()
        assert doc["type"].endswith("/database-full") and "database or disk is full" in doc["detail"], doc
        assert "retry-after" not in r.headers
        assert client.get("/api/jobs").json() == []  # nothing half-written; reads work
        limit["pages"] = None
        app.state.engine.dispose()
        assert client.post("/api/batches", json=body).status_code == 202


def _can_mount_tmpfs(tmp_path: Path) -> str | None:
    if shutil.which("unshare") is None:
        return "util-linux unshare is missing"
    target = tmp_path / "probe-mnt"
    target.mkdir()
    proc = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                           f"mount -t tmpfs -o size=1m tmpfs '{target}'"], capture_output=True, text=True)
    return None if proc.returncode == 0 else (proc.stderr.strip() or "unshare failed")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_d3_real_enospc_frames_and_database_507(tmp_path: Path, migrated_db_template: Path, tiny_mp4: Path) -> None:
    """The data dir, database included, on a 3 MiB tmpfs (a private mount namespace) filled up: a frame
    that cannot be cached and a database write both answer 507 with the cause; after space is freed
    both work."""
    from tests.api.server_helpers import run_server, server_env

    why = _can_mount_tmpfs(tmp_path)
    if why is not None:
        pytest.skip(f"D3 (real ENOSPC) needs a private tmpfs mount: {why}")
    data = tmp_path / "data"
    data.mkdir()
    prefix = ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
              f"mount -t tmpfs -o size=3m tmpfs '{data}' && cp '{migrated_db_template}' '{data}/monoshot.db' "
              "&& exec \"$0\" \"$@\""]
    with run_server(server_env(data), prefix=prefix) as server, httpx.Client(base_url=server.url, timeout=30) as c:
        inside = Path(f"/proc/{server.proc.pid}/root") / str(data).lstrip("/")
        up = c.post("/api/videos", files={"file": ("clip.mp4", tiny_mp4.read_bytes(), "video/mp4")})
        assert up.status_code == 201, up.text
        vid = up.json()["id"]
        filler = inside / "filler"
        with open(filler, "wb") as fh:
            try:
                while True:
                    fh.write(b"\x00" * 65536)
                    fh.flush()
            except OSError:
                pass
        r = c.get(f"/api/videos/{vid}/frames/3.jpg")
        assert r.status_code == 507, r.text
        assert "disk space" in r.json()["detail"] and "No space left" in r.json()["detail"]
        r = c.patch(f"/api/videos/{vid}", json={"notes": "n" * 9000})
        assert r.status_code == 507, r.text
        assert r.json()["type"].endswith("/database-full"), r.text
        filler.unlink()
        assert c.get(f"/api/videos/{vid}/frames/3.jpg").status_code == 200
        assert c.patch(f"/api/videos/{vid}", json={"notes": "n" * 9000}).status_code == 200
