"""Request checks in front of the editor's routes (an ASGI middleware).

The server has no authentication and listens on localhost, so the threats are other web pages the
user visits (cross-site requests, DNS rebinding) and oversized bodies:

* **Host**: every request's ``Host`` header must name one of ``allowed_hosts`` (any port); anything
  else is answered 400. A DNS-rebinding page reaches the server under its own host name and is
  refused.
* **Origin**: a state-changing request (any method but GET / HEAD / OPTIONS) with an ``Origin``
  header must come from the page's own origin (``Origin`` equal to ``http(s)://<Host>``); a foreign
  or ``null`` origin, or ``Sec-Fetch-Site: cross-site``, is answered 403.
* **JSON only**: a state-changing request must declare ``Content-Type: application/json`` (415
  otherwise). A cross-site form or ``text/plain`` fetch cannot set that type without a CORS
  preflight, which this server never grants.
* **Content-Security-Policy** on every response: scripts only from the server itself, no inline
  script or event handlers, no plugins, no framing -- so even scene data that reached the page as
  HTML could not run script (the pages also only ever insert scene data as text).
* **Body size**: a declared ``Content-Length`` over ``max_body_bytes`` is answered 413 before the
  body is read; a streamed (chunked) body is counted while it arrives and refused with 413 as soon
  as it passes the limit, so no more than the limit is ever buffered.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Iterable
from typing import Any
from urllib.parse import urlsplit

from starlette.exceptions import HTTPException

Scope = dict[str, Any]
Message = dict[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]

#: Methods that only read.
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: The policy sent with every response (see the module docstring).
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; media-src 'self' blob:; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
_SECURITY_HEADERS = [
    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
]
#: Host names a localhost server answers to by default.
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


def host_name(host: str) -> str:
    """The host part of a ``Host`` header value (``[::1]:8000`` -> ``::1``), lower case."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


async def _reply(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *_SECURITY_HEADERS,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class RequestGuard:
    """ASGI middleware applying the checks of this module.

    Args:
        app: the wrapped ASGI application.
        allowed_hosts: host names (no port) the ``Host`` header may name.
        max_body_bytes: largest request body, bytes.
    """

    def __init__(self, app: Any, allowed_hosts: Iterable[str], max_body_bytes: int) -> None:
        self.app = app
        self.allowed = frozenset(h.strip("[]").lower() for h in allowed_hosts)
        self.max_body_bytes = int(max_body_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers: dict[str, str] = {}
        for key, value in scope.get("headers", []):
            name = key.decode("latin-1").lower()
            if name in headers and name in ("host", "origin", "content-type", "content-length"):
                await _reply(send, 400, f"header {name}: given twice")
                return
            headers[name] = value.decode("latin-1")
        host = headers.get("host", "")
        if host_name(host) not in self.allowed:
            await _reply(
                send,
                400,
                f"header host: {host[:80]!r} is not a host this server answers to "
                f"(allowed: {', '.join(sorted(self.allowed))}; see prosim serve --allow-host)",
            )
            return
        if scope.get("method", "GET") not in SAFE_METHODS:
            origin = headers.get("origin")
            if origin is not None:
                parts = urlsplit(origin.strip().lower())
                if parts.scheme not in ("http", "https") or parts.netloc != host.strip().lower():
                    await _reply(
                        send,
                        403,
                        f"header origin: {origin[:80]!r} is not this server's origin; "
                        "cross-site requests are refused",
                    )
                    return
            if headers.get("sec-fetch-site", "").lower() == "cross-site":
                await _reply(send, 403, "header sec-fetch-site: cross-site requests are refused")
                return
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                await _reply(send, 415, f"header content-type: {ctype[:60]!r}; expected application/json")
                return
        length = headers.get("content-length")
        if length is not None and (not length.strip().isdigit() or int(length) > self.max_body_bytes):
            await _reply(
                send, 413, f"header content-length: {length[:30]!r}; the limit is {self.max_body_bytes} bytes"
            )
            return
        received = 0
        limit = self.max_body_bytes

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message.get("type") == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise HTTPException(413, f"request body exceeds the limit of {limit} bytes")
            return message

        async def secured_send(message: Message) -> None:
            if message.get("type") == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *_SECURITY_HEADERS]}
            await send(message)

        await self.app(scope, limited_receive, secured_send)
