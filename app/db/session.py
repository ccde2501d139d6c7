"""Engines and sessions for SQLite (WAL) and PostgreSQL (psycopg 3) from one URL.

Why this module: the recorder thread and the web requests write to the same database at once. On
SQLite that only works well in WAL mode (readers never block the writer) with a busy timeout (a second
writer waits instead of failing) and foreign keys switched on (SQLite leaves them off by default).
Acknowledged means durable: SQLite runs ``synchronous=FULL`` and PostgreSQL ``synchronous_commit=on``,
so a record the API answered 201 for is on disk before the answer.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import LOCAL_SITE

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SQLiteOptions:
    """Pragmas applied to every SQLite connection."""

    # How long a writer waits for another writer's transaction before "database is locked", ms.
    busy_timeout_ms: int = 10_000
    # FULL: every commit is on disk (the WAL fsynced) before it returns, so what the API acknowledged
    # survives an OS crash or a power cut too, not only a process crash (NORMAL's guarantee). The
    # recorder commits samples in batches of 50 ms, so the extra fsync costs it little.
    synchronous: Literal["NORMAL", "FULL", "EXTRA"] = "FULL"


def make_engine(url: str, *, sqlite: SQLiteOptions | None = None, echo: bool = False) -> Engine:
    """An engine for ``url``: ``sqlite:///path`` or ``postgresql+psycopg://user@host:port/db``."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        options = sqlite or SQLiteOptions()
        database = parsed.database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url,
            echo=echo,
            connect_args={"check_same_thread": False, "timeout": options.busy_timeout_ms / 1000},
        )

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, connection_record: Any) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={int(options.busy_timeout_ms)}")
            cursor.execute(f"PRAGMA synchronous={options.synchronous}")
            cursor.close()

        return engine
    if parsed.get_backend_name() == "postgresql":
        if parsed.get_driver_name() not in ("psycopg", ""):
            logger.warning("PostgreSQL driver %s; the station is tested with psycopg 3", parsed.drivername)
        if parsed.get_driver_name() == "":
            parsed = parsed.set(drivername="postgresql+psycopg")
        engine = create_engine(parsed, echo=echo, pool_pre_ping=True)

        @event.listens_for(engine, "connect")
        def _durable_commits(dbapi_connection: Any, connection_record: Any) -> None:
            # synchronous_commit=on (PostgreSQL's default, set here so a server or role setting cannot
            # weaken it): a commit returns only after its WAL is flushed. Outside a transaction, so no
            # rollback undoes it.
            autocommit = dbapi_connection.autocommit
            dbapi_connection.autocommit = True
            try:
                dbapi_connection.execute("SET synchronous_commit = on")
            finally:
                dbapi_connection.autocommit = autocommit

        return engine
    raise ValueError(f"unsupported database URL {url!r}: use sqlite:///... or postgresql+psycopg://...")


def make_sessionmaker(engine: Engine, *, site: str | None = None) -> sessionmaker[Session]:
    """Sessions that keep loaded values after commit (routes return objects they just committed).

    ``site``: the station's STATION_SITE; its sessions stamp it on every row they add and mean it by
    "here" (the running trial, the running capture). None: the single-station "local" site.
    """
    return sessionmaker(bind=engine, expire_on_commit=False, info={"site": site or LOCAL_SITE})


def disk_space(path: Path, floor_mb: int) -> dict[str, Any]:
    """The data folder's free space against its floor (STATION_MIN_FREE_MB): what health shows and what a
    trial's start checks (0: no floor)."""
    free_mb = shutil.disk_usage(path if path.exists() else path.parent).free / 2**20
    return {"path": str(path), "free_mb": int(free_mb), "floor_mb": floor_mb,
            "below_floor": bool(floor_mb) and free_mb < floor_mb, "low": bool(floor_mb) and free_mb < 2 * floor_mb}


def is_disk_full(exc: BaseException) -> bool:
    """Whether a database error says its disk is full: SQLite's SQLITE_FULL ("database or disk is full"),
    PostgreSQL's disk_full (SQLSTATE 53100, "could not extend file ... No space left on device")."""
    orig = getattr(exc, "orig", exc)
    if getattr(orig, "sqlite_errorname", None) == "SQLITE_FULL" or getattr(orig, "sqlstate", None) == "53100":
        return True
    text = str(orig).lower()
    return "disk is full" in text or "no space left" in text
