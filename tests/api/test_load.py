"""L1: many concurrent status reads while a job runs, against a real uvicorn with a pool of 5 (not timed).

The figures (p50/p99, errors, healthz under 500 pollers) come from bench/api_load.py; this test only
holds the behaviour: every read answers 200 and liveness answers while they are in flight.
"""

from __future__ import annotations

import asyncio
import shutil
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests import factories
from tests.api.server_helpers import run_server, server_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

READERS = 100


def _running_job(data: Path, template: Path) -> tuple[str, Any, str]:
    """A job claimed through the real queue (state ``running``): (job id, an engine, its lease token)."""
    from app import queue
    from app.config import Settings
    from app.db import make_engine, make_session_factory

    data.mkdir(parents=True)
    shutil.copyfile(template, data / "monoshot.db")
    settings = Settings(data_dir=data)
    engine = make_engine(settings)
    factory = make_session_factory(engine)
    vid = factories.insert_video_row(factory)
    cid = factories.insert_calibration_row(factory)
    with factory() as session, session.begin():
        queue.enqueue(session, video_id=vid, calibration_id=cid, options={}, max_attempts=3)
    claimed = queue.claim(engine, worker_id="load-test", lease_seconds=60)
    assert claimed is not None
    return claimed.id, engine, claimed.token


def test_l1_100_concurrent_status_reads_all_200_and_healthz_answers(tmp_path: Path,
                                                                    migrated_db_template: Path) -> None:
    """L1: 100 GET /api/jobs/{id} at once with MONOSHOT_DB_POOL_SIZE=5 while the job heartbeats
    (a writer every 20 ms through app.queue): all 200; /api/healthz answers 200 meanwhile."""
    from app import queue

    data = tmp_path / "data"
    job_id, engine, token = _running_job(data, migrated_db_template)
    stop = threading.Event()
    beats: list[bool] = []

    def heartbeats() -> None:
        n = 0
        while not stop.is_set():
            n += 1
            beats.append(bool(queue.heartbeat(engine, job_id, token, progress=(n % 100) / 100, stage="detect",
                                              lease_seconds=60)))
            stop.wait(0.02)

    async def load(url: str) -> tuple[list[int], int]:
        limits = httpx.Limits(max_connections=READERS + 5)
        async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits) as client, \
                httpx.AsyncClient(base_url=url, timeout=20) as probe:
            reads = [asyncio.create_task(client.get(f"/api/jobs/{job_id}")) for _ in range(READERS)]
            await asyncio.sleep(0.2)  # the reads are in flight
            health = await probe.get("/api/healthz")
            answers = await asyncio.gather(*reads)
        return [r.status_code for r in answers], health.status_code

    writer = threading.Thread(target=heartbeats, daemon=True)
    try:
        with run_server(server_env(data, MONOSHOT_DB_POOL_SIZE="5")) as server:
            writer.start()
            statuses, health = asyncio.run(load(server.url))
            job = httpx.get(f"{server.url}/api/jobs/{job_id}", timeout=10).json()
    finally:
        stop.set()
        if writer.is_alive():
            writer.join(10)
        engine.dispose()
    assert statuses == [200] * READERS, sorted(set(statuses))
    assert health == 200
    assert job["state"] == "running" and beats and all(beats)
    assert "QueuePool limit" not in server.log, server.log[-2000:]
