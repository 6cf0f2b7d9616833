"""``monoshot serve``: the API and web pages under uvicorn (default http://127.0.0.1:8000)."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="bind address (default MONOSHOT_HOST or 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="port (default MONOSHOT_PORT or 8000)")
    parser.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    parser.add_argument("--no-access-log", action="store_true", help="do not log one line per request")


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from app.config import SettingsError, load_settings
    from app.http_protocol import problem_protocol
    from app.main import create_app
    from worker.commands import UsageError

    # The service's own lines (what the start-up cleanup removed, a damaged database) at the chosen
    # level; the CLI's default of WARNING would drop them.
    logging.getLogger("app").setLevel(args.log_level.upper())
    try:
        settings = load_settings()
    except SettingsError as exc:
        raise UsageError(str(exc)) from None
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    if overrides:
        settings = settings.model_copy(update=overrides)
    if settings.host not in ("127.0.0.1", "localhost", "::1") and settings.api_token is None:
        log.warning("binding %s without MONOSHOT_API_TOKEN: anyone who can reach this port can use the API",
                    settings.host)
    app = create_app(settings)
    # uvicorn's access log prints method, path and status, never headers, so the bearer token stays out.
    # http: uvicorn's own protocol, with a problem+json 400 for requests it cannot parse (app/http_protocol.py).
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                access_log=not args.no_access_log, timeout_graceful_shutdown=10, http=problem_protocol())
    return 0
