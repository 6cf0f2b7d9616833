"""Readiness: does the database answer, is its schema current, is the file sound (``/api/readyz``).

What ``readyz`` claims, it checks: a connection and ``SELECT 1``; the Alembic revision against the
code's head; ``PRAGMA quick_check`` on SQLite (it reads every page, so it runs at start-up and then
at most every ``INTEGRITY_TTL_S``, cached; a request that meets a damaged page marks the cache at
once through ``note_corrupt``); and a one-row read of every table. The checks use a connection of
their own (no pool), so a readiness probe never queues behind requests for the pool and an exhausted
pool cannot make the probe hang (docs/reliability.md, L1 and D1).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import literal, select, text
from sqlalchemy.exc import DBAPIError
from sqlalchemy.pool import NullPool

from app.config import Settings
from app.db import head_revision, integrity_problem, make_engine
from app.errors import database_error_detail, database_error_kind
from app.models import Base

log = logging.getLogger(__name__)

#: How long a passed quick_check is trusted before the next readyz runs it again (seconds).
INTEGRITY_TTL_S = 300.0


@dataclass(frozen=True)
class Integrity:
    """The last integrity verdict: ``problem`` is ``None`` for a sound file; ``checked_at`` monotonic s."""

    problem: str | None
    checked_at: float


class NotReady(Exception):
    """A readiness check failed; ``detail`` says which and why, ``extra`` goes into the problem body."""

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class Readiness:
    """The readiness checks of one app (thread-safe; ``check`` and ``integrity`` block: call them in a thread).

    Args:
        settings: the database to check; its busy timeout is capped at ``readyz_timeout_s``.
        ttl_s: how long an integrity verdict is reused.
        clock: monotonic seconds (tests).
    """

    def __init__(self, settings: Settings, *, ttl_s: float = INTEGRITY_TTL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        busy_ms = min(settings.sqlite_busy_timeout_ms, int(settings.readyz_timeout_s * 1000))
        self.engine = make_engine(settings.model_copy(update={"sqlite_busy_timeout_ms": busy_ms}), poolclass=NullPool)
        self.ttl_s = ttl_s
        self.clock = clock
        self.checking = False
        self._lock = threading.Lock()
        self._integrity: Integrity | None = None
        self._head: str | None = None

    def dispose(self) -> None:
        self.engine.dispose()

    def note_corrupt(self, detail: str) -> None:
        """A request found the file damaged: readyz says so from now on (until a later check passes)."""
        self._integrity = Integrity(detail, self.clock())

    def integrity(self) -> Integrity:
        """The cached verdict, or a fresh ``PRAGMA quick_check`` when it is older than ``ttl_s``.

        Raises:
            sqlalchemy.exc.DBAPIError: the database cannot be reached at all (not cached).
        """
        with self._lock:
            current = self._integrity
            if current is not None and self.clock() - current.checked_at < self.ttl_s:
                return current
            self.checking = True
            try:
                problem = integrity_problem(self.engine)
            except DBAPIError as exc:
                if database_error_kind(exc) != "corrupt":
                    raise
                problem = str(exc.orig)
            finally:
                self.checking = False
            if problem is not None:
                log.error("the database file is damaged: PRAGMA quick_check: %s", problem)
            self._integrity = Integrity(problem, self.clock())
            return self._integrity

    def warm(self) -> None:
        """The start-up integrity check (run in a thread; its verdict is logged and cached)."""
        try:
            self.integrity()
        except DBAPIError as exc:
            log.warning("start-up integrity check skipped: %s", exc.orig)

    def check(self) -> dict[str, Any]:
        """Every readiness check, in order; the ``ReadyOut`` fields when all pass.

        Raises:
            NotReady: unreachable, damaged, behind the code's migrations, or a table unreadable.
        """
        if self._head is None:
            self._head = head_revision()
        head = self._head
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
                from alembic.runtime.migration import MigrationContext

                revision = MigrationContext.configure(conn).get_current_revision()
        except DBAPIError as exc:
            raise self._not_ready(exc, "database unreachable") from exc
        if revision != head:
            raise NotReady(f"database schema at {revision}, code expects {head}; run `monoshot migrate`",
                           code="schema_behind", revision=revision, head=head)
        try:
            verdict = self.integrity()
        except DBAPIError as exc:
            raise self._not_ready(exc, "database unreachable") from exc
        if verdict.problem is not None:
            raise NotReady(f"the database file is damaged (PRAGMA quick_check: {verdict.problem}); restore it "
                           "from a backup (docs/deploy.md)", code="database_corrupt")
        with self.engine.connect() as conn:
            for table in Base.metadata.sorted_tables:
                try:
                    conn.execute(select(literal(1)).select_from(table).limit(1)).all()
                except DBAPIError as exc:
                    raise self._not_ready(exc, f"table {table.name} unreadable") from exc
        return {"status": "ready", "database": self.engine.dialect.name, "revision": revision, "head": head}

    def _not_ready(self, exc: DBAPIError, what: str) -> NotReady:
        kind = database_error_kind(exc) or "unavailable"
        if kind == "corrupt":
            self.note_corrupt(str(exc.orig))
            return NotReady(database_error_detail(kind, exc), code="database_corrupt")
        # SQLite's messages name no host or path; a server's may, and readyz needs no token.
        cause = f": {exc.orig}" if self.engine.dialect.name == "sqlite" else ""
        return NotReady(f"{what}: {type(exc.orig).__name__}{cause}", code=f"database_{kind}")
