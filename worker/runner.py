"""The job runner: claim loop, lease heartbeat, the engine in a child process, signals.

One :class:`Worker` process runs ``concurrency`` *slots*. Each slot is a thread that claims a job
(``app.queue.claim``), starts the engine for it in a child process and supervises that child:

- it forwards the child's progress to the database with a heartbeat every ``heartbeat_seconds``
  that also extends the lease (a compare-and-set on the lease token: a refused heartbeat means the
  job is no longer ours, so the child is killed and nothing is written);
- it kills the child at ``job_time_limit_s`` (a hung decoder fails that job, not the worker; docs/reliability.md, Q8);
- a child that dies by a signal (segfault, OOM kill) fails that attempt with the signal recorded (docs/reliability.md, Q7);
- a cancel requested through the API is seen at the next heartbeat: the child is killed and the job
  marked cancelled.

The slot thread itself is the heartbeat thread: the engine never runs in the worker process, so the
slot only waits on the child's pipe and is always free to beat on time.

Children come from a ``forkserver`` multiprocessing context that preloads numpy, cv2 and the engine,
so starting one costs a fork, not an interpreter start and an OpenCV import. The child sets
``PR_SET_PDEATHSIG`` so it dies with the fork server, which exits when the worker dies (kill -9).

Signals (main thread): SIGTERM or SIGINT stops claiming; running jobs get
``worker_shutdown_grace_s`` to finish, then their child is killed and the job is *released* (queued
again, the attempt not counted against max_attempts); the process exits 0. A second signal cuts the
grace short.

Every worker reaps expired leases at start and every ``lease_seconds / 2`` (docs/reliability.md, Q2 and Q11), so a job whose
worker died is re-queued by whichever worker is alive.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import random
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, select
from sqlalchemy.exc import SQLAlchemyError

from app import queue
from app.config import Settings
from app.db import make_engine
from app.models import AttemptOutcome, Calibration, Video
from worker.pipeline.errors import PipelineError
from worker.pipeline.result.schema import SCHEMA as RESULT_SCHEMA

log = logging.getLogger(__name__)

# Modules the fork server imports once so each engine child starts warm.
_PRELOAD = ["worker.runner", "numpy", "cv2", "scipy.optimize", "worker.pipeline.analyze"]
# Child -> worker messages are throttled so a per-frame progress callback cannot flood the pipe.
_PROGRESS_MIN_INTERVAL_S = 0.1


# --------------------------------------------------------------------------------------------------
# The child process
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChildSpec:
    """Everything the engine's child needs; picklable, no database handles.

    Attributes:
        job_id: for log lines.
        video_path: absolute path of the stored video (may be missing: ``source_missing``).
        videos_dir: the directory every stored video must be inside.
        calibration: the calibration row's ``data`` (engine calibration JSON).
        options: job options (engine options; ``_fault`` only honoured with fault_injection).
        attempt: the attempt number counted toward max_attempts (1-based).
        fault_injection: settings.enable_fault_injection.
    """

    job_id: str
    video_path: str
    videos_dir: str
    calibration: dict[str, Any]
    options: dict[str, Any]
    attempt: int
    fault_injection: bool = False


class TransientFault(Exception):
    """An injected transient failure (tests only)."""


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent (the fork server) exits."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: orphans finish their job and exit on a broken pipe
        pass


def _stub_document(note: str) -> dict[str, Any]:
    """A valid result document without shots, for fault-injection jobs that skip the engine."""
    return {"schema": RESULT_SCHEMA, "video": {}, "calibration": {}, "shots": [], "warnings": [note]}


def _stub_shot(i: int) -> dict[str, Any]:
    """A placeholder shot for queue tests (fault injection only): fixed, plausible numbers."""
    t = 0.5 + i
    return {"release": {"frame": int(t * 30), "time_s": t, "position_m": [0.1 * i, 2.1, 0.0]},
            "speed_mps": 7.0 + 0.1 * i, "elevation_deg": 50.0, "azimuth_deg": 0.0,
            "uncertainty": {"speed_mps": 0.05, "elevation_deg": 0.5, "azimuth_deg": 0.5},
            "trajectory": [], "observations": [], "fit": {"method": "injected", "rmse_px": 0.0, "n_points": 0}}


def _apply_faults(spec: ChildSpec) -> dict[str, Any] | None:
    """Honour ``options._fault`` (comma separated, in order): segfault, hang, transient:N, shots:N, sleep:S.

    ``shots:N`` makes the stub document carry N placeholder shots (so queue tests can count rows).
    Returns a stub document when the engine is to be skipped (``sleep:S``), else None.
    """
    raw = spec.options.get("_fault")
    if not spec.fault_injection or not raw:
        return None
    n_shots = 0
    for item in str(raw).split(","):
        name, _, arg = item.strip().partition(":")
        if name == "segfault":
            os.kill(os.getpid(), signal.SIGSEGV)
            time.sleep(10)  # the signal is delivered at once; never reached
        elif name == "hang":
            while True:
                time.sleep(3600)
        elif name == "transient":
            n = int(arg or 1)
            if spec.attempt <= n:
                raise TransientFault(f"injected transient failure on attempt {spec.attempt} (first {n} fail)")
        elif name == "shots":
            n_shots = int(arg or 1)
        elif name == "sleep":
            time.sleep(float(arg or 0))
            doc = _stub_document(f"fault injection: slept {float(arg or 0):g} s, engine skipped")
            doc["shots"] = [_stub_shot(i) for i in range(n_shots)]
            return doc
        else:
            raise PipelineError(f"unknown _fault '{name}'", code="options_invalid")
    return None


def _execute(spec: ChildSpec, progress: Callable[[float, str], None]) -> dict[str, Any]:
    stub = _apply_faults(spec)
    if stub is not None:
        return stub
    path = Path(spec.video_path).resolve()
    if not path.is_relative_to(Path(spec.videos_dir).resolve()):
        raise PipelineError("the stored video path points outside the data directory", code="source_missing")
    if not path.is_file():
        raise PipelineError(f"the video file of this job is missing from the data directory ({path.name}); "
                            "upload the video again", code="source_missing")
    from worker.pipeline.analyze import analyze_video, config_from_options

    config = config_from_options(spec.options)
    progress(0.0, "analysing")
    return analyze_video(path, spec.calibration, config, progress=progress)


def child_main(conn: mpc.Connection, spec: ChildSpec) -> None:
    """Entry point of the engine's child process: run the engine, send one message, exit.

    Messages on ``conn``: ``("progress", fraction, stage)`` any number of times, then exactly one of
    ``("result", doc)`` or ``("error", code, message, permanent)``. A child that dies without sending
    either (a signal, ``os._exit``) is reported by the worker from its exit code.
    """
    _die_with_parent()
    # The worker decides when its children stop; Ctrl-C in a terminal signals the whole group.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        import resource

        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # a crashing engine must not fill the disk
    except (ImportError, ValueError, OSError):
        pass
    last_t, last_stage = 0.0, ""

    def progress(fraction: float, stage: str = "") -> None:
        nonlocal last_t, last_stage
        now = time.monotonic()
        if stage != last_stage or now - last_t >= _PROGRESS_MIN_INTERVAL_S:
            last_t, last_stage = now, stage
            conn.send(("progress", float(fraction), str(stage)))

    try:
        doc = _execute(spec, progress)
        msg: tuple[Any, ...] = ("result", doc)
    except PipelineError as exc:
        msg = ("error", exc.code, str(exc), bool(exc.permanent))
    except TransientFault as exc:
        msg = ("error", "transient_fault", str(exc), False)
    except MemoryError:
        msg = ("error", "engine_out_of_memory", "the engine ran out of memory", False)
    except Exception as exc:  # noqa: BLE001 - the process boundary: an engine bug fails this job only,
        # with its traceback in the worker's log; it is neither hidden nor allowed to kill the worker.
        logging.getLogger("worker.child").error("job %s: engine error\n%s", spec.job_id, traceback.format_exc())
        msg = ("error", "engine_error", f"internal engine error: {type(exc).__name__}: {exc}", False)
    try:
        conn.send(msg)
    except (BrokenPipeError, OSError):  # the worker is gone; nobody to tell
        pass
    finally:
        conn.close()


# --------------------------------------------------------------------------------------------------
# The worker process
# --------------------------------------------------------------------------------------------------

@dataclass
class _Outcome:
    kind: str  # result | error | crashed | timeout | lost | cancelled | released
    doc: dict[str, Any] | None = None
    code: str = ""
    message: str = ""
    permanent: bool = False
    exit_signal: int | None = None


@dataclass
class WorkerStats:
    """Counters for logs and tests."""

    claimed: int = 0
    succeeded: int = 0
    failed: int = 0
    released: int = 0
    lost: int = 0
    by_slot: dict[int, int] = field(default_factory=dict)


def _db_error(exc: SQLAlchemyError) -> str:
    """The driver's message only: ``str(exc)`` would include the SQL parameters, lease tokens among them."""
    orig = getattr(exc, "orig", None)
    return f"{type(exc).__name__}: {orig}" if orig is not None else type(exc).__name__


def _signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


class Worker:
    """A worker process: ``concurrency`` claim loops, each supervising one engine child at a time.

    Args:
        settings: service settings (lease, heartbeat, limits, grace, fault injection).
        concurrency: number of jobs run at once.
        worker_id: name in ``jobs.worker_id`` (default ``<host>-<pid>``).
        engine: a SQLAlchemy engine (default ``app.db.make_engine(settings)``).
        rng: jitter of retry back-off (tests pass a seeded one).
    """

    def __init__(self, settings: Settings, *, concurrency: int = 1, worker_id: str | None = None,
                 engine: Engine | None = None, rng: random.Random | None = None) -> None:
        if concurrency < 1:
            raise ValueError("concurrency must be at least 1")
        if settings.heartbeat_seconds >= settings.lease_seconds:
            # A lease that runs out between two heartbeats would be reaped from under a healthy worker.
            raise ValueError(f"MONOSHOT_HEARTBEAT_SECONDS ({settings.heartbeat_seconds:g}) must be shorter "
                             f"than MONOSHOT_LEASE_SECONDS ({settings.lease_seconds:g})")
        self.settings = settings
        self.concurrency = concurrency
        self.worker_id = worker_id or f"{socket.gethostname()}-{os.getpid()}"
        self.engine = engine or make_engine(settings)
        self.rng = rng or random.Random()
        self.backoff = queue.Backoff(settings.backoff_base_s, settings.backoff_max_s)
        self.stats = WorkerStats()
        self._stopping = threading.Event()
        self._stop_deadline: float | None = None  # monotonic time after which running jobs are released
        self._ctx = mp.get_context("forkserver")
        self._ctx.set_forkserver_preload(_PRELOAD)
        self._threads: list[threading.Thread] = []
        # Re-entrant: the signal handler takes it in the main thread, and a second signal may arrive
        # while the first handler holds it.
        self._lock = threading.RLock()
        self._slot_crashed = False

    # ---- lifecycle ---------------------------------------------------------------------------

    def request_stop(self, grace_s: float | None = None) -> None:
        """Stop claiming; running jobs may take ``grace_s`` (default the settings' grace) to finish.

        Calling it again shortens the grace to zero.
        """
        grace = self.settings.worker_shutdown_grace_s if grace_s is None else grace_s
        with self._lock:
            if self._stopping.is_set():
                self._stop_deadline = time.monotonic()
            else:
                self._stop_deadline = time.monotonic() + grace
                self._stopping.set()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        again = self._stopping.is_set()
        log.info("worker %s: %s received, %s", self.worker_id, _signal_name(signum),
                 "releasing running jobs now" if again else
                 f"no new claims; running jobs have {self.settings.worker_shutdown_grace_s:g} s")
        self.request_stop()

    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT -> graceful stop (main thread only)."""
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _warm_up(self) -> None:
        # Start the fork server now (it imports numpy/cv2/the engine once) rather than on the first
        # job, so "ready" means ready and the first job's timing is honest.
        p = self._ctx.Process(target=_noop, name="warmup")
        p.start()
        p.join(60)

    def run(self, *, install_signals: bool = True, ready: Callable[[], None] | None = None) -> int:
        """Run until stopped (SIGTERM/SIGINT or :meth:`request_stop`).

        Returns:
            The exit code: 0 after a graceful stop, 1 when a slot crashed (a runner bug).
        """
        if install_signals:
            self.install_signal_handlers()
        self._warm_up()
        self._reap()
        for slot in range(self.concurrency):
            t = threading.Thread(target=self._slot_loop, args=(slot,), name=f"slot-{slot}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info("worker %s ready (concurrency %d, lease %.3g s, heartbeat %.3g s, time limit %.3g s)",
                 self.worker_id, self.concurrency, self.settings.lease_seconds,
                 self.settings.heartbeat_seconds, self.settings.job_time_limit_s)
        if ready is not None:
            ready()
        reap_every = max(self.settings.lease_seconds / 2.0, self.settings.worker_poll_s)
        next_reap = time.monotonic() + reap_every
        # The main thread only waits (so signals are handled promptly) and reaps expired leases.
        while any(t.is_alive() for t in self._threads):
            for t in self._threads:
                t.join(timeout=0.2)
            if not self._stopping.is_set() and time.monotonic() >= next_reap:
                self._reap()
                next_reap = time.monotonic() + reap_every
        log.info("worker %s stopped (claimed %d, succeeded %d, failed %d, released %d, lease lost %d)",
                 self.worker_id, self.stats.claimed, self.stats.succeeded, self.stats.failed,
                 self.stats.released, self.stats.lost)
        self.engine.dispose()
        return 1 if self._slot_crashed else 0

    def _reap(self) -> None:
        try:
            queue.reap_expired(self.engine)
        except SQLAlchemyError as exc:
            log.error("worker %s: reaping failed: %s", self.worker_id, _db_error(exc))

    # ---- slots -------------------------------------------------------------------------------

    def _slot_loop(self, slot: int) -> None:
        try:
            self._claim_loop(slot)
        except BaseException:
            # A bug in the runner itself: stop the whole worker (other slots finish or release their
            # jobs) and exit non-zero so the supervisor restarts it, rather than limp on with fewer slots.
            log.exception("worker %s: slot %d crashed; stopping the worker", self.worker_id, slot)
            self._slot_crashed = True
            self.request_stop()
            raise

    def _claim_loop(self, slot: int) -> None:
        slot_id = self.worker_id if self.concurrency == 1 else f"{self.worker_id}/{slot}"
        db_backoff = 0.0
        while not self._stopping.is_set():
            try:
                job = queue.claim(self.engine, worker_id=slot_id, lease_seconds=self.settings.lease_seconds)
                db_backoff = 0.0
            except SQLAlchemyError as exc:
                # The database is unreachable or broken: retry with capped back-off (docs/reliability.md, Q12), never die.
                db_backoff = min(30.0, max(0.5, db_backoff * 2))
                log.error("worker %s: claim failed (%s), retrying in %.1f s", slot_id,
                          _db_error(exc), db_backoff)
                self._stopping.wait(db_backoff * self.rng.uniform(0.5, 1.5))
                continue
            if job is None:
                self._stopping.wait(self.settings.worker_poll_s * self.rng.uniform(0.8, 1.2))
                continue
            with self._lock:
                self.stats.claimed += 1
                self.stats.by_slot[slot] = self.stats.by_slot.get(slot, 0) + 1
            try:
                self._run_job(job, slot_id)
            except SQLAlchemyError as exc:
                # A write failed after retries; the lease will expire and the reaper re-queues the job.
                # No traceback: the exception's text carries the statement's parameters (the token).
                log.error("worker %s: database error while running job %s: %s", slot_id, job.id, _db_error(exc))

    def _child_spec(self, job: queue.ClaimedJob) -> ChildSpec:
        with self.engine.connect() as conn:
            stored = conn.execute(select(Video.stored_name).where(Video.id == job.video_id)).scalar_one_or_none()
            calib = conn.execute(select(Calibration.data).where(Calibration.id == job.calibration_id)
                                 ).scalar_one_or_none()
        videos_dir = self.settings.videos_dir
        return ChildSpec(
            job_id=job.id,
            video_path=str(videos_dir / stored) if stored else str(videos_dir / f"missing-{job.video_id}"),
            videos_dir=str(videos_dir),
            calibration=dict(calib or {}),
            options=dict(job.options),
            attempt=job.attempt,
            fault_injection=self.settings.enable_fault_injection,
        )

    def _run_job(self, job: queue.ClaimedJob, slot_id: str) -> None:
        if self._stopping.is_set():  # a signal arrived during the claim: give it straight back
            queue.release(self.engine, job.id, job.token)
            self.stats.released += 1
            return
        t0 = time.monotonic()
        outcome = self._supervise(job, self._child_spec(job))
        self._record(job, outcome)
        words = {"result": "engine finished", "error": f"engine error {outcome.code}", "crashed": "engine crashed",
                 "timeout": "engine timed out", "lost": "lease lost", "cancelled": "cancelled",
                 "released": "released at shutdown"}
        log.info("job %s: %s after %.2f s on %s", job.id, words.get(outcome.kind, outcome.kind),
                 time.monotonic() - t0, slot_id)

    def _supervise(self, job: queue.ClaimedJob, spec: ChildSpec) -> _Outcome:
        s = self.settings
        parent_conn, child_conn = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=child_main, args=(child_conn, spec), name=f"engine-{job.id[:8]}",
                                 daemon=True)
        try:
            proc.start()
        except OSError as exc:  # fork failed (EAGAIN, ENOMEM): this attempt fails, the worker goes on
            parent_conn.close()
            child_conn.close()
            return _Outcome("crashed", code="engine_start_failed",
                            message=f"could not start the engine process: {exc.strerror or exc}")
        child_conn.close()  # so the parent sees EOF when the child dies
        start = time.monotonic()
        deadline = start + s.job_time_limit_s
        next_beat = start + s.heartbeat_seconds
        progress, stage = 0.0, "starting"
        try:
            while True:
                now = time.monotonic()
                stop_at = self._stop_deadline if self._stopping.is_set() else None
                wake = min(deadline, next_beat, stop_at if stop_at is not None else deadline)
                try:
                    ready = parent_conn.poll(max(0.0, min(wake - now, 0.5)))
                    msg = parent_conn.recv() if ready else None
                except (EOFError, OSError):
                    # The child exited without a final message: crashed or was killed.
                    return self._exit_outcome(proc)
                if msg is not None:
                    if msg[0] == "progress":
                        progress, stage = float(msg[1]), str(msg[2]) or stage
                    elif msg[0] == "result":
                        if not isinstance(msg[1], dict):
                            return _Outcome("error", code="result_invalid", permanent=True,
                                            message="the engine returned no result document")
                        return _Outcome("result", doc=msg[1])
                    elif msg[0] == "error":
                        return _Outcome("error", code=str(msg[1]), message=str(msg[2]), permanent=bool(msg[3]))
                now = time.monotonic()
                if now >= deadline:
                    log.warning("job %s: time limit of %g s reached, killing the engine", job.id, s.job_time_limit_s)
                    return _Outcome("timeout", code="time_limit",
                                    message=f"the engine ran past the job time limit of {s.job_time_limit_s:g} s "
                                            "and was stopped")
                if stop_at is not None and now >= stop_at:
                    return _Outcome("released")
                if now >= next_beat:
                    hb = queue.heartbeat(self.engine, job.id, job.token, progress=progress, stage=stage,
                                         lease_seconds=s.lease_seconds)
                    if not hb.ok:
                        return _Outcome("lost")
                    if hb.cancel_requested:
                        return _Outcome("cancelled")
                    next_beat = time.monotonic() + s.heartbeat_seconds
        finally:
            self._stop_child(proc)
            parent_conn.close()

    @staticmethod
    def _exit_outcome(proc: Any) -> _Outcome:
        proc.join(5.0)
        code = proc.exitcode
        if code is not None and code < 0:
            sig = -code
            return _Outcome("crashed", code="engine_crashed", exit_signal=sig,
                            message=f"the engine process was killed by signal {sig} ({_signal_name(sig)})")
        return _Outcome("crashed", code="engine_crashed",
                        message=f"the engine process exited with code {code} without a result")

    @staticmethod
    def _stop_child(proc: Any) -> None:
        if proc.is_alive():
            proc.kill()  # SIGKILL: a hung decoder may ignore SIGTERM
        proc.join(5.0)
        try:
            proc.close()
        except ValueError:  # still running after SIGKILL + 5 s (uninterruptible I/O): leave it to init
            log.error("engine process %s did not exit after SIGKILL", proc.pid)

    def _record(self, job: queue.ClaimedJob, o: _Outcome) -> None:
        from worker.results import ResultFormatError, shot_rows

        eng = self.engine
        if o.kind == "result" and o.doc is not None:
            doc = o.doc
            try:
                rows = shot_rows(doc, job_id=job.id, video_id=job.video_id, calibration_id=job.calibration_id)
            except ResultFormatError as exc:
                o = _Outcome("error", code="result_invalid", message=f"the engine's result is malformed: {exc}",
                             permanent=True)
            else:
                if queue.complete(eng, job.id, job.token, doc, rows):
                    self.stats.succeeded += 1
                else:
                    self.stats.lost += 1
                return
        if o.kind == "lost":
            self.stats.lost += 1
            return
        if o.kind == "cancelled":
            queue.mark_cancelled(eng, job.id, job.token)
            return
        if o.kind == "released":
            if queue.release(eng, job.id, job.token):
                self.stats.released += 1
            return
        outcome = {"error": AttemptOutcome.FAILED, "crashed": AttemptOutcome.CRASHED,
                   "timeout": AttemptOutcome.TIMEOUT}[o.kind]
        state = queue.fail(eng, job.id, job.token, error=o.message, error_code=o.code,
                           permanent=o.permanent, exit_signal=o.exit_signal, outcome=outcome,
                           backoff=self.backoff, rng=self.rng)
        if state is None:
            self.stats.lost += 1
        else:
            self.stats.failed += 1


def _noop() -> None:
    """Target of the warm-up child."""
