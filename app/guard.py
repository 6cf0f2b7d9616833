"""Host and Origin checks for every request (docs/deploy.md; docs/reliability.md, S5 and S6).

With no token configured (the default: bound to 127.0.0.1) the API is open to every process of the
machine, and so, through the browser, to every web page the user opens. Two browser attacks reach
it, and this middleware refuses both before any route runs:

- **DNS rebinding** (a page of ``rebind.example`` whose name then resolves to 127.0.0.1 reads the API
  as its own origin): the ``Host`` header names the attacker's domain. Only the names of
  ``Settings.host_allowlist`` (loopback names, the bind host, ``MONOSHOT_ALLOWED_HOSTS``) and the
  literal address the connection arrived on (``scope["server"]``, set from the socket, never from a
  header: a page served from that address is this service) are accepted; anything else is a 421
  problem. The health checks are exempt (an orchestrator probes them by the pod's address).
- **Cross-site requests** (a form or ``fetch`` on any site POSTing to 127.0.0.1:8000; the browser
  sends it even though the page cannot read the answer): a POST/PUT/PATCH/DELETE whose
  ``Sec-Fetch-Site`` is not ``same-origin`` (or ``none``: typed by the user), or, from a browser
  that sends no ``Sec-Fetch-Site``, whose ``Origin`` is not this service's own, is a 403 problem,
  unless its ``Origin`` is in ``MONOSHOT_ALLOWED_ORIGINS``. A request with neither header is not
  from a browser (curl, scripts, the worker) and passes: every browser in use sends one of them
  with a cross-origin POST.

The pages are same-origin, so they pass. Pure ASGI (no BaseHTTPMiddleware): bodies stream through.
"""

from __future__ import annotations

import ipaddress
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from app.config import Settings
from app.errors import problem

#: Methods that change state: the Origin check applies to them.
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: Paths an orchestrator probes by address (no Host check; they change nothing and reveal little).
HEALTH_PATHS = frozenset({"/api/healthz", "/api/readyz"})


def host_name(value: str) -> str | None:
    """The host of a ``Host`` header (lower case, no port, IPv6 without brackets, no trailing dot);
    ``None`` when it is malformed."""
    value = value.strip().lower()
    if not value or any(c in value for c in "/\\@ \t?#"):
        return None
    if value.startswith("["):
        end = value.find("]")
        if end < 0 or (value[end + 1:] and not value[end + 1:].startswith(":")):
            return None
        name, port = value[1:end], value[end + 2:]
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
    else:
        name, _, port = value.partition(":")
        if ":" in port:
            return None
    if port and not port.isdigit():
        return None
    return name.rstrip(".") or None


def origin_netloc(origin: str) -> str | None:
    """``host[:port]`` of an ``Origin`` header (lower case), ``None`` for ``null`` or a malformed one."""
    try:
        parts = urlsplit(origin.strip().lower())
    except ValueError:
        return None
    if parts.scheme not in ("http", "https") or not parts.netloc or parts.path not in ("", "/"):
        return None
    return parts.netloc


class HostOriginGuard:
    """Refuses unknown ``Host`` headers (421) and cross-origin state-changing requests (403)."""

    def __init__(self, app: ASGIApp, *, settings: Settings) -> None:
        self.app = app
        self.hosts = settings.host_allowlist
        self.origins = settings.origin_allowlist
        self.any_host = "*" in self.hosts

    def host_ok(self, scope: Scope, name: str) -> bool:
        if self.any_host or name in self.hosts:
            return True
        server = scope.get("server")
        # The literal address this connection was accepted on (from the socket).
        return server is not None and str(server[0]).lower().strip("[]") == name

    def origin_ok(self, headers: dict[bytes, bytes], host: str) -> bool:
        origin = headers.get(b"origin", b"").decode("latin-1")
        if origin and origin.strip().lower().rstrip("/") in self.origins:
            return True
        site = headers.get(b"sec-fetch-site")
        if site is not None:
            return site.strip().lower() in (b"same-origin", b"none")
        if not origin:
            return True  # not a browser
        netloc = origin_netloc(origin)
        return netloc is not None and netloc == host.strip().lower()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":  # lifespan; the app has no websocket route
            await self.app(scope, receive, send)
            return
        headers: dict[bytes, bytes] = {}
        for key, value in scope.get("headers", []):
            headers.setdefault(key, value)
        raw_host = headers.get(b"host", b"").decode("latin-1")
        if scope.get("path") not in HEALTH_PATHS and raw_host:
            name = host_name(raw_host)
            if name is None or not self.host_ok(scope, name):
                shown = raw_host if len(raw_host) <= 100 else raw_host[:97] + "..."
                response = problem(421, f"this service does not answer for the host {shown!r}; add it to "
                                        "MONOSHOT_ALLOWED_HOSTS if it is yours (docs/deploy.md)",
                                   slug="unknown-host")
                await response(scope, receive, send)
                return
        method = str(scope.get("method", "GET")).upper()
        if method in UNSAFE_METHODS and not self.origin_ok(headers, raw_host):
            response = problem(403, "cross-origin request refused: this service accepts changes only from "
                                    "its own pages (or an origin in MONOSHOT_ALLOWED_ORIGINS)",
                               slug="cross-origin")
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)
