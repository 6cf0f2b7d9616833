"""U9: the API killed with -9 in the middle of uploads, then restarted, with real files.

What a crash leaves (a partial upload in tmp/, a stored file whose row never committed) is removed at
start-up because no live process holds its owner lock (app/storage.py), however fresh it is; what a
row references, and what a live process (another API on the same data dir) holds, is kept.
"""

from __future__ import annotations

import shutil
import signal
import socket
import time
import uuid
from pathlib import Path

import httpx
import pytest

from tests.api.server_helpers import hold_owner_locks, run_server, server_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

BOUNDARY = "monoshotcrash42"


def test_u9_kill9_during_uploads_then_restart_cleans_what_no_live_process_owns(
        tmp_path: Path, migrated_db_template: Path, tiny_mp4: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    shutil.copyfile(migrated_db_template, data / "monoshot.db")
    mp4 = tiny_mp4.read_bytes()
    env = server_env(data)
    with run_server(env) as server:
        kept = httpx.post(server.url + "/api/videos", files={"file": ("kept.mp4", mp4, "video/mp4")}, timeout=30)
        assert kept.status_code == 201, kept.text
        kept_id = kept.json()["id"]
        # An upload in flight: headers, the part's head and half the file, then nothing more.
        head = (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"cut.mp4\"\r\n"
                f"Content-Type: video/mp4\r\n\r\n").encode()
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        sock.sendall((f"POST /api/videos HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\n"
                      f"Content-Length: {len(head) + 10 * len(mp4)}\r\n\r\n").encode() + head + mp4)
        deadline = time.monotonic() + 10
        while not list((data / "tmp").glob("upload-*.part")) and time.monotonic() < deadline:
            time.sleep(0.02)
        partials = list((data / "tmp").glob("upload-*.part"))
        assert len(partials) == 1, "the upload never started"
        server.proc.send_signal(signal.SIGKILL)
        server.proc.wait(10)
        sock.close()
    assert partials[0].exists(), "kill -9 leaves the partial upload behind"
    # What a kill between moving a stored file in and committing its row leaves: a file, no row.
    orphan = data / "videos" / f"{uuid.uuid4().hex}.mp4"
    orphan.write_bytes(mp4)
    # Another API process on the same data dir, alive, in the middle of two uploads.
    live_part = data / "tmp" / f"upload-{uuid.uuid4().hex}.part"
    live_part.write_bytes(mp4[:100])
    live_video = data / "videos" / f"{uuid.uuid4().hex}.mp4"
    live_video.write_bytes(mp4)
    kept_file = data / "videos" / f"{kept_id}.mp4"

    with hold_owner_locks([live_part, live_video]), run_server(env) as server:
        assert not partials[0].exists() and not orphan.exists()
        assert live_part.exists() and live_video.exists() and kept_file.exists()
        assert httpx.get(f"{server.url}/api/videos/{kept_id}/frames/0.jpg", timeout=30).status_code == 200
        log = server.log
        assert f"removed partial upload {partials[0].name}" in log, log[-3000:]
        assert f"removed orphan upload {orphan.name}" in log, log[-3000:]
        assert f"keeping partial upload {live_part.name}" in log and f"keeping {live_video.name}" in log, log[-3000:]
    # Once that process is gone, its files are leftovers too.
    with run_server(env) as server:
        assert not live_part.exists() and not live_video.exists() and kept_file.exists()
        assert httpx.get(f"{server.url}/api/videos", timeout=10).json()[0]["id"] == kept_id
