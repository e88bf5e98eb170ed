"""Who may talk to the console: an ASGI middleware in front of every HTTP request and
WebSocket.

- Loopback bind, no token: the Host header must name this loopback port (a page on
  another site that resolves its name to 127.0.0.1, "DNS rebinding", is refused).
- A token (required for any other bind, optional on loopback): given as ``?token=``,
  the ``ehss_console_token`` cookie (set on the first page load, SameSite=Strict), or
  ``Authorization: Bearer``. Compared in constant time.
- WebSocket: a browser's Origin must be this very host (browsers let any site open a
  WebSocket to 127.0.0.1; the Origin header is how the server tells).
"""

from __future__ import annotations

import secrets
from collections.abc import Awaitable, Callable, MutableMapping
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

COOKIE = "ehss_console_token"


class Guard:
    def __init__(self, app: ASGIApp, token: str | None, allowed_hosts: set[str] | None
                 ) -> None:
        self.app = app
        self.token = token
        self.allowed_hosts = allowed_hosts  # None: any Host (token-protected binds)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        why = self._refuse(scope, headers, host)
        if why is not None:
            await _deny(scope, send, why)
            return
        query_token = parse_qs(scope.get("query_string", b"").decode()).get("token", [None])[0]
        if scope["type"] == "http" and self.token and query_token:
            await self.app(scope, receive, _with_cookie(send, self.token))
            return
        await self.app(scope, receive, send)

    def _refuse(self, scope: Scope, headers: dict[str, str], host: str) -> str | None:
        if self.allowed_hosts is not None and host not in self.allowed_hosts:
            return f"Host {host!r} is not this console (allowed: {sorted(self.allowed_hosts)})"
        if scope["type"] == "websocket":
            origin = headers.get("origin")
            if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
                return f"WebSocket from origin {origin!r} refused: only pages of {host}"
        if self.token is None:
            return None
        given = parse_qs(scope.get("query_string", b"").decode()).get("token", [None])[0]
        if given is None and "cookie" in headers:
            c: SimpleCookie = SimpleCookie()
            c.load(headers["cookie"])
            if COOKIE in c:
                given = c[COOKIE].value
        auth = headers.get("authorization", "")
        if given is None and auth.lower().startswith("bearer "):
            given = auth[7:].strip()
        if given is None:
            return "this console needs its token (printed when it started): open the URL " \
                   "with ?token=..."
        if not secrets.compare_digest(given.encode(), self.token.encode()):
            return "wrong token"
        return None


def _with_cookie(send: Send, token: str) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            cookie = f"{COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict"
            message["headers"] = [*message.get("headers", []),
                                  (b"set-cookie", cookie.encode())]
        await send(message)
    return wrapped


async def _deny(scope: Scope, send: Send, why: str) -> None:
    body = why.encode()
    if scope["type"] == "websocket":
        if "websocket.http.response" not in scope.get("extensions", {}):
            await send({"type": "websocket.close", "code": 1008, "reason": why[:120]})
            return
        # refuse the handshake with an HTTP 403 and the reason (ASGI denial response)
        await send({"type": "websocket.http.response.start", "status": 403,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8")]})
        await send({"type": "websocket.http.response.body", "body": body})
        return
    await send({"type": "http.response.start", "status": 403 if "Host" in why else 401,
                "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})
