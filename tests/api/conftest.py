"""Fixtures of the API tests: the study routers over each database backend (tests/conftest.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy.orm import Session, sessionmaker

from tests.signin import sign_in

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def definition():
    from app.study import load_study

    return load_study(REPO / "experiments" / "tiny.json")


def build_app(session_factory: sessionmaker[Session], definition) -> object:
    """The routers over a database, as the lead's create_app wires them (state set, router included)."""
    from fastapi import FastAPI

    from app.api.deps import install_error_handlers
    from app.main import STUDY_ROUTERS

    app = FastAPI()
    install_error_handlers(app)
    for routes in STUDY_ROUTERS:
        app.include_router(routes.router)
    app.state.sessionmaker = session_factory
    app.state.study_definition = definition
    app.state.recorder = None
    return app


@pytest.fixture
def app_factory():
    """build_app(session_factory, definition): a fresh app, as after a server restart."""
    return build_app


@pytest.fixture
def client(session_factory: sessionmaker[Session], definition) -> Iterator[object]:
    """Signed in as an experimenter (tests/signin.py), as the console is."""
    from fastapi.testclient import TestClient

    with TestClient(build_app(session_factory, definition)) as test_client:
        yield sign_in(test_client, "experimenter")


@pytest.fixture
def admin_client(session_factory: sessionmaker[Session], definition) -> Iterator[object]:
    """Signed in as an admin: the one who reads the audit log and exports."""
    from fastapi.testclient import TestClient

    with TestClient(build_app(session_factory, definition)) as test_client:
        yield sign_in(test_client, "admin")
