"""The Alembic migration builds exactly the models' schema, and tears it down again."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, text
from sqlalchemy.exc import DatabaseError

from app.db.migrate import downgrade_to_base, upgrade_to_head
from app.db.models import Base
from app.db.session import make_engine

pytestmark = pytest.mark.both_backends  # migrations differ by backend


@pytest.fixture
def empty_url(backend: str, test_databases) -> str:
    url = test_databases.empty(backend)
    yield url
    test_databases.drop(url)


def test_upgrade_then_downgrade_on_a_real_database(empty_url: str) -> None:
    upgrade_to_head(empty_url)
    engine = make_engine(empty_url)
    try:
        tables = set(inspect(engine).get_table_names())
        assert set(Base.metadata.tables) <= tables
        with engine.connect() as connection:
            assert connection.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0010"
        engine.dispose()
        downgrade_to_base(empty_url)
        left = set(inspect(engine).get_table_names())
        assert left & set(Base.metadata.tables) == set()
        upgrade_to_head(empty_url)  # and up again: the downgrade left nothing behind (triggers, function)
        assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_models_and_migration_agree(engine) -> None:
    with engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        assert compare_metadata(context, Base.metadata) == []


@pytest.mark.parametrize("statement", [
    "UPDATE audit_log SET who = 'mallory'",
    "DELETE FROM audit_log",
])
def test_database_triggers_refuse_changing_the_audit_log(engine, statement: str) -> None:
    with engine.begin() as connection:
        connection.execute(text(
            "INSERT INTO audit_log (at, who, action, table_name) VALUES (CURRENT_TIMESTAMP, 'a', 'create', 't')"
        ))
    with pytest.raises(DatabaseError, match="append-only"), engine.begin() as connection:
        connection.execute(text(statement))
    with engine.connect() as connection:
        assert connection.execute(text("SELECT who FROM audit_log")).scalars().all() == ["a"]


def test_upgrade_works_from_any_working_directory(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    url = f"sqlite:///{tmp_path / 'elsewhere.db'}"
    upgrade_to_head(url)
    engine = make_engine(url)
    try:
        assert "trials" in inspect(engine).get_table_names()
        with engine.connect() as connection:
            assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
    finally:
        engine.dispose()


def _sql(engine, *statements: str) -> None:
    with engine.begin() as connection:
        for statement in statements:
            connection.execute(text(statement))


def test_revision_0003_labels_old_accuracy_rows_training_and_keeps_every_check(empty_url: str) -> None:
    """Rows fitted before 0003 scored the model on its own data: after the upgrade they say so."""
    from alembic import command

    from app.db.migrate import alembic_config

    command.upgrade(alembic_config(empty_url), "0001")
    engine = make_engine(empty_url)
    try:
        _sql(engine,
             "INSERT INTO studies (id, name, definition_name, definition, seed, created_at) "
             "VALUES (1, 's', 'tiny', '{}', 1, CURRENT_TIMESTAMP)",
             "INSERT INTO subjects (id, study_id, code, sex, created_at) VALUES (1, 1, 'S01', 'male', CURRENT_TIMESTAMP)",
             "INSERT INTO mapping_models (id, subject_id, method, model, active, created_at) "
             "VALUES (1, 1, 'statics', '{}', false, CURRENT_TIMESTAMP)",
             "INSERT INTO mapping_accuracy (model_id, direction, n_samples, n_correct, accuracy) "
             "VALUES (1, 'L', 10, 10, 1.0)",
             "INSERT INTO trials (subject_id, task, interface, phase, index, status, wrong_movements, "
             "collisions_count, collisions_duration_s, eye_checks_count, eye_checks_duration_s, started_at, "
             "started_ns) VALUES (1, 'peg', 'pedal', 'task', 1, 'completed', 0, 0, 0, 0, 0, CURRENT_TIMESTAMP, 0)"
             .replace(" index,", ' "index",'))
        engine.dispose()
        upgrade_to_head(empty_url)
        with engine.connect() as connection:
            assert connection.execute(text("SELECT evaluation FROM mapping_accuracy")).scalars().all() == ["training"]
            assert connection.execute(text("SELECT rate_hz FROM mapping_models")).scalar() is None
            assert connection.execute(text("SELECT foot FROM trials")).scalar() is None
        # the same direction scored held out and on the training data: two rows, one per evaluation
        _sql(engine, "INSERT INTO mapping_accuracy (model_id, evaluation, direction, n_samples, n_correct, accuracy) "
                     "VALUES (1, 'held_out', 'L', 10, 8, 0.8)")
        _sql(engine, "UPDATE trials SET foot = 'left'")
        for bad in ("INSERT INTO mapping_accuracy (model_id, evaluation, direction, n_samples, n_correct, accuracy) "
                    "VALUES (1, 'held_out', 'L', 10, 8, 0.8)",  # the (model, evaluation, direction) key
                    "INSERT INTO mapping_accuracy (model_id, evaluation, direction, n_samples, n_correct, accuracy) "
                    "VALUES (1, 'fresh', 'R', 10, 8, 0.8)",  # an evaluation that is none of the three
                    "INSERT INTO mapping_accuracy (model_id, evaluation, direction, n_samples, n_correct, accuracy) "
                    "VALUES (1, 'held_out', 'R', 10, 11, 1.1)",  # 0001's count check survived the rebuild
                    "UPDATE trials SET foot = 'both'"):
            with pytest.raises(DatabaseError):
                _sql(engine, bad)
        engine.dispose()
        command.downgrade(alembic_config(empty_url), "0001")
        with engine.connect() as connection:
            rows = connection.execute(text("SELECT direction, n_correct FROM mapping_accuracy")).all()
            assert [tuple(r) for r in rows] == [("L", 8)], "one row per direction: the held-out one is kept"
            assert "foot" not in {c["name"] for c in inspect(connection).get_columns("trials")}
    finally:
        engine.dispose()
