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
            assert connection.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0002"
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
