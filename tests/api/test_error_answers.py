"""Errors become HTTP answers in one place: the app's handlers (app.api.deps.install_error_handlers).

A route only raises what went wrong (a record not found, a conflict, a refusal of the control loop); the
status and the ``{"detail": message}`` body come from the one table of handlers, whatever router or
route class the route has. Before, each router converted its own (a route class, raw HTTPExceptions,
a helper), and an error raised where none of them caught it was a 500.
"""

from __future__ import annotations

import pytest
from fastapi import APIRouter, FastAPI
from fastapi.testclient import TestClient

from app.api.deps import BadInputError, install_error_handlers
from app.db.records import ConflictError, InvalidError, NotFoundError
from app.study import QuestionnaireError
from app.teleop import TeleopError

RAISED = {
    "missing": (NotFoundError("trial 7 not found"), 404, "trial 7 not found"),
    "conflict": (ConflictError("capture 3 is still running; finish it first"), 409,
                 "capture 3 is still running; finish it first"),
    "invalid": (InvalidError("repetition 4 of 'F': the study asks for 3"), 422,
                "repetition 4 of 'F': the study asks for 3"),
    "bad-input": (BadInputError("body.t_ns", "NaN cannot be stored"), 422, "body.t_ns: NaN cannot be stored"),
    "loop": (TeleopError("a run is in progress"), 409, "a run is in progress"),
}


def _app() -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)
    plain = APIRouter()  # the default route class: no conversion of its own

    @plain.get("/raise/{name}")
    def raising(name: str) -> dict:
        raise RAISED[name][0]

    @plain.get("/questionnaire")
    def questionnaire() -> dict:
        raise QuestionnaireError([("q1", "out of range"), ("q4", "missing")])

    app.include_router(plain)
    return app


@pytest.mark.parametrize("name", sorted(RAISED))
def test_an_error_raised_by_any_route_is_answered_with_its_status_and_message(name: str) -> None:
    _, status, message = RAISED[name]
    with TestClient(_app()) as client:
        r = client.get(f"/raise/{name}")
    assert r.status_code == status
    assert r.json() == {"detail": message}


def test_questionnaire_problems_come_back_item_by_item() -> None:
    with TestClient(_app()) as client:
        r = client.get("/questionnaire")
    assert r.status_code == 422
    assert r.json()["detail"] == "invalid questionnaire answers: q1: out of range; q4: missing"
    assert r.json()["problems"] == [{"item": "q1", "message": "out of range"},
                                    {"item": "q4", "message": "missing"}]


def test_a_database_another_program_holds_locked_is_a_503_to_retry_and_nothing_is_lost(db_url, definition) -> None:
    """An analyst's SQLite browser holding `BEGIN EXCLUSIVE` on station.db: writes answered a bare 500
    after the busy timeout (10.3 s). Now 503 with Retry-After and a message, reads still answer (WAL), and
    the same write succeeds once the lock is gone. (The busy timeout is 0.3 s here, 10 s in the station.)"""
    import sqlite3

    from sqlalchemy.engine import make_url

    from app.db.migrate import upgrade_to_head
    from app.db.session import SQLiteOptions, make_engine, make_sessionmaker
    from tests.api.conftest import build_app
    from tests.signin import sign_in

    if make_url(db_url).get_backend_name() != "sqlite":
        raise AssertionError("this test is SQLite's: another program's exclusive lock on the file")
    upgrade_to_head(db_url)
    engine = make_engine(db_url, sqlite=SQLiteOptions(busy_timeout_ms=300))
    try:
        with TestClient(build_app(make_sessionmaker(engine), definition)) as client:
            sign_in(client, "experimenter")
            analyst = sqlite3.connect(make_url(db_url).database, isolation_level=None)
            analyst.execute("BEGIN EXCLUSIVE")
            try:
                refused = client.post("/api/studies", json={"name": "while locked"})
                assert refused.status_code == 503, refused.text
                assert refused.headers["retry-after"] == "5" and "busy" in refused.json()["detail"]
                assert client.get("/api/studies").status_code == 200, "reading goes on meanwhile (WAL)"
            finally:
                analyst.execute("ROLLBACK")
                analyst.close()
            assert client.post("/api/studies", json={"name": "while locked"}).status_code == 201
            assert [s["name"] for s in client.get("/api/studies").json()] == ["while locked"]
    finally:
        engine.dispose()


def test_a_snapshot_of_the_database_is_taken_while_another_program_holds_it_locked(db_url, definition, capsys,
                                                                                   tmp_path) -> None:
    """docs/RECORDS.md's safe way to read the database while the station runs: `python -m app db snapshot
    OUT` copies it with SQLite's backup API, even while a writer holds it (WAL lets a reader on), and the
    copy has what was committed."""
    import sqlite3

    from sqlalchemy.engine import make_url

    from app.__main__ import main
    from app.db.migrate import upgrade_to_head
    from app.db.records import create_study
    from app.db.session import make_engine, make_sessionmaker

    upgrade_to_head(db_url)
    engine = make_engine(db_url)
    try:
        with make_sessionmaker(engine)() as db:
            create_study(db, name="kept", definition=definition, seed=1, who="test")
            db.commit()
        writer = sqlite3.connect(make_url(db_url).database, isolation_level=None)
        writer.execute("BEGIN EXCLUSIVE")
        writer.execute("UPDATE studies SET name = 'not committed'")
        try:
            out = tmp_path / "copy.db"
            assert main(["db", "snapshot", str(out), "--database-url", db_url]) == 0, capsys.readouterr().err
            assert main(["db", "snapshot", str(out), "--database-url", db_url]) == 2, "never overwrites"
        finally:
            writer.execute("ROLLBACK")
            writer.close()
    finally:
        engine.dispose()
    copy = sqlite3.connect(out)
    assert copy.execute("SELECT name FROM studies").fetchall() == [("kept",)]
    copy.close()
    engine.dispose()  # every connection closed: the WAL is folded in, and a snapshot of a resting file works too
    again = tmp_path / "again.db"
    assert main(["db", "snapshot", str(again), "--database-url", db_url]) == 0, capsys.readouterr().err
    assert sqlite3.connect(again).execute("SELECT count(*) FROM studies").fetchone() == (1,)
