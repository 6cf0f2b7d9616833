"""docs/reliability.md Q1-Q8, Q11, V1 and V2 with real ``python -m worker`` processes, real signals,
one SQLite file.

Jobs use the fault-injection options (``MONOSHOT_ENABLE_FAULT_INJECTION``): ``sleep:S`` runs the
engine's child process but skips the engine (``shots:N`` adds N placeholder shots to its document),
``segfault`` kills the child with SIGSEGV, ``hang`` never returns, ``transient:N`` fails the first N
attempts. Leases are 2 s with a 0.5 s heartbeat so crash scenarios take seconds.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import psutil
import pytest
from sqlalchemy import func, select

from app import queue
from app.models import AttemptOutcome, JobState, Shot
from tests.factories import FFMPEG, make_calibration_doc
from tests.worker.worker_helpers import (
    Env,
    Workers,
    add_calibration,
    add_jobs,
    add_video,
    all_terminal,
    attempts,
    job,
    jobs,
    state_counts,
    wait_for,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _shot_count(env: Env, job_id: str) -> int:
    with env.session() as s:
        return s.scalar(select(func.count()).select_from(Shot).where(Shot.job_id == job_id)) or 0


def _running_on(env: Env, job_id: str, worker_pid: int) -> bool:
    j = job(env, job_id)
    return j.state == JobState.RUNNING and (j.worker_id or "").endswith(f"-{worker_pid}")


def _engine_children(worker_pid: int) -> list[psutil.Process]:
    """The worker's engine processes: children of its fork server (grandchildren of the worker)."""
    return [g for c in psutil.Process(worker_pid).children() for g in c.children()
            if g.status() != psutil.STATUS_ZOMBIE]


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def _real_clip(env: Env, tmp_path: Path, *, faststart: bool = True, cut: float | None = None) -> str:
    """A 320x180, 1 s, 30 fps H.264 MP4 made by ffmpeg (optionally cut to a fraction of its bytes)."""
    path = tmp_path / "src.mp4"
    cmd = [FFMPEG, "-v", "error", "-y", "-f", "lavfi", "-i", "testsrc=size=320x180:rate=30", "-t", "1",
           "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p"]
    if faststart:
        cmd += ["-movflags", "+faststart"]
    subprocess.run([*cmd, str(path)], check=True, timeout=120, capture_output=True)
    if cut is not None:
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * cut)])
    return add_video(env, src=path, width=320, height=180)


def test_q1_four_workers_200_jobs_each_attempted_once(env: Env, workers: Workers, tmp_path: Path) -> None:
    ids = add_jobs(env, 195, {"_fault": "sleep:0"})
    # and five real engine runs on a real clip (no ball in it: they succeed with no shots)
    real = add_jobs(env, 5, {}, video_id=_real_clip(env, tmp_path),
                    calibration_id=add_calibration(env, make_calibration_doc(image_size=(320, 180))))
    ids += real
    procs = [workers.start(wait_ready=False) for _ in range(4)]
    t0 = time.monotonic()
    wait_for(lambda: all_terminal(env), 180, "200 jobs terminal", interval_s=0.25)
    elapsed = time.monotonic() - t0
    got = jobs(env, ids)
    assert all(j.state == JobState.SUCCEEDED and j.attempts == 1 for j in got), state_counts(env)
    for j in jobs(env, real):
        assert j.result is not None and j.result["schema"] == "monoshot.result/1" and j.result["video"]["width"] == 320
    for jid in ids[::10]:
        assert [a.outcome for a in attempts(env, jid)] == [AttemptOutcome.SUCCEEDED]
    for p in procs:
        p.signal(signal.SIGTERM)
    for p in procs:
        assert p.wait(30) == 0
    logs = "".join(p.log() for p in procs)
    assert "database is locked" not in logs.lower() and "Traceback" not in logs
    # More than one worker took part (they share the queue, not one worker doing everything).
    assert len({j.worker_id for j in got}) >= 2
    print(f"Q1: 200 jobs through 4 workers in {elapsed:.1f} s (including worker start-up)")


def test_q2_kill9_mid_job_another_worker_finishes_exactly_once(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "shots:3,sleep:4"})
    a = workers.start()
    wait_for(lambda: _running_on(env, jid, a.pid), 30, "worker A running the job")
    token_a = job(env, jid).lease_token
    time.sleep(0.5)
    a.signal(signal.SIGKILL)
    a.wait(10)
    # The engine child and the fork server die with the worker (no orphan keeps running the job).
    wait_for(lambda: _group_gone(a.pid), 10, "A's children gone")
    b = workers.start()
    wait_for(lambda: job(env, jid).state == JobState.SUCCEEDED, 60, "job succeeded on B")
    j = job(env, jid)
    assert j.worker_id and j.worker_id.endswith(f"-{b.pid}")
    assert j.attempts == 2 and j.result is not None and len(j.result["shots"]) == 3
    assert _shot_count(env, jid) == 3
    assert [a.outcome for a in attempts(env, jid)] == [AttemptOutcome.EXPIRED, AttemptOutcome.SUCCEEDED]
    b.signal(signal.SIGTERM)
    assert b.wait(30) == 0
    assert token_a and token_a not in a.log() + b.log()  # lease tokens are never logged


def test_q3_sigstop_past_lease_then_sigcont_changes_nothing(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "shots:2,sleep:3"})
    a = workers.start()
    wait_for(lambda: _running_on(env, jid, a.pid), 30, "worker A running the job")
    a.signal(signal.SIGSTOP)
    try:
        b = workers.start()
        wait_for(lambda: job(env, jid).state == JobState.SUCCEEDED, 60, "job succeeded on B")
        before = job(env, jid)
        before_attempts = [(x.number, x.outcome, x.finished_at) for x in attempts(env, jid)]
        assert before.worker_id and before.worker_id.endswith(f"-{b.pid}")
        # A's engine child finished long ago; its result waits in the pipe for A to wake up.
    finally:
        a.signal(signal.SIGCONT)
    wait_for(lambda: "lease lost" in a.log() or "refused" in a.log(), 30, "A noticing it lost the lease")
    after = job(env, jid)
    assert (after.state, after.worker_id, after.result, after.attempts, after.updated_at) == (
        before.state, before.worker_id, before.result, before.attempts, before.updated_at)
    assert [(x.number, x.outcome, x.finished_at) for x in attempts(env, jid)] == before_attempts
    assert _shot_count(env, jid) == 2
    for p in (a, b):
        p.signal(signal.SIGTERM)
        assert p.wait(30) == 0


def test_q3_late_heartbeat_while_another_worker_runs_the_job(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "shots:2,sleep:8"})
    a = workers.start()
    wait_for(lambda: _running_on(env, jid, a.pid), 30, "worker A running the job")
    wait_for(lambda: len(_engine_children(a.pid)) == 1, 10, "A's engine child started")
    (engine_a,) = _engine_children(a.pid)
    a.signal(signal.SIGSTOP)
    try:
        b = workers.start()
        wait_for(lambda: _running_on(env, jid, b.pid), 30, "job re-claimed by B")
        token_b = job(env, jid).lease_token
    finally:
        a.signal(signal.SIGCONT)
    # A's next heartbeat is refused: it kills its engine child and writes nothing.
    wait_for(lambda: "lease lost" in a.log(), 30, "A's heartbeat refused")
    j = job(env, jid)
    assert j.state == JobState.RUNNING and j.lease_token == token_b and j.worker_id.endswith(f"-{b.pid}")
    wait_for(lambda: not engine_a.is_running() or engine_a.status() == psutil.STATUS_ZOMBIE, 10,
             "A's engine child killed")
    assert _engine_children(a.pid) == []
    wait_for(lambda: job(env, jid).state == JobState.SUCCEEDED, 60, "B finishing the job")
    assert _shot_count(env, jid) == 2 and job(env, jid).attempts == 2
    assert [x.outcome for x in attempts(env, jid)] == [AttemptOutcome.EXPIRED, AttemptOutcome.SUCCEEDED]
    for p in (a, b):
        p.signal(signal.SIGTERM)
        assert p.wait(30) == 0


def test_q4_sigterm_lets_the_running_job_finish_and_claims_nothing(env: Env, workers: Workers) -> None:
    first, second = add_jobs(env, 2, {"_fault": "shots:1,sleep:2"})
    w = workers.start()
    wait_for(lambda: _running_on(env, first, w.pid), 30, "first job running")
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0
    assert job(env, first).state == JobState.SUCCEEDED and _shot_count(env, first) == 1
    j2 = job(env, second)
    assert j2.state == JobState.QUEUED and j2.attempts == 0 and attempts(env, second) == []


def test_q4_sigterm_releases_a_job_longer_than_the_grace(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "sleep:60"})
    w = workers.start(MONOSHOT_WORKER_SHUTDOWN_GRACE_S="1")
    wait_for(lambda: _running_on(env, jid, w.pid), 30, "job running")
    t0 = time.monotonic()
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0
    assert time.monotonic() - t0 < 10
    wait_for(lambda: _group_gone(w.pid), 10, "the engine child killed")
    j = job(env, jid)
    assert j.state == JobState.QUEUED and j.attempts == 0 and j.lease_token is None
    assert [a.outcome for a in attempts(env, jid)] == [AttemptOutcome.RELEASED]


def test_q4_second_signal_cuts_the_grace_short(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "sleep:60"})
    w = workers.start(MONOSHOT_WORKER_SHUTDOWN_GRACE_S="60")
    wait_for(lambda: _running_on(env, jid, w.pid), 30, "job running")
    w.signal(signal.SIGTERM)
    wait_for(lambda: "SIGTERM received" in w.log(), 10, "first signal handled")
    t0 = time.monotonic()
    w.signal(signal.SIGINT)  # a second Ctrl-C: do not wait the 60 s
    assert w.wait(30) == 0
    assert time.monotonic() - t0 < 10
    assert job(env, jid).state == JobState.QUEUED
    assert [a.outcome for a in attempts(env, jid)] == [AttemptOutcome.RELEASED]


def test_q5_transient_twice_then_success_with_growing_jittered_backoff(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "transient:2,shots:1,sleep:0"})
    w = workers.start(MONOSHOT_BACKOFF_BASE_S="1.0")
    wait_for(lambda: job(env, jid).state == JobState.SUCCEEDED, 60, "job succeeded")
    rows = attempts(env, jid)
    assert [a.outcome for a in rows] == [AttemptOutcome.FAILED, AttemptOutcome.FAILED, AttemptOutcome.SUCCEEDED]
    assert all(a.error_code == "transient_fault" for a in rows[:2])
    assert job(env, jid).attempts == 3 and _shot_count(env, jid) == 1
    # Gap between a failure and the next try = the back-off base * 2**(n-1) * U(0.5, 1.5) for n = 1, 2,
    # plus up to one poll period (0.1 s) and scheduling delay on a loaded machine (slack 1 s).
    gaps = [(rows[n].started_at - rows[n - 1].finished_at).total_seconds() for n in (1, 2)]
    assert 0.5 <= gaps[0] <= 1.5 + 1.0, gaps
    assert 1.0 <= gaps[1] <= 3.0 + 1.0, gaps
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_q6_source_missing_fails_once_with_a_reason(env: Env, workers: Workers) -> None:
    vid = add_video(env)  # a row whose file was never stored (U8)
    (jid,) = add_jobs(env, 1, {}, video_id=vid)
    w = workers.start()
    wait_for(lambda: all_terminal(env), 60, "job terminal")
    j = job(env, jid)
    assert j.state == JobState.FAILED and j.error_code == "source_missing" and j.attempts == 1
    assert "missing" in (j.error or "")
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_q6_unreadable_video_fails_after_one_attempt(env: Env, workers: Workers) -> None:
    pytest.importorskip("worker.pipeline.video.decode")
    rng = __import__("numpy").random.default_rng(6)
    vid = add_video(env, content=rng.integers(0, 256, 50_000, dtype="uint8").tobytes())
    (jid,) = add_jobs(env, 1, {}, video_id=vid)
    w = workers.start()
    wait_for(lambda: all_terminal(env), 120, "job terminal")
    j = job(env, jid)
    assert j.state == JobState.FAILED and j.error_code == "video_unreadable", (j.error_code, j.error, w.log()[-3000:])
    assert j.attempts == 1 and len(attempts(env, jid)) == 1 and j.error and len(j.error) > 10
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


@pytest.mark.parametrize(("faststart", "code"), [(False, "video_unreadable"), (True, "video_truncated")],
                         ids=["V1-index-lost", "V2-faststart-cut"])
def test_v1_v2_video_cut_in_half_fails_with_the_reason(env: Env, workers: Workers, tmp_path: Path,
                                                       faststart: bool, code: str) -> None:
    vid = _real_clip(env, tmp_path, faststart=faststart, cut=0.5)
    cid = add_calibration(env, make_calibration_doc(image_size=(320, 180)))
    (jid,) = add_jobs(env, 1, {}, video_id=vid, calibration_id=cid)
    (after,) = add_jobs(env, 1, {"_fault": "sleep:0"})
    w = workers.start()
    wait_for(lambda: all_terminal(env), 120, "jobs terminal")
    j = job(env, jid)
    assert (j.state, j.error_code, j.attempts) == (JobState.FAILED, code, 1), (j.error, w.log()[-3000:])
    if code == "video_truncated":
        assert re.search(r"decoded \d+ of \d+ frames", j.error or ""), j.error
    assert job(env, after).state == JobState.SUCCEEDED  # the worker stays up
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_q7_segfault_every_time_is_dead_after_3_while_others_succeed(env: Env, workers: Workers) -> None:
    vid = add_video(env, content=b"\0")
    cid = add_calibration(env)
    (poison,) = add_jobs(env, 1, {"_fault": "segfault"}, video_id=vid, calibration_id=cid)
    good = add_jobs(env, 5, {"_fault": "shots:1,sleep:0.2"}, video_id=vid, calibration_id=cid)
    w = workers.start()
    wait_for(lambda: all_terminal(env), 90, "all terminal")
    p = job(env, poison)
    assert p.state == JobState.DEAD and p.attempts == 3
    assert "SIGSEGV" in (p.error or "") and p.error_code == "engine_crashed"
    rows = attempts(env, poison)
    assert [(a.outcome, a.exit_signal) for a in rows] == [(AttemptOutcome.CRASHED, signal.SIGSEGV)] * 3
    assert all(job(env, g).state == JobState.SUCCEEDED for g in good)
    assert w.proc.poll() is None  # the worker survived its children's crashes
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_q8_hang_is_killed_at_the_time_limit_and_the_worker_carries_on(env: Env, workers: Workers) -> None:
    (hung,) = add_jobs(env, 1, {"_fault": "hang"}, max_attempts=1)
    (after,) = add_jobs(env, 1, {"_fault": "shots:1,sleep:0"})
    w = workers.start(MONOSHOT_JOB_TIME_LIMIT_S="2")
    wait_for(lambda: all_terminal(env), 60, "both terminal")
    h = job(env, hung)
    assert h.state == JobState.DEAD and h.error_code == "time_limit" and "time limit" in (h.error or "")
    (row,) = attempts(env, hung)
    assert row.outcome == AttemptOutcome.TIMEOUT
    assert row.finished_at is not None
    took = (row.finished_at - row.started_at).total_seconds()
    assert 1.9 <= took <= 5.0, took
    assert job(env, after).state == JobState.SUCCEEDED
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_q11_kill9_while_jobs_run_then_restart_everything_terminal(env: Env, workers: Workers) -> None:
    ids = add_jobs(env, 8, {"_fault": "shots:1,sleep:1.5"})
    a = workers.start("--concurrency", "2")
    wait_for(lambda: sum(j.state == JobState.RUNNING for j in jobs(env)) == 2, 30, "two jobs running")
    a.signal(signal.SIGKILL)
    a.wait(10)
    assert state_counts(env).get("running", 0) == 2  # left behind with live-looking leases
    b = workers.start("--concurrency", "2")
    wait_for(lambda: all_terminal(env), 90, "every job terminal")
    got = jobs(env, ids)
    assert all(j.state == JobState.SUCCEEDED for j in got)
    assert all(_shot_count(env, j.id) == 1 for j in got)
    assert sum(j.attempts for j in got) == 8 + 2  # the two interrupted jobs ran twice
    b.signal(signal.SIGTERM)
    assert b.wait(30) == 0


def test_cancel_a_running_job_kills_its_engine(env: Env, workers: Workers) -> None:
    (jid,) = add_jobs(env, 1, {"_fault": "sleep:60"})
    w = workers.start()
    wait_for(lambda: _running_on(env, jid, w.pid), 30, "job running")
    t0 = time.monotonic()
    with env.session() as s:
        assert queue.cancel(s, jid) == JobState.RUNNING
    wait_for(lambda: job(env, jid).state == JobState.CANCELLED, 10, "job cancelled")
    assert time.monotonic() - t0 < 3.0  # seen at the next heartbeat (0.5 s)
    assert [a.outcome for a in attempts(env, jid)] == [AttemptOutcome.CANCELLED]
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0


def test_concurrency_runs_jobs_side_by_side(env: Env, workers: Workers) -> None:
    ids = add_jobs(env, 6, {"_fault": "sleep:1.5"})
    w = workers.start("--concurrency", "3")
    t0 = time.monotonic()
    wait_for(lambda: all_terminal(env), 60, "all done")
    elapsed = time.monotonic() - t0
    got = jobs(env, ids)
    assert all(j.state == JobState.SUCCEEDED for j in got)
    assert len({j.worker_id for j in got}) == 3
    assert elapsed < 6 * 1.5  # serial would take 9 s
    w.signal(signal.SIGINT)  # Ctrl-C stops it cleanly too
    assert w.wait(30) == 0


def test_queue_overhead_through_one_worker(env: Env, workers: Workers) -> None:
    """Jobs per minute through one worker when the engine is skipped (claim + child + complete)."""
    w = workers.start()
    ids = add_jobs(env, 150, {"_fault": "shots:2,sleep:0"})
    t0 = time.monotonic()
    wait_for(lambda: state_counts(env).get("succeeded", 0) == 150, 120, "150 jobs", interval_s=0.05)
    per_min = 150 / (time.monotonic() - t0) * 60
    print(f"queue overhead: {per_min:.0f} jobs/min through one worker (engine skipped)")
    assert all(_shot_count(env, j) == 2 for j in ids[::15])
    # A child process per job must stay cheap (fork server): well above one job per second.
    assert per_min > 120
    w.signal(signal.SIGTERM)
    assert w.wait(30) == 0
