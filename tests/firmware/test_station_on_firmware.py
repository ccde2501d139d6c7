"""The station and a whole A3 trial on the emulated firmware: `STATION_PEDAL_PORT=sim` and
`STATION_BUTTONS_PORT=sim` put the real Mega firmware behind the ptys the station opens.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from app.main import create_app
from app.settings import Settings
from hardware import protocol
from tests.app.conftest import wait_for
from tests.signin import station_client

ROOT = Path(__file__).resolve().parents[2]


def test_the_station_runs_on_both_emulated_boards(tmp_path, monkeypatch, build_dir) -> None:
    monkeypatch.setenv("STATION_PEDAL_PORT", "sim")
    monkeypatch.setenv("STATION_BUTTONS_PORT", "sim")
    settings = Settings(data_dir=tmp_path / "data", viser_port=0, _env_file=None)
    assert settings.pedal_port == "sim" and settings.buttons_port == "sim"
    with station_client(create_app(settings)) as c:
        wait_for(lambda: c.get("/api/health").json()["link"]["rate_hz"] > 900, 30)
        health = c.get("/api/health").json()
        pedal, buttons = health["link"], health["links"]["buttons"]
        assert pedal["device"]["firmware"] == "mega-pedal-1.0" and pedal["device"]["rate_hz"] == 1000
        assert pedal["lost"] == 0 and pedal["crc_errors"] == 0 and pedal["decode_errors"] == 0
        assert buttons["connected"] and buttons["device"]["firmware"] == "mega-buttons-1.0"
        # a push to the right through the firmware's ADC: Fx > 0 (Table 4), 8 N back through statics
        wait_for(lambda: c.get("/api/pedal/latest").json()["tared_from"] == "auto", 10)
        assert c.put("/api/virtual/foot", json={"fx": 8.0}).status_code == 200
        wait_for(lambda: abs(c.get("/api/pedal/latest").json()["wrench"]["Fx"] - 8.0) < 0.6, 10)
        assert abs(c.get("/api/pedal/latest").json()["wrench"]["Fy"]) < 0.6
        assert c.put("/api/virtual/buttons", json={"mask": protocol.BUTTON_LEFT}).status_code == 200
        assert c.put("/api/virtual/buttons", json={"mask": 64}).status_code == 422  # bad input: 4xx


def test_a_demo_peg_trial_runs_end_to_end_on_the_emulated_pedal_firmware(build_dir) -> None:
    r = subprocess.run([sys.executable, "-m", "app", "demo", "peg", "--interface", "pedal",
                        "--device", "sim"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["status"] == "completed" and out["success"] is True
    res = out["result"]
    assert out["presses"] == 5 and res["leds"] == ["on"] * 5  # A3.4.1: all five pegs
    assert out["n_wrong_hits"] == 0
    assert 0.0 < out["completion_time_s"] <= 300.0  # A3.4.1: within five minutes
