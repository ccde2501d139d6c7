"""The suite's tiers and shared database fixtures.

Tiers (docs/TESTING.md): a test marked ``integration`` (or ``slow``, ``browser``, ``postgres``,
``firmware``, which imply it) may start processes, open ports and ptys and sleep; every other test is of
the fast tier (`make check`), and this file holds it to that: starting a process, opening a pty, binding
or connecting a socket, or sleeping in the test's own thread fails the test with a message saying how to
mark it.

Every test that asks for ``db_url`` runs on SQLite; a test (or module) marked ``both_backends`` runs on a
real PostgreSQL as well (its PostgreSQL case is marked ``postgres``): locks, concurrency, migrations and
column types, where the backends differ. The PostgreSQL server is started once per test session in a
temporary folder (scripts/pg_test_server.py), on the first such case. Missing server binaries fail with a
message telling to run ``make test``.
"""

from __future__ import annotations

import importlib.util
import os
import pty
import socket
import subprocess
import sys
import threading
import time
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
SYSTEM_MARKERS = ("slow", "browser", "postgres", "firmware")  # each implies integration
TIER_BY_FOLDER = {"web": "browser", "firmware": "firmware"}
# fixtures that start a station, a device process or a server: a test that uses one is integration
INTEGRATION_FIXTURES = {"station_settings", "module_station", "module_station_both_loops", "pedal_device",
                        "buttons_device", "browser"}
POSTGRES_FIXTURES = {"pg_url"}  # a shared PostgreSQL database (tests/multisite)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        folder = Path(str(item.path)).parent.name
        if folder in TIER_BY_FOLDER:
            item.add_marker(TIER_BY_FOLDER[folder])
        fixtures = set(getattr(item, "fixturenames", ()))
        if POSTGRES_FIXTURES & fixtures:
            item.add_marker("postgres")
        if INTEGRATION_FIXTURES & fixtures:
            item.add_marker("integration")
        if any(item.get_closest_marker(m) for m in SYSTEM_MARKERS) and not item.get_closest_marker("integration"):
            item.add_marker("integration")
        # `make test` runs two pytest-xdist workers with --dist loadgroup (in the order below): a module's
        # tests stay on one worker (its module-scoped station is started once), the browser tests share one
        # Chromium on one worker, and the PostgreSQL cases one server
        if not item.get_closest_marker("xdist_group"):
            group = ("browser" if item.get_closest_marker("browser")
                     else "postgres" if item.get_closest_marker("postgres") else item.nodeid.split("::")[0])
            item.add_marker(pytest.mark.xdist_group(group))
    # Longest first: a worker takes the next group when it is done, so the browser group (a third of the
    # run) starts at once rather than last, then the modules with slow tests, then the rest. Each group's
    # tests keep their order (test_tiny_study.py's steps run in file order).
    def rank(item: pytest.Item) -> int:
        return 0 if item.get_closest_marker("browser") else 1 if item.get_closest_marker("slow") else 2

    group_of = {id(item): _group(item) for item in items}
    group_rank: dict[str, int] = {}
    for item in items:
        group = group_of[id(item)]
        group_rank[group] = min(group_rank.get(group, 2), rank(item))
    items.sort(key=lambda item: group_rank[group_of[id(item)]])


def _group(item: pytest.Item) -> str:
    """The item's xdist group (every item has one by now: its own mark or the one given above)."""
    mark = item.get_closest_marker("xdist_group")
    assert mark is not None
    return str(mark.args[0] if mark.args else mark.kwargs["name"])


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "backend" in metafunc.fixturenames:
        params = [pytest.param("sqlite", id="sqlite")]
        if metafunc.definition.get_closest_marker("both_backends"):
            params.append(pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgres))
        metafunc.parametrize("backend", params, indirect=True)


def pytest_configure(config: pytest.Config) -> None:
    # matplotlib lists the system's fonts with `fc-list` the first time it is imported on a machine (then
    # caches them): do it here, once, so a fast-tier report test does not start that process itself
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.font_manager  # noqa: F401


class FastTierViolation(AssertionError):
    pass


def _refuse(what: str):
    def refuse(*args: object, **kwargs: object) -> None:
        raise FastTierViolation(f"a fast-tier test {what}: mark it `integration` (or slow, browser, postgres, "
                                f"firmware) if it must, or give it a stepped clock / in-memory part instead")
    return refuse


@pytest.fixture(autouse=True)
def _fast_tier_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A test not marked integration starts no process, opens no pty or socket, and does not sleep."""
    if request.node.get_closest_marker("integration"):
        yield
        return
    main = threading.get_ident()
    real_sleep = time.sleep

    def sleep(seconds: float) -> None:
        if threading.get_ident() == main:
            _refuse(f"slept {seconds} s")()
        real_sleep(seconds)

    monkeypatch.setattr(subprocess.Popen, "_execute_child", _refuse("started a process"))
    monkeypatch.setattr(os, "fork", _refuse("forked a process"))
    monkeypatch.setattr(os, "openpty", _refuse("opened a pty"))
    monkeypatch.setattr(pty, "openpty", _refuse("opened a pty"))
    monkeypatch.setattr(socket.socket, "bind", _refuse("bound a socket"))
    monkeypatch.setattr(socket.socket, "connect", _refuse("connected a socket"))
    monkeypatch.setattr(socket.socket, "connect_ex", _refuse("connected a socket"))
    monkeypatch.setattr(time, "sleep", sleep)
    import multiprocessing.process

    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", _refuse("started a process"))
    yield


@pytest.fixture(scope="session")
def test_databases(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    try:
        yield pg.shared_test_databases(tmp_path_factory.mktemp("databases"))
    finally:
        pg.stop_shared_server()


@pytest.fixture
def backend(request: pytest.FixtureRequest) -> str:
    """sqlite, or postgresql for a test marked both_backends (pytest_generate_tests)."""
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
