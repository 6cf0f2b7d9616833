"""Engine and session factories.

SQLite is the default store. Every SQLite connection gets WAL journalling (readers never block the
writer), a busy timeout (writers wait instead of failing at once) and foreign keys on. Transactions
are begun explicitly by us rather than by the ``sqlite3`` module so that the queue can ask for
``BEGIN IMMEDIATE`` (take the write lock up front; see ``write_connection``) and so that SQLite's
transactional DDL works in migrations.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings

log = logging.getLogger(__name__)

#: Connection execution option read by the ``begin`` hook: ``"DEFERRED"`` (default) or ``"IMMEDIATE"``.
SQLITE_BEGIN_OPTION = "sqlite_begin"

def _install_sqlite_hooks(engine: Engine, busy_timeout_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Hand transaction control to SQLAlchemy (the sqlite3 module otherwise begins lazily and
        # would never emit BEGIN IMMEDIATE).
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {int(busy_timeout_ms)}")
            cur.execute("PRAGMA foreign_keys = ON")
            mode = cur.execute("PRAGMA journal_mode = WAL").fetchone()
            # In-memory databases cannot use WAL; that is fine for them and only them.
            if mode and str(mode[0]).lower() not in ("wal", "memory"):
                log.warning("SQLite journal_mode is %s, not WAL", mode[0])
            # NORMAL is durable across application crashes in WAL mode (only an OS crash can lose
            # the last commits), and much faster than FULL.
            cur.execute("PRAGMA synchronous = NORMAL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        mode = str(conn.get_execution_options().get(SQLITE_BEGIN_OPTION, "DEFERRED")).upper()
        if mode not in ("DEFERRED", "IMMEDIATE", "EXCLUSIVE"):
            raise ValueError(f"bad {SQLITE_BEGIN_OPTION} option {mode!r}")
        conn.exec_driver_sql(f"BEGIN {mode}")

def make_engine(settings: Settings, **kwargs: Any) -> Engine:
    """Create the engine for ``settings.database_url``.

    Args:
        settings: the service settings (database URL, SQLite busy timeout).
        **kwargs: extra ``create_engine`` arguments (tests).

    Returns:
        An Engine; for SQLite with WAL, busy timeout and foreign keys set on every connection.
    """
    url = make_url(settings.database_url)
    if "poolclass" not in kwargs and not _is_memory_sqlite(url.get_backend_name(), url.database or ""):
        # A bounded pool with a short wait: the API never runs more database units of work than it
        # has connections (app.api.deps.Db), so a wait here means overload, answered 503.
        kwargs.setdefault("pool_size", settings.db_pool_size)
        kwargs.setdefault("max_overflow", settings.db_max_overflow)
        kwargs.setdefault("pool_timeout", settings.db_pool_timeout_s)
    if url.get_backend_name() == "sqlite":
        database = url.database or ""
        if database and database != ":memory:" and not database.startswith("file:"):
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        # check_same_thread off: FastAPI runs sync routes in a thread pool; each connection is still
        # used by one thread at a time through the pool. The sqlite3 timeout is in seconds and
        # governs the wait for locks at BEGIN time as well.
        connect_args = {"check_same_thread": False, "timeout": settings.sqlite_busy_timeout_ms / 1000.0}
        connect_args.update(kwargs.pop("connect_args", {}))
        engine = create_engine(url, connect_args=connect_args, **kwargs)
        _install_sqlite_hooks(engine, settings.sqlite_busy_timeout_ms)
    else:
        kwargs.setdefault("pool_pre_ping", True)
        engine = create_engine(url, **kwargs)
    return engine

def _is_memory_sqlite(backend: str, database: str) -> bool:
    # In-memory SQLite uses SQLAlchemy's singleton/static pools, which take no pool size.
    return backend == "sqlite" and (not database or database == ":memory:" or "mode=memory" in database)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Session factory; objects stay readable after commit (routes serialise them after the commit)."""
    return sessionmaker(bind=engine, expire_on_commit=False)

@contextmanager
def write_connection(engine: Engine) -> Iterator[Connection]:
    """A connection inside a transaction that holds the write lock from its first statement.

    On SQLite this is ``BEGIN IMMEDIATE`` (so a read-then-write cannot deadlock into SQLITE_BUSY);
    on other databases a normal transaction. Commits on success, rolls back on error.
    """
    with engine.connect() as conn:
        if engine.dialect.name == "sqlite":
            conn = conn.execution_options(**{SQLITE_BEGIN_OPTION: "IMMEDIATE"})
        with conn.begin():
            yield conn

@contextmanager
def write_transaction(session: Session) -> Iterator[Session]:
    """``with session.begin():`` for a transaction that will write: on SQLite it begins IMMEDIATE.

    A deferred transaction that reads first and then writes cannot wait for a busy writer (SQLite
    fails the upgrade at once with "database is locked"); taking the lock at BEGIN makes it wait up to
    the busy timeout instead, and fail cleanly (HTTP 503) only when that runs out.
    """
    if session.in_transaction():
        # A read the caller made autobegan a (deferred) transaction. If it changed nothing, end it
        # (objects stay loaded: expire_on_commit is off) so the write can start IMMEDIATE.
        if session.new or session.dirty or session.deleted:
            raise RuntimeError("write_transaction() on a session with unflushed changes; commit them first")
        session.commit()
    with session.begin():
        if session.get_bind().dialect.name == "sqlite":
            session.connection(execution_options={SQLITE_BEGIN_OPTION: "IMMEDIATE"})
        yield session


@contextmanager
def read_transaction(session: Session) -> Iterator[Session]:
    """Reads that end their transaction (and give the connection back to the pool) on exit.

    A session's first read begins a transaction that holds its connection until commit, rollback or
    close; a service that goes on to slow work (a decode, a solve) after its reads ends it here.
    """
    if session.in_transaction():
        if session.new or session.dirty or session.deleted:
            raise RuntimeError("read_transaction() on a session with unflushed changes; commit them first")
        session.commit()
    with session.begin():
        yield session


@contextmanager
def write_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction begins with ``BEGIN IMMEDIATE`` on SQLite; commits on success."""
    session = factory()
    try:
        bind = session.get_bind()
        if bind.dialect.name == "sqlite":
            session.connection(execution_options={SQLITE_BEGIN_OPTION: "IMMEDIATE"})
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()

# --- integrity ---------------------------------------------------------------------------------------

#: Lines of ``PRAGMA quick_check`` kept in a message.
QUICK_CHECK_LINES = 5


def integrity_problem(engine: Engine) -> str | None:
    """``PRAGMA quick_check`` on SQLite: ``None`` when the file is sound, else what SQLite found.

    quick_check reads every page of the file (O(size), no index cross-check), so callers run it at
    start-up and cache it (``app.services.readiness``). Other databases: ``None`` (they check
    themselves).

    Raises:
        sqlalchemy.exc.DBAPIError: the file cannot be opened at all (a zeroed header: "file is not a
            database"); ``app.errors.database_error_kind`` says ``corrupt``.
    """
    if engine.dialect.name != "sqlite":
        return None
    with engine.connect() as conn:
        rows = [str(r[0]) for r in conn.exec_driver_sql(f"PRAGMA quick_check({QUICK_CHECK_LINES})")]
    if rows == ["ok"]:
        return None
    # One row may hold several lines; "*** in database main ***" names the schema, not the damage.
    lines = [ln.strip() for row in rows for ln in row.splitlines()]
    found = [ln for ln in lines if ln and not ln.startswith("***")]
    return "; ".join(found[:QUICK_CHECK_LINES]) or "; ".join(rows)


# --- migrations -------------------------------------------------------------------------------------

MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"

def alembic_config(settings: Settings, connection: Connection | None = None) -> Any:
    """An Alembic ``Config`` for ``settings.database_url`` that does not need alembic.ini.

    Args:
        settings: whose ``database_url`` is migrated.
        connection: an open connection to run on (optional; otherwise env.py makes an engine).
    """
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.attributes["database_url"] = settings.database_url
    cfg.attributes["configure_logging"] = False
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg

def upgrade_head(settings: Settings) -> None:
    """Apply all migrations (``alembic upgrade head``) to ``settings.database_url``."""
    from alembic import command

    if settings.is_sqlite:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    command.upgrade(alembic_config(settings), "head")

def head_revision() -> str | None:
    """The newest migration revision in the code."""
    from alembic.script import ScriptDirectory

    cfg = alembic_config(Settings(database_url="sqlite://"))
    return ScriptDirectory.from_config(cfg).get_current_head()

def current_revision(engine: Engine) -> str | None:
    """The revision the database is at (``None`` when never migrated)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()
