"""The loop runs a trial with the loaded study definition's numbers, not literals of the code (issue: 300 s).

A pilot's definition with a 1.5 s peg limit, LEDs starting lit and the plate as a wrong area: the run the
station starts for a recorded trial carries exactly those.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.app.conftest import wait_for

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


@pytest.fixture
def pilot_client(tmp_path):
    data = json.loads((EXPERIMENTS / "tiny.json").read_text(encoding="utf-8"))
    data["name"] = "pilot"
    peg = data["tasks"]["peg"]
    peg.update(time_limit_s=1.5, led_start="on", wrong_areas=["peg_side", "board"],
               board=str(EXPERIMENTS / peg["board"]))
    data["tasks"]["wire"]["board"] = str(EXPERIMENTS / data["tasks"]["wire"]["board"])
    path = tmp_path / "pilot.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    settings = Settings(data_dir=tmp_path / "data", viser_port=0, study_file=path, _env_file=None)
    with TestClient(create_app(settings)) as c:
        wait_for(lambda: c.get("/api/health").json()["link"]["connected"], 15)
        yield c


def test_a_recorded_peg_trial_runs_under_the_definitions_limit_and_led_state(pilot_client) -> None:
    c = pilot_client
    study = c.post("/api/studies", json={"name": f"pilot {time.monotonic_ns()}"}).json()
    sid = c.post(f"/api/studies/{study['id']}/subjects", json={"code": "P01", "sex": "female"}).json()["id"]
    tid = c.post(f"/api/subjects/{sid}/trials", json={"task": "peg", "interface": "buttons",
                                                     "phase": "practice"}).json()["id"]
    c.put("/api/virtual/buttons", json={"mask": 0})
    assert c.post(f"/api/trials/{tid}/run", json={}).status_code == 200
    wait_for(lambda: (c.get("/api/teleop/state").json()["snapshot"].get("run") or {}).get("trial_id") == tid, 3)
    run = c.get("/api/teleop/state").json()["snapshot"]["run"]
    assert run["time_limit_s"] == 1.5, "the definition's limit, not the 300 s fallback"
    assert run["leds"] == ["on"] * 5, "the definition's LED start state"
    assert c.post("/api/teleop/stop").status_code == 200
    wait_for(lambda: c.get(f"/api/trials/{tid}").json()["status"] != "running", 3)
