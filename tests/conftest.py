"""Shared database fixtures: every test that asks for ``db_url`` runs on SQLite and on a real PostgreSQL.

The PostgreSQL server is started once per test session in a temporary folder (scripts/pg_test_server.py)
and shared with tests/api. Missing server binaries fail with a message telling to run ``make test``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.db.session import make_engine, make_sessionmaker

_NAME = "station_pg_test_server"


def _pg_module():
    if _NAME not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "scripts" / "pg_test_server.py"
        spec = importlib.util.spec_from_file_location(_NAME, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[_NAME] = module
        spec.loader.exec_module(module)
    return sys.modules[_NAME]


pg = _pg_module()

# The suite runs on shared, loaded machines, where a tick 10 ms late (the station's watchdog bound) comes
# every few seconds and holds the arm until neutral input; tests that hold a pedal push or a button for a
# whole trial would then stall. Stations started by tests (in this process or as `python -m app`
# children, which inherit the environment) get a 250 ms bound and no run limit; the watchdog's own tests
# set theirs.
os.environ.setdefault("STATION_CONTROL_LATE_MS", "250")
os.environ.setdefault("STATION_CONTROL_LATE_RUN", "100000")
BACKENDS = ["sqlite", "postgresql"]


@pytest.fixture(scope="session")
def test_databases(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    try:
        yield pg.shared_test_databases(tmp_path_factory.mktemp("databases"))
    finally:
        pg.stop_shared_server()


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def db_url(backend: str, test_databases) -> Iterator[str]:
    try:
        url = test_databases.new(backend)
    except pg.PostgresMissingError as exc:
        pytest.fail(str(exc))
    yield url
    test_databases.drop(url)


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    eng = make_engine(db_url)
    yield eng
    eng.dispose()


@pytest.fixture
def session_factory(engine: Engine) -> sessionmaker[Session]:
    return make_sessionmaker(engine)
