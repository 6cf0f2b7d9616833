"""Load benchmark: many clients polling one job's status while a worker runs it (not a timed test).

    .venv/bin/python bench/api_load.py [--pollers 500] [--requests 4] [--pool-size 5] [--real-job]

Starts, on a temporary data dir and SQLite file, a real API (``monoshot serve`` on 127.0.0.1, a free
port) and a real worker (``python -m worker``); uploads a 64x64 clip made by ffmpeg, stores a solved
calibration and submits a job. By default the job is the worker's ``_fault: sleep`` (the engine is
skipped, the job stays ``running`` and heartbeats: a writer while the readers poll); ``--real-job``
runs the engine on the clip instead (it may finish during the load). Then ``--pollers`` clients at
once each send ``--requests`` GET /api/jobs/{id} in turn, while one more client times GET
/api/healthz every 0.2 s. Prints p50/p99/max latency, the error count (non-200 answers and transport
errors, by kind) and healthz's latency under that load. Everything it starts is stopped by pid.

The figures before and after the fix of the pool freeze are in docs/reliability.md (row L1).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from worker.synth.clip import FFMPEG  # noqa: E402

_PORT_RE = re.compile(r"Uvicorn running on http://127\.0\.0\.1:(\d+)")


def _env(data_dir: Path, args: argparse.Namespace) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MONOSHOT_")}
    env.update({
        "MONOSHOT_DATA_DIR": str(data_dir),
        "MONOSHOT_DATABASE_URL": f"sqlite:///{data_dir / 'monoshot.db'}",
        "MONOSHOT_ENABLE_FAULT_INJECTION": "true",
        "MONOSHOT_LEASE_SECONDS": "3",
        "MONOSHOT_WORKER_POLL_S": "0.1",
        "MONOSHOT_DB_POOL_SIZE": str(args.pool_size),
        "PYTHONUNBUFFERED": "1",
    })
    return env


def _make_clip(path: Path) -> Path:
    subprocess.run([FFMPEG, "-v", "error", "-y", "-f", "lavfi", "-i", "testsrc=size=64x64:rate=30", "-t", "1",
                    "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p", "-movflags", "+faststart",
                    str(path)], check=True, timeout=120, capture_output=True)
    return path


def _calibration(name: str = "bench camera") -> dict[str, Any]:
    """A solvable calibration: court points projected through a known pinhole camera (1920x1080)."""
    w, h = 1920, 1080
    f = 0.9 * w
    cam = np.array([1.0, 2.5, 8.0])
    fwd = np.array([0.0, 1.0, -2.5]) - cam
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    rot = np.stack([right, down, fwd])
    world = {"lane near left": (-2.45, 0.0, 0.0), "lane near right": (2.45, 0.0, 0.0),
             "lane far left": (-2.45, 0.0, -5.8), "lane far right": (2.45, 0.0, -5.8),
             "free-throw centre": (0.0, 0.0, -5.8), "baseline centre": (0.0, 0.0, 0.0),
             "rim centre": (0.0, 3.05, -1.575), "backboard top left": (-0.9, 3.95, -1.2)}
    points = []
    for label, p in world.items():
        c = rot @ (np.array(p) - cam)
        points.append({"name": label, "world": list(p),
                       "image": [float(f * c[0] / c[2] + (w - 1) / 2), float(f * c[1] / c[2] + (h - 1) / 2)]})
    return {"name": name, "image_size": [w, h],
            "intrinsics": {"model": "pinhole", "fx": f, "fy": f, "cx": (w - 1) / 2, "cy": (h - 1) / 2,
                           "dist": [0.0] * 5},
            "points": points}


class Proc:
    """A child process whose output is kept (and echoed on failure)."""

    def __init__(self, argv: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines: list[str] = []
        self.port = 0
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            m = _PORT_RE.search(line)
            if m:
                self.port = int(m.group(1))
                self.ready.set()
            if " ready" in line and "worker" in line:
                self.ready.set()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(5)


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


class RawClient:
    """A minimal HTTP/1.1 keep-alive client on one connection (GET only).

    httpx spends several milliseconds of CPU per request with hundreds of connections open, more than
    the server does: the figures would measure the client. This one costs a fraction of that.
    """

    def __init__(self, host: str, port: int, timeout_s: float) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def get(self, path: str) -> int:
        """The status of ``GET path`` (reconnecting when the server closed the connection)."""
        return await asyncio.wait_for(self._get(path), self.timeout_s)

    async def _get(self, path: str) -> int:
        if self.writer is None or self.writer.is_closing():
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        assert self.reader is not None
        self.writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n\r\n".encode())
        await self.writer.drain()
        head = await self.reader.readuntil(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        headers = dict((k.strip().lower(), v.strip()) for k, _, v in (ln.partition(":") for ln in lines[1:] if ln))
        await self.reader.readexactly(int(headers.get("content-length", "0")))
        if headers.get("connection", "").lower() == "close":
            self.close()
        return status

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


async def _load(port: int, job_id: str, args: argparse.Namespace) -> dict[str, Any]:
    latencies: list[float] = []
    errors: Counter[str] = Counter()
    health: list[float] = []
    health_errors: Counter[str] = Counter()
    done = asyncio.Event()

    async def poller() -> None:
        client = RawClient("127.0.0.1", port, args.timeout_s)
        try:
            for _ in range(args.requests):
                t0 = time.perf_counter()
                try:
                    status = await client.get(f"/api/jobs/{job_id}")
                    if status != 200:
                        errors[f"HTTP {status}"] += 1
                except (OSError, asyncio.IncompleteReadError, TimeoutError, ValueError) as exc:
                    errors[type(exc).__name__] += 1
                    client.close()
                latencies.append(time.perf_counter() - t0)
        finally:
            client.close()

    async def healthz() -> None:
        client = RawClient("127.0.0.1", port, args.timeout_s)
        while not done.is_set():
            t0 = time.perf_counter()
            try:
                status = await client.get("/api/healthz")
                if status != 200:
                    health_errors[f"HTTP {status}"] += 1
            except (OSError, asyncio.IncompleteReadError, TimeoutError, ValueError) as exc:
                health_errors[type(exc).__name__] += 1
                client.close()
            health.append(time.perf_counter() - t0)
            try:
                await asyncio.wait_for(done.wait(), 0.2)
            except TimeoutError:
                pass
        client.close()

    probe_task = asyncio.create_task(healthz())
    t_start = time.perf_counter()
    await asyncio.gather(*(poller() for _ in range(args.pollers)))
    wall = time.perf_counter() - t_start
    done.set()
    await probe_task
    return {"latencies": latencies, "errors": errors, "health": health, "health_errors": health_errors,
            "wall_s": wall}


def _wait(pred: Any, timeout_s: float, what: str) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.1)
    raise RuntimeError(f"timed out waiting for {what}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pollers", type=int, default=500, help="concurrent clients (default 500)")
    parser.add_argument("--requests", type=int, default=4, help="GETs each client sends in turn (default 4)")
    parser.add_argument("--pool-size", type=int, default=5, help="MONOSHOT_DB_POOL_SIZE of the API (default 5)")
    parser.add_argument("--timeout-s", type=float, default=90.0, help="client timeout per request (default 90)")
    parser.add_argument("--real-job", action="store_true", help="run the engine on the clip (not a sleeping job)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary data dir and print its path")
    args = parser.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="monoshot-load-"))
    data = tmp / "data"
    env = _env(data, args)
    cli = [sys.executable, "-m", "worker.cli"]
    subprocess.run([*cli, "migrate"], cwd=ROOT, env=env, check=True, capture_output=True, timeout=120)
    api = Proc([*cli, "serve", "--host", "127.0.0.1", "--port", "0", "--no-access-log", "--log-level", "warning"],
               env)
    worker: Proc | None = None
    try:
        # --log-level warning hides uvicorn's "running on" line; find the port from the socket instead.
        port = _wait(lambda: _listening_port(api.proc.pid), 60, "the API to listen")
        url = f"http://127.0.0.1:{port}"
        _wait(lambda: _ok(url + "/api/healthz"), 60, "healthz")
        worker = Proc([sys.executable, "-m", "worker"], env)
        clip = _make_clip(tmp / "clip.mp4")
        with httpx.Client(base_url=url, timeout=60) as c, open(clip, "rb") as fh:
            video = c.post("/api/videos", files={"file": ("clip.mp4", fh, "video/mp4")}).raise_for_status().json()
            cal = c.post("/api/calibrations", json=_calibration()).raise_for_status().json()
            options: dict[str, Any] = {} if args.real_job else {"_fault": "sleep:600"}
            job = c.post("/api/jobs", json={"video_id": video["id"], "calibration_id": cal["id"],
                                            "options": options}).raise_for_status().json()
            state = _wait(lambda: (s := c.get(f"/api/jobs/{job['id']}").json()["state"]) != "queued" and s,
                          60, "the worker to claim the job")
        print(f"API {url}, pool_size={args.pool_size}; job {job['id']} is {state}; "
              f"{args.pollers} pollers x {args.requests} GET /api/jobs/{{id}}")
        import psutil

        server_proc, me = psutil.Process(api.proc.pid), psutil.Process()
        cpu0 = (sum(server_proc.cpu_times()[:2]), sum(me.cpu_times()[:2]))
        res = asyncio.run(_load(port, job["id"], args))
        cpu1 = (sum(server_proc.cpu_times()[:2]), sum(me.cpu_times()[:2]))
        lat = res["latencies"]
        n = len(lat)
        errors = res["errors"]
        print(f"requests {n} in {res['wall_s']:.1f} s ({n / res['wall_s']:.0f}/s); "
              f"errors {sum(errors.values())} {dict(errors) or ''}")
        print(f"CPU during the load: API {cpu1[0] - cpu0[0]:.1f} s ({(cpu1[0] - cpu0[0]) / n * 1000:.1f} ms/request), "
              f"these clients {cpu1[1] - cpu0[1]:.1f} s; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        print(f"status latency  p50 {_pct(lat, 0.5) * 1000:8.1f} ms  p99 {_pct(lat, 0.99) * 1000:8.1f} ms  "
              f"max {max(lat) * 1000:8.1f} ms")
        h = res["health"]
        print(f"healthz latency p50 {_pct(h, 0.5) * 1000:8.1f} ms  p99 {_pct(h, 0.99) * 1000:8.1f} ms  "
              f"max {max(h) * 1000:8.1f} ms  ({len(h)} probes, errors {sum(res['health_errors'].values())} "
              f"{dict(res['health_errors']) or ''})")
        with httpx.Client(base_url=url, timeout=10) as c:
            t0 = time.perf_counter()
            r = c.get("/api/readyz")
            elapsed_ms = (time.perf_counter() - t0) * 1000
            final = c.get(f"/api/jobs/{job['id']}").json()["state"]
            print(f"readyz after the load: {r.status_code} in {elapsed_ms:.1f} ms; job state {final}")
        return 0
    except BaseException:
        sys.stderr.write("".join(api.lines[-40:]))
        if worker is not None:
            sys.stderr.write("".join(worker.lines[-40:]))
        raise
    finally:
        if worker is not None:
            worker.stop()
        api.stop()
        if args.keep:
            print(f"data kept in {tmp}")
        else:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)


def _ok(url: str) -> bool:
    try:
        return httpx.get(url, timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def _listening_port(pid: int) -> int:
    import psutil

    try:
        for conn in psutil.Process(pid).net_connections(kind="tcp"):
            if conn.status == psutil.CONN_LISTEN and conn.laddr:
                return int(conn.laddr.port)
    except psutil.Error:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
