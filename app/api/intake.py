"""What a client sends, before a route sees it: body limits, parsing off the event loop, short errors.

The e-stop route runs on the event loop itself, so anything else that holds the loop holds the e-stop.
A 10 MB JSON array once kept it waiting 7 s: the body was read, parsed and validated on the loop and
echoed back whole in the 422. Here:

- `BodyLimit` refuses a body over its limit with 413 before reading it (from Content-Length; a body
  without one is counted as it arrives and refused the moment it passes the limit);
- `OffloadingRoute` (the route class of every router) parses, and for a single body model validates,
  bodies of more than `OFFLOAD_BYTES` in a worker thread; the route then gets the finished value;
- `json_depth` measures a body's nesting before anything parses it recursively: a body nested deeper
  than `MAX_JSON_DEPTH` is a 422 (`too_deep`), never a RecursionError (a 500) in a parser;
- `validation_error` answers 422 with the location, message and a short excerpt of each bad value,
  never the value itself;
- `AccessLog` logs every request at DEBUG (the station log at INFO says what happened, not who asked).
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import reprlib
import time
import weakref
from collections.abc import Awaitable, Callable, Coroutine, Iterable
from typing import Any

import anyio
import msgspec
import numpy as np
from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from pydantic import BaseModel
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.settings import OFFLOAD_BYTES

log = logging.getLogger(__name__)
access_log = logging.getLogger("app.access")

REFUSAL_LOG_S = 10.0  # at most one log line per this many seconds about refused bodies
EXCERPT_CHARS = 60  # enough to recognise the value, never enough to echo a flood back
MAX_JSON_DEPTH = 64  # no body of the API nests deeper than 4; json.loads fails past about 1 000

_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')  # a JSON string, escapes included (linear)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 2, 8, 8, 4
_REPR.maxstring = _REPR.maxother = EXCERPT_CHARS


def json_depth(body: bytes) -> int:
    """How deep a JSON text nests its arrays and objects, without parsing it (no recursion, C speed).

    Strings are cut out first (a bracket inside one is text), then the brackets left are counted with
    a running sum. Malformed text gets a number too; the parser then says what is wrong with it."""
    brackets = _JSON_STRING.sub(b"", body).translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, np.uint8)
    return int(np.cumsum(np.where((codes == 0x5B) | (codes == 0x7B), 1, -1)).max())


def too_deep(body: bytes) -> JSONResponse | None:
    """The 422 of a body nested past `MAX_JSON_DEPTH`, None for any other."""
    depth = json_depth(body)
    if depth <= MAX_JSON_DEPTH:
        return None
    return JSONResponse({"detail": [{"type": "too_deep", "loc": ["body"],
                                     "msg": f"JSON nested {depth} levels deep; at most {MAX_JSON_DEPTH} are read"}]},
                        status_code=422)


def excerpt(value: Any, *, limit: int = EXCERPT_CHARS) -> str:
    """A short, printable stand-in for a client's value, at most `limit` characters.

    reprlib stops at a few items and a few levels, so the cost is that of the excerpt, never of the
    value (a full repr of a large array costs as much as the array); a large container says its size."""
    text = _REPR.repr(value)
    if isinstance(value, list | tuple | dict) and len(value) > 8:
        text = f"{type(value).__name__} of {len(value)} items: {text}"
    return text if len(text) <= limit else text[: limit - 1] + "…"


def short_errors(errors: Iterable[dict[str, Any]], *, keep: int = 10) -> list[dict[str, Any]]:
    """Validation errors with `input` replaced by an excerpt; at most `keep` of them and a count."""
    out: list[dict[str, Any]] = []
    n = 0
    for err in errors:
        n += 1
        if len(out) >= keep:
            continue
        item: dict[str, Any] = {"type": err.get("type"), "loc": list(err.get("loc", ())), "msg": err.get("msg")}
        if "input" in err and err["input"] != {}:
            item["input_excerpt"] = excerpt(err["input"])
        ctx = err.get("ctx")
        if ctx:
            item["ctx"] = {str(k): excerpt(v) if not isinstance(v, int | float) else v for k, v in ctx.items()}
        out.append(item)
    if n > keep:
        out.append({"type": "more", "loc": [], "msg": f"{n - keep} more errors not shown"})
    return out


async def validation_error(request: Request, exc: Exception) -> JSONResponse:
    """422 for a body, query or path value that does not fit, naming the field, never echoing the value."""
    errors = exc.errors() if isinstance(exc, RequestValidationError) else []
    return JSONResponse({"detail": short_errors(errors)}, status_code=422)


class BodyLimit:
    """Pure ASGI middleware: 413 for a request body over the limit of its route, before reading it."""

    def __init__(self, app: ASGIApp, *, max_bytes: int, larger: dict[str, int] | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        # path pattern -> a larger limit, for the routes whose bodies are big by nature
        self.larger = [(re.compile(p), n) for p, n in (larger or {}).items()]
        self.refused = 0
        self._logged_at = -REFUSAL_LOG_S

    def limit_for(self, scope: Scope) -> int:
        path = scope.get("path", "")
        for pattern, n in self.larger:
            if pattern.fullmatch(path):
                return n
        return self.max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.limit_for(scope)
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            await self._refuse(scope, send, declared, limit)
            return
        seen = 0
        started = False

        async def counted_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise _TooLarge(seen)
            return message

        async def watched_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted_receive, watched_send)
        except _TooLarge as exc:
            if started:
                raise
            await self._refuse(scope, send, exc.seen, limit, streamed=True)

    async def _refuse(self, scope: Scope, send: Send, size: int, limit: int, *, streamed: bool = False) -> None:
        what = f"more than {size} bytes so far" if streamed else f"{size} bytes"
        self.refused += 1
        now = time.monotonic()
        if now - self._logged_at >= REFUSAL_LOG_S:  # a flood is one line per interval, not one per request
            log.warning("refused a request body of %s to %s %s (limit %d bytes; %d refused so far)", what,
                        scope.get("method"), scope.get("path"), limit, self.refused)
            self._logged_at = now
        body = json.dumps({"detail": f"request body of {what} is over this route's limit of {limit} bytes "
                                     "(STATION_MAX_BODY_BYTES)"}).encode()
        # close the connection: the rest of the body is never read, so the stream cannot be reused
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    def __init__(self, seen: int) -> None:
        super().__init__(seen)
        self.seen = seen


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


class AccessLog:
    """Pure ASGI middleware: one DEBUG line per request (method, path, status, duration)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not access_log.isEnabledFor(logging.DEBUG):
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 0

        async def watched_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, watched_send)
        finally:
            access_log.debug("%s %s -> %s in %.1f ms", scope.get("method"), scope.get("path"), status or "-",
                             (time.perf_counter() - t0) * 1e3)


Handler = Callable[[Request], Awaitable[Any]]


class OffloadingRoute(APIRoute):
    """An APIRoute that parses (and validates) JSON bodies over `OFFLOAD_BYTES` in a worker thread.

    FastAPI parses and validates a body on the event loop. Here a large one is parsed in a thread; a
    single body model is validated there too, and the route's own handler then gets the finished value
    (a validated model passes FastAPI's check again without being walked). Every router of the app uses
    this class (`RecordErrorRoute` derives from it)."""

    # Called with every parsed large body in the worker thread (a subclass refuses values no record can
    # keep there, so a large body is never walked on the event loop).
    value_check: Callable[[Any], None] | None = None

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        return _offloading(self, super().get_route_handler(), OFFLOAD_BYTES)


def _offloading(route: OffloadingRoute, handler: Handler, threshold: int) -> Any:
    field = route.body_field
    # one body model, not embedded: the body *is* the model, so it can be validated whole in the thread
    single = len(route.dependant.body_params) == 1 and not getattr(route, "_embed_body_fields", True)

    # a body that is one model must be a JSON object: anything else is refused at its first byte,
    # before a large array is built only to be thrown away (the issue's `[1,1,…]` flood)
    body_type = getattr(getattr(field, "field_info", None), "annotation", None)
    must_be_object = single and isinstance(body_type, type) and issubclass(body_type, BaseModel)

    def parse(body: bytes) -> tuple[Any, list[dict[str, Any]] | None]:
        if json_depth(body) > MAX_JSON_DEPTH:
            return None, [{"type": "too_deep", "loc": ("body",),
                           "msg": f"JSON nested deeper than {MAX_JSON_DEPTH} levels"}]
        if must_be_object:
            try:
                value = msgspec.json.decode(body, type=dict)
            except msgspec.ValidationError:
                return None, [{"type": "model_attributes_type", "loc": ("body",),
                               "msg": "Input should be a valid dictionary or object to extract fields from",
                               "input": body[:EXCERPT_CHARS].decode("utf-8", "replace")}]
        else:
            value = msgspec.json.decode(body)  # the same values as json.loads, in a third of its GIL time
        if route.value_check is not None:
            route.value_check(value)
        if single and field is not None:
            validated, errors = field.validate(value, {}, loc=("body",))
            if errors:
                return None, list(errors)
            return validated, None
        return value, None

    async def run(request: Request) -> Any:
        if field is None or not is_json(request.headers.get("content-type")):
            return await handler(request)
        try:
            body = await request.body()
        except ClientDisconnect:
            return await handler(request)
        if len(body) < threshold:
            return await handler(request)
        try:
            value, errors = await anyio.to_thread.run_sync(parse, body, limiter=_parse_limiter())
        except msgspec.DecodeError as exc:  # its message names the byte, never quotes the input
            return JSONResponse({"detail": [{"type": "json_invalid", "loc": ["body"],
                                             "msg": f"JSON decode error: {str(exc)[:200]}"}]},
                                status_code=422)
        if errors is not None:
            return JSONResponse({"detail": short_errors(errors)}, status_code=422)
        request._json = value  # what FastAPI's `await request.json()` returns: parsed once, off the loop
        return await handler(request)

    return run


_limiters: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, anyio.CapacityLimiter] = (
    weakref.WeakKeyDictionary())


def _parse_limiter() -> anyio.CapacityLimiter:
    """One large parse at a time per event loop.

    A parse holds the GIL throughout (json.loads about 20 ms for a 1 MiB array of ones, msgspec 7), so three
    parses side by side keep the loop, and the e-stop, waiting for all three; one at a time, it waits
    for one at most and the flood queues behind itself."""
    loop = asyncio.get_running_loop()
    limiter = _limiters.get(loop)
    if limiter is None:
        limiter = _limiters[loop] = anyio.CapacityLimiter(1)
    return limiter


def is_json(content_type: str | None) -> bool:
    if not content_type:
        return True  # FastAPI reads a body without a content type as JSON
    main = content_type.split(";", 1)[0].strip().lower()
    return main == "application/json" or (main.startswith("application/") and main.endswith("+json"))
