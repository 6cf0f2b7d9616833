"""``monoshot migrate [--check]``: apply database migrations (``alembic upgrade head``) using monoshot Settings.

``--check`` changes nothing: exit 0 when the database answers, its file is sound and it is at the
newest revision; 1 when it is unreachable or behind (the worker container's health check); 2, with
one line, when the file is damaged (SQLite ``PRAGMA quick_check``, or a file that is no database at
all). A damaged file is never migrated either (exit 2 before anything is written).
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--database-url", default=None,
                        help="database to migrate (default: MONOSHOT_DATABASE_URL or the SQLite file in MONOSHOT_DATA_DIR)")
    parser.add_argument("--check", action="store_true",
                        help="only check: exit 0 when the database is reachable, sound and at head; 1 when "
                             "unreachable or behind; 2 when its file is damaged")


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import DBAPIError

    from app.config import SettingsError, load_settings
    from app.db import current_revision, head_revision, integrity_problem, make_engine, upgrade_head
    from app.errors import database_error_kind
    from worker.commands import UsageError

    try:
        settings = load_settings(**({"database_url": args.database_url} if args.database_url else {}))
    except SettingsError as exc:
        raise UsageError(str(exc)) from None
    if settings.is_sqlite:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings)
    try:
        problem = integrity_problem(engine)
        if problem is None and not args.check:
            upgrade_head(settings)
        rev = current_revision(engine)
    except DBAPIError as exc:
        if database_error_kind(exc) == "corrupt":
            print(f"monoshot migrate: the database file is damaged: {exc.orig}", file=sys.stderr)
            return 2
        print(f"monoshot migrate: database unreachable: {exc.orig}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    if problem is not None:
        print(f"monoshot migrate: the database file is damaged: PRAGMA quick_check: {problem}", file=sys.stderr)
        return 2
    if rev != head_revision():
        print(f"monoshot migrate: database at revision {rev}, code expects {head_revision()}", file=sys.stderr)
        return 1
    return 0
