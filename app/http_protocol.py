"""uvicorn's HTTP protocol with a problem+json answer for requests it cannot parse.

A request line or header that the HTTP parser refuses (a ``Content-Length: abc``, two different
Content-Lengths, a header without a colon, a bad chunk size) never reaches the application: uvicorn
answers it itself, with a plain-text ``400 Invalid HTTP request received.``. ``problem_protocol()``
returns uvicorn's own protocol class (the one ``http="auto"`` picks) with that one answer replaced by
an RFC 9457 problem document carrying the security headers, so every 400 of the service has the
same shape (docs/api.md, Errors). Everything else, including when the answer is sent and that the
connection is then closed, stays uvicorn's. ``monoshot serve`` passes it as ``uvicorn.run(http=...)``.

The hook (``send_400_response``) is uvicorn's, not a public API: if a uvicorn release renames it,
the subclass changes nothing and the plain-text answer comes back (tests/api/test_hostile_requests.py
notices).
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

#: The problem document of an unparseable request.
BAD_REQUEST_BODY = json.dumps({
    "type": "https://monoshot.invalid/problems/bad-request", "title": "Bad Request", "status": 400,
    "detail": "the HTTP request could not be parsed (request line, headers or framing such as "
              "Content-Length)",
}).encode()


def problem_protocol() -> type[asyncio.Protocol]:
    """uvicorn's automatic HTTP protocol class, answering unparseable requests with problem+json."""
    from uvicorn.protocols.http.auto import AutoHTTPProtocol

    from app.factory import SECURITY_HEADERS

    base: Any = AutoHTTPProtocol
    extra = b"".join(f"{k.lower()}: {v}\r\n".encode("latin-1") for k, v in SECURITY_HEADERS.items())

    class ProblemHTTPProtocol(base):  # type: ignore[misc, valid-type]
        def send_400_response(self, msg: str) -> None:
            transport = getattr(self, "transport", None)
            if transport is None:  # not the uvicorn we know: its own answer
                super().send_400_response(msg)
                return
            state = getattr(self, "server_state", None)
            default = b"".join(name + b": " + value + b"\r\n" for name, value in getattr(state, "default_headers", []))
            transport.write(b"HTTP/1.1 400 Bad Request\r\n" + default
                            + b"content-type: application/problem+json\r\n"
                            + b"content-length: " + str(len(BAD_REQUEST_BODY)).encode() + b"\r\n"
                            + extra + b"connection: close\r\n\r\n" + BAD_REQUEST_BODY)
            transport.close()

    ProblemHTTPProtocol.__name__ = ProblemHTTPProtocol.__qualname__ = f"Problem{base.__name__}"
    return ProblemHTTPProtocol
