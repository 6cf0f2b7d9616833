"""A real uvicorn API process on 127.0.0.1 for upload tests: start, wait, sample memory, stop."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import psutil

REPO = Path(__file__).resolve().parents[2]
_PORT_RE = re.compile(r"Uvicorn running on http://127\.0\.0\.1:(\d+)")


@dataclass
class Server:
    proc: subprocess.Popen[str]
    port: int
    lines: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log(self) -> str:
        return "".join(self.lines)

    def rss(self) -> int:
        return int(psutil.Process(self.proc.pid).memory_info().rss)


class RssSampler:
    """Samples a process's resident set size every ``interval_s`` in a thread; ``peak`` in bytes."""

    def __init__(self, pid: int, interval_s: float = 0.02) -> None:
        self.proc = psutil.Process(pid)
        self.interval_s = interval_s
        self.peak = 0
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.peak = max(self.peak, int(self.proc.memory_info().rss))
                self.samples += 1
            except psutil.NoSuchProcess:
                return
            self._stop.wait(self.interval_s)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def server_env(data_dir: Path, database_url: str | None = None, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MONOSHOT_")}
    env["MONOSHOT_DATA_DIR"] = str(data_dir)
    if database_url:
        env["MONOSHOT_DATABASE_URL"] = database_url
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


@contextmanager
def run_server(env: dict[str, str], *, prefix: Sequence[str] = (), timeout_s: float = 60.0) -> Iterator[Server]:
    """Start ``monoshot serve --port 0`` (optionally wrapped by ``prefix``), wait for /api/healthz.

    Always terminates and reaps the process (by its pid) on exit.
    """
    argv = [*prefix, sys.executable, "-c", "import sys; from worker.cli import main; sys.exit(main(sys.argv[1:]))", "serve", "--host", "127.0.0.1", "--port", "0",
            "--log-level", "info"]
    proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    server = Server(proc=proc, port=0)
    port_found = threading.Event()

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            server.lines.append(line)
            m = _PORT_RE.search(line)
            if m and not port_found.is_set():
                server.port = int(m.group(1))
                port_found.set()

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    try:
        if not port_found.wait(timeout_s):
            raise RuntimeError(f"server did not start:\n{server.log}")
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if httpx.get(server.url + "/api/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"server not healthy:\n{server.log}")
            time.sleep(0.1)
        yield server
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        t.join(5)


def read_response_head(sock: socket.socket, timeout_s: float = 10.0) -> tuple[int, dict[str, str], bytes]:
    """Read an HTTP/1.1 response's status, headers and whatever body bytes came with them."""
    sock.settimeout(timeout_s)
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        if not chunk:
            break
        buf += chunk
    head, _, rest = buf.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {}
    for ln in lines[1:]:
        k, _, v = ln.partition(":")
        headers[k.strip().lower()] = v.strip()
    length = int(headers.get("content-length", "0"))
    while len(rest) < length:
        chunk = sock.recv(65536)
        if not chunk:
            break
        rest += chunk
    return status, headers, rest


_HOLDER = """
import fcntl, os, sys
fds = []
for p in sys.argv[1:]:
    fd = os.open(p, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    fds.append(fd)
print("locked", flush=True)
sys.stdin.read()
"""


@contextmanager
def hold_owner_locks(paths: Sequence[Path], timeout_s: float = 30.0) -> Iterator[subprocess.Popen[str]]:
    """A live process holding the owner lock (flock, as an upload in progress does; app/storage.py) on
    each of ``paths`` until the block ends; it is then stopped and reaped by its pid."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, *map(str, paths)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if line.strip() != "locked":
            raise RuntimeError(f"the lock holder did not start (exit {proc.poll()})")
        yield proc
    finally:
        if proc.stdin is not None:
            proc.stdin.close()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
