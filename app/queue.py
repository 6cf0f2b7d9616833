"""The job queue: the ONLY module that changes job state (docs/architecture.md, rule 4).

Design (after Oban, Solid Queue and procrastinate): jobs live in the ``jobs`` table; a worker
*claims* one with an atomic ``UPDATE ... RETURNING`` that sets ``state='running'``, a fresh random
``lease_token`` and ``lease_expires_at``. From then on every write the worker makes (heartbeat,
complete, fail, release, cancel) is a compare-and-set on ``(id, lease_token, state='running')``: a
worker that lost its lease (it was paused past the lease, or the reaper gave the job to someone
else) changes nothing. Execution is at-least-once; results are recorded exactly once because
``complete`` writes the result, the shot rows and ``succeeded`` in one transaction behind that fence.

State machine::

    queued --claim--> running --complete--> succeeded
                         |--fail(permanent)--> failed
                         |--fail(transient), attempts < max--> queued (run_after = now + back-off)
                         |--fail(transient), attempts >= max--> dead
                         |--lease expired (reap_expired)--> queued, or dead at max_attempts
                         |--release (worker shutting down)--> queued (attempt not counted)
                         |--cancel requested, seen at heartbeat--> cancelled
    queued --cancel--> cancelled;  failed|dead|cancelled --retry--> queued (attempts reset)

Every claim creates a ``job_attempts`` row; every way an attempt ends closes it with an outcome,
so all attempts are kept for inspection. ``job_attempts.number`` counts every try (1, 2, ...),
while ``jobs.attempts`` counts the tries that count against ``max_attempts``: a *released* attempt
(SIGTERM during a deploy is not the job's fault) is given back.

SQLite: claims and all worker writes run in ``BEGIN IMMEDIATE`` transactions (``app.db``), so the
write lock is taken up front and SQLite's busy timeout applies; on top of that a bounded retry with
jitter catches ``database is locked`` so it never escapes to a worker. PostgreSQL: the claim's
sub-select uses ``FOR UPDATE SKIP LOCKED`` so concurrent workers skip each other's rows.

Functions called by the API (``enqueue``, ``enqueue_many``, ``cancel``, ``retry``) take the caller's
``Session`` and run inside the caller's transaction (services own their transactions); functions
called by workers take an ``Engine`` and own short transactions of their own.

Tokens are secrets: they are never logged.
"""

from __future__ import annotations

import datetime as dt
import logging
import random
import secrets
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy import CursorResult, Engine, func, insert, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from app.db import write_connection
from app.models import AttemptOutcome, Job, JobAttempt, JobState, Shot, new_id, utcnow

log = logging.getLogger(__name__)

#: Error codes that must never be retried: the input is bad and will stay bad. These are the codes
#: of ``worker.pipeline.errors`` whose ``permanent`` is true, plus the service's own ``source_missing``
#: (``app`` may not import ``worker``, so they are listed here; tests/worker check the two agree).
PERMANENT_ERROR_CODES = frozenset({
    "video_unreadable",
    "video_truncated",
    "video_limits",
    "calibration_invalid",
    "calibration_left_handed",
    "model_invalid",
    "source_missing",
    "result_invalid",
})

#: States a job may be retried from (by a person, through the API).
RETRYABLE_STATES = frozenset({JobState.FAILED, JobState.DEAD, JobState.CANCELLED})

T = TypeVar("T")

# Jitter of the lock retry only; it has no effect on results, so a module-level generator is fine.
_lock_rng = random.Random()
_LOCK_RETRIES = 8


class JobNotFound(LookupError):
    """No job with this id."""

    def __init__(self, job_id: str) -> None:
        super().__init__(f"job {job_id} not found")
        self.job_id = job_id


class InvalidTransition(ValueError):
    """The requested change is not allowed from the job's current state (HTTP 409)."""

    def __init__(self, job_id: str, state: JobState, action: str) -> None:
        super().__init__(f"job {job_id} is {state.value}; it cannot be {action}")
        self.job_id = job_id
        self.state = state
        self.action = action


@dataclass(frozen=True)
class ClaimedJob:
    """What a worker gets from :func:`claim`.

    Attributes:
        id: job id.
        token: the lease token; every later write must present it (never log it).
        attempt: ``jobs.attempts`` after this claim (1 on the first try; counts toward max_attempts).
        attempt_number: ``job_attempts.number`` of this try (counts every try, released ones too).
        max_attempts: the job's attempt limit.
        video_id, calibration_id: the inputs.
        options: the job's options (engine options plus ``_fault`` in tests).
        lease_expires_at: UTC time the lease runs out unless heartbeated.
    """

    id: str
    token: str
    attempt: int
    attempt_number: int
    max_attempts: int
    video_id: str
    calibration_id: str
    options: dict[str, Any]
    lease_expires_at: dt.datetime


@dataclass(frozen=True)
class HeartbeatResult:
    """Outcome of a heartbeat. Truthy while the lease is held.

    Attributes:
        ok: the lease is still ours (extended); False = lost, stop and write nothing.
        cancel_requested: someone asked to cancel the job; the worker should stop it and call
            :func:`mark_cancelled`.
    """

    ok: bool
    cancel_requested: bool = False

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class Backoff:
    """Exponential back-off with jitter: ``min(max_s, base_s * 2**(attempt-1)) * U(0.5, 1.5)``.

    The jitter spreads retries of jobs that failed together (a shared cause) so they do not all come
    back at the same instant.
    """

    base_s: float = 2.0
    max_s: float = 300.0

    def delay_s(self, attempt: int, rng: random.Random | None = None) -> float:
        """Seconds to wait before the try after ``attempt`` (1-based) failed."""
        r = rng if rng is not None else random
        raw = min(self.max_s, self.base_s * 2.0 ** max(0, attempt - 1))
        return raw * r.uniform(0.5, 1.5)


def _is_locked(exc: OperationalError) -> bool:
    msg = str(exc.orig if exc.orig is not None else exc).lower()
    return "database is locked" in msg or "database is busy" in msg or "database table is locked" in msg


def _retry_locked(fn: Callable[[], T], what: str) -> T:
    """Run ``fn`` (one whole transaction), retrying a bounded number of times on SQLite lock errors.

    The busy timeout already waits for the lock; this covers the rare cases it does not (a WAL
    checkpoint, a lock storm longer than the timeout) without letting the error reach a worker's
    log. After the last retry the error is raised: a database locked for minutes is an outage.
    """
    for i in range(_LOCK_RETRIES):
        try:
            return fn()
        except OperationalError as exc:
            if not _is_locked(exc) or i == _LOCK_RETRIES - 1:
                raise
            delay = min(2.0, 0.05 * 2**i) * _lock_rng.uniform(0.5, 1.5)
            log.debug("%s: database busy, retry %d in %.2f s", what, i + 1, delay)
            time.sleep(delay)
    raise AssertionError("unreachable")


def _now(now: dt.datetime | None) -> dt.datetime:
    return now if now is not None else utcnow()


def _fence(job_id: str, token: str) -> Any:
    """The compare-and-set condition of every worker write."""
    return (Job.id == job_id) & (Job.lease_token == token) & (Job.state == JobState.RUNNING)


# --------------------------------------------------------------------------------------------------
# API side: run inside the caller's Session transaction.
# --------------------------------------------------------------------------------------------------

def enqueue(
    session: Session,
    *,
    video_id: str,
    calibration_id: str,
    options: Mapping[str, Any] | None = None,
    idempotency_key: str | None = None,
    batch_id: str | None = None,
    max_attempts: int = 3,
    now: dt.datetime | None = None,
) -> Job:
    """Add a queued job (in the caller's transaction) and return it.

    With an ``idempotency_key`` that already names a job, that job is returned unchanged (a client
    retrying a request gets the same job, docs/reliability.md Q9). A concurrent insert with the same key is caught by the
    unique index inside a savepoint and resolved the same way.
    """
    if idempotency_key is not None:
        existing = session.scalar(select(Job).where(Job.idempotency_key == idempotency_key))
        if existing is not None:
            return existing
    now = _now(now)
    job = Job(
        id=new_id(), video_id=video_id, calibration_id=calibration_id, batch_id=batch_id,
        options=dict(options or {}), state=JobState.QUEUED, progress=0.0, stage="queued", attempts=0,
        max_attempts=max_attempts, run_after=now, cancel_requested=False, idempotency_key=idempotency_key,
        created_at=now, updated_at=now,
    )
    if idempotency_key is None:
        session.add(job)
        session.flush()
        return job
    try:
        with session.begin_nested():
            session.add(job)
    except IntegrityError:
        existing = session.scalar(select(Job).where(Job.idempotency_key == idempotency_key))
        if existing is None:
            raise
        return existing
    return job


def enqueue_many(
    session: Session,
    items: Iterable[Mapping[str, Any]],
    *,
    batch_id: str | None = None,
    max_attempts: int = 3,
    now: dt.datetime | None = None,
) -> list[str]:
    """Queue many jobs with one bulk INSERT (in the caller's transaction); returns their ids in order.

    Args:
        items: mappings with ``video_id``, ``calibration_id`` and optional ``options``.

    Jobs of one batch get strictly increasing ``created_at`` (1 microsecond apart) so they are
    claimed in submission order.
    """
    now = _now(now)
    rows = []
    for i, item in enumerate(items):
        t = now + dt.timedelta(microseconds=i)
        rows.append({
            "id": new_id(), "video_id": item["video_id"], "calibration_id": item["calibration_id"],
            "batch_id": batch_id, "options": dict(item.get("options") or {}), "state": JobState.QUEUED,
            "progress": 0.0, "stage": "queued", "attempts": 0, "max_attempts": max_attempts,
            "run_after": now, "cancel_requested": False, "created_at": t, "updated_at": now,
        })
    if rows:
        session.execute(insert(Job), rows)
    return [r["id"] for r in rows]


def cancel(session: Session, job_id: str, *, now: dt.datetime | None = None) -> JobState:
    """Cancel a job (in the caller's transaction); returns its state afterwards.

    A queued job is ``cancelled`` at once. A running job gets ``cancel_requested``: its worker sees it
    at the next heartbeat, kills the engine and marks it cancelled (the state stays ``running`` until
    then). Cancelling a cancelled job is a no-op.

    Raises:
        JobNotFound, InvalidTransition (succeeded, failed or dead jobs).
    """
    now = _now(now)
    state = session.scalar(select(Job.state).where(Job.id == job_id))
    if state is None:
        raise JobNotFound(job_id)
    if state == JobState.CANCELLED:
        return state
    if state.terminal:
        raise InvalidTransition(job_id, state, "cancelled")
    if state == JobState.QUEUED:
        res: CursorResult[Any] = session.execute(  # type: ignore[assignment]
            update(Job).where(Job.id == job_id, Job.state == JobState.QUEUED)
            .values(state=JobState.CANCELLED, cancel_requested=True, finished_at=now, updated_at=now,
                    stage="cancelled")
        )
        if res.rowcount == 1:
            log.info("job %s cancelled while queued", job_id)
            return JobState.CANCELLED
    # Running (or it was claimed between our read and write): ask its worker.
    session.execute(
        update(Job).where(Job.id == job_id, Job.state == JobState.RUNNING)
        .values(cancel_requested=True, updated_at=now)
    )
    log.info("job %s: cancel requested", job_id)
    return session.scalar(select(Job.state).where(Job.id == job_id)) or JobState.RUNNING


def retry(session: Session, job_id: str, *, now: dt.datetime | None = None) -> JobState:
    """Queue a failed, dead or cancelled job again with a fresh attempt budget.

    Its earlier ``job_attempts`` rows are kept (numbering continues). Returns ``queued``.

    Raises:
        JobNotFound, InvalidTransition (queued, running or succeeded jobs).
    """
    now = _now(now)
    state = session.scalar(select(Job.state).where(Job.id == job_id))
    if state is None:
        raise JobNotFound(job_id)
    if state not in RETRYABLE_STATES:
        raise InvalidTransition(job_id, state, "retried")
    res: CursorResult[Any] = session.execute(  # type: ignore[assignment]
        update(Job).where(Job.id == job_id, Job.state.in_(list(RETRYABLE_STATES)))
        .values(state=JobState.QUEUED, attempts=0, run_after=now, cancel_requested=False, error=None,
                error_code=None, progress=0.0, stage="queued", finished_at=None, lease_token=None,
                lease_expires_at=None, worker_id=None, updated_at=now)
    )
    if res.rowcount != 1:  # changed under us
        raise InvalidTransition(job_id, session.scalar(select(Job.state).where(Job.id == job_id)) or state,
                                "retried")
    log.info("job %s re-queued by retry (was %s)", job_id, state.value)
    return JobState.QUEUED


# --------------------------------------------------------------------------------------------------
# Worker side: each call is its own short write transaction.
# --------------------------------------------------------------------------------------------------

def claim_statement(dialect_name: str, *, worker_id: str, token: str, now: dt.datetime,
                    expires: dt.datetime) -> Any:
    """The claim's single ``UPDATE ... WHERE id = (SELECT ... LIMIT 1) RETURNING`` statement.

    On PostgreSQL the sub-select locks its row with ``FOR UPDATE SKIP LOCKED`` so concurrent claims
    pass over each other's rows instead of queueing behind them; SQLite needs no row lock because
    the whole statement runs under the database write lock taken by ``BEGIN IMMEDIATE``.
    """
    pick = (
        select(Job.id)
        .where(Job.state == JobState.QUEUED, Job.run_after <= now)
        .order_by(Job.created_at, Job.id)
        .limit(1)
    )
    if dialect_name == "postgresql":
        pick = pick.with_for_update(skip_locked=True)
    return (
        update(Job)
        .where(Job.id == pick.scalar_subquery(), Job.state == JobState.QUEUED)
        .values(state=JobState.RUNNING, lease_token=token, lease_expires_at=expires,
                worker_id=worker_id, attempts=Job.attempts + 1, heartbeat_at=now,
                started_at=func.coalesce(Job.started_at, now), progress=0.0, stage="starting",
                updated_at=now)
        .returning(Job.id, Job.attempts, Job.max_attempts, Job.video_id, Job.calibration_id, Job.options)
    )


def claim(engine: Engine, *, worker_id: str, lease_seconds: float,
          now: dt.datetime | None = None) -> ClaimedJob | None:
    """Atomically take the oldest runnable queued job, or return None when there is none.

    One statement does the pick and the state change (``UPDATE jobs ... WHERE id = (SELECT id ...
    LIMIT 1) RETURNING``), inside ``BEGIN IMMEDIATE`` on SQLite, so two workers can never claim the
    same job. On PostgreSQL the sub-select is ``FOR UPDATE SKIP LOCKED``. A ``job_attempts`` row is
    created in the same transaction.
    """
    now = _now(now)
    token = secrets.token_hex(16)
    expires = now + dt.timedelta(seconds=lease_seconds)

    def any_runnable() -> bool:
        # A plain read first: in WAL mode it never waits for or takes the write lock, so idle
        # workers polling an empty queue do not compete with the API's writes.
        with engine.connect() as conn:
            return conn.execute(select(Job.id).where(Job.state == JobState.QUEUED, Job.run_after <= now)
                                .limit(1)).first() is not None

    def tx() -> ClaimedJob | None:
        with write_connection(engine) as conn:
            row = conn.execute(claim_statement(engine.dialect.name, worker_id=worker_id, token=token,
                                               now=now, expires=expires)).first()
            if row is None:
                return None
            number = conn.execute(
                select(func.coalesce(func.max(JobAttempt.number), 0)).where(JobAttempt.job_id == row.id)
            ).scalar_one() + 1
            conn.execute(insert(JobAttempt).values(id=new_id(), job_id=row.id, number=number,
                                                   worker_id=worker_id, started_at=now))
            return ClaimedJob(id=row.id, token=token, attempt=row.attempts, attempt_number=number,
                              max_attempts=row.max_attempts, video_id=row.video_id,
                              calibration_id=row.calibration_id, options=dict(row.options or {}),
                              lease_expires_at=expires)

    if not _retry_locked(any_runnable, "claim (peek)"):
        return None
    claimed = _retry_locked(tx, "claim")
    if claimed is not None:
        log.info("job %s claimed by %s (attempt %d of %d)", claimed.id, worker_id, claimed.attempt,
                 claimed.max_attempts)
    return claimed


def heartbeat(engine: Engine, job_id: str, token: str, *, progress: float | None = None,
              stage: str | None = None, lease_seconds: float, now: dt.datetime | None = None) -> HeartbeatResult:
    """Extend the lease and record progress (0..1) and the stage name.

    Returns a falsy result when the lease is no longer ours (another worker has the job, or it was
    reaped/cancelled/finished): the caller must stop the engine and write nothing.
    """
    now = _now(now)
    values: dict[str, Any] = {"lease_expires_at": now + dt.timedelta(seconds=lease_seconds),
                              "heartbeat_at": now, "updated_at": now}
    if progress is not None:
        values["progress"] = max(0.0, min(1.0, float(progress)))
    if stage is not None:
        values["stage"] = stage[:64]

    def tx() -> HeartbeatResult:
        with write_connection(engine) as conn:
            row = conn.execute(update(Job).where(_fence(job_id, token)).values(**values)
                               .returning(Job.cancel_requested)).first()
            if row is None:
                return HeartbeatResult(ok=False)
            return HeartbeatResult(ok=True, cancel_requested=bool(row.cancel_requested))

    res = _retry_locked(tx, "heartbeat")
    if not res.ok:
        log.warning("job %s: lease lost (heartbeat refused)", job_id)
    return res


def _close_attempt(conn: Any, job_id: str, now: dt.datetime, outcome: AttemptOutcome, *,
                   error: str | None = None, error_code: str | None = None,
                   exit_signal: int | None = None) -> None:
    conn.execute(
        update(JobAttempt).where(JobAttempt.job_id == job_id, JobAttempt.finished_at.is_(None))
        .values(finished_at=now, outcome=outcome, error=error, error_code=error_code, exit_signal=exit_signal)
    )


def complete(engine: Engine, job_id: str, token: str, result_doc: Mapping[str, Any],
             shots: Sequence[Mapping[str, Any]] = (), *, now: dt.datetime | None = None) -> bool:
    """Record success: the result document, its shot rows and ``succeeded`` in ONE transaction.

    Args:
        result_doc: the engine's ``monoshot.result/1`` document (stored in ``jobs.result``).
        shots: rows for the ``shots`` table (``worker.results.shot_rows``), without ids.

    Returns:
        True when recorded; False when the lease was lost (nothing written: the job is someone
        else's now, or was cancelled/reaped). So a job's shots are written at most once.
    """
    now = _now(now)

    def tx() -> bool:
        with write_connection(engine) as conn:
            row = conn.execute(
                update(Job).where(_fence(job_id, token))
                .values(state=JobState.SUCCEEDED, result=dict(result_doc), progress=1.0, stage="done",
                        finished_at=now, lease_token=None, lease_expires_at=None, error=None,
                        error_code=None, updated_at=now)
                .returning(Job.id)
            ).first()
            if row is None:
                return False
            if shots:
                conn.execute(insert(Shot), [{**s, "id": new_id(), "job_id": job_id, "created_at": now}
                                            for s in shots])
            _close_attempt(conn, job_id, now, AttemptOutcome.SUCCEEDED)
            return True

    ok = _retry_locked(tx, "complete")
    if ok:
        log.info("job %s succeeded (%d shots)", job_id, len(shots))
    else:
        log.warning("job %s: completion refused, lease lost; result discarded", job_id)
    return ok


def fail(engine: Engine, job_id: str, token: str, *, error: str, error_code: str,
         permanent: bool | None = None, exit_signal: int | None = None,
         outcome: AttemptOutcome = AttemptOutcome.FAILED, backoff: Backoff | None = None,
         rng: random.Random | None = None, now: dt.datetime | None = None) -> JobState | None:
    """Record a failed attempt and decide what happens next.

    Permanent errors (``permanent=True``, or None with ``error_code`` in PERMANENT_ERROR_CODES) make
    the job ``failed`` at once. Otherwise it is queued again after ``backoff.delay_s(attempt)``
    seconds, or ``dead`` with this last error once ``attempts >= max_attempts``.

    Args:
        exit_signal: the signal that killed the engine's process, if one did (kept on the attempt).
        outcome: how the attempt ended (failed, crashed, timeout).

    Returns:
        The job's new state, or None when the lease was lost (nothing written).
    """
    now = _now(now)
    backoff = backoff or Backoff()
    if permanent is None:
        permanent = error_code in PERMANENT_ERROR_CODES

    def tx() -> JobState | None:
        with write_connection(engine) as conn:
            row = conn.execute(select(Job.attempts, Job.max_attempts).where(_fence(job_id, token))).first()
            if row is None:
                return None
            values: dict[str, Any] = {"error": error, "error_code": error_code, "lease_token": None,
                                      "lease_expires_at": None, "updated_at": now}
            if permanent:
                new_state = JobState.FAILED
            elif row.attempts >= row.max_attempts:
                new_state = JobState.DEAD
            else:
                new_state = JobState.QUEUED
            if new_state == JobState.QUEUED:
                delay = backoff.delay_s(row.attempts, rng)
                values.update(state=new_state, run_after=now + dt.timedelta(seconds=delay),
                              stage="retry scheduled", worker_id=None)
            else:
                values.update(state=new_state, finished_at=now, stage=new_state.value)
            res = conn.execute(update(Job).where(_fence(job_id, token)).values(**values))
            if res.rowcount != 1:
                return None
            _close_attempt(conn, job_id, now, outcome, error=error, error_code=error_code,
                           exit_signal=exit_signal)
            return new_state

    state = _retry_locked(tx, "fail")
    if state is None:
        log.warning("job %s: failure not recorded, lease lost", job_id)
    else:
        log.info("job %s attempt failed (%s: %s) -> %s", job_id, error_code, error, state.value)
    return state


def release(engine: Engine, job_id: str, token: str, *, now: dt.datetime | None = None) -> bool:
    """Give a running job back to the queue (worker shutting down). The attempt does not count.

    Returns False when the lease was lost (nothing written).
    """
    now = _now(now)

    def tx() -> bool:
        with write_connection(engine) as conn:
            res = conn.execute(
                update(Job).where(_fence(job_id, token))
                .values(state=JobState.QUEUED, attempts=func.max(Job.attempts - 1, 0)
                        if engine.dialect.name == "sqlite" else func.greatest(Job.attempts - 1, 0),
                        run_after=now, lease_token=None, lease_expires_at=None, worker_id=None,
                        stage="released", progress=0.0, updated_at=now)
            )
            if res.rowcount != 1:
                return False
            _close_attempt(conn, job_id, now, AttemptOutcome.RELEASED, error="worker shut down",
                           error_code="released")
            return True

    ok = _retry_locked(tx, "release")
    log.info("job %s %s", job_id, "released to the queue" if ok else "not released: lease lost")
    return ok


def mark_cancelled(engine: Engine, job_id: str, token: str, *, now: dt.datetime | None = None) -> bool:
    """The worker stopped a job whose cancel was requested: mark it ``cancelled``."""
    now = _now(now)

    def tx() -> bool:
        with write_connection(engine) as conn:
            res = conn.execute(
                update(Job).where(_fence(job_id, token))
                .values(state=JobState.CANCELLED, finished_at=now, lease_token=None, lease_expires_at=None,
                        stage="cancelled", updated_at=now)
            )
            if res.rowcount != 1:
                return False
            _close_attempt(conn, job_id, now, AttemptOutcome.CANCELLED, error="cancelled",
                           error_code="cancelled")
            return True

    ok = _retry_locked(tx, "mark_cancelled")
    if ok:
        log.info("job %s cancelled while running", job_id)
    return ok


def reap_expired(engine: Engine, *, now: dt.datetime | None = None) -> list[tuple[str, JobState]]:
    """Re-queue running jobs whose lease ran out (their worker died or hangs), or mark them dead.

    The attempt that lost its lease counts (a worker killed by the job it ran, e.g. the OOM killer,
    must not loop forever) and is closed with outcome ``expired``. A re-queued job is runnable at once.
    Every worker calls this at start and periodically.

    Returns:
        (job id, new state) for every job reaped.
    """
    now = _now(now)

    def tx() -> list[tuple[str, JobState]]:
        done: list[tuple[str, JobState]] = []
        with write_connection(engine) as conn:
            rows = conn.execute(
                select(Job.id, Job.attempts, Job.max_attempts, Job.worker_id)
                .where(Job.state == JobState.RUNNING, Job.lease_expires_at < now)
            ).all()
            for r in rows:
                err = f"worker {r.worker_id} lost: lease expired during attempt {r.attempts}"
                if r.attempts >= r.max_attempts:
                    new_state = JobState.DEAD
                    values: dict[str, Any] = {"state": new_state, "finished_at": now, "stage": "dead",
                                              "error": err, "error_code": "lease_expired"}
                else:
                    new_state = JobState.QUEUED
                    values = {"state": new_state, "run_after": now, "stage": "re-queued",
                              "worker_id": None, "error": err, "error_code": "lease_expired"}
                res = conn.execute(
                    update(Job).where(Job.id == r.id, Job.state == JobState.RUNNING, Job.lease_expires_at < now)
                    .values(lease_token=None, lease_expires_at=None, updated_at=now, **values)
                )
                if res.rowcount == 1:
                    _close_attempt(conn, r.id, now, AttemptOutcome.EXPIRED, error=err, error_code="lease_expired")
                    done.append((r.id, new_state))
        return done

    reaped = _retry_locked(tx, "reap_expired")
    for job_id, state in reaped:
        log.warning("job %s: lease expired, -> %s", job_id, state.value)
    return reaped
