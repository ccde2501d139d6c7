"""The admin's report of the current study through the station's API: 404 before a study exists, 202 and a
worker thread on regenerate (the event loop answers meanwhile), then the HTML and the CSV of its numbers;
the observer is refused (the rights table)."""

from __future__ import annotations

import csv
import io
import time

import pytest
from fastapi.testclient import TestClient

from app.analysis.simulate import SimulationConfig, run_study
from app.main import create_app
from app.settings import Settings
from tests.quiet import without_devices
from tests.signin import BASE_URL, bearer

pytestmark = pytest.mark.integration  # a whole station

SUBJECTS = 3


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("report") / "data", viser_port=0, **without_devices(),
                        _env_file=None)
    with TestClient(create_app(settings), base_url=BASE_URL) as client:
        yield client, settings


def _wait_ready(client: TestClient, headers: dict[str, str], timeout_s: float = 900.0) -> dict:
    """Poll until the job ends; the limit only stops a hung job (a loaded machine takes minutes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = client.get("/api/analysis/report", headers=headers).json()
        if status["state"] != "running":
            return status
        time.sleep(0.2)
    raise AssertionError("the report did not finish")


def test_the_current_studys_report_is_regenerated_and_served(station) -> None:
    client, settings = station
    factory = client.app.state.sessionmaker
    admin = bearer(factory, "admin")
    experimenter = bearer(factory, "experimenter")
    none_yet = client.get("/api/analysis/report", headers=admin)  # a new station: no study, not an error
    assert none_yet.status_code == 200 and none_yet.json()["study_id"] is None and none_yet.json()["state"] == "none"
    assert client.post("/api/analysis/report", headers=admin).status_code == 404  # nothing to make it of
    assert client.get("/api/analysis/report", params={"study_id": 99}, headers=admin).status_code == 404

    run_study(settings.db_url, config=SimulationConfig(subjects=SUBJECTS, seed=7, mode="generated"))
    status = client.get("/api/analysis/report", headers=admin).json()
    assert status["state"] == "none" and status["html"] is None
    assert client.get("/api/analysis/report.html", headers=admin).status_code == 404

    started = client.post("/api/analysis/report", headers=experimenter)
    assert started.status_code == 202 and started.json()["state"] == "running"
    again = client.post("/api/analysis/report", headers=admin)  # one at a time: the running one is reported
    assert again.status_code == 202
    assert client.get("/api/health", headers=admin).status_code == 200  # the loop serves meanwhile
    status = _wait_ready(client, admin)
    assert status["state"] == "ready", status
    assert status["subjects"] == SUBJECTS and status["requested_by"] == "experimenter"
    page = client.get(status["html"], headers=admin)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "Study report" in page.text and "data:image/png;base64," in page.text
    numbers = list(csv.DictReader(io.StringIO(client.get(status["numbers_csv"], headers=experimenter).text)))
    assert len(numbers) == status["numbers"]
    assert {"learning pooled", "comparison", "mixed model", "questionnaire", "mapping accuracy"} <= {
        r["section"] for r in numbers}
    subjects = [r for r in numbers if r["section"] == "study" and r["statistic"] == "subjects"]
    assert subjects[0]["value"] == str(SUBJECTS)

    observer = bearer(factory, "observer")
    refused = client.post("/api/analysis/report", headers=observer)
    assert refused.status_code == 403 and "the observer role may not read or regenerate" in refused.json()["detail"]
    assert client.get("/api/analysis/report?study_id=999", headers=admin).status_code == 404
