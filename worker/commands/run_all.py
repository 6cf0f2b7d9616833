"""``monoshot run [--host --port] [--concurrency N]``: migrate, then the API and one worker; Ctrl-C stops both.

This is what ``make run`` starts. The API (``monoshot serve``) and the worker (``python -m worker``)
run as two child processes in their own process group, so one Ctrl-C reaches this supervisor only
and is forwarded once as SIGTERM: the API drains its requests, the worker finishes or releases its
job (``MONOSHOT_WORKER_SHUTDOWN_GRACE_S``). Both children get ``PR_SET_PDEATHSIG`` (SIGTERM), so
they stop as well if this supervisor is killed outright. If either child dies on its own, the other
is stopped and the exit code is 1.
"""

from __future__ import annotations

import argparse
import logging
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

log = logging.getLogger("monoshot.run")

ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=None, help="API bind address (default MONOSHOT_HOST or 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="API port (default MONOSHOT_PORT or 8000)")
    parser.add_argument("--concurrency", "-c", type=int, default=1, metavar="N",
                        help="jobs the worker runs at once (default 1)")
    parser.add_argument("--no-migrate", action="store_true", help="do not apply migrations first")


def _child_setup() -> None:
    """Runs in each child between fork and exec: SIGTERM it when the supervisor dies."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _spawn(argv: list[str]) -> subprocess.Popen[bytes]:
    # process_group=0: a terminal's Ctrl-C goes to the supervisor only, which forwards one SIGTERM
    # (two signals would cut the worker's grace short).
    return subprocess.Popen(argv, process_group=0, preexec_fn=_child_setup)  # noqa: PLW1509


def _wait_healthy(url: str, proc: subprocess.Popen[bytes], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        try:
            with urllib.request.urlopen(url, timeout=1.0) as resp:  # noqa: S310 - our own 127.0.0.1 API
                if resp.status == 200:
                    return True
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.2)
    return False


def run(args: argparse.Namespace) -> int:
    from app.config import Settings
    from worker.commands import UsageError
    from worker.commands.worker_cmd import _configure_logging

    if args.concurrency < 1:
        raise UsageError("--concurrency must be at least 1")
    _configure_logging(getattr(args, "verbose", False))
    settings = Settings()
    host = args.host or settings.host
    port = args.port if args.port is not None else settings.port
    if not args.no_migrate:
        from app.db import upgrade_head

        upgrade_head(settings)
        log.info("database migrated (%s)", settings.database_url.split("://", 1)[0])

    api = _spawn([sys.executable, "-m", "worker.cli", "serve", "--host", host, "--port", str(port)])
    wrk = _spawn([sys.executable, "-m", "worker", "--concurrency", str(args.concurrency)])
    children = {"api": api, "worker": wrk}
    stopping: dict[str, Any] = {"signal": None}

    def on_signal(signum: int, _frame: Any) -> None:
        if stopping["signal"] is None:
            log.info("%s: stopping the API and the worker", signal.Signals(signum).name)
        stopping["signal"] = signum
        for p in children.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rc = 0
    try:
        shown = f"[{host}]" if ":" in host else host
        if _wait_healthy(f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else shown}:{port}/api/healthz", api, 60):
            log.info("monoshot running: http://%s:%d (Ctrl-C stops the API and the worker)", shown, port)
        while all(p.poll() is None for p in children.values()) and stopping["signal"] is None:
            time.sleep(0.2)
        if stopping["signal"] is None:
            dead = [n for n, p in children.items() if p.poll() is not None]
            log.error("the %s exited unexpectedly (code %s); stopping", dead[0], children[dead[0]].returncode)
            rc = 1
            on_signal(signal.SIGTERM, None)
        deadline = time.monotonic() + settings.worker_shutdown_grace_s + 15.0
        for name, p in children.items():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.error("the %s did not stop in time; killing it", name)
                p.kill()
                p.wait(10)
                rc = 1
            if stopping["signal"] is not None and rc == 0 and p.returncode not in (0, -signal.SIGTERM):
                log.error("the %s exited with code %s", name, p.returncode)
                rc = 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for p in children.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
    log.info("monoshot stopped")
    return rc
