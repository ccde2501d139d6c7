"""The question every route asks: who is this, and may they do this route's action?

``authorize`` is the dependency each router carries (``dependencies=[Authorized]``): it reads the route the
request matched, looks its action up in the one table (``app.auth.rights``) and answers 401 when nobody is
signed in, 403 with a message when the role may not, and lets the request through otherwise. Who it is
comes from ``Authorization: Bearer <token>`` (scripts) or the signed session cookie (pages); the actor is
kept on the request for the audit's "who" (``actor_name``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from typing import Annotated
from urllib.parse import quote

import anyio
from fastapi import Depends, HTTPException, WebSocketException, status
from starlette.requests import HTTPConnection

from app.auth import accounts
from app.auth.accounts import SCREEN_COOKIE, SESSION_COOKIE, Actor, Sessions
from app.auth.rights import ACTION_WORDS, BODY_ACTIONS, Action, action_of, in_scope, may
from app.settings import OFFLOAD_BYTES

log = logging.getLogger(__name__)

_ACTOR_KEY = "station.actor"
_AUTHORIZED_KEY = "station.authorized"
_UNSET = object()


def _deny(conn: HTTPConnection, code: int, message: str, headers: dict[str, str] | None = None) -> Exception:
    if conn.scope["type"] == "websocket":
        return WebSocketException(code=status.WS_1008_POLICY_VIOLATION, reason=message[:120])
    return HTTPException(code, message, headers=headers)


def identify(conn: HTTPConnection) -> Actor | None:
    """The signed-in account of this request (token first, then the session cookie, then a screen pass's
    cookie), or None."""
    cached = conn.scope.get(_ACTOR_KEY, _UNSET)
    if cached is not _UNSET:
        return cached
    factory = getattr(conn.app.state, "sessionmaker", None)
    actor: Actor | None = None
    auth = conn.headers.get("authorization", "")
    if factory is not None and auth:
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise _deny(conn, 401, "the Authorization header must be 'Bearer <token>' "
                        "(a token from `python -m app users token NAME`)")
        with factory() as db:
            actor = accounts.actor_of_token(db, token)
        if actor is None:
            raise _deny(conn, 401, "this API token is unknown, revoked, or its account is disabled")
        _note_use(conn, token)
    elif factory is not None and SESSION_COOKIE in conn.cookies:
        sessions: Sessions | None = getattr(conn.app.state, "sessions", None)
        key = sessions.loads(conn.cookies[SESSION_COOKIE]) if sessions else None
        if key is not None:
            with factory() as db:
                actor = accounts.actor_of_session(db, key)
    if actor is None and factory is not None and not auth and SCREEN_COOKIE in conn.cookies:
        sessions = getattr(conn.app.state, "sessions", None)
        key = sessions.loads(conn.cookies[SCREEN_COOKIE]) if sessions else None
        if key is not None:
            with factory() as db:
                actor = accounts.actor_of_screen(db, key)
    conn.scope[_ACTOR_KEY] = actor
    return actor


_noted: dict[str, float] = {}  # token -> when its use was last handed to the recorder (monotonic s)


def _note_use(conn: HTTPConnection, token: str) -> None:
    """Hand the token's last use to the recorder's thread (at most once a minute per token): a request
    never writes for it, so a database another program holds locked still answers reads."""
    recorder = getattr(conn.app.state, "recorder", None)
    now = time.monotonic()
    if recorder is None or now - _noted.get(token, -1e9) < accounts.TOKEN_USE_RESOLUTION.total_seconds():
        return
    _noted[token] = now
    with contextlib.suppress(RuntimeError):  # a recorder not running (yet): the use goes unnoted
        recorder.submit(lambda session: accounts.note_token_use(session, token))


async def authorize(conn: HTTPConnection) -> Actor | None:
    """Refuse the request unless the signed-in role may do the action of the route it matched.

    Asked twice for one request (the route class first, before the body is read; then the router's
    dependency), it answers once."""
    done = conn.scope.get(_AUTHORIZED_KEY, _UNSET)
    if done is not _UNSET:
        return done
    actor = await _authorize(conn)
    conn.scope[_AUTHORIZED_KEY] = actor
    return actor


async def _authorize(conn: HTTPConnection) -> Actor | None:
    route = conn.scope.get("route")
    path = getattr(route, "path", conn.url.path)
    method = "WS" if conn.scope["type"] == "websocket" else conn.scope["method"]
    action = action_of(method, path)
    if action is None:
        log.error("route %s %s is not in the table of rights: refused", method, path)
        raise _deny(conn, 403, f"no right is defined for {method} {path}: it is refused to everyone")
    actor = identify(conn)
    if action == "public":
        return actor
    if actor is None:
        if method == "GET" and "text/html" in conn.headers.get("accept", ""):  # a browser: sign in, come back
            target = conn.url.path + (f"?{conn.url.query}" if conn.url.query else "")
            raise HTTPException(status.HTTP_303_SEE_OTHER, "sign in first",
                                headers={"Location": f"/login?next={quote(target, safe='')}"})
        raise _deny(conn, 401, "sign in first: a session cookie from /login, or 'Authorization: Bearer "
                    "<token>' from `python -m app users token NAME`", {"WWW-Authenticate": "Bearer"})
    refine = BODY_ACTIONS.get((method, path))
    if refine is not None and hasattr(conn, "body") and not all(
            may(actor.role, a) for a in refine[1].values()):  # only a role the body could refuse reads it
        action = await _body_action(conn, action, *refine)
    if not may(actor.role, action):
        raise _deny(conn, 403, f"signed in as {actor.name} ({actor.role}): the {actor.role} role may not "
                    f"{ACTION_WORDS[action]}")
    if not in_scope(actor.role, actor.subject_id, conn.scope.get("path_params", {}), conn.query_params):
        raise _deny(conn, 403, f"this is the screen of subject {actor.subject_id}: it may not reach another "
                    "subject's")
    return actor


async def _body_action(conn: HTTPConnection, action: Action, field: str, actions: dict[str, Action]) -> Action:
    """The action a body names in ``field`` (POST /api/events: its type). A large body is parsed in a
    worker thread, as the routes do (app.api.intake), so no body holds the event loop and the e-stop."""
    body = await conn.body()  # type: ignore[attr-defined]  # a Request: the caller checked hasattr(conn, "body")
    try:
        data = (json.loads(body or b"{}") if len(body) <= OFFLOAD_BYTES
                else await anyio.to_thread.run_sync(json.loads, body))
    except (ValueError, RecursionError):  # not JSON, or nested too deep: the route answers 422
        return action
    value = data.get(field) if isinstance(data, dict) else None
    return actions.get(value, action) if isinstance(value, str) else action


def actor_name(conn: HTTPConnection) -> str:
    """The audit's "who": the signed-in account (the X-Station-User header is not trusted)."""
    actor = identify(conn)
    if actor is None:
        raise HTTPException(401, "sign in first")
    return actor.name


Authorized = Depends(authorize)
ActorDep = Annotated[Actor | None, Depends(authorize)]
