"""Service settings: one ``Settings`` object read once from the environment (prefix ``MONOSHOT_``).

Every process (API, worker, CLI) builds a ``Settings`` once and injects it; nothing else reads the
environment. See docs/api.md for the table of variables.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

GIB = 1024**3
#: The models shipped with the engine (worker/models: release_net.onnx, the converted BlazePose).
SHIPPED_MODELS_DIR = Path(__file__).resolve().parents[1] / "worker" / "models"


class Settings(BaseSettings):
    """All service settings. Environment variables are ``MONOSHOT_<FIELD>`` (case-insensitive).

    Attributes:
        data_dir: root of everything the service writes (database, videos, caches, temp uploads).
        database_url: SQLAlchemy URL; default ``sqlite:///{data_dir}/monoshot.db``.
        api_token: bearer token for every ``/api`` route but the health checks; ``None`` = open
            (the default bind is 127.0.0.1). An empty string is refused (a typo must not open the API).
        max_upload_bytes: upload size limit in bytes (default 4 GiB).
        host, port: where ``monoshot serve`` binds (default 127.0.0.1:8000).
        lease_seconds: job lease length; heartbeat_seconds: heartbeat period (default lease/3).
        max_attempts: attempts before a job is ``dead``.
        job_time_limit_s: wall-clock limit of one engine run (child process).
        backoff_base_s, backoff_max_s: retry back-off ``min(max, base * 2**(attempt-1))`` plus jitter.
        worker_poll_s: idle poll period of the worker; worker_shutdown_grace_s: SIGTERM grace.
        sqlite_busy_timeout_ms: SQLite busy timeout per connection.
        enable_fault_injection: honour ``options._fault`` in jobs (tests only).
        max_video_width, max_video_height: largest frame accepted (pixels).
        max_duration_s: longest video accepted (seconds); max_fps: highest frame rate accepted.
        models_dir: the folder of model files API clients may name in job options (``ball_model``,
            ``pose_model``, ``release_model``); default ``{data_dir}/models``. The project's shipped
            ``worker/models`` folder is always allowed too (``model_dirs``).
        db_pool_size, db_max_overflow: the API's database connections (SQLAlchemy QueuePool); the
            API runs at most ``db_pool_size + db_max_overflow`` database units of work at once, so a
            request never waits in the pool while holding a thread (docs/reliability.md, L1).
        db_pool_timeout_s: how long a unit of work may wait for a connection before 503.
        readyz_timeout_s: ``/api/readyz`` answers 503 when its checks take longer than this.
        allowed_hosts: comma-separated host names (no port) accepted in the ``Host`` header besides
            ``localhost``, ``127.0.0.1``, ``[::1]``, the bind ``host`` and the address a request
            arrived on (docs/deploy.md); ``*`` accepts any (behind a proxy that checks it).
        allowed_origins: comma-separated origins (``https://coach.example``) whose pages may send
            POST/PUT/PATCH/DELETE besides the service's own origin.
    """

    model_config = SettingsConfigDict(env_prefix="MONOSHOT_", extra="ignore")

    data_dir: Path = Path("./data")
    database_url: str = ""
    api_token: str | None = None
    max_upload_bytes: int = Field(default=4 * GIB, gt=0)
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    lease_seconds: float = Field(default=60.0, gt=0)
    heartbeat_seconds: float = Field(default=0.0, ge=0)
    max_attempts: int = Field(default=3, ge=1)
    job_time_limit_s: float = Field(default=900.0, gt=0)
    backoff_base_s: float = Field(default=2.0, ge=0)
    backoff_max_s: float = Field(default=300.0, ge=0)
    worker_poll_s: float = Field(default=0.5, gt=0)
    worker_shutdown_grace_s: float = Field(default=20.0, ge=0)
    sqlite_busy_timeout_ms: int = Field(default=5000, ge=0)
    enable_fault_injection: bool = False
    max_video_width: int = Field(default=4096, gt=0)
    max_video_height: int = Field(default=4096, gt=0)
    max_duration_s: float = Field(default=1800.0, gt=0)
    max_fps: float = Field(default=1000.0, gt=0)
    models_dir: Path | None = None
    db_pool_size: int = Field(default=5, ge=1)
    db_max_overflow: int = Field(default=10, ge=0)
    db_pool_timeout_s: float = Field(default=10.0, gt=0)
    readyz_timeout_s: float = Field(default=2.0, gt=0)
    allowed_hosts: str = ""
    allowed_origins: str = ""

    @field_validator("api_token")
    @classmethod
    def _token_not_empty(cls, value: str | None) -> str | None:
        # An empty or blank token is almost always a broken deployment template; refuse to start
        # rather than silently serving an open API.
        if value is not None and not value.strip():
            raise ValueError("MONOSHOT_API_TOKEN is set but empty; unset it or give a real token")
        return value

    @model_validator(mode="after")
    def _derived(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir}/monoshot.db"
        if self.models_dir is None:
            self.models_dir = self.data_dir / "models"
        if self.heartbeat_seconds <= 0:
            self.heartbeat_seconds = self.lease_seconds / 3.0
        return self

    # Paths under data_dir: storage.py is the only other place that builds paths.
    @property
    def videos_dir(self) -> Path:
        """Stored uploads (server-chosen names)."""
        return self.data_dir / "videos"

    @property
    def tmp_dir(self) -> Path:
        """Partial uploads; on the same filesystem as ``videos_dir`` so the final rename is atomic."""
        return self.data_dir / "tmp"

    @property
    def cache_dir(self) -> Path:
        """Derived files (frame JPEGs) that may be deleted at any time."""
        return self.data_dir / "cache"

    @property
    def model_dirs(self) -> tuple[Path, ...]:
        """Where a job's model options may point: ``models_dir`` and the shipped ``worker/models``."""
        assert self.models_dir is not None  # set by _derived
        return (self.models_dir, SHIPPED_MODELS_DIR)

    @property
    def is_sqlite(self) -> bool:
        return self.database_url.startswith("sqlite")

    @property
    def db_max_connections(self) -> int:
        """The API's database connections at most (pool size plus overflow)."""
        return self.db_pool_size + self.db_max_overflow

    @property
    def host_allowlist(self) -> frozenset[str]:
        """Host names (lower case, IPv6 without brackets, no port) a request's ``Host`` may name; ``*`` = any."""
        names = {"localhost", "127.0.0.1", "::1", self.host}
        names.update(h for h in self.allowed_hosts.split(","))
        return frozenset(n.strip().lower().strip("[]").rstrip(".") for n in names if n.strip())

    @property
    def origin_allowlist(self) -> frozenset[str]:
        """Origins (``scheme://host[:port]``, lower case) allowed to send state-changing requests."""
        return frozenset(o.strip().lower().rstrip("/") for o in self.allowed_origins.split(",") if o.strip())


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read from the environment once."""
    return Settings()


class SettingsError(ValueError):
    """The environment holds an invalid MONOSHOT_* value (one readable line, no secrets)."""


def load_settings(**overrides: object) -> Settings:
    """``Settings()`` from the environment with a one-line error instead of a validation dump.

    Raises:
        SettingsError: naming the variable(s) and what is wrong (never their values).
    """
    from pydantic import ValidationError

    try:
        return Settings(**overrides)  # type: ignore[arg-type]
    except ValidationError as exc:
        parts = []
        for err in exc.errors():
            loc = "_".join(str(p) for p in err.get("loc", ()) if p) or "settings"
            msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
            parts.append(f"MONOSHOT_{loc.upper()}: {msg}")
        raise SettingsError("; ".join(parts)) from None
