"""Signed-in test clients: accounts made in the test's own database, a Bearer token on the client.

Why: every route asks for a signed-in account (app/auth); the tests sign in as the role they act as, the
way a lab script does (``python -m app users token NAME``), so nothing in the station is relaxed for them.
"""

from __future__ import annotations

from collections.abc import Iterator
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
