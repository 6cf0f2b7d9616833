"""``monoshot worker [--concurrency N]``: claim and run analysis jobs until SIGTERM/SIGINT.

Settings come from the environment (``MONOSHOT_*``, see app/config.py); the exit code is 0 after a
graceful stop (running jobs finished or released to the queue).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

LOG_FORMAT = "%(asctime)s %(levelname)s %(processName)s %(name)s: %(message)s"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--concurrency", "-c", type=int, default=1, metavar="N",
                        help="jobs run at once in this worker (default 1; each runs in its own child process)")
    parser.add_argument("--worker-id", default=None, help="name recorded on claimed jobs (default host-pid)")


def _configure_logging(verbose: bool = False) -> None:
    # The CLI configures WARNING by default; a worker is a service, so its INFO lines (claims,
    # outcomes, "ready") are its log. Reconfigure explicitly.
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format=LOG_FORMAT,
                        stream=sys.stderr, force=True)
    # SQLAlchemy's INFO would log every statement.
    logging.getLogger("sqlalchemy").setLevel(logging.WARNING)


def run(args: argparse.Namespace) -> int:
    from app.config import get_settings
    from worker.commands import UsageError
    from worker.runner import Worker

    if args.concurrency < 1:
        raise UsageError("--concurrency must be at least 1")
    _configure_logging(getattr(args, "verbose", False))
    settings = get_settings()
    try:
        worker = Worker(settings, concurrency=args.concurrency, worker_id=args.worker_id)
    except ValueError as exc:  # inconsistent settings: a user's mistake
        raise UsageError(str(exc)) from exc
    return worker.run()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m worker``."""
    parser = argparse.ArgumentParser(prog="python -m worker", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true")
    add_arguments(parser)
    args = parser.parse_args(argv)
    from worker.commands import UsageError

    try:
        return run(args)
    except UsageError as exc:
        parser.exit(2, f"python -m worker: error: {exc}\n")
