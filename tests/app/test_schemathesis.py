"""Schemathesis against the running station's own OpenAPI schema: no input the schema allows (or
nearly allows) may answer 5xx. Bounded: a few cases per operation, a few hundred in all, derandomised
so a failure repeats.

The station is real (the virtual pedal, the loop, the recorder on a SQLite file; the arm over EGM with no
controller) and shared by the module: the generated calls reach every route as a client would.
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
from tests.quiet import without_devices
from tests.signin import bearer, sign_in

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # a few hundred requests against a whole station

CASES_PER_OPERATION = 6


@pytest.fixture(scope="module")
def station_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    data = tmp_path_factory.mktemp("schemathesis") / "data"
    # schemathesis calls the app as host "testserver"; it is allowed here so the calls reach the routes
    # the pedal (its routes answer from its samples), no arm: the loop waits for a controller that never
    # comes (a run is refused with a 409), so the station costs the machine little while it is fuzzed
    settings = Settings(data_dir=data, viser_port=0, allowed_hosts=["testserver"],
                        **{**without_devices(), "pedal_port": "virtual"}, _env_file=None)
    with TestClient(create_app(settings)) as client:
        sign_in(client, "experimenter")
        wait_for(lambda: client.get("/api/health").json()["link"]["connected"], 15)
        client.post("/api/studies", json={"name": "fuzzed"})  # ids 1 exist, so deeper code runs too
        yield client.app, dict(sign_in(client, "admin", "fuzz-admin").headers)


def test_no_generated_request_gets_a_server_error(station_app) -> None:
    station_app, signed_in = station_app
    # an admin reads everything, an experimenter runs everything: each case is sent as one that may call it
    experimenter = bearer(station_app.state.sessionmaker, "experimenter", "fuzz-experimenter")
    admin = {"Authorization": signed_in["authorization"]}
    api_schema = schemathesis.openapi.from_asgi("/openapi.json", station_app, headers=experimenter)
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
            needs_admin = case.path.startswith(("/api/audit", "/api/export", "/api/accounts"))
            response = case.call(headers=admin if needs_admin else experimenter)
            assert response.status_code not in (401, 403) or case.path.startswith("/api/accounts"), (
                case.method, case.formatted_path, response.text[:200])
            if response.status_code >= 500:
                failures.append((case.method, case.formatted_path, case.query, case.body, response.status_code,
                                 response.text[:300]))

        run()
    assert failures == []
    assert calls >= 150, f"only {calls} cases ran"
