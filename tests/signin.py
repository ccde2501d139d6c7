"""Signed-in test clients: accounts made in the test's own database, a Bearer token on the client.

Why: every route asks for a signed-in account (app/auth); the tests sign in as the role they act as, the
way a lab script does (``python -m app users token NAME``), so nothing in the station is relaxed for them.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.auth import accounts
from app.db.models import Account

#: TestClient's host is "testserver"; the station allows 127.0.0.1 by default (STATION_ALLOWED_HOSTS).
BASE_URL = "http://127.0.0.1"
WS_BASE = "ws://127.0.0.1"  # websocket_connect takes no base_url: a full URL sets its Host


def token_for(factory: sessionmaker[Session], role: str, name: str | None = None,
              password: str | None = None) -> str:
    """A new API token of the account ``name`` (default: the role's name), created with ``role`` if new."""
    name = name or role
    with factory() as db:
        account = db.scalars(select(Account).where(Account.name == name)).first()
        if account is None:
            account = accounts.create_account(db, name=name, role=role, password=password)
        token = accounts.new_token(db, account)
        db.commit()
    return token


def bearer(factory: sessionmaker[Session], role: str, name: str | None = None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token_for(factory, role, name)}"}


def sign_in(client: TestClient, role: str = "experimenter", name: str | None = None,
            factory: sessionmaker[Session] | None = None) -> TestClient:
    """Give ``client`` the Bearer token of an account of ``role`` (the app's database unless ``factory``)."""
    client.headers.update(bearer(factory or client.app.state.sessionmaker, role, name))
    return client


@contextmanager
def station_client(app: object, role: str = "experimenter") -> Iterator[TestClient]:
    """A started station (its lifespan runs) and a client signed in as ``role``."""
    with TestClient(app, base_url=BASE_URL) as client:
        yield sign_in(client, role)


def as_role(client: TestClient, role: str, name: str | None = None) -> TestClient:
    """Another client of the same running app, signed in as ``role`` (an admin reading the audit log...)."""
    return sign_in(TestClient(client.app, base_url=BASE_URL), role, name)


def users_command(args: list[str], env: Mapping[str, str], stdin: str = "") -> tuple[int, str, str]:
    """`python -m app users ARGS` run in this process (`app.__main__.main`, what the command calls) with
    the STATION_* settings of ``env`` and ``stdin`` as a stdin that is not a terminal: (exit status,
    stdout, stderr). A process per call costs seconds of imports; tests/auth/test_signin.py runs the
    command as a process too."""
    from app.__main__ import main as app_main

    settings = {k: v for k, v in env.items() if k.startswith("STATION_")}
    saved_env = {k: v for k, v in os.environ.items() if k.startswith("STATION_")}
    saved_stdin = sys.stdin
    out, err = io.StringIO(), io.StringIO()
    for k in saved_env:
        del os.environ[k]
    os.environ.update(settings)
    sys.stdin = io.StringIO(stdin)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = app_main(["users", *args])
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        sys.stdin = saved_stdin
        for k in settings:
            os.environ.pop(k, None)
        os.environ.update(saved_env)
    return code, out.getvalue(), err.getvalue()


def screen_client(app: object, link: str) -> TestClient:
    """A browser of the subject's monitor that opened a screen pass's ``link`` (`POST
    /api/subjects/{id}/screen-pass`): its cookie, and the CSRF header a page sends with it."""
    client = TestClient(app, base_url=BASE_URL)
    opened = client.get(link, follow_redirects=False)
    assert opened.status_code == 303, opened.text
    client.get(opened.headers["location"], headers={"accept": "text/html"})  # the page sets the CSRF cookie
    client.headers["x-csrftoken"] = client.cookies.get("station_csrf") or ""
    return client
