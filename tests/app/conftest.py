"""Fixtures for the app: a real station (virtual devices behind ptys) on a temporary data folder."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.signin import station_client


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.005) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(step)
    return time.monotonic() - t0


@pytest.fixture
def station_settings(tmp_path) -> Settings:
    return Settings(data_dir=tmp_path / "data", viser_port=0, _env_file=None)


@pytest.fixture(params=["thread", "process"])
def both_loops_settings(request, tmp_path) -> Settings:
    """The station with its control loop in a thread, then in a process: one contract, one set of tests.

    A test module opts in by overriding `station_settings` with it (test_station_api.py does)."""
    return Settings(data_dir=tmp_path / "data", viser_port=0, control_process=request.param == "process",
                    _env_file=None)


def started(settings: Settings) -> Iterator[TestClient]:
    """A started station on ``settings`` and an experimenter's client, once the pedal link is up (if it has
    a pedal)."""
    with station_client(create_app(settings)) as c:
        if settings.pedal_port != "none":
            wait_for(lambda: c.get("/api/health").json()["link"]["connected"], 60)
        yield c


@pytest.fixture
def client(station_settings) -> Iterator[TestClient]:
    """A fresh station for each test (a test that changes what the next one would see)."""
    yield from started(station_settings)


@pytest.fixture(scope="module")
def module_station(request, tmp_path_factory) -> Iterator[TestClient]:
    """One station for all the tests of a module that leave it as they found it (no e-stop left latched,
    no run left running): a module opts in by a ``client`` fixture that returns ``shared_client`` (below),
    and sets the station's own settings in a module-level ``STATION_OPTIONS`` dict."""
    options = getattr(request.module, "STATION_OPTIONS", {})
    yield from started(Settings(data_dir=tmp_path_factory.mktemp("station") / "data", viser_port=0,
                                _env_file=None, **options))


@pytest.fixture(scope="module", params=["thread", "process"])
def module_station_both_loops(request, tmp_path_factory) -> Iterator[TestClient]:
    """One station per loop kind (thread, then process) for a module's tests: app/loop.py's contract."""
    yield from started(Settings(data_dir=tmp_path_factory.mktemp(request.param) / "data", viser_port=0,
                                control_process=request.param == "process", _env_file=None))


@pytest.fixture
def shared_client(module_station) -> TestClient:
    """The module's station, checked to be as a test expects it: not e-stopped, no run on the loop."""
    return as_found(module_station)


@pytest.fixture
def shared_client_both_loops(module_station_both_loops) -> TestClient:
    return as_found(module_station_both_loops)


def as_found(c: TestClient) -> TestClient:
    snap = c.get("/api/teleop/state").json()["snapshot"]
    assert not snap["safety"]["estop"] and snap.get("run") is None, (
        f"an earlier test of this module left the shared station e-stopped or running: {snap['safety']}")
    c.put("/api/virtual/foot", json={})
    c.put("/api/virtual/buttons", json={"mask": 0})
    return c
