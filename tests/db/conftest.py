"""Database fixtures: every test that asks for ``db_url`` runs on SQLite and on a real PostgreSQL.

The PostgreSQL server is started once per test session in a temporary folder (scripts/pg_test_server.py)
and shared with tests/api. Missing server binaries fail with a message telling to run ``make test``.
"""

from __future__ import annotations

import importlib.util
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
        path = Path(__file__).resolve().parents[2] / "scripts" / "pg_test_server.py"
        spec = importlib.util.spec_from_file_location(_NAME, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[_NAME] = module
        spec.loader.exec_module(module)
    return sys.modules[_NAME]


pg = _pg_module()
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


@pytest.fixture
def subject_id(session_factory: sessionmaker[Session]) -> int:
    """A study with one subject (and its schedule); returns the subject id."""
    from app.db.models import Schedule, Study, Subject

    with session_factory() as session:
        study = Study(name="study", definition_name="tiny", definition={"name": "tiny"}, seed=7)
        session.add(study)
        session.flush()
        subject = Subject(study_id=study.id, code="S01", sex="female", age=30)
        session.add(subject)
        session.flush()
        session.add(Schedule(subject_id=subject.id, counterbalance_group=1, first_interface="pedal",
                             interface_order="pedal,buttons", seed=7, subject_index=0, tie_broken=True))
        session.commit()
        return subject.id


@pytest.fixture
def make_trial(session_factory: sessionmaker[Session]):
    """make_trial(subject_id, index=1, status="running") -> trial id."""
    import time

    from app.db.models import Trial

    def make(subject: int, *, index: int = 1, status: str = "running") -> int:
        with session_factory() as session:
            trial = Trial(subject_id=subject, task="peg", interface="pedal", phase="task", index=index,
                          arrangement_index=0, day=2, status=status, started_ns=time.monotonic_ns())
            session.add(trial)
            session.commit()
            return trial.id

    return make
