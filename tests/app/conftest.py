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


@pytest.fixture
def client(station_settings) -> Iterator[TestClient]:
    with station_client(create_app(station_settings)) as c:
        wait_for(lambda: c.get("/api/health").json()["link"]["connected"], 15)
        yield c
