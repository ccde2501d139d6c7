"""Schemathesis against the running station's own OpenAPI schema: no input the schema allows (or
nearly allows) may answer 5xx. Bounded: a few cases per operation, a few hundred in all, derandomised
so a failure repeats.

The station is real (virtual devices, pybullet, the recorder on a SQLite file) and shared by the module:
the generated calls reach every route as a client would.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

from app.main import create_app
from app.settings import Settings
from tests.app.conftest import wait_for

CASES_PER_OPERATION = 6


@pytest.fixture(scope="module")
def station_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    data = tmp_path_factory.mktemp("schemathesis") / "data"
    with TestClient(create_app(Settings(data_dir=data, viser_port=0, _env_file=None))) as client:
        wait_for(lambda: client.get("/api/health").json()["link"]["connected"], 15)
        client.post("/api/studies", json={"name": "fuzzed"})  # ids 1 exist, so deeper code runs too
        yield client.app


def test_no_generated_request_gets_a_server_error(station_app) -> None:
    api_schema = schemathesis.openapi.from_asgi("/openapi.json", station_app)
    failures: list[tuple] = []
    calls = 0
    for result in api_schema.get_all_operations():
        operation = result.ok()

        @settings(max_examples=CASES_PER_OPERATION, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(case=operation.as_strategy())
        def run(case) -> None:
            nonlocal calls
            calls += 1
            response = case.call()
            if response.status_code >= 500:
                failures.append((case.method, case.formatted_path, case.query, case.body, response.status_code,
                                 response.text[:300]))

        run()
    assert failures == []
    assert calls >= 150, f"only {calls} cases ran"
