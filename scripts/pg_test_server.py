"""A throw-away PostgreSQL server in a temporary folder, for the database tests.

Why: the station must run the same code on PostgreSQL as on SQLite, and the only honest check is a real
server. Debian's ``postgresql`` package provides initdb/pg_ctl (``make test`` installs it through
scripts/setup-test-system.sh). PostgreSQL refuses to run as root, so when the tests run as root the server
is run as the ``postgres`` OS user (``runuser``), with its data folder owned by that user. It listens on
127.0.0.1 on a free port with trust authentication and fsync off (speed; the data is thrown away).

Run by hand: ``python scripts/pg_test_server.py`` starts one, prints its URL, and stops on Enter.
"""

from __future__ import annotations

import glob
import logging
import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

logger = logging.getLogger(__name__)


class PostgresMissingError(RuntimeError):
    """The PostgreSQL server binaries are not installed."""


def find_pg_bin() -> Path:
    """The folder of initdb/pg_ctl (newest Debian postgresql), or a clear error."""
    candidates = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(p.split("/")[4]))
    if candidates:
        return Path(candidates[-1]).parent
    found = shutil.which("initdb")
    if found:
        return Path(found).parent
    raise PostgresMissingError(
        "PostgreSQL server binaries (initdb, pg_ctl) not found: run `make test`, whose setup step "
        "(scripts/setup-test-system.sh) installs Debian's postgresql package"
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class PostgresServer:
    """One server; ``start()`` returns its base URL (database ``postgres``)."""

    # A running test must never wait forever for a server that will not come up.
    start_timeout_s: float = 30.0
    port: int = 0
    root: Path | None = None
    _as_user: list[str] = field(default_factory=list)
    _bin: Path | None = None
    _options: str = ""

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def url_for(self, database: str) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{database}"

    def _run(self, *args: str) -> None:
        result = subprocess.run([*self._as_user, *args], capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            raise RuntimeError(f"{args[0]} failed ({result.returncode}): {result.stderr or result.stdout}")

    def start(self) -> str:
        self._bin = find_pg_bin()
        self.root = Path(tempfile.mkdtemp(prefix="station-pg-"))
        data = self.root / "data"
        if os.geteuid() == 0:
            import pwd

            pw = pwd.getpwnam("postgres")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            self._as_user = ["runuser", "-u", "postgres", "--"]
        self.port = _free_port()
        self._run(str(self._bin / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres", "--no-sync",
                  "-E", "UTF8", "--locale=C")
        options = (
            f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.root} -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=50"
        )
        self._options = options
        self._pg_ctl_start()
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    logger.info("postgres up on port %d in %s", self.port, self.root)
                    return self.url
            time.sleep(0.05)
        raise RuntimeError(f"postgres did not accept connections on port {self.port}")

    def _pg_ctl_start(self) -> None:
        assert self.root is not None and self._bin is not None
        self._run(str(self._bin / "pg_ctl"), "-D", str(self.root / "data"), "-o", self._options, "-l",
                  str(self.root / "log"), "-w", "-t", str(int(self.start_timeout_s)), "start")

    def pause(self) -> None:
        """Stop the server and keep its data (a database lost mid-trial, in a test); ``resume`` restarts it."""
        assert self.root is not None and self._bin is not None
        self._run(str(self._bin / "pg_ctl"), "-D", str(self.root / "data"), "-m", "immediate", "-w", "stop")

    def resume(self) -> None:
        """Start the paused server again, on the same port with the same data."""
        self._pg_ctl_start()

    def stop(self) -> None:
        if self.root is None or self._bin is None:
            return
        root, self.root = self.root, None
        try:
            self._run(str(self._bin / "pg_ctl"), "-D", str(root / "data"), "-m", "immediate", "-w", "stop")
        except Exception:  # noqa: BLE001 - teardown must still remove the folder
            logger.exception("pg_ctl stop failed")
        shutil.rmtree(root, ignore_errors=True)


class TestDatabases:
    """Fresh, migrated databases for tests: a copy of a template migrated once per backend.

    SQLite: the template file is copied; PostgreSQL: ``CREATE DATABASE ... TEMPLATE`` (a file copy inside
    the server), so every test starts from the real migration without paying for it each time.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self._counter = 0
        self._sqlite_template: Path | None = None
        self._pg_template = False

    def _next(self) -> int:
        self._counter += 1
        return self._counter

    def new(self, backend: str) -> str:
        from app.db.migrate import upgrade_to_head

        if backend == "sqlite":
            if self._sqlite_template is None:
                template = self.root / "template.db"
                upgrade_to_head(f"sqlite:///{template}")
                self._sqlite_template = template
            target = self.root / f"test{self._next()}.db"
            shutil.copyfile(self._sqlite_template, target)
            return f"sqlite:///{target}"
        if backend == "postgresql":
            server = shared_server()
            if not self._pg_template:
                self._execute(server, "CREATE DATABASE station_template")
                upgrade_to_head(server.url_for("station_template"))
                self._pg_template = True
            name = f"station_test_{os.getpid()}_{self._next()}"
            self._execute(server, f"CREATE DATABASE {name} TEMPLATE station_template")
            return server.url_for(name)
        raise ValueError(f"unknown backend {backend!r}")

    def drop(self, url: str) -> None:
        if url.startswith("postgresql"):
            name = url.rsplit("/", 1)[1]
            self._execute(shared_server(), f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")

    def empty(self, backend: str) -> str:
        """A URL of an empty database (no tables), for migration tests."""
        if backend == "sqlite":
            return f"sqlite:///{self.root / f'empty{self._next()}.db'}"
        server = shared_server()
        name = f"station_empty_{os.getpid()}_{self._next()}"
        self._execute(server, f"CREATE DATABASE {name}")
        return server.url_for(name)

    @staticmethod
    def _execute(server: PostgresServer, sql: str) -> None:
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=server.port, user="postgres", dbname="postgres",
                             autocommit=True) as connection:
            connection.execute(sql)


_shared: PostgresServer | None = None


def shared_server() -> PostgresServer:
    """One server per test session, shared by every conftest that asks (started on first use)."""
    global _shared
    if _shared is None:
        server = PostgresServer()
        server.start()
        _shared = server
    return _shared


_shared_databases: TestDatabases | None = None


def shared_test_databases(root: Path) -> TestDatabases:
    """One TestDatabases per test session (tests/db and tests/api share templates and name counter)."""
    global _shared_databases
    if _shared_databases is None:
        _shared_databases = TestDatabases(root)
    return _shared_databases


def stop_shared_server() -> None:
    global _shared, _shared_databases
    _shared_databases = None
    if _shared is not None:
        _shared.stop()
        _shared = None


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    srv = PostgresServer()
    print(srv.start())
    try:
        input("running; press Enter to stop\n")
    finally:
        srv.stop()
