"""The station's outer gate, before any route: allowed Host names, same-origin browsers, CSRF.

Why a middleware: these checks do not depend on the route and must hold for every request, including
websockets (which CSRF tokens cannot protect: a browser lets any page open a websocket to the station, so
its Origin must be the station's own) and requests that never reach a route.

- Host: only the names in ``Settings.allowed_hosts`` (400 otherwise), against DNS rebinding.
- Origin: a browser's state-changing request or websocket from another origin is refused (403 / close
  1008). Scripts send no Origin and authenticate with a Bearer token.
- CSRF: starlette-csrf's double-submit cookie on every state-changing request that carries the session
  cookie (the pages send the ``x-csrftoken`` header); the sign-in forms are exempt (no session yet) and
  covered by the Origin check.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import urlsplit

from fastapi import HTTPException
from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.responses import JSONResponse, PlainTextResponse
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocketClose
from starlette_csrf import CSRFMiddleware

from app.auth.accounts import SCREEN_COOKIE, SESSION_COOKIE
from app.auth.deps import authorize

log = logging.getLogger(__name__)

# Routes FastAPI adds itself (the API documentation): no router dependency reaches them, so they are
# checked against the table here.
FRAMEWORK_ROUTES = frozenset({"/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS", "TRACE"})
CSRF_COOKIE = "station_csrf"
CSRF_HEADER = "x-csrftoken"


def host_name(host: str) -> str:
    """The name of a Host header value, without its port ("[::1]:8000" -> "[::1]")."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[: host.find("]") + 1] if "]" in host else host
    return host.rsplit(":", 1)[0] if ":" in host else host


def same_origin(origin: str, host: str) -> bool:
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.strip().lower()


class Guard:
    """ASGI middleware: Host allow-list, Origin check, then starlette-csrf for HTTP."""

    def __init__(self, app: ASGIApp, *, hosts: frozenset[str], secret: str) -> None:
        self.app = app
        self.hosts = hosts
        # two of starlette-csrf's middleware, one setting its cookie `Secure`: a request that came over
        # https (itself, or behind a proxy's X-Forwarded-Proto that uvicorn trusts) gets that one, as the
        # session cookie does; the same secret signs both, so a token of either is good for the other
        self.csrf, self.csrf_https = (CSRFMiddleware(
            app, secret, sensitive_cookies={SESSION_COOKIE, SCREEN_COOKIE}, cookie_name=CSRF_COOKIE,
            header_name=CSRF_HEADER, cookie_samesite="strict", cookie_secure=secure,
            exempt_urls=[re.compile(r"^/login$"), re.compile(r"^/auth/first$")]) for secure in (False, True))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        origin = headers.get("origin")
        if host_name(host) not in self.hosts:
            log.warning("refused Host %r (allowed: %s)", host, ", ".join(sorted(self.hosts)))
            await self._refuse(scope, receive, send, 400, f"Host {host!r} is not allowed here; the station "
                               "answers to " + ", ".join(sorted(self.hosts)) + " (STATION_ALLOWED_HOSTS)")
            return
        if scope["type"] == "websocket":
            if origin is not None and not same_origin(origin, host):
                log.warning("refused a websocket to %s from origin %r", scope.get("path"), origin)
                await WebSocketClose(code=1008, reason="cross-origin websocket refused")(scope, receive, send)
                return
            await self.app(scope, receive, send)
            return
        if scope["method"] not in SAFE_METHODS and origin is not None and not same_origin(origin, host):
            log.warning("refused %s %s from origin %r", scope["method"], scope.get("path"), origin)
            await self._refuse(scope, receive, send, 403, f"cross-origin request refused: Origin {origin!r} "
                               "is not this station")
            return
        if scope.get("path") in FRAMEWORK_ROUTES:
            try:
                await authorize(Request(scope, receive))
            except HTTPException as exc:
                await JSONResponse({"detail": exc.detail}, status_code=exc.status_code,
                                   headers=exc.headers)(scope, receive, send)
                return
        await (self.csrf_https if scope.get("scheme") == "https" else self.csrf)(scope, receive, send)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, code: int, message: str) -> None:
        if scope["type"] == "websocket":
            await WebSocketClose(code=1008, reason=message[:120])(scope, receive, send)
        else:
            await PlainTextResponse(message, status_code=code)(scope, receive, send)
