"""``monoshot migrate [--check]``: apply database migrations (``alembic upgrade head``) using monoshot Settings.

``--check`` changes nothing: exit 0 when the database answers and is at the newest revision, 1
otherwise (the worker container's health check).
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--database-url", default=None,
                        help="database to migrate (default: MONOSHOT_DATABASE_URL or the SQLite file in MONOSHOT_DATA_DIR)")
    parser.add_argument("--check", action="store_true",
                        help="only check: exit 0 when the database is reachable and at head, else 1")


def run(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import DBAPIError

    from app.config import SettingsError, load_settings
    from app.db import current_revision, head_revision, make_engine, upgrade_head
    from worker.commands import UsageError

    try:
        settings = load_settings(**({"database_url": args.database_url} if args.database_url else {}))
    except SettingsError as exc:
        raise UsageError(str(exc)) from None
    if not args.check:
        upgrade_head(settings)
    engine = make_engine(settings)
    try:
        rev = current_revision(engine)
    except DBAPIError as exc:
        print(f"monoshot migrate: database unreachable: {exc.orig}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    if rev != head_revision():
        print(f"monoshot migrate: database at revision {rev}, code expects {head_revision()}", file=sys.stderr)
        return 1
    return 0
