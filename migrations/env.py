"""Alembic environment: runs the station's migrations on the URL app.db.migrate (or the CLI) gives.

Why not a URL in alembic.ini: the station has one source of the database URL (STATION_DATABASE_URL /
Settings); this file takes it from the Alembic config's attributes, else from that environment variable.
"""

from __future__ import annotations

import os

from alembic import context
from sqlalchemy import Connection

from app.db.models import Base
from app.db.session import make_engine

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = (
        config.attributes.get("url")
        or config.get_main_option("sqlalchemy.url")
        or os.environ.get("STATION_DATABASE_URL")
    )
    if not url:
        raise RuntimeError("no database URL: set STATION_DATABASE_URL or call app.db.migrate.upgrade_to_head")
    return url


def _configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        compare_type=True,
        # SQLite cannot ALTER most things in place: later migrations use batch mode there.
        render_as_batch=connection.dialect.name == "sqlite",
    )


def run_migrations_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as connection:
            _configure(connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
